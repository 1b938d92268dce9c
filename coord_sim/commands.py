"""Which torque the simulator applies in each step (no rclpy): the pairing of lock-step
answers with states, and the latest commands of a real-time run.

Commands carry no stamp. In lock-step the next command of an arm after state k is its answer
to state k; once the arms answered, their answers drive the step. After a foreign publisher
(the ``tainted`` arms, whose commands were dropped for a while) an authority's answer to state
k may have been dropped with the foreign messages: the step is then the safe hold as soon as
the arms that stayed clean answered, so that no later answer is taken for the wrong state.

In real time each arm's latest command is held over a tick while it is at most ``timeout``
old; until every arm has had one (``commanded``), and while the command authority holds,
the whole chain is held.
"""
from __future__ import annotations

from typing import Callable

import numpy as np


class LockstepAnswers:
    """The answers of ``m`` arms to the current state."""

    def __init__(self, m: int):
        self._pending: list[np.ndarray | None] = [None] * m

    def offer(self, i: int, tau_i: np.ndarray) -> bool:
        """Arm ``i``'s command: False (ignored) if it already answered the current state."""
        if self._pending[i] is not None:
            return False
        self._pending[i] = tau_i
        return True

    def step_torque(self, tainted: set[int],
                    hold: Callable[[], np.ndarray]) -> tuple[np.ndarray | None, bool]:
        """The torque of the step from the current state and whether it is the hold (None
        while an answer is awaited); a returned torque starts the next state's answers."""
        pending = self._pending
        if all(p is not None for p in pending):
            tau, held = np.array(pending), False
        elif tainted and all(p is not None for i, p in enumerate(pending) if i not in tainted):
            tau, held = hold(), True
        else:
            return None, False
        self._pending = [None] * len(pending)
        return tau, held


class LatestCommands:
    """The latest command of each of ``m`` arms with its receive time (integer ns of a steady
    clock), for a real-time run whose commands go stale after ``timeout_ns``."""

    def __init__(self, m: int, timeout_ns: int):
        self._timeout, self._m = timeout_ns, m
        self.commanded = False
        self.forget()

    def forget(self) -> None:
        """Drop every command (none from before is applied after; none of them times out)."""
        self._latest: list[np.ndarray | None] = [None] * self._m
        self._received: list[int | None] = [None] * self._m
        self._fresh = [False] * self._m

    def receive(self, i: int, tau_i: np.ndarray, now: int) -> None:
        self._latest[i], self._received[i] = tau_i, now

    def step_torque(self, now: int, held: bool, hold: Callable[[], np.ndarray]
                    ) -> tuple[np.ndarray, list[int], bool]:
        """The torque of the tick at ``now``: each fresh arm's command, the others' share of
        the hold (all of it while ``held`` or before every arm was commanded); the arms whose
        command went stale since the last tick (not counted while ``held``); and True on the
        tick on which the chain is first commanded."""
        fresh = [r is not None and now - r <= self._timeout for r in self._received]
        first = not held and not self.commanded and all(fresh)
        self.commanded |= first
        lapsed = [i for i in range(self._m) if self._fresh[i] and not fresh[i] and not held]
        self._fresh = fresh
        use = [f and self.commanded and not held for f in fresh]
        full = None if all(use) else hold()       # the hold only when needed
        tau = np.array([self._latest[i] if use[i] else full[i] for i in range(self._m)])
        return tau, lapsed, first
