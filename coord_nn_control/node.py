"""The controller node: :class:`~coord_nn_control.controller.AdaptiveController` behind the
topics of :mod:`msg_config.topics` (docs/ros_graph.md, "The controller node"; the watch of
the inputs: docs/safety.md). It creates the subscriptions, publishers, services and timers
and forwards to the ROS-free decisions of :mod:`coord_nn_control.node_logic`: the pairing of
measurements (:class:`MeasurementPairing`), the start handshake (:class:`StartGate`, the
``ready`` event), the source watch (:class:`SourceWatch`), the checkpoints
(:class:`CheckpointWriter`) and the reference switches (:class:`ReferenceSwitch`)."""
from __future__ import annotations

import msg_config.quiet_start  # noqa: F401  (first: a signal while importing is quiet)

import math
import sys
from collections import Counter

import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.exceptions import InvalidTopicNameException
from std_srvs.srv import Trigger

from coord_nn_control import checkpoint
from coord_nn_control.controller import (RUNTIME_GAINS, ControllerInputError, ControlOutput,
                                         Measurement, build_controller)
from coord_nn_control.estimators import Weights
from coord_nn_control.node_logic import (CheckpointWriter, Dropped, MeasurementPairing,
                                         ReferenceSwitch, SourceWatch, StartGate, qos_advice,
                                         restore)
from coord_nn_control.params import CONTROLLER_PARAMS
from coord_nn_control.safety import Fault, FaultKind
from coord_sim.errors import CoordSimError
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

    Public attributes: ``controller`` (the core), ``fit`` (weight-fit errors), ``steps``
    (control steps answered), ``dropped`` (Counter of dropped inputs by reason), ``holds``,
    ``qos_events``, ``checkpoints`` (Counters), ``last_output``, ``pairing``, ``gate``,
    ``watch``, ``writer``, ``reference`` (the :mod:`~coord_nn_control.node_logic` objects),
    ``state_subscriptions``, ``watchdog_timer``."""

    def __init__(self, node_name: str = "controller", **node_kwargs):
        super().__init__(node_name, **node_kwargs)

    def _configure(self) -> None:
        params = declare_table(self, CONTROLLER_PARAMS)
        self.settings = s = declare_table(self, CONTROLLER_NODE_PARAMS)
        if 0 < s.fault_timeout < s.stale_timeout:
            raise ParameterError(f"fault_timeout ({s.fault_timeout}) must not be shorter than "
                                 f"stale_timeout ({s.stale_timeout})")
        try:
            self.controller, info = build_controller(params)
        except (CoordSimError, ValueError) as exc:
            raise ParameterError(f"the controller parameters are invalid: {exc}") from None
        self.controller.warm_up()            # not in the first control cycle
        self.fit = info.get("fit")
        self._m, self._n = self.controller.kin.m, self.controller.kin.n
        self.interface = names = T.interface(declare_table(self, INTERFACE_PARAMS), self._m,
                                             self._n)
        self.steps = 0
        self.holds, self.qos_events, self.checkpoints = Counter(), Counter(), Counter()
        self.last_output: ControlOutput | None = None
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.pairing = MeasurementPairing(self._required, self._topic, s.max_future_stamp * 1e9,
                                          s.max_measurement_age * 1e9, self._warn_drop)
        self.dropped = self.pairing.dropped
        self.gate = StartGate()
        self.watch = SourceWatch(s.stale_timeout, s.fault_timeout, self.controller.dt)
        self.reference = ReferenceSwitch()
        self._status = StatusReporter(self, T.CONTROLLER_STATUS, self.counters)
        self.writer = CheckpointWriter(checkpoint.save, s.checkpoint_period, self.checkpoints,
                                       lambda exc: self.get_logger().error(
                                           f"periodic checkpoint failed: {exc}",
                                           throttle_duration_sec=1.0))
        if s.weights_file:
            try:
                checkpoint.check_writable(s.weights_file)
            except checkpoint.CheckpointError as exc:
                raise ParameterError(f"weights_file: {exc}") from None
            if s.restore_weights:
                weights, (event, text, level, fields) = restore(
                    s.weights_file, self.controller.estimator, s.checkpoint_weight_bound,
                    self.checkpoints)
                if weights is not None:
                    self.controller.set_weights(weights)
                self._report(event, text, level, **fields)
        qos = T.state_qos(s.state_deadline, s.liveliness_lease)
        self._out = ControllerMessages(self._m, self._n)

        def state_sub(msg_type, topic: str, key):
            events = SubscriptionEventCallbacks(
                deadline=lambda info: self._on_deadline(topic, info),
                liveliness=self._on_liveliness if key == "joints" else None,
                incompatible_qos=lambda info: self._on_incompatible(topic, info))
            try:
                return self.create_subscription(
                    msg_type, topic, lambda data: self._on_raw(key, DECODERS[msg_type], data),
                    qos, event_callbacks=events, raw=True)
            except InvalidTopicNameException as exc:
                raise ParameterError(f"invalid topic name {topic!r}: {exc}") from None
        # pose and twist always: object_state_source may change to 'measured' at run time
        self.state_subscriptions = [
            state_sub(T.JOINT_STATE_TYPE, names.joint_states, "joints"),
            *(state_sub(T.WRENCH_TYPE, topic, i) for i, topic in enumerate(names.wrenches)),
            state_sub(T.POSE_TYPE, names.object_pose, "pose"),
            state_sub(T.TWIST_TYPE, names.object_twist, "twist")]
        self.create_subscription(T.STATUS_TYPE, T.SIMULATOR_STATUS, self._on_plant_status,
                                 T.STATUS_QOS)
        self.create_subscription(T.TRAJECTORY_TYPE, s.trajectory_topic,
                                 lambda msg: self._on_reference("trajectory", msg), T.STATE_QOS)
        self.create_subscription(T.TARGET_TYPE, s.target_topic,
                                 lambda msg: self._on_reference("target", msg), T.STATE_QOS)
        for name, call in (("hold", self._hold), ("reset_weights", self._reset),
                           ("save_weights", self._save), ("rearm", self._rearm)):
            self.create_service(Trigger, f"~/{name}", call)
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
        self._match_timer = self.create_timer(MATCH_POLL, self._poll_gate, clock=self._steady)
        watch = min(t for t in (s.stale_timeout, s.fault_timeout, math.inf) if t > 0)
        self.watchdog_timer = self.create_timer(watch / 2, self._watchdog, clock=self._steady) \
            if math.isfinite(watch) else None
        self.create_timer(s.status_period, lambda: self._report(
            "status", f"{self.steps} steps served of {self.watch.cycles} cycles", "debug",
            throttle=False), clock=self._steady)
        self.get_logger().info(f"ready: {self._m} arms, estimator {params.estimator}")

    # --- status -----------------------------------------------------------------------------
    @property
    def plant_mode(self) -> str | None:
        """What the simulator reported on simulator/status, or None."""
        return self.watch.plant_mode

    @property
    def cycles(self) -> int:
        return self.watch.cycles

    def counters(self) -> dict:
        """What every status event carries."""
        cycles, fault = self.watch.cycles, self.controller.fault_status
        return {"steps": self.steps, "cycles": cycles,
                "served": self.steps / cycles if cycles else None,
                "dropped": dict(self.dropped), "holds": dict(self.holds),
                "qos_events": dict(self.qos_events), "checkpoints": dict(self.checkpoints),
                "holding": bool(self.watch.stale or self.last_output is not None
                                and self.last_output.safety.holding),
                "latched": fault.latched, "fault": fault.as_dict()["first"],
                "plant_mode": self.plant_mode}

    def _report(self, event: str, text: str, level: str = "info", throttle: bool = False,
                **fields) -> None:
        self._status.report(event, text, level, throttle, **fields)

    def _now(self) -> int:
        return self._steady.now().nanoseconds

    # --- input ------------------------------------------------------------------------------
    def _warn_drop(self, reason: str, text: str) -> None:
        self.get_logger().warning(f"dropped input ({reason}): {text} [{sum(self.dropped.values())}"
                                  f" dropped so far]", throttle_duration_sec=1.0)

    def _required(self) -> set:
        keys = {"joints", *range(self._m)}
        return keys | {"pose", "twist"} if self.controller.gains.measured_object else keys

    def _topic(self, key) -> str:
        names = self.interface
        return {"joints": names.joint_states, "pose": names.object_pose,
                "twist": names.object_twist}.get(key) or names.wrenches[key]

    def _convert(self, key, msg):
        """A message's arrays; NaN and infinity pass (the core holds on them in this cycle and
        reports the fault); a foreign frame or malformed structure is Dropped."""
        try:
            if key == "joints":
                return T.joint_state_arrays(msg, self.interface.joint_names, finite=False,
                                            fields=("position", "velocity"))
            T.check_frame(msg, self.interface.world_frame, self._topic(key))
        except T.MessageError as exc:
            raise Dropped("frame" if key != "joints" else "malformed", str(exc)) from None
        try:
            return {"pose": T.pose_array, "twist": T.twist_array}.get(key, T.wrench_array)(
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
        instant = self.pairing.offer(key, T.time_nanoseconds(msg.header.stamp),
                                     self.get_clock().now().nanoseconds,
                                     lambda: self._convert(key, msg),
                                     self.get_parameter("use_sim_time").value)
        if instant is None:
            return
        answer, superseded = self.gate.offer(instant, self._matched)
        if superseded is not None:
            self.pairing.drop("unmatched", f"instant {superseded[0]} ns superseded before the "
                              f"command publishers were matched")
        self._answer(answer)

    def _matched(self) -> bool:
        """Every command publisher matched, and every publisher to each subscriber the graph
        shows (a recorder too): the start condition, asked until it holds once."""
        return all(pub.get_subscription_count() > 0 for pub in self._cmd_pubs) and all(
            pub.get_subscription_count() >= self.count_subscribers(pub.topic_name)
            for pub in (*self._cmd_pubs, self._diag_pub))

    def _poll_gate(self) -> None:
        """(timer while the gate is closed) the start condition, and the waiting instant."""
        self._answer(self.gate.poll(self._matched))

    def _answer(self, instant) -> None:
        if self.gate.announce:
            self._match_timer.cancel()
            self._report("ready", "the command publishers are matched: answering measurements")
        if instant is not None:
            self._control(*instant)

    # --- control ----------------------------------------------------------------------------
    def _control(self, stamp: int, entry: dict) -> None:
        self.pairing.supersede(stamp)
        for event in self.watch.fresh(stamp, self._now()):
            if event.kind == "lost":
                self._lose_source(FaultKind.STALE, self._why(event.gap, ", seen on arrival"))
            elif event.kind == "source":
                self.controller.new_source(event.restarted)
                self._report("source", f"measurements again at t = {stamp / 1e9:.6g} s"
                             f"{' (time restarted)' if event.restarted else ''}; holding "
                             f"until ~/rearm", "warning")
            else:
                self._report("fresh", f"fresh measurements after {event.gap * 1e3:.1f} ms: "
                             "tracking")
        self.pairing.accept(stamp)
        q, dq = entry["joints"]
        meas = Measurement(stamp / 1e9, q, dq, np.array([entry[i] for i in range(self._m)]),
                           entry.get("pose"), entry.get("twist"))
        used = self.controller.weights             # the weights behind this step's torque
        self.reference.apply()                      # between steps: at this measurement
        try:
            out = self.controller.step(meas)
        except ControllerInputError as exc:
            self.pairing.drop("malformed", str(exc))
            self._report_reference()
            return
        for fault in out.safety.faults:
            self._status.report("fault", fault.message, "error", kind=fault.kind.value)
        self._publish(out, meas.t, used)
        self.steps += 1
        self.reference.observe(self.controller.reference_status(), meas.t, out.ref.x, out.x_o)
        self._report_reference()
        if self.settings.weights_file and self.controller.weights is not None:
            self.writer.measured(meas.t, self._checkpoint_args)

    def _publish(self, out: ControlOutput, t: float, weights: Weights | None = None) -> None:
        """The command and the diagnostics of ``out``, the output for measurement time ``t``
        computed with ``weights`` (default: the current ones)."""
        for pub, tau in zip(self._cmd_pubs, out.tau):
            pub.publish(self._out.command(tau))
        est, safety = out.estimate, out.safety
        weights = weights if weights is not None else self.controller.weights
        self._diag_pub.publish(self._out.diagnostics({
            "t": t, "e_o": out.e_o, "de_o": out.de_o, "r_o": out.r_o, "u_M": out.u_M,
            "F_I": out.F_I, "e_I": out.e_I, "F_Ic": out.F_Ic,
            "norm_D_hat": np.linalg.norm(est.D), "norm_C_hat": np.linalg.norm(est.C),
            "norm_G_hat": np.linalg.norm(est.G),
            "norm_weights": weights.norm() if weights is not None else 0.0,
            "holding": safety.holding, "latched": safety.latched, "speed": safety.speed,
            "clamped": safety.clamped, "rate_limited": safety.rate_limited, "x_od": out.ref.x}))
        self.last_output = out

    # --- watching the inputs (node_logic.SourceWatch) ---------------------------------------
    def _why(self, gap: float, seen: str = "") -> str:
        return self.pairing.no_measurement(
            f"{gap:.3f} s (fault_timeout {self.settings.fault_timeout} s{seen})")

    def _watchdog(self) -> None:
        event = self.watch.tick(self._now())
        if event is not None and event.kind == "lost":
            self._lose_source(FaultKind.STALE, self._why(event.gap))
        elif event is not None:
            self._hold_stale(self.pairing.no_measurement(f"{event.gap * 1e3:.1f} ms"))

    def _hold_stale(self, reason: str) -> None:
        """Publish the safe hold without a new measurement (not latching by itself)."""
        if self.watch.hold():
            self._report("stale", f"{reason}: holding, adaptation frozen", "warning")
        self.holds["stale"] += 1
        self._publish(self.controller.safe_hold(message=reason, latch=False), self.watch.t_last)

    def _lose_source(self, kind: FaultKind, reason: str) -> None:
        """A latched fault: the source is gone. No more holds are published (a hold from a
        state that old is a guess; the plant's watchdog holds it); the next measurements are
        a new source, answered once the start condition holds again."""
        self.pairing.reset()
        self.gate.reset()
        self._match_timer.reset()
        self.controller.faults.report(Fault(kind, self.watch.t_last, reason))
        self._report("fault", f"{reason}: no commands until measurements return, then the "
                     f"hold until ~/rearm", "error", kind=kind.value)

    def _on_plant_status(self, msg) -> None:
        try:
            fields = T.status_fields(msg)
        except T.MessageError:
            return
        verdict = self.watch.plant_status(fields["event"], fields.get("mode"))
        if verdict == "mode":
            self._report("plant_mode", f"the simulator runs in {self.plant_mode} mode")
            self._start_as_the_plant_runs()
        elif verdict == "done":
            self._report("plant_done", f"the simulator ended its run ({fields['event']}): its "
                         "silence is no fault")

    def _start_as_the_plant_runs(self) -> None:
        """A real-time plant runs its clock from its own start, not from our first step: its
        reference starts from the measured state ('auto' means 'measured' then); a lock-step
        plant gets the configured start (the paper's stamp start of 'auto')."""
        start = self._effective_start(self.get_parameter("reference_start").value)
        if self.controller.params.reference_start != start:
            self.controller.set_params(reference_start=start)

    def _effective_start(self, configured: str) -> str:
        return "measured" if configured == "auto" and self.plant_mode == "realtime" \
            else configured

    def _on_deadline(self, topic: str, info) -> None:
        verdict = self.watch.deadline_missed()
        if verdict == "ignore":                 # the plant ended its run: silence is its end
            return
        self.qos_events["deadline_missed"] += info.total_count_change
        self._status.report("deadline_missed", f"{topic}: QoS deadline missed "
                            f"({info.total_count} in all)", topic=topic)
        if verdict == "hold":          # one hold per gap; the watchdog repeats it
            self._hold_stale(f"{topic}: QoS deadline {self.settings.state_deadline} s missed")

    def _on_liveliness(self, info) -> None:
        for event in self.watch.liveliness(info.alive_count, info.alive_count_change):
            if event == "regained":
                self.qos_events["liveliness_regained"] += 1
                self._report("liveliness_regained", "the joint_states publisher is alive again")
            elif event == "lost":
                self.qos_events["liveliness_lost"] += 1
            elif event == "early":     # nothing measured yet, nothing to hold
                self._report("liveliness_lost", "the joint_states publisher lost its "
                             "liveliness before its first measurement", "warning")
            else:
                self._lose_source(FaultKind.LIVELINESS_LOST, "the joint_states publisher lost "
                                  "its liveliness")

    def _on_incompatible(self, topic: str, info) -> None:
        self.qos_events["incompatible_qos"] += info.total_count_change
        policy = getattr(info.last_policy_kind, "name", str(info.last_policy_kind))
        policy = policy.removeprefix("RMW_QOS_POLICY_")
        change = qos_advice(policy, self.settings.state_deadline,
                            self.settings.liveliness_lease)
        offers = "; ".join(f"{i.node_namespace.rstrip('/')}/{i.node_name} offers "
                           f"{T.describe_qos(i.qos_profile)}" for i in
                           self.get_publishers_info_by_topic(self.resolve_topic_name(topic)))
        self._report("incompatible_qos", f"{topic}: a publisher's QoS is incompatible (policy "
                     f"{policy}), its messages are not received: {change}"
                     f"{'. ' + offers if offers else ''}", "error", topic=topic, policy=policy)

    # --- the reference (node_logic.ReferenceSwitch) -----------------------------------------
    def _on_reference(self, source: str, msg) -> None:
        """A trajectory or target message: queued for the next step, or rejected now."""
        frame = self.interface.world_frame
        try:
            if source == "trajectory":
                args = T.trajectory_arrays(msg, frame)
                self.reference.request(source, lambda: self.controller.set_trajectory(*args))
            else:
                pose = T.target_array(msg, frame)
                self.reference.request(source, lambda: self.controller.set_target(pose))
        except T.MessageError as exc:
            self.reference.reject(source, str(exc))
            self._report_reference()

    def _hold(self, request, response):
        self.reference.request("hold", self.controller.hold_reference)
        response.success, response.message = True, "the reference holds from the next step"
        return response

    def _report_reference(self) -> None:
        for ev in self.reference.take():
            self._report(ev.event, ev.text, "error" if ev.event == "reference_rejected"
                         else "info", **ev.fields)

    # --- checkpoints (node_logic.CheckpointWriter) ------------------------------------------
    def _checkpoint_args(self) -> tuple:
        w, t = self.controller.weights, self.watch.t_last
        return (self.settings.weights_file, self.controller.estimator,
                Weights(w.D.copy(), w.C.copy(), w.G.copy()),
                {"t": t if math.isfinite(t) else None, "steps": self.steps})

    def destroy_node(self) -> None:
        """Write the last checkpoint (if any is configured), then destroy the node."""
        writer = getattr(self, "writer", None)
        if writer is not None:
            if self.settings.weights_file and self.controller.weights is not None \
                    and self.steps:
                try:
                    writer.save_now(*self._checkpoint_args())
                except checkpoint.CheckpointError as exc:
                    self.get_logger().error(f"final checkpoint failed: {exc}")
            writer.shutdown()
            self.writer = None
        super().destroy_node()

    # --- parameters and services ------------------------------------------------------------
    def _on_set_parameters(self, parameters) -> SetParametersResult:
        fixed = [p.name for p in parameters if p.name not in RUNTIME_GAINS
                 and p.name in {q.name for q in CONTROLLER_PARAMS}]
        if fixed:
            return SetParametersResult(successful=False,
                                       reason=f"{fixed} cannot change while running")
        changes = {p.name: p.value if isinstance(p.value, (bool, int, float, str))
                   else list(p.value) for p in parameters if p.name in RUNTIME_GAINS}
        if "reference_start" in changes:
            changes["reference_start"] = self._effective_start(changes["reference_start"])
        try:
            if changes:
                self.controller.set_params(**changes)
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _reset(self, request, response):
        self.controller.reset()
        response.success, response.message = True, "weights reset to their initial values"
        return response

    def _save(self, request, response):
        response.success = False
        if self.controller.weights is None:
            response.message = "this estimator has no weights"
        elif not self.settings.weights_file:
            response.message = "no weights_file is configured"
        else:
            try:
                path = self.writer.save_now(*self._checkpoint_args())
                response.success, response.message = True, f"weights saved to {path}"
            except checkpoint.CheckpointError as exc:
                self.checkpoints["failed"] += 1
                response.message = str(exc)
        return response

    def _rearm(self, request, response):
        """Clear the latched faults, once the inputs are sound again."""
        problems = self.watch.rearm_problems(self._now())
        if problems:
            response.success, response.message = False, "not re-armed: " + "; ".join(problems)
            return response
        cause = self.controller.fault_status.first
        self.controller.clear_faults()
        self.watch.rearm()
        response.success = True
        response.message = "re-armed" + (f" (the fault was: {cause.message})" if cause else "")
        self._report("rearmed", response.message)
        return response


def main(args: list[str] | None = None) -> int:
    """Run the controller until shut down; exit status 2 for invalid parameters."""
    return run_node("controller", ControllerNode, args)


if __name__ == "__main__":
    sys.exit(main())
