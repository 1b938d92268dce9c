"""The controller node: :class:`~coord_nn_control.controller.AdaptiveController` behind the
topics of :mod:`msg_config.topics` (docs/ros_graph.md, "The controller node"; the watch of
the inputs: docs/safety.md). It creates the subscriptions, publishers, services and timers
and hands what they receive to a :class:`~coord_nn_control.node_session.NodeSession`, which
decides without ROS (with :mod:`coord_nn_control.node_logic`, ``node_status`` and
``node_services``)."""
from __future__ import annotations

import msg_config.quiet_start  # noqa: F401  (first: a signal while importing is quiet)

import sys
import time

from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.exceptions import InvalidTopicNameException
from std_srvs.srv import Trigger

from coord_nn_control import node_services
from coord_nn_control.controller import ControlOutput, build_controller
from coord_nn_control.estimators import Weights
from coord_nn_control.node_logic import Dropped
from coord_nn_control.node_session import NodeSession
from coord_nn_control.node_status import Report, configured_report, diagnostics, status_report
from coord_nn_control.params import CONTROLLER_PARAMS
from coord_nn_control.spatial_node import FIXED_REFERENCE, build_spatial_controller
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
    """The adaptive controller as a ROS 2 node (docs/ros_graph.md). ``scenario`` picks the
    core: ``planar`` :func:`~coord_nn_control.controller.build_controller`, ``ur5-pair``
    :func:`coord_nn_control.spatial_node.build_spatial_controller` (joints and 6-D wrenches
    in; the fixed box trajectory: ``~/hold``, trajectory and target messages are refused).

    Public attributes: ``controller`` (the core), ``fit`` (weight-fit errors), ``session``
    (the :class:`~coord_nn_control.node_session.NodeSession`) and its ``steps``, ``dropped``
    (by reason), ``holds``, ``qos_events``, ``checkpoints`` (Counters), ``last_output``,
    ``pairing``, ``gate``, ``watch``, ``writer``, ``reference``; ``state_subscriptions``,
    ``watchdog_timer``, ``counters()`` (the fields of every status event)."""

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
        try:
            self.controller, info = build_spatial_controller(params, scenario) \
                if self.spatial else build_controller(params)
        except (CoordSimError, ValueError) as exc:
            raise ParameterError(f"the controller parameters are invalid: {exc}") from None
        self.controller.warm_up()            # not in the first control cycle
        self.fit = info.get("fit")
        self._m, self._n = self.controller.kin.m, self.controller.kin.n
        self.interface = names = T.interface(declare_table(self, INTERFACE_PARAMS), self._m,
                                             self._n, joint_names(scenario))
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.session = ses = NodeSession.for_interface(
            self.controller, s, names, self._publish, self._send,
            lambda: self._match_timer.cancel(), lambda: self._match_timer.reset(),
            self._warn_drop, lambda exc: self.get_logger().error(
                f"periodic checkpoint failed: {exc}", throttle_duration_sec=1.0),
            FIXED_REFERENCE if self.spatial else None)
        self.pairing, self.writer, self.counts = ses.pairing, ses.writer, ses.counts
        self.counters = self.session.counters       # what every status event carries
        self._status = StatusReporter(self, T.CONTROLLER_STATUS, self.counters)
        self._send(configured_report(scenario.scenario, info) if self.spatial else None,
                   node_services.start_checkpoints(s, self.controller, self.checkpoints))
        qos = T.state_qos(s.state_deadline, s.liveliness_lease)
        self._out = ControllerMessages(self._m, self._n)

        def state_sub(msg_type, topic: str, key):
            decode = DECODERS[msg_type]
            kind = key if isinstance(key, str) else "wrench6" if self.spatial else "wrench"
            events = SubscriptionEventCallbacks(
                deadline=lambda i: self.session.deadline(topic, i.total_count,
                                                         i.total_count_change),
                liveliness=(lambda i: self.session.liveliness(i.alive_count,
                                                              i.alive_count_change))
                if key == "joints" else None,
                incompatible_qos=lambda info: self._on_incompatible(topic, info))
            try:
                return self.create_subscription(
                    msg_type, topic, lambda data: self._on_raw(key, topic, kind, decode, data),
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
        for name, decide in (("hold", self.session.hold), ("reset_weights", self.session.reset),
                             ("save_weights", self.session.save),
                             ("rearm", lambda: self.session.rearm(self._now()))):
            self.create_service(Trigger, f"~/{name}", node_services.trigger(decide))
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

    def _send(self, *reports: Report | None) -> None:
        for r in reports:
            if r is not None:
                self._status.report(r.event, r.text, r.level, r.throttle, **r.fields)

    def _now(self) -> int:
        """The steady clock's time (ns): CLOCK_MONOTONIC, as rcl's steady clock reads it."""
        return time.monotonic_ns()

    def _warn_drop(self, reason: str, text: str) -> None:
        self.get_logger().warning(f"dropped input ({reason}): {text} [{sum(self.dropped.values())}"
                                  f" dropped so far]", throttle_duration_sec=1.0)

    def _on_raw(self, key, topic: str, kind: str, decode, data: bytes) -> None:
        """A state message on ``topic`` as CDR bytes (a raw subscription): offered to the
        session as instant key ``key``, converted as ``kind``
        (:func:`msg_config.topics.state_arrays`); what is malformed or in a foreign frame is
        dropped."""
        try:
            msg = decode(data)
        except T.MessageError as exc:
            self.pairing.drop("malformed", f"{topic}: {exc}")
            return

        def convert():
            try:
                return T.state_arrays(msg, kind, self.interface, topic)
            except T.MessageError as exc:
                raise Dropped("frame" if isinstance(exc, T.FrameError) else "malformed",
                              str(exc)) from None
        # the node clock: under use_sim_time the simulation's (0 before the first /clock)
        clock = self.get_clock()
        self.session.offer(key, T.time_nanoseconds(msg.header.stamp), clock.now().nanoseconds,
                           convert, clock.ros_time_is_active, self._now(), self._matched)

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

    def _publish(self, out: ControlOutput, t: float, weights: Weights | None) -> None:
        """The command and the diagnostics of ``out``, the output for measurement time ``t``
        computed with ``weights``."""
        for pub, tau in zip(self._cmd_pubs, out.tau):
            pub.publish(self._out.command(tau))
        self._diag_pub.publish(self._out.diagnostics(diagnostics(out, t, weights)))

    def _on_plant_status(self, msg) -> None:
        try:
            fields = T.status_fields(msg)
        except T.MessageError:
            return
        self.session.plant_status(fields["event"], fields.get("mode"),
                                  self.get_parameter("reference_start").value)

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
        self.session.reference_message(source, (lambda: T.trajectory_arrays(msg, frame))
                                       if source == "trajectory"
                                       else lambda: (T.target_array(msg, frame),))

    def destroy_node(self) -> None:
        """Write the last checkpoint (if any is configured), then destroy the node."""
        if getattr(self, "writer", None) is not None:
            if (error := self.session.final_checkpoint()) is not None:
                self.get_logger().error(f"final checkpoint failed: {error}")
            self.writer = None
        super().destroy_node()

    def _on_set_parameters(self, parameters) -> SetParametersResult:
        ok, reason = node_services.set_parameters(
            self.controller, [(p.name, p.value) for p in parameters],
            self.session.effective_start)
        return SetParametersResult(successful=ok, reason=reason)


def main(args: list[str] | None = None) -> int:
    """Run the controller until shut down; exit status 2 for invalid parameters."""
    return run_node("controller", ControllerNode, args)


if __name__ == "__main__":
    sys.exit(main())
