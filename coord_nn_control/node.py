"""The controller node: :class:`~coord_nn_control.controller.AdaptiveController` behind the
topics of :mod:`msg_config.topics`. Every number comes from the core; this module moves data
and watches the inputs.

Subscribes to ``joint_states``, ``armI/wrench``, ``object/pose`` and ``object/twist`` (the last
two needed when ``object_state_source`` is ``measured``; every name, and the joint names, are
parameters: ``INTERFACE_PARAMS`` of :mod:`msg_config.node_params`); pairs the messages of one
instant by their header stamps; runs one control step per complete set and publishes
``armI/effort_controller/commands`` (each arm's torques in its ``joint_names`` order) and
``controller/diagnostics``. Joints are matched by name: a joint state may list them in any
order, with other joints besides. The state subscriptions request no QoS deadline and no
liveliness lease unless ``state_deadline`` / ``liveliness_lease`` ask for them, so they hear
any reliable publisher (ros2_control's SystemDefaultsQoS too). Malformed input (a missing
joint, a bad quaternion), a pose, twist or wrench not in ``world_frame`` (``frame``), stale
stamps (older than ``max_measurement_age`` behind the node's clock under ``use_sim_time``),
stamps more than ``max_future_stamp`` ahead of it (``future``; under ``use_sim_time`` the
simulation clock, else the system clock) and out-of-order stamps are dropped with a
throttled warning and counted in ``dropped``; no torque is computed from them. NaN and infinity
in a value are not dropped: the core answers with the safe hold in the same cycle and reports
the fault (on ``controller/status``, throttled per kind), latched until ``~/rearm``. A complete
instant is answered once every command publisher is matched to a subscriber (a command
published earlier would be lost, and a lock-step simulator would wait for it forever); until
then the newest complete instant waits, and one superseded while waiting is counted as
``unmatched``.

Watching the inputs (docs/safety.md lists the parameters):

* no complete measurement for ``stale_timeout`` (wall clock), or a missed QoS deadline on a
  state topic: the safe hold is published (every ``stale_timeout / 2``), adaptation frozen;
  fresh measurements resume tracking;
* no measurement for ``fault_timeout`` (seen by the watchdog, or on the arrival of the next
  measurement), or the liveliness of the ``joint_states`` publisher lost (after a first
  measurement; before, it is only reported): a latched fault (the source is lost) and no
  more commands (the plant's own watchdog holds it: a hold from a state that old is a
  guess); measurements from a new source (a restarted simulator, whose time may begin
  again) are answered with the hold at their own pose until ``~/rearm``;
* while the simulator reports lock-step on ``simulator/status`` it waits for the controller,
  so a wall-clock gap is no fault and no hold is published (a command would be taken as the
  answer to a state); a lost liveliness still latches;
* once the simulator reported ``done`` (or ``error``) its silence is its end: no missed
  deadline, staleness or fault is reported or held on until a simulator reports
  ``configured`` again.

A hold or fault for want of measurements says why there were none: nothing arrived, or what
arrived was dropped (the reasons counted since the last complete set, and the last one's
text), or which messages of the instants that did arrive were missing.

Events and counters (cycles served, drops, holds, QoS events, checkpoints) go to
``controller/status`` as JSON, on each event and every ``status_period``.

Every controller parameter is a ROS parameter with a descriptor; runtime gains
(:data:`~coord_nn_control.controller.RUNTIME_GAINS`) may change while running and are validated
as a whole (a rejected change keeps the old values and says why); the rest is read-only.
Services (std_srvs/Trigger): ``~/reset_weights``, ``~/save_weights`` (a checkpoint to
``weights_file``, see :mod:`coord_nn_control.checkpoint`), ``~/rearm`` (clears latched faults
once fresh measurements arrive). With ``weights_file`` set, the weights are restored from it
at start (a rejected checkpoint is renamed ``NAME.rejected-TIME``, so that no save overwrites
it, reported, and the initial weights used), checkpointed every ``checkpoint_period`` of
measurement time in a background thread, and at shutdown; a ``weights_file`` that cannot be
written is refused at start.
"""
from __future__ import annotations

import msg_config.quiet_start  # noqa: F401  (first: a signal while importing is quiet)

import math
import os
import sys
from collections import Counter
from concurrent.futures import Future, ThreadPoolExecutor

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
from coord_nn_control.params import CONTROLLER_PARAMS
from coord_nn_control.safety import Fault, FaultKind
from coord_sim.errors import CoordSimError
from msg_config import topics as T
from msg_config.node_main import ConfiguredNode, run_node
from msg_config.node_params import CONTROLLER_NODE_PARAMS, INTERFACE_PARAMS
from msg_config.ros_parameters import declare_table
from msg_config.schema import ParameterError
from msg_config.status import StatusReporter

#: Incomplete instants kept while waiting for their other messages.
PENDING_STAMPS = 50
#: Seconds between checks whether the command publishers are matched while an instant waits.
MATCH_POLL = 0.005


class ControllerNode(ConfiguredNode):
    """The adaptive controller as a ROS 2 node (see the module docstring).

    Public attributes: ``controller`` (the core), ``fit`` (weight-fit errors), ``steps``
    (control steps answered from measurements), ``dropped`` (Counter of dropped inputs by
    reason), ``holds`` (safe holds published without a measurement, by cause), ``qos_events``
    (Counter: deadline_missed, liveliness_lost, liveliness_regained, incompatible_qos),
    ``checkpoints`` (Counter: written, failed, restored, rejected), ``plant_mode`` (what the
    simulator reported, or None), ``last_output``.
    """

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
        kin = self.controller.kin
        self._m, self._n = kin.m, kin.n
        self.interface = names = T.interface(declare_table(self, INTERFACE_PARAMS), self._m,
                                             self._n)
        self._names = names.joint_names
        self.steps = 0
        self.dropped: Counter = Counter()
        self.holds: Counter = Counter()
        self.qos_events: Counter = Counter()
        self.checkpoints: Counter = Counter()
        self.plant_mode: str | None = None
        self._plant_done = False              # the simulator reported the end of its run
        self._plant_started = False           # a simulator reported its start (since a loss)
        self.last_output: ControlOutput | None = None
        self._pending: dict[int, dict] = {}
        self._last_stamp = -1
        self._since: Counter = Counter()       # drops since the last complete set, by reason
        self._last_drop = ""                   # the text of the last of them
        self._stream = (None, None)           # first and last stamp of the current source
        self._cycles_before = 0               # control periods of earlier (lost) sources
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._last_fresh: int | None = None   # steady ns of the last complete measurement
        self._stale = False                   # holding for want of measurements
        self._source_lost = False             # latched: the measurements' source is gone
        self._alive: int | None = None        # live joint_states publishers (QoS liveliness)
        self._status = StatusReporter(self, T.CONTROLLER_STATUS, self.counters)

        self._writer = ThreadPoolExecutor(1, thread_name_prefix="checkpoint")
        self._write: Future | None = None
        self._checkpoint_t: float | None = None
        if s.weights_file:
            try:
                checkpoint.check_writable(s.weights_file)
            except checkpoint.CheckpointError as exc:
                raise ParameterError(f"weights_file: {exc}") from None
        if s.weights_file and s.restore_weights:
            self._restore(s.weights_file)

        qos = T.state_qos(s.state_deadline, s.liveliness_lease)

        def events(topic: str, key) -> SubscriptionEventCallbacks:
            return SubscriptionEventCallbacks(
                deadline=lambda info: self._on_deadline(topic, info),
                liveliness=(lambda info: self._on_liveliness(info)) if key == "joints"
                else None,
                incompatible_qos=lambda info: self._on_incompatible(topic, info))

        def state_sub(msg_type, topic: str, key):
            try:
                return self.create_subscription(msg_type, topic, lambda msg: self._on(key, msg),
                                                qos, event_callbacks=events(topic, key))
            except InvalidTopicNameException as exc:
                raise ParameterError(f"invalid topic name {topic!r}: {exc}") from None
        # pose and twist always: object_state_source may change to 'measured' at run time
        self._subs = [state_sub(T.JOINT_STATE_TYPE, names.joint_states, "joints"),
                      *(state_sub(T.WRENCH_TYPE, topic, i)
                        for i, topic in enumerate(names.wrenches)),
                      state_sub(T.POSE_TYPE, names.object_pose, "pose"),
                      state_sub(T.TWIST_TYPE, names.object_twist, "twist"),
                      self.create_subscription(T.STATUS_TYPE, T.SIMULATOR_STATUS,
                                               self._on_plant_status, T.STATUS_QOS)]
        self.create_service(Trigger, "~/reset_weights", self._reset)
        self.create_service(Trigger, "~/save_weights", self._save)
        self.create_service(Trigger, "~/rearm", self._rearm)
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
        self._waiting: tuple[int, dict] | None = None      # complete, awaiting matching
        self._match_timer = self.create_timer(MATCH_POLL, self._answer_waiting,
                                              clock=self._steady)
        self._match_timer.cancel()
        watch = min(t for t in (s.stale_timeout, s.fault_timeout, math.inf) if t > 0)
        self._watchdog_timer = self.create_timer(watch / 2, self._watchdog, clock=self._steady) \
            if math.isfinite(watch) else None
        self.create_timer(s.status_period, self._heartbeat, clock=self._steady)
        self.get_logger().info(f"ready: {self._m} arms, estimator {params.estimator}")

    # --- counters and status ----------------------------------------------------------------
    @property
    def cycles(self) -> int:
        """Control periods from the first to the last measured instant (of every source)."""
        first, last = self._stream
        if first is None:
            return self._cycles_before
        return self._cycles_before + round((last - first) / (self.controller.dt * 1e9)) + 1

    def counters(self) -> dict:
        """What every status event carries."""
        cycles = self.cycles
        fault = self.controller.fault_status
        return {"steps": self.steps, "cycles": cycles,
                "served": self.steps / cycles if cycles else None,
                "dropped": dict(self.dropped), "holds": dict(self.holds),
                "qos_events": dict(self.qos_events), "checkpoints": dict(self.checkpoints),
                "holding": bool(self._stale or self.last_output is not None
                                and self.last_output.safety.holding),
                "latched": fault.latched, "fault": fault.as_dict()["first"],
                "plant_mode": self.plant_mode}

    def _heartbeat(self) -> None:
        self._status.report("status", f"{self.steps} steps served of {self.cycles} cycles",
                            "debug", throttle=False)

    # --- input ------------------------------------------------------------------------------
    def _drop(self, reason: str, text: str) -> None:
        self.dropped[reason] += 1
        self._since[reason] += 1
        self._last_drop = f"{reason}: {text}"
        self.get_logger().warning(f"dropped input ({reason}): {text} "
                                  f"[{sum(self.dropped.values())} dropped so far]",
                                  throttle_duration_sec=1.0)

    def _convert(self, key, msg):
        """A message's arrays; NaN and infinity pass (the core holds on them in this cycle
        and reports the fault), malformed structure raises MessageError."""
        if key == "joints":
            return T.joint_state_arrays(msg, self._names, finite=False,
                                        fields=("position", "velocity"))
        if key == "pose":
            return T.pose_array(msg, finite=False)
        if key == "twist":
            return T.twist_array(msg, finite=False)
        return T.wrench_array(msg, finite=False)

    def _required(self) -> set:
        keys = {"joints", *range(self._m)}
        return keys | {"pose", "twist"} if self.controller.gains.measured_object else keys

    def _key_name(self, key) -> str:
        """The topic of an input key."""
        names = self.interface
        return {"joints": names.joint_states, "pose": names.object_pose,
                "twist": names.object_twist}.get(key) or names.wrenches[key]

    def _on(self, key, msg) -> None:
        stamp = T.time_nanoseconds(msg.header.stamp)
        s = self.settings
        now = self.get_clock().now().nanoseconds
        # under use_sim_time the node clock is the simulation's (0 before the first /clock:
        # not started, nothing to compare with); else the system clock
        if s.max_future_stamp > 0 and now > 0:
            ahead = stamp - now
            if ahead > s.max_future_stamp * 1e9:
                self._drop("future", f"{self._key_name(key)} stamped {ahead / 1e9:.4g} s "
                           f"ahead of the clock (max_future_stamp {s.max_future_stamp} s)")
                return
        if stamp <= self._last_stamp:
            self._drop("out_of_order", f"{self._key_name(key)} stamped {stamp} ns, already "
                       f"at {self._last_stamp} ns")
            return
        if key != "joints":
            try:
                T.check_frame(msg, self.interface.world_frame, self._key_name(key))
            except T.MessageError as exc:
                self._drop("frame", str(exc))
                return
        if s.max_measurement_age > 0 and self.get_parameter("use_sim_time").value:
            age = now - stamp
            if age > s.max_measurement_age * 1e9:
                self._drop("stale", f"{self._key_name(key)} is {age / 1e9:.4f} s old")
                return
        try:
            value = self._convert(key, msg)
        except T.MessageError as exc:
            self._drop("malformed", str(exc))
            return
        entry = self._pending.setdefault(stamp, {})
        entry[key] = value
        if self._required() <= entry.keys():
            self._complete(stamp, self._pending.pop(stamp))
        while len(self._pending) > PENDING_STAMPS:
            oldest = min(self._pending)
            self._pending.pop(oldest)
            self._drop("incomplete", f"instant {oldest} ns never completed")

    def _on_plant_status(self, msg) -> None:
        try:
            fields = T.status_fields(msg)
        except T.MessageError:
            return
        if fields["event"] == "configured":
            self._plant_done, self._plant_started = False, True
            if fields.get("mode") != self.plant_mode:
                self.plant_mode = fields.get("mode")
                self._status.report("plant_mode", f"the simulator runs in {self.plant_mode} "
                                    "mode", "info", throttle=False)
        elif fields["event"] in ("done", "error") and not self._plant_done:
            self._plant_done = True
            self._status.report("plant_done", f"the simulator ended its run "
                                f"({fields['event']}): its silence is no fault", "info",
                                throttle=False)

    # --- watching the inputs ----------------------------------------------------------------
    @property
    def _lockstep(self) -> bool:
        return self.plant_mode == "lockstep"

    def _gap(self) -> float:
        """Wall-clock seconds since the last complete measurement."""
        return (self._steady.now().nanoseconds - self._last_fresh) / 1e9

    def _watching(self) -> bool:
        """Wall-clock gaps count: a source has measured, is not lost, has not said it is
        done, and is no lock-step simulator (which waits for us)."""
        return self._last_fresh is not None and not (self._lockstep or self._source_lost
                                                     or self._plant_done)

    def _no_measurement(self, gap: str) -> str:
        """``no measurement for GAP`` if nothing arrived since the last complete set, else
        ``no complete measurement for GAP: WHY``: what was dropped, or which messages the
        instants that arrived lacked."""
        if self._since:
            counts = ", ".join(f"{n} {reason}" for reason, n in sorted(self._since.items()))
            return f"no complete measurement for {gap}: every input since was dropped " \
                   f"({counts}; last: {self._last_drop})"
        if self._pending:
            newest = self._pending[max(self._pending)]
            lacking = [self._key_name(k) for k in sorted(self._required() - newest.keys(),
                                                         key=str)]
            return f"no complete measurement for {gap}: {len(self._pending)} instants " \
                   f"arrived incomplete (the newest lacks {', '.join(lacking)})"
        return f"no measurement for {gap}"

    def _lost_after_gap(self, gap: float, seen: str = "") -> bool:
        """Latch the loss of the source if ``gap`` reaches ``fault_timeout``; True if so."""
        timeout = self.settings.fault_timeout
        if not 0 < timeout <= gap:
            return False
        self._lose_source(FaultKind.STALE, self._no_measurement(
            f"{gap:.3f} s (fault_timeout {timeout} s{seen})"))
        return True

    def _watchdog(self) -> None:
        if not self._watching():
            return
        s, gap = self.settings, self._gap()
        if not self._lost_after_gap(gap) and gap >= (s.stale_timeout or s.fault_timeout):
            self._hold_stale(self._no_measurement(f"{gap * 1e3:.1f} ms"))

    def _hold_stale(self, reason: str) -> None:
        """Publish the safe hold without a new measurement (not latching by itself)."""
        if not self._stale:
            self._status.report("stale", f"{reason}: holding, adaptation frozen",
                                throttle=False)
        self._stale = True
        self.holds["stale"] += 1
        self._publish(self.controller.safe_hold(message=reason, latch=False), self._t_last())

    def _lose_source(self, kind: FaultKind, reason: str) -> None:
        """A latched fault: the source of the measurements is gone. No more holds are
        published (a hold computed from a state that old is a guess, and a restarted plant
        would take it for its own; the plant's watchdog holds it). The next measurements are
        taken as a new source (its stamps may begin again)."""
        self._source_lost, self._stale, self._plant_started = True, True, False
        first, last = self._stream
        if first is not None:
            self._cycles_before = self.cycles
        self._stream = (None, last)
        self._last_stamp = -1
        self._pending.clear()
        self._waiting = None
        self.controller.faults.report(Fault(kind, self._t_last(), reason))
        self._status.report("fault", f"{reason}: no commands until measurements return, then "
                            f"the hold until ~/rearm", "error", throttle=False, kind=kind.value)

    def _t_last(self) -> float:
        """The last measured instant (s; nan before any)."""
        last = self._stream[1]
        return last / 1e9 if last is not None else math.nan

    def _on_deadline(self, topic: str, info) -> None:
        if self._plant_done:                     # the plant ended its run: silence is its end
            return
        self.qos_events["deadline_missed"] += info.total_count_change
        self._status.report("deadline_missed", f"{topic}: QoS deadline missed "
                            f"({info.total_count} in all)", topic=topic)
        # one hold for a gap, not one per topic whose deadline it misses (the watchdog
        # repeats it while the gap lasts)
        if self._watching() and not self._stale:
            self._hold_stale(f"{topic}: QoS deadline {self.settings.state_deadline} s missed")

    def _on_liveliness(self, info) -> None:
        was, self._alive = self._alive, info.alive_count
        if info.alive_count_change > 0 and was == 0:
            self.qos_events["liveliness_regained"] += 1
            self._status.report("liveliness_regained", "the joint_states publisher is alive "
                                "again", "info", throttle=False)
        if info.alive_count == 0 and was:        # not alive, or gone
            self.qos_events["liveliness_lost"] += 1
            if self._plant_done or self._source_lost:
                return                  # its end (reported with its done event), or known
            if self._stream[0] is None:
                # nothing measured from it yet, so nothing to hold (a lock-step simulator
                # waiting for its subscribers, its process starved while compiling)
                self._status.report("liveliness_lost", "the joint_states publisher lost its "
                                    "liveliness before its first measurement", "warning",
                                    throttle=False)
            else:
                self._lose_source(FaultKind.LIVELINESS_LOST, "the joint_states publisher "
                                  "lost its liveliness")

    def _on_incompatible(self, topic: str, info) -> None:
        self.qos_events["incompatible_qos"] += info.total_count_change
        policy = getattr(info.last_policy_kind, "name", str(info.last_policy_kind))
        policy = policy.removeprefix("RMW_QOS_POLICY_")
        s = self.settings
        change = {"DEADLINE": f"the requested state_deadline ({s.state_deadline} s) is shorter "
                              f"than the offer: set state_deadline to 0 (none) or at least "
                              f"the publisher's deadline",
                  "LIVELINESS": f"the requested liveliness_lease ({s.liveliness_lease} s) is "
                                f"shorter than the offer: set liveliness_lease to 0 "
                                f"(infinite) or at least the publisher's lease",
                  "RELIABILITY": "the publisher is best effort: this node needs a reliable "
                                 "publisher"}.get(policy, f"the publisher's {policy} offer is "
                                                  f"weaker than this node's request")
        offers = "; ".join(f"{i.node_namespace.rstrip('/')}/{i.node_name} offers "
                           f"{T.describe_qos(i.qos_profile)}"
                           for i in self.get_publishers_info_by_topic(
                               self.resolve_topic_name(topic)))
        self._status.report("incompatible_qos", f"{topic}: a publisher's QoS is incompatible "
                            f"(policy {policy}), its messages are not received: {change}"
                            f"{'. ' + offers if offers else ''}", "error", topic=topic,
                            policy=policy)

    # --- control ----------------------------------------------------------------------------
    def _matched(self) -> bool:
        """Every command publisher matched, and every publisher to each subscriber the graph
        shows (a recorder too; checked every step, 20 us)."""
        return all(pub.get_subscription_count() > 0 for pub in self._cmd_pubs) and all(
            pub.get_subscription_count() >= self.count_subscribers(pub.topic_name)
            for pub in (*self._cmd_pubs, self._diag_pub))

    def _complete(self, stamp: int, entry: dict) -> None:
        if self._waiting is not None:
            self._drop("unmatched", f"instant {self._waiting[0]} ns superseded before the "
                       f"command publishers were matched")
            self._waiting = None
        if self._matched():
            self._control(stamp, entry)
        else:
            self._waiting = (stamp, entry)
            self._match_timer.reset()

    def _answer_waiting(self) -> None:
        if self._waiting is None:
            self._match_timer.cancel()
        elif self._matched():
            self._match_timer.cancel()
            waiting, self._waiting = self._waiting, None
            self._control(*waiting)

    def _fresh(self, stamp: int) -> None:
        """Book-keeping of a complete measurement: a new source, the end of a gap. A gap past
        ``fault_timeout`` is a lost source here too: the watchdog may not have run in it
        (a paused process takes its queued measurements before its timers)."""
        if self._watching():
            self._lost_after_gap(self._gap(), ", seen on arrival")
        self._since.clear()
        first, last = self._stream
        if first is None:
            if self._source_lost:
                restarted = self._plant_started or last is not None and stamp <= last
                self.controller.new_source(restarted)
                self._status.report("source", f"measurements again at t = {stamp / 1e9:.6g} s"
                                    f"{' (time restarted)' if restarted else ''}; holding "
                                    f"until ~/rearm", throttle=False)
            first = stamp
        elif self._stale and not self._source_lost:
            self._status.report("fresh", f"fresh measurements after {self._gap() * 1e3:.1f} "
                                f"ms: tracking", "info", throttle=False)
            self._stale = False
        self._stream = (first, stamp)
        self._last_fresh = self._steady.now().nanoseconds

    def _control(self, stamp: int, entry: dict) -> None:
        for old in [s for s in self._pending if s < stamp]:
            self._pending.pop(old)
            self._drop("incomplete", f"instant {old} ns superseded")
        self._fresh(stamp)
        self._last_stamp = stamp
        q, dq = entry["joints"]
        meas = Measurement(stamp / 1e9, q, dq, np.array([entry[i] for i in range(self._m)]),
                           entry.get("pose"), entry.get("twist"))
        used = self.controller.weights             # the weights behind this step's torque
        try:
            out = self.controller.step(meas)
        except ControllerInputError as exc:
            self._drop("malformed", str(exc))
            return
        for fault in out.safety.faults:
            self._status.report("fault", fault.message, "error", kind=fault.kind.value)
        self._publish(out, meas.t, used)
        self.steps += 1
        self._periodic_checkpoint(meas.t)

    def _publish(self, out: ControlOutput, t: float, weights: Weights | None = None) -> None:
        """The command and the diagnostics of ``out``, the output for measurement time ``t``
        computed with ``weights`` (default: the current ones)."""
        for pub, tau in zip(self._cmd_pubs, out.tau):
            pub.publish(T.command_msg(tau))
        est, safety = out.estimate, out.safety
        weights = weights if weights is not None else self.controller.weights
        self._diag_pub.publish(T.diagnostics_msg({
            "t": t, "e_o": out.e_o,
            "de_o": out.de_o, "r_o": out.r_o, "u_M": out.u_M, "F_I": out.F_I, "e_I": out.e_I,
            "F_Ic": out.F_Ic, "norm_D_hat": np.linalg.norm(est.D),
            "norm_C_hat": np.linalg.norm(est.C), "norm_G_hat": np.linalg.norm(est.G),
            "norm_weights": weights.norm() if weights is not None else 0.0,
            "holding": safety.holding, "latched": safety.latched, "speed": safety.speed,
            "clamped": safety.clamped, "rate_limited": safety.rate_limited},
            self._m, self._n))
        self.last_output = out

    # --- checkpoints ------------------------------------------------------------------------
    def _restore(self, path: str) -> None:
        if not os.path.exists(path):
            self._status.report("checkpoint", f"no checkpoint at {path}: starting from the "
                                "initial weights", "info", throttle=False)
            return
        try:
            weights, extra = checkpoint.load(path, self.controller.estimator,
                                             self.settings.checkpoint_weight_bound)
            self.controller.set_weights(weights)
        except (checkpoint.CheckpointError, ValueError) as exc:
            self.checkpoints["rejected"] += 1
            try:
                kept = checkpoint.move_aside(path)
            except checkpoint.CheckpointError as move:
                raise ParameterError(f"weights_file: checkpoint rejected ({exc}) and {move}; "
                                     f"not starting, the saves would overwrite it") from None
            self._status.report("checkpoint_rejected", f"checkpoint rejected, kept as {kept}, "
                                f"starting from the initial weights: {exc}", "error",
                                throttle=False, kept=str(kept))
            return
        self.checkpoints["restored"] += 1
        self._status.report("checkpoint_restored", f"weights restored from {path} (saved at "
                            f"t = {extra.get('t')} s)", "info", throttle=False)

    def _checkpoint_args(self) -> tuple:
        w, t = self.controller.weights, self._t_last()
        return (self.settings.weights_file, self.controller.estimator,
                Weights(w.D.copy(), w.C.copy(), w.G.copy()),
                {"t": t if math.isfinite(t) else None, "steps": self.steps})

    def _periodic_checkpoint(self, t: float) -> None:
        s = self.settings
        if not s.weights_file or s.checkpoint_period <= 0 or self.controller.weights is None:
            return
        if self._checkpoint_t is None or t < self._checkpoint_t:
            self._checkpoint_t = t             # the first measurement (of this source)
        elif t - self._checkpoint_t >= s.checkpoint_period and \
                (self._write is None or self._write.done()):
            self._checkpoint_t = t
            self._write = self._writer.submit(checkpoint.save, *self._checkpoint_args())
            self._write.add_done_callback(self._written)

    def _written(self, future: Future) -> None:
        """(checkpoint thread) count the result of a periodic write."""
        exc = future.exception()
        self.checkpoints["failed" if exc else "written"] += 1
        if exc:
            self.get_logger().error(f"periodic checkpoint failed: {exc}",
                                    throttle_duration_sec=1.0)

    def _save_now(self) -> str:
        """Write a checkpoint now (after any periodic write in flight); returns the path."""
        if self._write is not None:
            self._write.exception()
        path = checkpoint.save(*self._checkpoint_args())
        self.checkpoints["written"] += 1
        return str(path)

    def destroy_node(self) -> None:
        """Write the last checkpoint (if any is configured), then destroy the node."""
        writer = getattr(self, "_writer", None)
        if writer is not None:
            if self.settings.weights_file and self.controller.weights is not None \
                    and self.steps:
                try:
                    self._save_now()
                except checkpoint.CheckpointError as exc:
                    self.get_logger().error(f"final checkpoint failed: {exc}")
            writer.shutdown(wait=True)
            self._writer = None
        super().destroy_node()

    # --- parameters and services ------------------------------------------------------------
    def _on_set_parameters(self, parameters) -> SetParametersResult:
        changes = {p.name: p.value for p in parameters if p.name in RUNTIME_GAINS}
        others = [p.name for p in parameters if p.name not in RUNTIME_GAINS]
        table = {p.name for p in CONTROLLER_PARAMS}
        fixed = [name for name in others if name in table]
        if fixed:
            return SetParametersResult(successful=False,
                                       reason=f"{fixed} cannot change while running")
        if changes:
            try:
                self.controller.set_params(**{k: list(v) if not isinstance(v, (bool, int, float,
                                                                                 str)) else v
                                              for k, v in changes.items()})
            except ValueError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _reset(self, request, response):
        self.controller.reset()
        response.success, response.message = True, "weights reset to their initial values"
        return response

    def _save(self, request, response):
        if self.controller.weights is None:
            response.success, response.message = False, "this estimator has no weights"
        elif not self.settings.weights_file:
            response.success, response.message = False, "no weights_file is configured"
        else:
            try:
                response.success, response.message = True, f"weights saved to {self._save_now()}"
            except checkpoint.CheckpointError as exc:
                self.checkpoints["failed"] += 1
                response.success, response.message = False, str(exc)
        return response

    def _rearm(self, request, response):
        """Clear the latched faults, once the inputs are sound again."""
        problems = []
        if self._alive == 0:
            problems.append("the joint_states publisher is not alive")
        if self._last_fresh is None:
            problems.append("no measurement yet")
        elif self._source_lost and self._stream[0] is None:
            problems.append("no measurement from a new source yet")
        elif not self._lockstep and 0 < self.settings.stale_timeout <= self._gap():
            problems.append(f"the last measurement is {self._gap():.3f} s old")
        if problems:
            response.success, response.message = False, "not re-armed: " + "; ".join(problems)
            return response
        cause = self.controller.fault_status.first
        self.controller.clear_faults()
        self._source_lost = self._stale = False
        response.success = True
        response.message = "re-armed" + (f" (the fault was: {cause.message})" if cause else "")
        self._status.report("rearmed", response.message, "info", throttle=False)
        return response


def main(args: list[str] | None = None) -> int:
    """Run the controller until shut down; exit status 2 for invalid parameters."""
    return run_node("controller", ControllerNode, args)


if __name__ == "__main__":
    sys.exit(main())
