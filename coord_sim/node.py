"""The simulator node: the plant of the ``scenario`` parameter (:mod:`coord_sim.backend`)
behind the topics of :mod:`msg_config.topics` (docs/ros_graph.md, "The simulator node"). The
decisions come from :mod:`coord_sim.run`, :mod:`coord_sim.authority` and
:mod:`coord_sim.commands`; this module creates the publishers, subscriptions and timers.

State k (time ``k * time_step``, every message stamped with it) goes out as ``/clock``, the
object pose and twist, the arms' wrenches, every ``marker_period`` steps the markers, and last
``joint_states`` (with the torque held over the step that ended in it). Only
``command_authority`` may command; what is applied passes the actuators' own limits
(:mod:`coord_sim.limits`). Events go to ``simulator/status``, the first (``configured``)
naming the mode. ``lockstep`` steps once every arm answered the last state; ``realtime`` once
per tick of a steady-clock timer at ``rate`` Hz. The run ends after ``round(duration /
time_step)`` steps (``done``) or at a physics error (``error``); invalid parameters make the
constructor raise :class:`~msg_config.schema.ParameterError`.
"""
from __future__ import annotations

import msg_config.quiet_start  # noqa: F401  (first: a signal while importing is quiet)

import sys
import time
from fractions import Fraction
from typing import Callable

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.exceptions import InvalidTopicNameException

from coord_sim.authority import CommandGate, qualified_name
from coord_sim.backend import open_backend
from coord_sim.commands import LockstepAnswers
from coord_sim.params import SIM_PARAMS
from coord_sim.run import (Counters, Event, LockstepStart, RealtimeTick, StartGraph,
                           configured_event, lockstep_offer, lockstep_torque, rejected,
                           state_events, verdict_event)
from coord_sim.scenario import SCENARIO_PARAMS
from msg_config import topics as T
from msg_config.node_params import INTERFACE_PARAMS, SIMULATOR_NODE_PARAMS
from msg_config.node_main import ConfiguredNode, run_node
from msg_config.ros_parameters import declare_table
from msg_config.schema import ParameterError
from msg_config.status import StatusReporter
from msg_config.step_messages import DECODERS, StateMessages

__all__ = ["SimulatorNode", "main"]


class SimulatorNode(ConfiguredNode):
    """The simulator as a ROS 2 node (see the module docstring for topics and modes).

    Public attributes: ``params`` (SIM_PARAMS values), ``scenario`` (SCENARIO_PARAMS values),
    ``settings`` (SIMULATOR_NODE_PARAMS values), ``interface`` (the topic and joint names),
    ``backend`` (:mod:`coord_sim.backend`), its ``chain``, ``dt``, ``steps`` (run length in
    steps), ``step`` (index of the last published state, -1 before the first), ``state`` (its
    ChainState), ``wrenches`` (its F_e, (m, n) planar, (m, 6) spatial), ``tau`` (the torque
    held over the step into it), ``gate`` (the :class:`~coord_sim.authority.CommandGate`),
    ``command_subscriptions`` (one per arm), ``counters`` (:class:`~coord_sim.run.Counters`,
    also as ``rejected_commands``, ``ignored_commands``, ``command_timeouts``,
    ``foreign_commands``), ``limited_torques``, ``error`` (text or None) and ``done``.
    """

    rejected_commands = property(lambda self: self.counters.rejected_commands)
    ignored_commands = property(lambda self: self.counters.ignored_commands)
    command_timeouts = property(lambda self: self.counters.command_timeouts)
    foreign_commands = property(lambda self: self.counters.foreign_commands)
    limited_torques = property(lambda self: self.backend.limits.limited)
    chain = property(lambda self: self.backend.chain)
    state = property(lambda self: self.backend.state)
    wrenches = property(lambda self: self.backend.wrenches)
    done = property(lambda self: self._done,
                    doc="True once the run ended (its last state published, or a physics error).")

    #: Called with each state after its messages are published, ``handoff(stamp, q, dq,
    #: position, orientation, twist, wrench)`` with the messages' arrays (the composed
    #: process's :class:`~coord_nn_control.handoff.StateHandoff`); None: the topics only.
    handoff: Callable[..., None] | None = None

    def __init__(self, node_name: str = "simulator", **node_kwargs):
        super().__init__(node_name, **node_kwargs)

    def _configure(self) -> None:
        self.params = declare_table(self, SIM_PARAMS)
        self.scenario = declare_table(self, SCENARIO_PARAMS)
        self.settings = s = declare_table(self, SIMULATOR_NODE_PARAMS)
        interface = declare_table(self, INTERFACE_PARAMS)
        self.backend = run = open_backend(self.params, self.scenario, s, self.get_namespace())
        m, n, authority, self.steps = run.m, run.n, run.authority, run.steps
        self._hold = lambda: run.hold(s.hold_damping)
        self.tau, self.dt = np.zeros((m, n)), self.params.time_step
        self._dt = Fraction(self.dt)
        realtime = s.mode == "realtime"
        self.gate = CommandGate(m, authority, round(s.resume_quiet * 1e9), not realtime)
        self.step, self.counters = -1, Counters()
        self.error, self._done, self._timer = None, False, None
        self.interface = names = T.interface(interface, m, n, run.joint_names)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._status = StatusReporter(self, T.SIMULATOR_STATUS, lambda: self.counters.fields(
            self.step, self.dt, run.limits.limited))

        qos = T.state_qos(s.state_deadline, s.liveliness_lease, T.OFFERED_QOS)
        self._clock_pub = self.create_publisher(T.CLOCK_TYPE, T.CLOCK, T.CLOCK_QOS)
        try:
            self._pose_pub = self.create_publisher(T.POSE_TYPE, names.object_pose, qos)
            self._twist_pub = self.create_publisher(T.TWIST_TYPE, names.object_twist, qos)
            self._wrench_pubs = [self.create_publisher(T.WRENCH_TYPE, topic, qos)
                                 for topic in names.wrenches]
            self._joint_pub = self.create_publisher(T.JOINT_STATE_TYPE, names.joint_states, qos)
        except InvalidTopicNameException as exc:
            raise ParameterError(f"invalid topic name: {exc}") from None
        self._marker_pub = self.create_publisher(T.MARKER_TYPE, T.MARKERS, T.OFFERED_QOS)
        self._sensor_pubs = [self._pose_pub, self._twist_pub, *self._wrench_pubs, self._joint_pub]
        self._out = StateMessages(names.joint_names, names.world_frame)
        self._emit(configured_event(run, s, self.dt))
        try:
            self.command_subscriptions = [self.create_subscription(
                T.COMMAND_TYPE, topic, lambda data, i=i: self._on_command(i, data),
                T.COMMAND_QOS, event_callbacks=SubscriptionEventCallbacks(
                    matched=lambda _, i=i: self._judge(i, force=True)), raw=True)
                for i, topic in enumerate(names.commands)]
        except InvalidTopicNameException as exc:
            raise ParameterError(f"invalid command topic name: {exc}") from None
        self._answers = LockstepAnswers(m)
        self._start = LockstepStart(authority, s.start_subscribers, s.resume_quiet)
        self._realtime = RealtimeTick(m, authority, s.command_timeout) if realtime else None

        if realtime:
            self._emit(self._realtime.holding())
        if realtime or self.steps == 0:
            self._publish_state()
        if not self.done:
            self._timer = self.create_timer(1.0 / s.rate if realtime else 0.02,
                                            self._tick if realtime else self._watch,
                                            clock=self._steady)

    def _now(self) -> int:
        """The steady clock's time (ns): CLOCK_MONOTONIC, as rcl's steady clock reads it."""
        return time.monotonic_ns()

    def _emit(self, *events: Event) -> None:
        """Count each event and publish it with the counters; one that ends the run ends it
        first (``done``, ``error``, the timer stopped)."""
        for e in events:
            if e.ends:
                self._done = True
                self.error = e.text if e.name == "error" else self.error
                if self._timer is not None:
                    self._timer.cancel()
            self.counters.count(e)
            self._status.report(e.name, e.text, e.level, e.throttle, **e.fields)

    def _judge(self, i: int | None = None, force: bool = False) -> None:
        """Judge command topic ``i`` (all if None) again if its match count changed (or
        ``force``: its matched event); report a changed verdict."""
        for j in range(self.backend.m) if i is None else (i,):
            sub = self.command_subscriptions[j]
            matched = sub.get_publisher_count()
            if not (force or self.gate.stale(j, matched)):
                continue
            infos = self.get_publishers_info_by_topic(sub.topic_name)
            verdict = self.gate.update(j, [(x.node_namespace, x.node_name) for x in infos],
                                       matched, self._now())
            if verdict is not None:
                self._emit(verdict_event(sub.topic_name, self.gate.authority, verdict))

    def _start_graph(self) -> StartGraph:
        """The graph data of the lock-step start (see :class:`~coord_sim.run.LockstepStart`)."""
        return StartGraph(
            [(sub.topic_name, sub.get_publisher_count()) for sub in self.command_subscriptions],
            self._joint_pub.get_subscription_count(),
            [(pub.topic_name, pub.get_subscription_count(), self.count_subscribers(
                pub.topic_name)) for pub in (*self._sensor_pubs, self._status.publisher)],
            [pub.topic_name for pub in (self._joint_pub, *self._wrench_pubs)],
            lambda topic: [qualified_name(x.node_namespace, x.node_name)
                           for x in self.get_subscriptions_info_by_topic(topic)])

    def _watch(self) -> None:
        """Lockstep timer: judge the command topics, start the run when connected, and after
        a foreign publisher take the step from the state it interrupted."""
        self._judge()
        if self.step >= 0:
            self._try_advance()
            return
        start, waiting = self._start.poll(self._start_graph(), self.gate, self._now())
        if start:
            self._publish_state()
        elif waiting is not None:
            self._emit(waiting)

    def _on_command(self, i: int, data: bytes) -> None:
        """Arm ``i``'s command, as CDR bytes (a raw subscription)."""
        self._judge(i)
        if not self.gate.message(i, self._now()):
            self.counters.foreign_commands += 1
            return
        try:
            tau_i = T.command_array(DECODERS[T.COMMAND_TYPE](data), self.backend.n)
        except T.MessageError as exc:
            self._emit(rejected(i, str(exc)))
            return
        if self._realtime is not None and not self.done:
            self._realtime.latest.receive(i, tau_i, self._now())
        elif (event := lockstep_offer(self._answers, i, tau_i, self.step, self.done)) is not None:
            self._emit(event)
        else:
            self._try_advance()

    def _try_advance(self) -> None:
        """Lockstep: the step from the current state once it is due (see
        :func:`~coord_sim.run.lockstep_torque`)."""
        if self.done:
            return
        tau, events = lockstep_torque(self._answers, self.gate, self._now(), self.step, self._hold)
        self._emit(*events)
        if tau is not None:
            self._advance(tau)

    def _tick(self) -> None:
        """Realtime: one step (see :class:`~coord_sim.run.RealtimeTick`)."""
        self._judge()
        tau, events = self._realtime.tick(self.gate, self._now(), self._hold)
        self._emit(*events)
        self._advance(tau)

    def _advance(self, tau: np.ndarray) -> None:
        tau, events = self.backend.advance(tau, self.step)
        self._emit(*events)
        if tau is not None:
            self.tau = tau
            self._publish_state()

    def _publish_state(self) -> None:
        self.step += 1
        self.gate.tainted.clear()
        ns, b, out = T.to_nanoseconds(self.step * self._dt), self.backend, self._out
        pose, twist, wrench = b.pose(), b.twist(), b.wrench()
        self._clock_pub.publish(out.clock(ns))
        self._pose_pub.publish(out.pose_quaternion(ns, *pose))
        self._twist_pub.publish(out.twist6(ns, twist))
        for pub, F in zip(self._wrench_pubs, wrench):
            pub.publish(out.wrench6(ns, F))
        if self.settings.publish_markers and self.step % self.settings.marker_period == 0:
            self._marker_pub.publish(T.markers_msg(*b.markers(), T.time_msg(
                self.step * self._dt), self.interface.world_frame))
        self._joint_pub.publish(out.joint_state(ns, b.q, b.dq, self.tau))
        self._emit(*state_events(self.step, b, self.settings.mode, self.dt))
        if self.handoff is not None:
            self.handoff(ns, b.q, b.dq, *pose, twist, wrench)

    def finish(self) -> int:
        """Exit status of a run that ended: what was sent is delivered first (if done), then
        1 after a physics error, else 0."""
        if self.done:
            self.flush()
        return 1 if self.error else 0

    def flush(self, timeout_sec: float = 1.0) -> None:
        """Wait (up to ``timeout_sec`` each) until subscribers acknowledged what was sent."""
        for pub in (self._clock_pub, self._marker_pub, self._status.publisher,
                    *self._sensor_pubs):
            pub.wait_for_all_acked(Duration(nanoseconds=int(timeout_sec * 1e9)))


def main(args: list[str] | None = None) -> int:
    """Run the simulator until its run is done; exit status 0 when done, 1 after a physics
    error, 2 for invalid parameters."""
    return run_node("simulator", SimulatorNode, args)


if __name__ == "__main__":
    sys.exit(main())
