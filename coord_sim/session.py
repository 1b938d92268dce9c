"""The simulator node's run from one callback to the next, without ROS: a
:class:`SimulatorSession` takes the decoded commands, the steady time (ns) and the graph data
of the lock-step start, joins the decisions of :mod:`coord_sim.run`,
:mod:`coord_sim.authority` and :mod:`coord_sim.commands`, steps the backend
(:mod:`coord_sim.backend`) and hands the node what to publish: each status event to ``emit``,
each new state to ``publish``."""
from __future__ import annotations

from typing import Any, Callable

import numpy as np

from coord_sim.authority import CommandGate
from coord_sim.commands import LockstepAnswers
from coord_sim.run import (Counters, Event, LockstepStart, RealtimeTick, StartGraph,
                           configured_event, lockstep_offer, lockstep_torque, state_events)
from msg_config.schema import ParamSet


class SimulatorSession:
    """The run of ``backend`` under ``settings`` (SIMULATOR_NODE_PARAMS values) at period
    ``dt`` (s): ``lockstep`` steps once every arm answered the last state, ``realtime`` once
    per :meth:`tick`.

    ``emit(event)`` publishes a status event (counted first), ``publish()`` the state
    ``step`` of the backend, ``stop()`` is called once when the run ends. Public: ``backend``,
    ``settings``, ``dt``, ``gate`` (:class:`~coord_sim.authority.CommandGate`), ``counters``
    (:class:`~coord_sim.run.Counters`), ``step`` (the last published state, -1 before the
    first), ``tau`` (the torque held over the step into it), ``realtime`` (the
    :class:`~coord_sim.run.RealtimeTick`, None in lock-step), ``error`` (text or None) and
    ``done``."""

    def __init__(self, backend: Any, settings: ParamSet, dt: float,
                 emit: Callable[[Event], None], publish: Callable[[], None],
                 stop: Callable[[], None] = lambda: None):
        self.backend, self.settings, self.dt = backend, settings, dt
        self._emit, self._publish, self._stop = emit, publish, stop
        m, authority = backend.m, backend.authority
        realtime = settings.mode == "realtime"
        self.gate = CommandGate(m, authority, round(settings.resume_quiet * 1e9), not realtime)
        self.counters = Counters()
        self.step, self.tau = -1, np.zeros((m, backend.n))
        self.error: str | None = None
        self.done = False
        self._answers = LockstepAnswers(m)
        self._start = LockstepStart(authority, settings.start_subscribers,
                                    settings.resume_quiet)
        self.realtime = RealtimeTick(m, authority, settings.command_timeout) \
            if realtime else None

    def _hold(self) -> np.ndarray:
        return self.backend.hold(self.settings.hold_damping)

    def report(self, *events: Event) -> None:
        """Count each event and emit it; one that ends the run ends it first (``done``,
        ``error``, ``stop()``)."""
        for e in events:
            if e.ends:
                self.done = True
                self.error = e.text if e.name == "error" else self.error
                self._stop()
            self.counters.count(e)
            self._emit(e)

    def begin(self) -> None:
        """The start of the run: ``configured``; in real time (or for a run of no steps) state
        0 now, else once the lock-step start condition holds (:meth:`watch`)."""
        self.report(configured_event(self.backend, self.settings, self.dt))
        if self.realtime is not None:
            self.report(self.realtime.holding())
        if self.realtime is not None or self.backend.steps == 0:
            self.publish_state()

    def admit(self, i: int, now: int) -> bool:
        """Whether a message on arm ``i``'s command topic at ``now`` may command (its topic
        open); one that may not is counted in ``foreign_commands``."""
        if self.gate.message(i, now):
            return True
        self.counters.foreign_commands += 1
        return False

    def command(self, i: int, tau_i: np.ndarray, now: int) -> None:
        """Arm ``i``'s admitted command ``tau_i`` (n,) at ``now``: the latest one in real
        time; in lock-step the answer to the current state, stepping once every arm
        answered."""
        if self.realtime is not None and not self.done:
            self.realtime.latest.receive(i, tau_i, now)
        elif (event := lockstep_offer(self._answers, i, tau_i, self.step, self.done)) \
                is not None:
            self.report(event)
        else:
            self.try_advance(now)

    def watch(self, graph: Callable[[], StartGraph], now: int) -> None:
        """The lock-step timer at ``now``: before state 0, start once ``graph()`` (asked only
        then) allows it (:class:`~coord_sim.run.LockstepStart`); after it, the step once it is
        due (after a foreign publisher, from the state it interrupted)."""
        if self.step >= 0:
            self.try_advance(now)
            return
        start, waiting = self._start.poll(graph(), self.gate, now)
        if start:
            self.publish_state()
        elif waiting is not None:
            self.report(waiting)

    def try_advance(self, now: int) -> None:
        """Lock-step: the step from the current state once it is due (see
        :func:`~coord_sim.run.lockstep_torque`)."""
        if self.done:
            return
        tau, events = lockstep_torque(self._answers, self.gate, now, self.step, self._hold)
        self.report(*events)
        if tau is not None:
            self._advance(tau)

    def tick(self, now: int) -> None:
        """Real time: one step at ``now`` (see :class:`~coord_sim.run.RealtimeTick`)."""
        tau, events = self.realtime.tick(self.gate, now, self._hold)
        self.report(*events)
        self._advance(tau)

    def _advance(self, tau: np.ndarray) -> None:
        tau, events = self.backend.advance(tau, self.step)
        self.report(*events)
        if tau is not None:
            self.tau = tau
            self.publish_state()

    def publish_state(self) -> None:
        """The next state: published, then its events (the first, the last: ``done``)."""
        self.step += 1
        self.gate.tainted.clear()
        self._publish()
        self.report(*state_events(self.step, self.backend, self.settings.mode, self.dt))
