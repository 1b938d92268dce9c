"""The controller node: :class:`~coord_nn_control.controller.AdaptiveController` behind the
topics of :mod:`msg_config.topics` (docs/ros_graph.md, "The controller node"; the watch of
the inputs: docs/safety.md). It creates the subscriptions, publishers, services and timers
and forwards to the ROS-free decisions of :mod:`coord_nn_control.node_logic`: the pairing of
measurements (:class:`MeasurementPairing`), the start handshake (:class:`StartGate`, the
``ready`` event), the source watch (:class:`SourceWatch`), the checkpoints
(:class:`CheckpointWriter`) and the reference switches (:class:`ReferenceSwitch`); what it
reports comes from :mod:`coord_nn_control.node_status`, what its services and parameter
callback decide from :mod:`coord_nn_control.node_services`."""
from __future__ import annotations

import msg_config.quiet_start  # noqa: F401  (first: a signal while importing is quiet)

import sys
import time

from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.exceptions import InvalidTopicNameException
from std_srvs.srv import Trigger

from coord_nn_control import checkpoint, node_services
from coord_nn_control.controller import ControlOutput, build_controller
from coord_nn_control.estimators import Weights
from coord_nn_control.node_logic import CheckpointWriter, Dropped, MeasurementPairing
from coord_nn_control.node_session import NodeSession, required_keys, topic_of
from coord_nn_control.node_status import NodeCounts, Report, diagnostics, status_report
from coord_nn_control.params import CONTROLLER_PARAMS
from coord_nn_control.spatial_node import build_spatial_controller
from coord_sim.errors import CoordSimError
from coord_sim.scenario import SCENARIO_PARAMS, joint_names
from msg_config import topics as T
from msg_config.node_main import ConfiguredNode, run_node
from msg_config.node_params import CONTROLLER_NODE_PARAMS, INTERFACE_PARAMS
from msg_config.ros_parameters import declare_table
from msg_config.schema import ParameterError
from msg_config.status import StatusReporter
from msg_config.step_messages import DECODERS, ControllerMessages

#: Seconds between checks whether the command publishers are matched while an instant waits.
MATCH_POLL = 0.005


class ControllerNode(ConfiguredNode):
    """The adaptive controller as a ROS 2 node (docs/ros_graph.md).

    ``scenario`` (SCENARIO_PARAMS values) picks the core: ``planar`` builds it with
    :func:`~coord_nn_control.controller.build_controller`, ``ur5-pair`` with
    :func:`coord_nn_control.spatial_node.build_spatial_controller` (the case its parameters
    select; joints and 6-D wrenches in, the object state from arm 1's joints; the reference
    is the fixed box trajectory: ``~/hold``, trajectory and target messages are refused).

    Public attributes: ``controller`` (the core), ``fit`` (weight-fit errors), ``session``
    (the :class:`~coord_nn_control.node_session.NodeSession`) and its ``steps`` (control
    steps answered), ``dropped`` (Counter of dropped inputs by reason), ``holds``,
    ``qos_events``, ``checkpoints`` (Counters), ``last_output``, ``pairing``, ``gate``,
    ``watch``, ``writer``, ``reference`` (the :mod:`~coord_nn_control.node_logic` objects);
    ``state_subscriptions``, ``watchdog_timer``, ``counters()`` (the fields of every status
    event)."""

    steps = property(lambda self: self.counts.steps)
    dropped = property(lambda self: self.counts.dropped)
    holds = property(lambda self: self.counts.holds)
    qos_events = property(lambda self: self.counts.qos_events)
    checkpoints = property(lambda self: self.counts.checkpoints)
    last_output = property(lambda self: self.session.last_output)
    gate = property(lambda self: self.session.gate)
    watch = property(lambda self: self.session.watch)
    reference = property(lambda self: self.session.reference)
    plant_mode = property(lambda self: self.watch.plant_mode,
                          doc="What the simulator reported on simulator/status, or None.")
    cycles = property(lambda self: self.watch.cycles)

    def __init__(self, node_name: str = "controller", **node_kwargs):
        super().__init__(node_name, **node_kwargs)

    def _configure(self) -> None:
        params = declare_table(self, CONTROLLER_PARAMS)
        self.scenario = scenario = declare_table(self, SCENARIO_PARAMS)
        self.settings = s = declare_table(self, CONTROLLER_NODE_PARAMS)
        self.spatial = scenario.scenario != "planar"
        build = (lambda p: build_spatial_controller(p, scenario)) if self.spatial \
            else build_controller
        try:
            self.controller, info = build(params)
        except (CoordSimError, ValueError) as exc:
            raise ParameterError(f"the controller parameters are invalid: {exc}") from None
        self.controller.warm_up()            # not in the first control cycle
        self.fit = info.get("fit")
        self._m, self._n = self.controller.kin.m, self.controller.kin.n
        self.interface = names = T.interface(declare_table(self, INTERFACE_PARAMS), self._m,
                                             self._n, joint_names(scenario))
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.pairing = MeasurementPairing(
            lambda: required_keys(self._m, self.controller.gains.measured_object),
            lambda key: topic_of(names, key), s.max_future_stamp * 1e9,
            s.max_measurement_age * 1e9, self._warn_drop)
        self.counts = NodeCounts(self.pairing.dropped)
        self.writer = CheckpointWriter(checkpoint.save, s.checkpoint_period, self.checkpoints,
                                       lambda exc: self.get_logger().error(
                                           f"periodic checkpoint failed: {exc}",
                                           throttle_duration_sec=1.0))
        self.session = NodeSession(self.controller, s, self.pairing, self.writer, self.counts,
                                   self._publish, self._send, lambda: self._match_timer.cancel(),
                                   lambda: self._match_timer.reset())
        self.counters = self.session.counters       # what every status event carries
        self._status = StatusReporter(self, T.CONTROLLER_STATUS, self.counters)
        if self.spatial:
            self._send(Report("configured", f"scenario {scenario.scenario}, case {info['case']}",
                              fields={"case": info["case"], "fit_errors": tuple(
                                  float(v) for v in info["fit_errors"])}))
        self._send(node_services.start_checkpoints(s, self.controller, self.checkpoints))
        qos = T.state_qos(s.state_deadline, s.liveliness_lease)
        self._out = ControllerMessages(self._m, self._n)

        def state_sub(msg_type, topic: str, key):
            events = SubscriptionEventCallbacks(
                deadline=lambda i: self.session.deadline(topic, i.total_count,
                                                         i.total_count_change),
                liveliness=(lambda i: self.session.liveliness(i.alive_count,
                                                              i.alive_count_change))
                if key == "joints" else None,
                incompatible_qos=lambda info: self._on_incompatible(topic, info))
            try:
                return self.create_subscription(
                    msg_type, topic, lambda data: self._on_raw(key, DECODERS[msg_type], data),
                    qos, event_callbacks=events, raw=True)
            except InvalidTopicNameException as exc:
                raise ParameterError(f"invalid topic name {topic!r}: {exc}") from None
        # planar: pose and twist always (object_state_source may change to 'measured' at run
        # time); spatial: the object state comes from arm 1's joints only (Remark 4.1)
        self.state_subscriptions = [
            state_sub(T.JOINT_STATE_TYPE, names.joint_states, "joints"),
            *(state_sub(T.WRENCH_TYPE, topic, i) for i, topic in enumerate(names.wrenches)),
            *(() if self.spatial else (state_sub(T.POSE_TYPE, names.object_pose, "pose"),
                                       state_sub(T.TWIST_TYPE, names.object_twist, "twist")))]
        self.create_subscription(T.STATUS_TYPE, T.SIMULATOR_STATUS, self._on_plant_status,
                                 T.STATUS_QOS)
        self.create_subscription(T.TRAJECTORY_TYPE, s.trajectory_topic,
                                 lambda msg: self._on_reference("trajectory", msg), T.STATE_QOS)
        self.create_subscription(T.TARGET_TYPE, s.target_topic,
                                 lambda msg: self._on_reference("target", msg), T.STATE_QOS)
        hold = self._refuse_hold if self.spatial else self.session.hold
        for name, decide in (("hold", hold), ("reset_weights", self.session.reset),
                             ("save_weights", self.session.save),
                             ("rearm", lambda: self.session.rearm(self._now()))):
            self.create_service(Trigger, f"~/{name}", self._service(decide))
        self.add_on_set_parameters_callback(self._on_set_parameters)
        # publishers last: a lock-step simulator starts once it sees the command publishers,
        # and by then every subscription above exists
        self._diag_pub = self.create_publisher(T.DIAGNOSTICS_TYPE, T.CONTROLLER_DIAGNOSTICS,
                                               T.OFFERED_QOS)
        try:
            self._cmd_pubs = [self.create_publisher(T.COMMAND_TYPE, topic, T.OFFERED_QOS)
                              for topic in names.commands]
        except InvalidTopicNameException as exc:
            raise ParameterError(f"invalid command topic name: {exc}") from None
        self._match_timer = self.create_timer(
            MATCH_POLL, lambda: self.session.poll(self._now(), self._matched),
            clock=self._steady)
        period = self.watch.period
        self.watchdog_timer = None if period is None else self.create_timer(
            period, lambda: self.session.watchdog(self._now()), clock=self._steady)
        self.create_timer(s.status_period, lambda: self._send(status_report(
            self.counts, self.watch)), clock=self._steady)
        what = f"case {info['case']}" if self.spatial else f"estimator {params.estimator}"
        self.get_logger().info(f"ready: {self._m} arms, {scenario.scenario}, {what}")

    @staticmethod
    def _refuse_hold() -> tuple[bool, str]:
        return False, ("scenario ur5-pair: the box follows its fixed trajectory; no reference "
                       "hold (the safe hold on stale inputs still acts)")

    def _send(self, *reports: Report | None) -> None:
        for r in reports:
            if r is not None:
                self._status.report(r.event, r.text, r.level, r.throttle, **r.fields)

    def _now(self) -> int:
        """The steady clock's time (ns): CLOCK_MONOTONIC, as rcl's steady clock reads it."""
        return time.monotonic_ns()

    # --- input ------------------------------------------------------------------------------
    def _warn_drop(self, reason: str, text: str) -> None:
        self.get_logger().warning(f"dropped input ({reason}): {text} [{sum(self.dropped.values())}"
                                  f" dropped so far]", throttle_duration_sec=1.0)

    def _convert(self, key, msg):
        """A message's arrays; NaN and infinity pass (the core holds on them in this cycle and
        reports the fault); a foreign frame or malformed structure is Dropped."""
        try:
            if key == "joints":
                return T.joint_state_arrays(msg, self.interface.joint_names, finite=False,
                                            fields=("position", "velocity"))
            T.check_frame(msg, self.interface.world_frame, self.pairing.name(key))
        except T.MessageError as exc:
            raise Dropped("frame" if key != "joints" else "malformed", str(exc)) from None
        wrench = T.wrench6_array if self.spatial else T.wrench_array
        try:
            return {"pose": T.pose_array, "twist": T.twist_array}.get(key, wrench)(
                msg, finite=False)
        except T.MessageError as exc:
            raise Dropped("malformed", str(exc)) from None

    def _on_raw(self, key, decode, data: bytes) -> None:
        """A state message as CDR bytes (a raw subscription): decoded, or dropped as
        malformed."""
        try:
            msg = decode(data)
        except T.MessageError as exc:
            self.pairing.drop("malformed", f"{self._topic(key)}: {exc}")
            return
        self._on(key, msg)

    def _on(self, key, msg) -> None:
        # the node clock: under use_sim_time the simulation's (0 before the first /clock)
        clock = self.get_clock()
        self.session.offer(key, T.time_nanoseconds(msg.header.stamp), clock.now().nanoseconds,
                           lambda: self._convert(key, msg), clock.ros_time_is_active,
                           self._now(), self._matched)

    def offer_instant(self, stamp: int, entry: dict) -> None:
        """A complete instant from a simulator in this process, its values converted
        (:class:`~coord_nn_control.handoff.StateHandoff`); decided as the messages are."""
        clock = self.get_clock()
        self.session.offer_instant(stamp, entry, clock.now().nanoseconds,
                                   clock.ros_time_is_active, self._now(), self._matched)

    def _matched(self) -> bool:
        """Every command publisher matched, and every publisher to each subscriber the graph
        shows (a recorder too): the start condition, asked until it holds once."""
        return all(pub.get_subscription_count() > 0 for pub in self._cmd_pubs) and all(
            pub.get_subscription_count() >= self.count_subscribers(pub.topic_name)
            for pub in (*self._cmd_pubs, self._diag_pub))

    def _publish(self, out: ControlOutput, t: float, weights: Weights | None = None) -> None:
        """The command and the diagnostics of ``out``, the output for measurement time ``t``
        computed with ``weights`` (default: the current ones)."""
        for pub, tau in zip(self._cmd_pubs, out.tau):
            pub.publish(self._out.command(tau))
        weights = weights if weights is not None else self.controller.weights
        self._diag_pub.publish(self._out.diagnostics(diagnostics(out, t, weights)))

    def _on_plant_status(self, msg) -> None:
        try:
            fields = T.status_fields(msg)
        except T.MessageError:
            return
        # spatial: the trajectory starts by its stamps (spatial_loop.spatial_parameters)
        start = self.controller.params.reference_start if self.spatial \
            else self.get_parameter("reference_start").value
        self.session.plant_status(fields["event"], fields.get("mode"), start)

    def _on_incompatible(self, topic: str, info) -> None:
        policy = getattr(info.last_policy_kind, "name", str(info.last_policy_kind))
        offers = [f"{i.node_namespace.rstrip('/')}/{i.node_name} offers "
                  f"{T.describe_qos(i.qos_profile)}" for i in
                  self.get_publishers_info_by_topic(self.resolve_topic_name(topic))]
        self._send(self.session.qos.incompatible(
            topic, policy.removeprefix("RMW_QOS_POLICY_"), info.total_count_change, offers))

    def _on_reference(self, source: str, msg) -> None:
        """A trajectory or target message: queued for the next step, or rejected now."""
        frame = self.interface.world_frame
        if self.spatial:
            self.reference.reject(source, "scenario ur5-pair: the box follows its fixed "
                                  "trajectory (spatial_loop.BoxTrajectory)")
            self.session.report_reference()
            return
        try:
            if source == "trajectory":
                args = T.trajectory_arrays(msg, frame)
                self.reference.request(source, lambda: self.controller.set_trajectory(*args))
            else:
                pose = T.target_array(msg, frame)
                self.reference.request(source, lambda: self.controller.set_target(pose))
        except T.MessageError as exc:
            self.reference.reject(source, str(exc))
            self.session.report_reference()

    def destroy_node(self) -> None:
        """Write the last checkpoint (if any is configured), then destroy the node."""
        if getattr(self, "writer", None) is not None:
            if (error := self.session.final_checkpoint()) is not None:
                self.get_logger().error(f"final checkpoint failed: {error}")
            self.writer = None
        super().destroy_node()

    # --- parameters and services (node_session, node_services) -------------------------------
    def _on_set_parameters(self, parameters) -> SetParametersResult:
        ok, reason = node_services.set_parameters(
            self.controller, [(p.name, p.value) for p in parameters],
            self.session.effective_start)
        return SetParametersResult(successful=ok, reason=reason)

    @staticmethod
    def _service(decide):
        """A Trigger service answering with ``decide()``'s (success, message)."""
        def call(request, response):
            response.success, response.message = decide()
            return response
        return call


def main(args: list[str] | None = None) -> int:
    """Run the controller until shut down; exit status 2 for invalid parameters."""
    return run_node("controller", ControllerNode, args)


if __name__ == "__main__":
    sys.exit(main())
