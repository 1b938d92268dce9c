"""What the simulator node decides besides the torque (no rclpy): the start of a run from the
parameters, when a lock-step run starts and what a waiting start reports, what a real-time tick
applies and reports, the status counters, and the geometry of the markers.

Times are integer nanoseconds of a steady clock, graph data plain names and counts; decisions
come back as :class:`Event` values that the node publishes on ``simulator/status``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from coord_sim.authority import CommandGate, Verdict, resolve_authority
from coord_sim.closed_chain import ChainState, ClosedChain
from coord_sim.commands import LatestCommands, LockstepAnswers
from coord_sim.errors import CoordSimError
from coord_sim.integrate import SampledStep, zoh_step
from coord_sim.limits import ActuatorLimits, per_joint
from coord_sim.params import build_chain
from msg_config.schema import ParameterError, ParamSet

WAITING_PERIOD_NS = 2_000_000_000    #: between two ``waiting`` reports of a lock-step start


@dataclass(frozen=True)
class RunSetup:
    """State 0 of a run: the chain, its state, its wrenches under zero torque ((m, n)), the
    command authority (fully qualified), the actuator limits and the run length in steps."""

    chain: ClosedChain
    state: ChainState
    wrenches: np.ndarray
    authority: str
    limits: ActuatorLimits
    steps: int


def setup_run(params: ParamSet, settings: ParamSet, namespace: str) -> RunSetup:
    """The run of ``params`` (SIM_PARAMS) and ``settings`` (SIMULATOR_NODE_PARAMS) for a node in
    ``namespace``; compiles (or loads from numba's cache) the step now, so that a real-time
    run's first tick is not late. ParameterError naming the parameter when they give no run."""
    try:
        chain = build_chain(params)
        state = chain.state(params.initial_pose, params.initial_velocity)
        tau = np.zeros((chain.m, chain.n))
        wrenches = chain.forward_dynamics(state, tau).F_e
        zoh_step(chain, state.x_o, state.dx_o, tau, params.time_step)
    except CoordSimError as exc:
        raise ParameterError(f"the simulator parameters give no valid initial state: "
                             f"{exc}") from None
    authority, limits = command_setup(settings, namespace, chain.m, chain.n, params.time_step)
    return RunSetup(chain, state, wrenches, authority, limits,
                    round(params.duration / params.time_step))


def command_setup(settings: ParamSet, namespace: str, m: int, n: int,
                  dt: float) -> tuple[str, ActuatorLimits]:
    """The command authority (fully qualified) and the actuator limits of ``settings``
    (SIMULATOR_NODE_PARAMS) for m arms of n joints; ParameterError when they give none."""
    try:
        authority = resolve_authority(settings.command_authority, namespace)
        limits = ActuatorLimits(
            per_joint(settings.actuator_torque_limit, m, n, "actuator_torque_limit"),
            per_joint(settings.actuator_rate_limit, m, n, "actuator_rate_limit"), dt)
    except ValueError as exc:
        raise ParameterError(str(exc)) from None
    return authority, limits


@dataclass(frozen=True)
class Event:
    """A status event: name, log text, level ('info', 'warning', 'error'), whether repeats
    are throttled, and its own fields (the node adds the counters)."""

    name: str
    text: str
    level: str = "info"
    throttle: bool = False
    fields: dict[str, Any] = field(default_factory=dict)

    @property
    def ends(self) -> bool:
        """The run ends with this event (``done``, or ``error`` after a physics failure)."""
        return self.name in ("done", "error")


#: The counter each counted event increments (see :meth:`Counters.count`).
COUNTED = {"command_rejected": "rejected_commands", "command_ignored": "ignored_commands",
           "command_timeout": "command_timeouts"}


@dataclass
class Counters:
    """The counters every status event carries. ``foreign_commands`` (commands dropped
    because their topic was not open) has no event of its own."""

    rejected_commands: int = 0
    ignored_commands: int = 0
    command_timeouts: int = 0
    foreign_commands: int = 0

    def count(self, event: Event) -> None:
        """Count ``event`` if it is one of :data:`COUNTED` (before it is reported)."""
        if event.name in COUNTED:
            setattr(self, COUNTED[event.name], getattr(self, COUNTED[event.name]) + 1)

    def fields(self, step: int, dt: float, limited_torques: int) -> dict[str, Any]:
        """The fields of every event: the last published state (``step``, ``t``) and the
        counters (``limited_torques`` from :class:`~coord_sim.limits.ActuatorLimits`)."""
        return dict(step=step, t=step * dt, rejected_commands=self.rejected_commands,
                    ignored_commands=self.ignored_commands,
                    command_timeouts=self.command_timeouts,
                    foreign_commands=self.foreign_commands, limited_torques=limited_torques)


def physics_step(run: RunSetup, state: ChainState, tau: np.ndarray, step: int, dt: float
                 ) -> tuple[SampledStep | None, np.ndarray, list[Event]]:
    """The zero-order-hold step of ``dt`` from state ``step`` under ``tau`` after the actuator
    limits: its result (None when the physics failed), the torque applied, and the events
    (``torque_limited``; ``error``, which ends the run)."""
    tau, limited = run.limits.apply(tau)
    events = [Event("torque_limited", f"{limited} torque elements limited to the actuator "
                    f"limits in the step from state {step}", "warning", True)] if limited else []
    try:
        return zoh_step(run.chain, state.x_o, state.dx_o, tau, dt), tau, events
    except (CoordSimError, np.linalg.LinAlgError) as exc:
        return None, tau, [*events, Event("error", f"physics failed in the step from t = "
                                                   f"{step * dt:.6g} s: {exc}", "error")]


def configured_event(run: RunSetup, settings: ParamSet, dt: float) -> Event:
    """The first event of a run: the mode, rate, time step, length, authority and scenario
    (``run.scenario``, planar without it)."""
    return Event("configured", f"{settings.mode} simulator of {run.chain.m} arms, time step "
                 f"{dt} s, commanded by {run.authority}", fields=dict(
                     mode=settings.mode, rate=settings.rate, time_step=dt, steps=run.steps,
                     authority=run.authority, scenario=getattr(run, "scenario", "planar")))


def state_events(step: int, run: RunSetup, mode: str, dt: float) -> list[Event]:
    """What publishing state ``step`` reports: ``started`` (state 0), ``done`` (the last)."""
    events = [Event("started", f"{mode} run of {run.steps} steps of {dt} s with "
                    f"{run.chain.m} arms")] if step == 0 else []
    if step == run.steps:
        events.append(Event("done", f"run complete at t = {step * dt:.6g} s"))
    return events


def rejected(i: int, reason: str) -> Event:
    """Arm ``i``'s (0-based) command was malformed."""
    return Event("command_rejected", f"arm {i + 1}: rejected command: {reason}", "warning",
                 True, dict(arm=i + 1))


def ignored(i: int) -> Event:
    """Arm ``i``'s lock-step command answers no state (a second answer, or after the end)."""
    return Event("command_ignored", f"arm {i + 1}: command ignored (no state awaits it)",
                 "warning", True, dict(arm=i + 1))


def verdict_event(topic: str, authority: str, verdict: Verdict) -> Event:
    """The report of a changed verdict on command topic ``topic``."""
    if verdict.clean:
        return Event("foreign_publisher_gone", f"only {authority} publishes on {topic} again",
                     fields=dict(topic=topic))
    return Event("foreign_publisher", f"{topic} has publishers other than {authority}: "
                 f"{verdict.describe()}; holding the chain, dropping its commands", "error",
                 fields=dict(topic=topic, nodes=verdict.foreign,
                             unidentified=verdict.unidentified))


@dataclass(frozen=True)
class StartGraph:
    """What the lock-step start reads from the ROS graph.

    ``command_publishers``: (topic, matched publishers) per command topic;
    ``joint_state_subscribers``: matched subscribers of joint states; ``outputs``: (topic,
    matched subscribers, subscribers the graph shows) per sensor topic and the status topic;
    ``authority_topics``: the topics the authority must subscribe to (joint states, wrenches);
    ``subscribers``: the qualified node names subscribing to a topic (asked last, and only
    when nothing else is missing: the graph may show a node's publishers before its
    subscriptions).
    """

    command_publishers: Sequence[tuple[str, int]]
    joint_state_subscribers: int
    outputs: Sequence[tuple[str, int, int]]
    authority_topics: Sequence[str]
    subscribers: Callable[[str], Iterable[str]]


class LockstepStart:
    """When a lock-step run publishes state 0: every command topic has a publisher and none
    is foreign, joint states has ``start_subscribers`` subscribers, every subscriber the graph
    shows on an output is matched, the authority subscribes to joint states and wrenches, and
    the gate does not hold. While it waits, a ``waiting`` event every ``period_ns``."""

    def __init__(self, authority: str, start_subscribers: int, resume_quiet: float,
                 period_ns: int = WAITING_PERIOD_NS):
        self.authority, self.start_subscribers = authority, start_subscribers
        self.resume_quiet, self.period = resume_quiet, period_ns
        self._reported: int | None = None

    def blockers(self, graph: StartGraph, gate: CommandGate, now: int) -> list[str]:
        """What the start waits for (empty: start)."""
        blockers = [f"a publisher on {topic}" for topic, count in graph.command_publishers
                    if count == 0]
        blockers += [f"the foreign publishers to leave ({who})" for who in gate.foreign()]
        if graph.joint_state_subscribers < self.start_subscribers:
            blockers.append(f"{self.start_subscribers} subscribers on joint_states")
        blockers += [f"the subscribers of {topic} to match" for topic, matched, shown
                     in graph.outputs if matched < shown]
        if not blockers:
            blockers = [f"{self.authority} to subscribe to {topic}" for topic in
                        graph.authority_topics if self.authority not in
                        set(graph.subscribers(topic))]
        if not blockers and gate.held(now):
            blockers.append(f"{self.resume_quiet} s of silence on the command topics")
        return blockers

    def poll(self, graph: StartGraph, gate: CommandGate, now: int) -> tuple[bool, Event | None]:
        """(True, None) to start now; else (False, a ``waiting`` event when one is due)."""
        blockers = self.blockers(graph, gate, now)
        if not blockers:
            return True, None
        if self._reported is not None and now - self._reported < self.period:
            return False, None
        self._reported = now
        return False, Event("waiting", "lock-step start waits for " + "; ".join(blockers),
                            "warning" if gate.foreign() else "info",
                            fields=dict(waiting_for=tuple(blockers)))


def lockstep_offer(answers: LockstepAnswers, i: int, tau_i: np.ndarray, step: int,
                   done: bool) -> Event | None:
    """Arm ``i``'s command as its answer to state ``step``: None if taken, else the
    ``command_ignored`` event (no state awaits it: before state 0, after the end, or a second
    answer to the state)."""
    return ignored(i) if done or step < 0 or not answers.offer(i, tau_i) else None


def lockstep_torque(answers: LockstepAnswers, gate: CommandGate, now: int, step: int,
                    hold: Callable[[], np.ndarray]) -> tuple[np.ndarray | None, list[Event]]:
    """The torque of the lock-step step from state ``step`` (None: not yet, while the gate
    holds or an answer is awaited), with a ``resumed`` event when the step follows a foreign
    publisher (see :meth:`~coord_sim.commands.LockstepAnswers.step_torque`)."""
    if gate.held(now):
        return None, []
    tainted = sorted(j + 1 for j in gate.tainted)
    tau, held = answers.step_torque(gate.tainted, hold)
    if tau is None or not tainted:
        return tau, []
    how = (f"the safe hold (answers of arms {tainted} may have been dropped)" if held
           else "the answers of every arm")
    return tau, [Event("resumed", f"lock-step resumes: the step from state {step} with {how}",
                       fields=dict(hold=held))]


class RealtimeTick:
    """The torque and events of each real-time tick: the latest commands
    (:class:`~coord_sim.commands.LatestCommands`) while the gate lets them apply; when the
    gate starts holding they are forgotten, when it stops ``resumed`` is reported."""

    def __init__(self, m: int, authority: str, timeout: float):
        self.latest = LatestCommands(m, round(timeout * 1e9))
        self.authority, self.timeout = authority, timeout
        self.held = False

    def holding(self) -> Event:
        """The event of the start: held until every arm was commanded."""
        return Event("holding", f"holding the object until every arm is commanded by "
                     f"{self.authority}", fields=dict(reason="no_command_yet"))

    def tick(self, gate: CommandGate, now: int,
             hold: Callable[[], np.ndarray]) -> tuple[np.ndarray, list[Event]]:
        """The torque held over the tick at ``now`` and what to report."""
        held, events = gate.held(now), []
        if held and not self.held:
            self.latest.forget()
        elif self.held and not held:
            events.append(Event("resumed", f"commands of {self.authority} apply again"))
        self.held = held
        tau, lapsed, first = self.latest.step_torque(now, held, hold)
        if first:
            events.append(Event("commanded", f"{self.authority} commands every arm"))
        events += [Event("command_timeout", f"arm {i + 1}: no command for {self.timeout} s, "
                         f"holding", "warning", True, dict(arm=i + 1)) for i in lapsed]
        return tau, events


def marker_points(chain: ClosedChain, s: ChainState) -> tuple[list[np.ndarray], np.ndarray]:
    """The markers of state ``s``: each arm's polyline through its base, joints and tip
    ((n + 1, 2), link k ending at ``sum_{j<=k} l_j [cos phi_j, sin phi_j]``, ``phi_j = q_1
    + ... + q_j``, from the base) and the object's grasp points ((m, 2))."""
    arms = []
    for arm, q in zip(chain.arms, s.q):
        phi = np.cumsum(q)
        links = arm.lengths[:, None] * np.column_stack([np.cos(phi), np.sin(phi)])
        arms.append(np.vstack([arm.base, arm.base + np.cumsum(links, axis=0)]))
    return arms, chain.obj.grasp_poses(s.x_o)[:, :2]
