"""The simulator node: the closed chain of :mod:`coord_sim` behind the topics of
:mod:`msg_config.topics`. Every number comes from coord_sim; this module only moves them.

State k (time ``k * time_step``, every message stamped with it) is published as ``/clock``,
``object/pose``, ``object/twist``, ``armI/wrench``, every ``marker_period`` steps
``markers``, and last ``joint_states``. Its wrenches and joint efforts are those under the
torque held over the step that ended in state k (zero for state 0). Torques arrive per arm on
``armI/effort_controller/commands``; malformed ones (wrong length, non-finite) are counted in
``rejected_commands`` and never applied. Events go to ``simulator/status`` as JSON; the first,
``configured``, names the mode, rate and time step (a controller reads the mode from it). The
state topics offer a QoS deadline (``state_deadline``) and an automatic liveliness lease
(``liveliness_lease``), so a subscriber can detect a late or a dead simulator.

Modes (parameter ``mode``):

* ``lockstep``: deterministic and as fast as the graph allows. State 0 is published once
  every command topic has a publisher, ``joint_states`` a subscriber, and every subscriber
  the graph shows on a sensor topic (joint states, pose, twist, wrenches) is matched. After
  state k, the next command of each arm is its command for state k (commands carry no
  stamp); once every arm has one, the node advances one
  :func:`~coord_sim.integrate.zoh_step` and publishes state k+1. Further commands of an arm
  before that are ignored and counted in ``ignored_commands``. A controller therefore
  creates its subscriptions before its command publishers, answers every state exactly
  once, and waits until its command publishers are matched before answering state 0.
* ``realtime``: a steady-clock timer at ``rate`` Hz advances one step per tick with each
  arm's latest command held. An arm without a command for ``command_timeout`` seconds (or
  none yet) gets its share of the safe hold (:func:`hold_torque`); every lapse is counted in
  ``command_timeouts`` and reported.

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

from coord_sim.arm import PlanarArm
from coord_sim.closed_chain import ChainState, ClosedChain, distribute
from coord_sim.errors import CoordSimError
from coord_sim.integrate import zoh_step
from coord_sim.params import SIM_PARAMS, build_chain
from msg_config import topics as T
from msg_config.node_params import SIMULATOR_NODE_PARAMS
from msg_config.node_main import ConfiguredNode, run_node
from msg_config.ros_parameters import declare_table
from msg_config.schema import ParameterError
from msg_config.status import StatusReporter


def hold_torque(chain: ClosedChain, s: ChainState, damping: float) -> np.ndarray:
    """Safe hold (m, n): the torques whose object force is ``u_M = G_M + C_M x_o' - d D_M
    x_o'`` (so ``x_o'' = -d x_o'``) with zero internal force, ``tau_i = J_ei^T F_i`` with
    ``F = (J_o^T)^+ u_M``."""
    model = chain.model(s)
    u = model.G_M + model.C_M @ s.dx_o - damping * (model.D_M @ s.dx_o)
    F = distribute(s.J_o_stacked, u).reshape(chain.m, chain.n)
    return (s.J_e.transpose(0, 2, 1) @ F[..., None])[..., 0]


class SimulatorNode(ConfiguredNode):
    """The simulator as a ROS 2 node (see the module docstring for topics and modes).

    Public attributes: ``params`` (SIM_PARAMS values), ``settings`` (SIMULATOR_NODE_PARAMS
    values), ``chain``, ``dt``, ``steps`` (run length in steps), ``step`` (index of the last
    published state, -1 before the first), ``state`` (its ChainState), ``wrenches`` (its F_e,
    (m, n)), ``tau`` (the torque held over the step into it), the counters
    ``rejected_commands``, ``ignored_commands``, ``command_timeouts``, ``error`` (text or
    None) and ``done``.
    """

    def __init__(self, node_name: str = "simulator", **node_kwargs):
        super().__init__(node_name, **node_kwargs)

    def _configure(self) -> None:
        self.params = declare_table(self, SIM_PARAMS)
        self.settings = declare_table(self, SIMULATOR_NODE_PARAMS)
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
        self.steps = round(self.params.duration / self.dt)
        self.step = -1
        self.rejected_commands = self.ignored_commands = self.command_timeouts = 0
        self.error: str | None = None
        self._done = False
        self._names = T.joint_names(m, n)
        self._link_arms = [[PlanarArm(arm.lengths[:k], arm.base) for k in range(1, arm.n + 1)]
                           for arm in self.chain.arms]
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._status = StatusReporter(self, T.SIMULATOR_STATUS, lambda: dict(
            step=self.step, t=self.step * self.dt, rejected_commands=self.rejected_commands,
            ignored_commands=self.ignored_commands, command_timeouts=self.command_timeouts))

        qos = T.state_qos(self.settings.state_deadline, self.settings.liveliness_lease,
                          T.OFFERED_QOS)
        self._clock_pub = self.create_publisher(T.CLOCK_TYPE, T.CLOCK, T.CLOCK_QOS)
        self._pose_pub = self.create_publisher(T.POSE_TYPE, T.OBJECT_POSE, qos)
        self._twist_pub = self.create_publisher(T.TWIST_TYPE, T.OBJECT_TWIST, qos)
        self._wrench_pubs = [self.create_publisher(T.WRENCH_TYPE, T.wrench_topic(i), qos)
                             for i in range(1, m + 1)]
        self._marker_pub = self.create_publisher(T.MARKER_TYPE, T.MARKERS, T.OFFERED_QOS)
        self._joint_pub = self.create_publisher(T.JOINT_STATE_TYPE, T.JOINT_STATES, qos)
        self._sensor_pubs = [self._pose_pub, self._twist_pub, *self._wrench_pubs, self._joint_pub]
        self._report("configured", f"{self.settings.mode} simulator of {m} arms, time step "
                     f"{self.dt} s", "info", throttle=False, mode=self.settings.mode,
                     rate=self.settings.rate, time_step=self.dt, steps=self.steps)
        self._command_subs = [
            self.create_subscription(T.COMMAND_TYPE, T.command_topic(i + 1),
                                     lambda msg, i=i: self._on_command(i, msg), T.COMMAND_QOS)
            for i in range(m)]
        self._pending: list[np.ndarray | None] = [None] * m       # lockstep
        self._latest: list[np.ndarray | None] = [None] * m        # realtime
        self._received: list[int | None] = [None] * m               # steady ns
        self._fresh = [False] * m

        realtime = self.settings.mode == "realtime"
        self._timer = None
        if realtime or self.steps == 0:
            self._publish_state()
        if not self.done:
            self._timer = self.create_timer(
                1.0 / self.settings.rate if realtime else 0.02,
                self._tick if realtime else self._start_when_connected, clock=self._steady)

    @property
    def done(self) -> bool:
        """True once the run ended (its last state published, or a physics error)."""
        return self._done

    # --- the run ----------------------------------------------------------------------------
    def _start_when_connected(self) -> None:
        """Lockstep start: publish state 0 once the controller can hear and answer it: every
        command topic has a publisher, joint_states ``start_subscribers`` matched
        subscribers, every subscriber the graph shows on a sensor topic (joint states, pose,
        twist, wrenches) or on the status topic (which says lock-step) is matched, and every
        node publishing commands subscribes to the joint states and the wrenches."""
        answered = all(sub.get_publisher_count() > 0 for sub in self._command_subs)
        heard = self._joint_pub.get_subscription_count() >= self.settings.start_subscribers \
            and all(pub.get_subscription_count() >= self.count_subscribers(pub.topic_name)
                    for pub in (*self._sensor_pubs, self._status.publisher))
        if answered and heard:
            # the graph may show a controller's command publishers before its subscriptions
            # (then only a recorder's would be counted above): every node that commands must
            # be seen subscribing to the joint states and the wrenches
            def nodes(infos) -> set:
                return {(i.node_namespace, i.node_name) for i in infos}
            commanders = set().union(*(nodes(self.get_publishers_info_by_topic(sub.topic_name))
                                       for sub in self._command_subs))
            heard = all(commanders <= nodes(self.get_subscriptions_info_by_topic(pub.topic_name))
                        for pub in (self._joint_pub, *self._wrench_pubs))
        if answered and heard:
            self._timer.cancel()
            self._publish_state()

    def _on_command(self, i: int, msg) -> None:
        try:
            tau_i = T.command_array(msg, self.chain.n)
        except T.MessageError as exc:
            self.rejected_commands += 1
            self._report("command_rejected", f"arm {i + 1}: rejected command: {exc}", arm=i + 1)
            return
        realtime = self.settings.mode == "realtime"
        if self.done or not realtime and (self.step < 0 or self._pending[i] is not None):
            self.ignored_commands += 1
            self._report("command_ignored", f"arm {i + 1}: command ignored (no state "
                         f"awaits it)", arm=i + 1)
        elif realtime:
            self._latest[i], self._received[i] = tau_i, self._steady.now().nanoseconds
        else:
            self._pending[i] = tau_i
            if all(p is not None for p in self._pending):
                tau, self._pending = np.array(self._pending), [None] * self.chain.m
                self._advance(tau)

    def _tick(self) -> None:
        """Realtime: one step with the latest commands, stale arms held."""
        now = self._steady.now().nanoseconds
        timeout = self.settings.command_timeout * 1e9
        hold = None                     # computed only if an arm needs it (55 us a tick)
        tau = np.empty((self.chain.m, self.chain.n))
        for i, received in enumerate(self._received):
            fresh = received is not None and now - received <= timeout
            if self._fresh[i] and not fresh:
                self.command_timeouts += 1
                self._report("command_timeout", f"arm {i + 1}: no command for "
                             f"{self.settings.command_timeout} s, holding", arm=i + 1)
            self._fresh[i] = fresh
            if not fresh and hold is None:
                hold = hold_torque(self.chain, self.state, self.settings.hold_damping)
            tau[i] = self._latest[i] if fresh else hold[i]
        self._advance(tau)

    def _advance(self, tau: np.ndarray) -> None:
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
        stamp = T.time_msg(self.step * Fraction(self.dt))
        s = self.state
        self._clock_pub.publish(T.clock_msg(stamp))
        self._pose_pub.publish(T.pose_msg(s.x_o, stamp))
        self._twist_pub.publish(T.twist_msg(s.dx_o, stamp))
        for pub, F in zip(self._wrench_pubs, self.wrenches):
            pub.publish(T.wrench_msg(F, stamp))
        if self.settings.publish_markers and self.step % self.settings.marker_period == 0:
            arms = [np.vstack([arm.base, *(a.forward_kinematics(q[:a.n])[:2] for a in links)])
                    for arm, links, q in zip(self.chain.arms, self._link_arms, s.q)]
            grasps = self.chain.obj.grasp_poses(s.x_o)[:, :2]
            self._marker_pub.publish(T.markers_msg(arms, grasps, stamp))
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
