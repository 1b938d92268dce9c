"""The simulator node: the plant of the ``scenario`` parameter (:mod:`coord_sim.backend`)
behind the topics of :mod:`msg_config.topics` (docs/ros_graph.md, "The simulator node"). The
run is a :class:`~coord_sim.session.SimulatorSession` (its decisions from :mod:`coord_sim.run`,
:mod:`coord_sim.authority` and :mod:`coord_sim.commands`); this module creates the
publishers, subscriptions and timers and moves messages to and from it.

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

from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.exceptions import InvalidTopicNameException

from coord_sim.authority import qualified_name
from coord_sim.backend import open_backend
from coord_sim.params import SIM_PARAMS
from coord_sim.run import Event, StartGraph, rejected, verdict_event
from coord_sim.scenario import SCENARIO_PARAMS
from coord_sim.session import SimulatorSession
from msg_config import topics as T
from msg_config.node_params import INTERFACE_PARAMS, SIMULATOR_NODE_PARAMS
from msg_config.node_main import ConfiguredNode, run_node
from msg_config.ros_parameters import declare_table
from msg_config.schema import ParameterError
from msg_config.status import StatusReporter
from msg_config.step_messages import DECODERS, StateMessages

__all__ = ["SimulatorNode", "main"]


class SimulatorNode(ConfiguredNode):
    """The simulator as a ROS 2 node (see the module docstring for topics and modes); its run
    is a :class:`~coord_sim.session.SimulatorSession` (``session``).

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
    step = property(lambda self: self.session.step)
    tau = property(lambda self: self.session.tau)
    gate = property(lambda self: self.session.gate)
    counters = property(lambda self: self.session.counters)
    error = property(lambda self: self.session.error)
    done = property(lambda self: self.session.done,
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
        self.steps, self.dt, self._timer = run.steps, self.params.time_step, None
        self._dt = Fraction(self.dt)
        self.session = SimulatorSession(run, s, self.dt, self._emit, self._publish_state,
                                        self._stop)
        self.interface = names = T.interface(interface, run.m, run.n, run.joint_names)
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
        try:
            self.command_subscriptions = [self.create_subscription(
                T.COMMAND_TYPE, topic, lambda data, i=i: self._on_command(i, data),
                T.COMMAND_QOS, event_callbacks=SubscriptionEventCallbacks(
                    matched=lambda _, i=i: self._judge(i, force=True)), raw=True)
                for i, topic in enumerate(names.commands)]
        except InvalidTopicNameException as exc:
            raise ParameterError(f"invalid command topic name: {exc}") from None
        self.session.begin()
        if not self.done:
            realtime = s.mode == "realtime"
            self._timer = self.create_timer(1.0 / s.rate if realtime else 0.02,
                                            self._tick if realtime else self._watch,
                                            clock=self._steady)

    def _now(self) -> int:
        """The steady clock's time (ns): CLOCK_MONOTONIC, as rcl's steady clock reads it."""
        return time.monotonic_ns()

    def _emit(self, e: Event) -> None:
        self._status.report(e.name, e.text, e.level, e.throttle, **e.fields)

    def _stop(self) -> None:
        """The run ended: no more ticks."""
        if self._timer is not None:
            self._timer.cancel()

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
                self.session.report(verdict_event(sub.topic_name, self.gate.authority, verdict))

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
        """Lockstep timer: judge the command topics, then the session's start or step."""
        self._judge()
        self.session.watch(self._start_graph, self._now())

    def _tick(self) -> None:
        """Realtime timer: judge the command topics, then one step of the session."""
        self._judge()
        self.session.tick(self._now())

    def _on_command(self, i: int, data: bytes) -> None:
        """Arm ``i``'s command, as CDR bytes (a raw subscription)."""
        self._judge(i)
        if not self.session.admit(i, self._now()):
            return
        try:
            tau_i = T.command_array(DECODERS[T.COMMAND_TYPE](data), self.backend.n)
        except T.MessageError as exc:
            self.session.report(rejected(i, str(exc)))
            return
        self.session.command(i, tau_i, self._now())

    def _publish_state(self) -> None:
        """State ``step`` of the backend, every message stamped with its time; then the
        handoff, if any."""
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
