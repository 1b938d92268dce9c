"""The simulator node: the closed chain of :mod:`coord_sim` behind the topics of
:mod:`msg_config.topics`. Every number comes from coord_sim; this module only moves them.

State k (time ``k * time_step``, every message stamped with it) is published as ``/clock``,
``object/pose``, ``object/twist``, ``armI/wrench``, every ``marker_period`` steps
``markers``, and last ``joint_states``. Its wrenches and joint efforts are those under the
torque held over the step that ended in state k (zero for state 0). Torques arrive per arm on
``armI/effort_controller/commands``; malformed ones (wrong length, non-finite) are counted in
``rejected_commands`` and never applied. What is applied passes the actuators' own limits
(:mod:`coord_sim.limits`; changed elements counted in ``limited_torques``). Events go to
``simulator/status`` as JSON; the first, ``configured``, names the mode, rate and time step (a
controller reads the mode from it). The state topics offer a QoS deadline
(``state_deadline``) and an automatic liveliness lease (``liveliness_lease``). The topic and
joint names and the frame are parameters shared with the controller (``INTERFACE_PARAMS`` of
:mod:`msg_config.node_params`; defaults: the names above).

Only ``command_authority`` may command (:mod:`coord_sim.authority`): a command topic is
judged on its matched event and whenever its match count differs on a command, tick or
lock-step watch; while one is not clean the whole chain is held with
:func:`~coord_sim.hold.hold_torque`, that topic's commands are dropped (``foreign_commands``),
and ``foreign_publisher``, ``foreign_publisher_gone`` and ``resumed`` are reported.

Modes (parameter ``mode``; the torque of a step: :mod:`coord_sim.commands`):

* ``lockstep``: deterministic, as fast as the graph allows. State 0 is published once every
  command topic has a publisher and no foreign one, ``joint_states`` ``start_subscribers``
  subscribers, every subscriber the graph shows on a sensor or the status topic is matched
  and the authority subscribes to joint states and wrenches (``waiting`` says what is missing,
  every 2 s). The next command of each arm after state k is its answer to state k; once all
  arms answered, one :func:`~coord_sim.integrate.zoh_step` gives state k+1 (further commands
  are counted in ``ignored_commands``). While a topic is not clean time stands still.
* ``realtime``: a steady-clock timer at ``rate`` Hz advances one step per tick, the chain held
  until every arm was commanded (``holding``, then ``commanded``); then each arm's latest
  command is held over the tick, and an arm without one for ``command_timeout`` seconds gets
  its share of the hold (``command_timeouts``, reported).

The run ends after ``round(duration / time_step)`` steps with a ``done`` status event, or
earlier with an ``error`` event when the physics fails (unreachable or singular state);
``done`` is then true and :func:`main` exits. Invalid parameters make the constructor raise
:class:`~msg_config.schema.ParameterError` naming the parameter.
"""
from __future__ import annotations

import msg_config.quiet_start  # noqa: F401  (first: a signal while importing is quiet)

import sys
from fractions import Fraction

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.exceptions import InvalidTopicNameException

from coord_sim.arm import PlanarArm
from coord_sim.authority import CommandGate, qualified_name, resolve_authority
from coord_sim.commands import LatestCommands, LockstepAnswers
from coord_sim.errors import CoordSimError
from coord_sim.hold import hold_torque
from coord_sim.integrate import zoh_step
from coord_sim.limits import ActuatorLimits, per_joint
from coord_sim.params import SIM_PARAMS, build_chain
from msg_config import topics as T
from msg_config.node_params import INTERFACE_PARAMS, SIMULATOR_NODE_PARAMS
from msg_config.node_main import ConfiguredNode, run_node
from msg_config.ros_parameters import declare_table
from msg_config.schema import ParameterError
from msg_config.status import StatusReporter

__all__ = ["SimulatorNode", "hold_torque", "main"]
WAITING_PERIOD = 2.0    #: s between two ``waiting`` reports of a lock-step start


class SimulatorNode(ConfiguredNode):
    """The simulator as a ROS 2 node (see the module docstring for topics and modes).

    Public attributes: ``params`` (SIM_PARAMS values), ``settings`` (SIMULATOR_NODE_PARAMS
    values), ``chain``, ``dt``, ``steps`` (run length in steps), ``step`` (index of the last
    published state, -1 before the first), ``state`` (its ChainState), ``wrenches`` (its F_e,
    (m, n)), ``tau`` (the torque held over the step into it), ``gate`` (the
    :class:`~coord_sim.authority.CommandGate`), the counters ``rejected_commands``,
    ``ignored_commands``, ``command_timeouts``, ``foreign_commands``, ``limited_torques``,
    ``error`` (text or None) and ``done``.
    """

    def __init__(self, node_name: str = "simulator", **node_kwargs):
        super().__init__(node_name, **node_kwargs)

    def _configure(self) -> None:
        self.params = declare_table(self, SIM_PARAMS)
        self.settings = declare_table(self, SIMULATOR_NODE_PARAMS)
        interface = declare_table(self, INTERFACE_PARAMS)
        s = self.settings
        try:
            self.chain = build_chain(self.params)
            self.state = self.chain.state(self.params.initial_pose, self.params.initial_velocity)
            m, n = self.chain.m, self.chain.n
            self.tau = np.zeros((m, n))
            self.wrenches = self.chain.forward_dynamics(self.state, self.tau).F_e
            # compile (or load from numba's cache) the step now, not in the first step (a
            # real-time run's first tick would be seconds late with a cold cache)
            zoh_step(self.chain, self.state.x_o, self.state.dx_o, self.tau,
                     self.params.time_step)
        except CoordSimError as exc:
            raise ParameterError(f"the simulator parameters give no valid initial state: "
                                 f"{exc}") from None
        self.dt = self.params.time_step
        try:
            authority = resolve_authority(s.command_authority, self.get_namespace())
            self._limits = ActuatorLimits(
                per_joint(s.actuator_torque_limit, m, n, "actuator_torque_limit"),
                per_joint(s.actuator_rate_limit, m, n, "actuator_rate_limit"), self.dt)
        except ValueError as exc:
            raise ParameterError(str(exc)) from None
        self._realtime = s.mode == "realtime"
        self.gate = CommandGate(m, authority, round(s.resume_quiet * 1e9), not self._realtime)
        self.steps = round(self.params.duration / self.dt)
        self.step = -1
        self.rejected_commands = self.ignored_commands = self.command_timeouts = 0
        self.foreign_commands = 0
        self.error: str | None = None
        self._done = self._held = False
        self.interface = names = T.interface(interface, m, n)
        self._names, self._frame = names.joint_names, names.world_frame
        self._link_arms = [[PlanarArm(arm.lengths[:k], arm.base) for k in range(1, arm.n + 1)]
                           for arm in self.chain.arms]
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._status = StatusReporter(self, T.SIMULATOR_STATUS, lambda: dict(
            step=self.step, t=self.step * self.dt, rejected_commands=self.rejected_commands,
            ignored_commands=self.ignored_commands, command_timeouts=self.command_timeouts,
            foreign_commands=self.foreign_commands, limited_torques=self._limits.limited))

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
        self._report("configured", f"{s.mode} simulator of {m} arms, time step {self.dt} s, "
                     f"commanded by {authority}", "info", throttle=False, mode=s.mode,
                     rate=s.rate, time_step=self.dt, steps=self.steps, authority=authority)
        try:
            self._command_subs = [self.create_subscription(
                T.COMMAND_TYPE, topic, lambda msg, i=i: self._on_command(i, msg),
                T.COMMAND_QOS, event_callbacks=SubscriptionEventCallbacks(
                    matched=lambda _, i=i: self._judge(i, force=True)))
                for i, topic in enumerate(names.commands)]
        except InvalidTopicNameException as exc:
            raise ParameterError(f"invalid command topic name: {exc}") from None
        self._answers = LockstepAnswers(m)
        self._latest = LatestCommands(m, round(s.command_timeout * 1e9))
        self._waiting_reported: int | None = None

        self._timer = None
        if self._realtime:
            self._report("holding", "holding the object until every arm is commanded by "
                         f"{authority}", "info", throttle=False, reason="no_command_yet")
        if self._realtime or self.steps == 0:
            self._publish_state()
        if not self.done:
            self._timer = self.create_timer(1.0 / s.rate if self._realtime else 0.02,
                                            self._tick if self._realtime else self._watch,
                                            clock=self._steady)

    @property
    def done(self) -> bool:
        """True once the run ended (its last state published, or a physics error)."""
        return self._done

    # --- command authority ------------------------------------------------------------------
    def _now(self) -> int:
        return self._steady.now().nanoseconds

    def _judge(self, i: int | None = None, force: bool = False) -> None:
        """Judge command topic ``i`` (all if None) again if its match count changed (or
        ``force``: its matched event); report a changed verdict."""
        for j in range(self.chain.m) if i is None else (i,):
            sub, now = self._command_subs[j], self._now()
            matched = sub.get_publisher_count()
            if not (force or self.gate.stale(j, matched)):
                continue
            infos = self.get_publishers_info_by_topic(sub.topic_name)
            verdict = self.gate.update(j, [(x.node_namespace, x.node_name) for x in infos],
                                       matched, now)
            if verdict is None:
                continue
            if verdict.clean:
                self._report("foreign_publisher_gone", f"only {self.gate.authority} publishes "
                             f"on {sub.topic_name} again", "info", throttle=False,
                             topic=sub.topic_name)
            else:
                self._report("foreign_publisher", f"{sub.topic_name} has publishers other "
                             f"than {self.gate.authority}: {verdict.describe()}; holding the "
                             f"chain, dropping its commands", "error", throttle=False,
                             topic=sub.topic_name, nodes=verdict.foreign,
                             unidentified=verdict.unidentified)

    def _held_now(self) -> bool:
        """The gate holds the chain; on a change, realtime forgets its commands (a command
        from before is not applied after) and reports the resumption."""
        held = self.gate.held(self._now())
        if held and not self._held:
            self._latest.forget()
        elif self._held and not held and self._realtime:
            self._report("resumed", f"commands of {self.gate.authority} apply again", "info",
                         throttle=False)
        self._held = held
        return held

    # --- the run ----------------------------------------------------------------------------
    def _watch(self) -> None:
        """Lockstep timer: judge the command topics, start the run when connected, and after
        a foreign publisher take the step from the state it interrupted."""
        self._judge()
        if self.step < 0:
            self._start_when_connected()
        else:
            self._try_advance()

    def _start_blockers(self) -> list[str]:
        """What the lockstep start waits for (empty: start; see the module docstring). The
        status topic's subscribers count too (it says lock-step); the authority's
        subscriptions are checked last (the graph may show its publishers first)."""
        blockers = [f"a publisher on {sub.topic_name}" for sub in self._command_subs
                    if sub.get_publisher_count() == 0]
        blockers += [f"the foreign publishers to leave ({who})" for who in self.gate.foreign()]
        if self._joint_pub.get_subscription_count() < self.settings.start_subscribers:
            blockers.append(f"{self.settings.start_subscribers} subscribers on joint_states")
        blockers += [f"the subscribers of {pub.topic_name} to match" for pub in
                     (*self._sensor_pubs, self._status.publisher)
                     if pub.get_subscription_count() < self.count_subscribers(pub.topic_name)]
        if not blockers:
            who = self.gate.authority
            blockers = [f"{who} to subscribe to {pub.topic_name}"
                        for pub in (self._joint_pub, *self._wrench_pubs)
                        if who not in {qualified_name(x.node_namespace, x.node_name) for x
                                       in self.get_subscriptions_info_by_topic(pub.topic_name)}]
        if not blockers and self.gate.held(self._now()):
            blockers.append(f"{self.settings.resume_quiet} s of silence on the command topics")
        return blockers

    def _start_when_connected(self) -> None:
        blockers, now = self._start_blockers(), self._now()
        if not blockers:
            self._publish_state()
        elif self._waiting_reported is None or \
                now - self._waiting_reported >= WAITING_PERIOD * 1e9:
            self._waiting_reported = now
            self._report("waiting", "lock-step start waits for " + "; ".join(blockers),
                         "warning" if self.gate.foreign() else "info", throttle=False,
                         waiting_for=tuple(blockers))

    def _on_command(self, i: int, msg) -> None:
        self._judge(i)
        if not self.gate.message(i, self._now()):
            self.foreign_commands += 1
            return
        try:
            tau_i = T.command_array(msg, self.chain.n)
        except T.MessageError as exc:
            self.rejected_commands += 1
            self._report("command_rejected", f"arm {i + 1}: rejected command: {exc}", arm=i + 1)
            return
        if self._realtime and not self.done:
            self._latest.receive(i, tau_i, self._now())
        elif self.done or self.step < 0 or not self._answers.offer(i, tau_i):
            self.ignored_commands += 1
            self._report("command_ignored", f"arm {i + 1}: command ignored (no state "
                         f"awaits it)", arm=i + 1)
        else:
            self._try_advance()

    def _try_advance(self) -> None:
        """Lockstep: the step from the current state once every arm answered it, or, after a
        foreign publisher, with the safe hold once the arms that stayed clean answered."""
        if self.done or self._held_now():
            return
        tainted = sorted(j + 1 for j in self.gate.tainted)
        tau, held = self._answers.step_torque(self.gate.tainted, self._hold)
        if tau is None:
            return
        if tainted:
            how = (f"the safe hold (answers of arms {tainted} may have been dropped)" if held
                   else "the answers of every arm")
            self._report("resumed", f"lock-step resumes: the step from state {self.step} "
                         f"with {how}", "info", throttle=False, hold=held)
        self._advance(tau)

    def _hold(self) -> np.ndarray:
        return hold_torque(self.chain, self.state, self.settings.hold_damping)

    def _tick(self) -> None:
        """Realtime: one step with the latest commands (see
        :class:`~coord_sim.commands.LatestCommands`)."""
        self._judge()
        tau, lapsed, first = self._latest.step_torque(self._now(), self._held_now(), self._hold)
        if first:
            self._report("commanded", f"{self.gate.authority} commands every arm", "info",
                         throttle=False)
        for i in lapsed:
            self.command_timeouts += 1
            self._report("command_timeout", f"arm {i + 1}: no command for "
                         f"{self.settings.command_timeout} s, holding", arm=i + 1)
        self._advance(tau)

    def _advance(self, tau: np.ndarray) -> None:
        tau, limited = self._limits.apply(tau)
        if limited:
            self._report("torque_limited", f"{limited} torque elements limited to the "
                         f"actuator limits in the step from state {self.step}")
        try:
            out = zoh_step(self.chain, self.state.x_o, self.state.dx_o, tau, self.dt)
        except (CoordSimError, np.linalg.LinAlgError) as exc:
            self._finish("error", f"physics failed in the step from t = "
                         f"{self.step * self.dt:.6g} s: {exc}")
            return
        self.state, self.wrenches, self.tau = out.state, out.dynamics.F_e, tau
        self._publish_state()

    def _publish_state(self) -> None:
        self.step += 1
        self.gate.tainted.clear()
        stamp = T.time_msg(self.step * Fraction(self.dt))
        s = self.state
        self._clock_pub.publish(T.clock_msg(stamp))
        self._pose_pub.publish(T.pose_msg(s.x_o, stamp, self._frame))
        self._twist_pub.publish(T.twist_msg(s.dx_o, stamp, self._frame))
        for pub, F in zip(self._wrench_pubs, self.wrenches):
            pub.publish(T.wrench_msg(F, stamp, self._frame))
        if self.settings.publish_markers and self.step % self.settings.marker_period == 0:
            arms = [np.vstack([arm.base, *(a.forward_kinematics(q[:a.n])[:2] for a in links)])
                    for arm, links, q in zip(self.chain.arms, self._link_arms, s.q)]
            grasps = self.chain.obj.grasp_poses(s.x_o)[:, :2]
            self._marker_pub.publish(T.markers_msg(arms, grasps, stamp, self._frame))
        self._joint_pub.publish(T.joint_state_msg(self._names, s.q, s.dq, self.tau, stamp))
        if self.step == 0:
            self._report("started", f"{self.settings.mode} run of {self.steps} steps of "
                         f"{self.dt} s with {self.chain.m} arms", "info", throttle=False)
        if self.step == self.steps:
            self._finish("done", f"run complete at t = {self.step * self.dt:.6g} s")

    def _finish(self, event: str, text: str) -> None:
        self._done = True
        if event == "error":
            self.error = text
        if self._timer is not None:
            self._timer.cancel()
        self._report(event, text, "error" if event == "error" else "info", throttle=False)

    def _report(self, event: str, text: str, level: str = "warning", throttle: bool = True,
                **fields) -> None:
        """A status event with the counters (see :class:`~msg_config.status.StatusReporter`)."""
        self._status.report(event, text, level, throttle, **fields)

    @property
    def limited_torques(self) -> int:
        return self._limits.limited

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
