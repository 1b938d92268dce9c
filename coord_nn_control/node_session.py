"""The controller node's decisions from one measurement to the next, without ROS: a
:class:`NodeSession` takes the messages' contents, the steady time (ns) and the events of the
graph, runs the controller and hands what to publish to the node's callbacks. It joins the
pieces of :mod:`coord_nn_control.node_logic` (pairing, start gate, source watch, reference
switch, checkpoint writer) and the reports of :mod:`coord_nn_control.node_status`."""
from __future__ import annotations

from typing import Any, Callable, Hashable

import numpy as np

from coord_nn_control import checkpoint, node_services
from coord_nn_control.controller import (AdaptiveController, ControllerInputError,
                                         ControlOutput, Measurement)
from coord_nn_control.estimators import Weights
from coord_nn_control.node_logic import (CheckpointWriter, Instant, MeasurementPairing,
                                         ReferenceSwitch, SourceWatch, StartGate)
from coord_nn_control.node_status import (NodeCounts, QosEvents, Report, effective_start,
                                          lost_report, plant_report, stale_report,
                                          watch_report)
from coord_nn_control.safety import Fault, FaultKind
from msg_config.schema import ParamSet

#: ``publish(out, t, weights)``: the command and diagnostics of ``out``, the output for
#: measurement time ``t`` (s) computed with ``weights`` (None for estimators without).
Publish = Callable[[ControlOutput, float, "Weights | None"], None]


def required_keys(m: int, measured_object: bool) -> set:
    """The keys of a complete instant: the joints, the wrench of each of ``m`` arms and, with
    a measured object state, its pose and twist."""
    keys = {"joints", *range(m)}
    return keys | {"pose", "twist"} if measured_object else keys


def topic_of(interface: Any, key: Hashable) -> str:
    """The topic of instant key ``key`` in ``interface`` (:func:`msg_config.topics.interface`)."""
    return {"joints": interface.joint_states, "pose": interface.object_pose,
            "twist": interface.object_twist}.get(key) or interface.wrenches[key]


class NodeSession:
    """What the controller node decides between its callbacks.

    ``settings`` are the CONTROLLER_NODE_PARAMS values; ``pairing`` pairs the messages;
    ``publish`` sends an output, ``send`` status reports, ``ready`` is called when the start
    gate opens and ``lost`` when the source is lost (the gate closed again).
    ``fixed_reference``: why the reference cannot be changed (trajectory and target messages
    are rejected with it, ``~/hold`` refused), None when it can. Public: the ``controller``,
    ``pairing``, ``gate``, ``watch``, ``reference``, ``writer``, ``counts``, ``qos``,
    ``fixed_reference`` and ``last_output``."""

    def __init__(self, controller: AdaptiveController, settings: ParamSet,
                 pairing: MeasurementPairing, writer: CheckpointWriter, counts: NodeCounts,
                 publish: Publish, send: Callable[..., None], ready: Callable[[], None],
                 lost: Callable[[], None], fixed_reference: str | None = None):
        self.controller, self.settings, self.pairing = controller, settings, pairing
        self.writer, self.counts, self.fixed_reference = writer, counts, fixed_reference
        self._publish_out, self.send, self._ready, self._lost = publish, send, ready, lost
        self.gate = StartGate()
        self.watch = SourceWatch(settings.stale_timeout, settings.fault_timeout, controller.dt)
        self.qos = QosEvents(self.watch, counts.qos_events, settings.state_deadline,
                             settings.liveliness_lease)
        self.reference = ReferenceSwitch()
        self.last_output: ControlOutput | None = None

    @classmethod
    def for_interface(cls, controller: AdaptiveController, settings: ParamSet, interface: Any,
                      publish: Publish, send: Callable[..., None], ready: Callable[[], None],
                      lost: Callable[[], None], on_drop: Callable[[str, str], None],
                      on_checkpoint_error: Callable[[BaseException], None],
                      fixed_reference: str | None = None) -> "NodeSession":
        """The session of a node on the topics of ``interface``
        (:func:`msg_config.topics.interface`): the pairing by the stamp limits of
        ``settings`` (each drop passed to ``on_drop(reason, text)``), the counters and the
        writer of :func:`coord_nn_control.checkpoint.save` every ``checkpoint_period``
        (a failed periodic write passed to ``on_checkpoint_error``)."""
        m = controller.kin.m
        pairing = MeasurementPairing(
            lambda: required_keys(m, controller.gains.measured_object),
            lambda key: topic_of(interface, key), settings.max_future_stamp * 1e9,
            settings.max_measurement_age * 1e9, on_drop)
        counts = NodeCounts(pairing.dropped)
        writer = CheckpointWriter(checkpoint.save, settings.checkpoint_period,
                                  counts.checkpoints, on_checkpoint_error)
        return cls(controller, settings, pairing, writer, counts, publish, send, ready, lost,
                   fixed_reference)

    # --- measurements ---------------------------------------------------------------------
    def offer(self, key: Hashable, stamp: int, clock: int, convert: Callable[[], Any],
              check_age: bool, now: int, matched: Callable[[], bool]) -> None:
        """One state message stamped ``stamp`` at node clock time ``clock`` and steady time
        ``now`` (ns); answered once its instant is complete and ``matched()`` held once."""
        self._complete(self.pairing.offer(key, stamp, clock, convert, check_age), now, matched)

    def offer_instant(self, stamp: int, entry: dict, clock: int, check_age: bool, now: int,
                      matched: Callable[[], bool]) -> None:
        """A complete instant stamped ``stamp``, its values converted (the composed process's
        handoff, :mod:`coord_nn_control.handoff`); otherwise as :meth:`offer`."""
        self._complete(self.pairing.offer_instant(stamp, entry, clock, check_age), now, matched)

    def _complete(self, instant: Instant | None, now: int, matched: Callable[[], bool]) -> None:
        if instant is None:
            return
        answer, superseded = self.gate.offer(instant, matched)
        if superseded is not None:
            self.pairing.drop("unmatched", f"instant {superseded[0]} ns superseded before the "
                              f"command publishers were matched")
        self._answer(answer, now)

    def poll(self, now: int, matched: Callable[[], bool]) -> None:
        """(while the gate is closed) the start condition, and the waiting instant."""
        self._answer(self.gate.poll(matched), now)

    def _answer(self, instant: Instant | None, now: int) -> None:
        if self.gate.announce:
            self._ready()
            self.send(Report("ready", "the command publishers are matched: answering "
                             "measurements"))
        if instant is not None:
            self.control(*instant, now)

    def control(self, stamp: int, entry: dict, now: int) -> None:
        """A control step at the complete instant ``entry`` stamped ``stamp`` (ns)."""
        self.pairing.supersede(stamp)
        for event in self.watch.fresh(stamp, now):
            if event.kind == "lost":
                self.lose_source(FaultKind.STALE, self._why(event.gap, ", seen on arrival"))
                continue
            if event.kind == "source":
                self.controller.new_source(event.restarted)
            self.send(watch_report(event, stamp))
        self.pairing.accept(stamp)
        q, dq = entry["joints"]
        m = self.controller.kin.m
        meas = Measurement(stamp / 1e9, q, dq, np.array([entry[i] for i in range(m)]),
                           entry.get("pose"), entry.get("twist"))
        used = self.controller.weights             # the weights behind this step's torque
        self.reference.apply()                      # between steps: at this measurement
        try:
            out = self.controller.step(meas)
        except ControllerInputError as exc:
            self.pairing.drop("malformed", str(exc))
            self.report_reference()
            return
        self.send(*(Report("fault", fault.message, "error", True,
                           {"kind": fault.kind.value}) for fault in out.safety.faults))
        self._publish(out, meas.t, used)
        self.counts.steps += 1
        self.reference.observe(self.controller.reference_status(), meas.t, out.ref.x, out.x_o)
        self.report_reference()
        if self.settings.weights_file and self.controller.weights is not None:
            self.writer.measured(meas.t, self.checkpoint_args)

    def _publish(self, out: ControlOutput, t: float, weights: Weights | None = None) -> None:
        self._publish_out(out, t, self.controller.weights if weights is None else weights)
        self.last_output = out

    def reference_message(self, source: str, parse: Callable[[], tuple]) -> None:
        """A ``trajectory`` or ``target`` message (``source``): ``parse()`` gives the arguments
        of the controller's ``set_trajectory`` or ``set_target`` (ValueError when the message
        is malformed); the change is queued for the next step, or rejected now."""
        reason = self.fixed_reference
        if reason is None:
            try:
                args = parse()
            except ValueError as exc:
                reason = str(exc)
        if reason is not None:
            self.reference.reject(source, reason)
            self.report_reference()
            return
        change = self.controller.set_trajectory if source == "trajectory" \
            else self.controller.set_target
        self.reference.request(source, lambda: change(*args))

    def report_reference(self) -> None:
        """The events of the reference switch since the last call."""
        self.send(*(Report(ev.event, ev.text, "error" if ev.event == "reference_rejected"
                           else "info", fields=ev.fields) for ev in self.reference.take()))

    # --- watching the inputs --------------------------------------------------------------
    def _why(self, gap: float, seen: str = "") -> str:
        return self.pairing.no_measurement(
            f"{gap:.3f} s (fault_timeout {self.settings.fault_timeout} s{seen})")

    def watchdog(self, now: int) -> None:
        """The watchdog timer at steady time ``now`` (ns)."""
        event = self.watch.tick(now)
        if event is not None and event.kind == "lost":
            self.lose_source(FaultKind.STALE, self._why(event.gap))
        elif event is not None:
            self.hold_stale(self.pairing.no_measurement(f"{event.gap * 1e3:.1f} ms"))

    def hold_stale(self, reason: str) -> None:
        """Publish the safe hold without a new measurement (not latching by itself)."""
        if self.watch.hold():
            self.send(stale_report(reason))
        self.counts.holds["stale"] += 1
        self._publish(self.controller.safe_hold(message=reason, latch=False), self.watch.t_last)

    def lose_source(self, kind: FaultKind, reason: str) -> None:
        """A latched fault: the source is gone. No more holds are published (a hold from a
        state that old is a guess; the plant's watchdog holds it); the next measurements are
        a new source, answered once the start condition holds again."""
        self.pairing.reset()
        self.gate.reset()
        self._lost()
        self.controller.faults.report(Fault(kind, self.watch.t_last, reason))
        self.send(lost_report(kind.value, reason))

    def plant_status(self, event: str, mode: str | None, configured_start: str) -> None:
        """A simulator status ``event`` (with its ``mode``); ``configured_start``: the
        ``reference_start`` parameter (:func:`~coord_nn_control.node_status.effective_start`
        once the plant's mode is known)."""
        verdict = self.watch.plant_status(event, mode)
        self.send(plant_report(verdict, self.watch.plant_mode, event))
        if verdict == "mode":
            start = self.effective_start(configured_start)
            if self.controller.params.reference_start != start:
                self.controller.set_params(reference_start=start)

    def effective_start(self, configured: str) -> str:
        return effective_start(configured, self.watch.plant_mode)

    def deadline(self, topic: str, total: int, change: int) -> None:
        """A missed QoS deadline on ``topic``."""
        reports, hold = self.qos.deadline(topic, total, change)
        self.send(*reports)
        if hold is not None:
            self.hold_stale(hold)

    def liveliness(self, alive: int, change: int) -> None:
        """A liveliness report of the joint_states publishers."""
        reports, lose = self.qos.liveliness(alive, change)
        self.send(*reports)
        if lose is not None:
            self.lose_source(FaultKind.LIVELINESS_LOST, lose)

    # --- services (their texts: node_services) -------------------------------------------
    def hold(self) -> tuple[bool, str]:
        """``~/hold``: the reference holds from the next step (refused under a fixed
        reference: the safe hold on stale inputs still acts)."""
        if self.fixed_reference is not None:
            return False, f"{self.fixed_reference}; no reference hold (the safe hold on " \
                "stale inputs still acts)"
        self.reference.request("hold", self.controller.hold_reference)
        return True, "the reference holds from the next step"

    def reset(self) -> tuple[bool, str]:
        """``~/reset_weights``."""
        self.controller.reset()
        return True, "weights reset to their initial values"

    def save(self) -> tuple[bool, str]:
        """``~/save_weights``."""
        return node_services.save_weights(self.controller, self.settings.weights_file,
                                          self.writer, self.checkpoint_args,
                                          self.counts.checkpoints)

    def rearm(self, now: int) -> tuple[bool, str]:
        """``~/rearm`` at steady time ``now`` (ns); reported once re-armed."""
        ok, message = node_services.rearm(self.controller, self.watch, now)
        if ok:
            self.send(Report("rearmed", message))
        return ok, message

    # --- status and checkpoints -----------------------------------------------------------
    def counters(self) -> dict:
        """What every status event carries."""
        out = self.last_output
        return self.counts.fields(self.watch, self.controller.fault_status,
                                  out is not None and out.safety.holding)

    def checkpoint_args(self) -> tuple:
        return node_services.checkpoint_args(self.settings.weights_file, self.controller,
                                             self.watch.t_last, self.counts.steps)

    def final_checkpoint(self) -> str | None:
        """Write the last checkpoint (if one is configured and a step was answered) and stop
        the writer; the error text of a failed write, else None."""
        error = None
        if self.settings.weights_file and self.controller.weights is not None \
                and self.counts.steps:
            try:
                self.writer.save_now(*self.checkpoint_args())
            except checkpoint.CheckpointError as exc:
                error = str(exc)
        self.writer.shutdown()
        return error
