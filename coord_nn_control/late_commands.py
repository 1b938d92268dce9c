"""Commands that reach the plant late, as in a real-time graph: the simulator applies at each
tick the newest answer it has received, so an answer that misses its tick leaves the previous
one applied for that tick.

Answer ``j`` (computed from state ``j``) arrives ``delay`` ticks late; with probability
``late_fraction`` (independent, seeded) a tick starts a stall of ``stall`` ticks, whose
answers all arrive at its end (``stall`` 1: that one answer one tick later). Tick ``k``
applies the newest answer that has arrived by then, and ``initial`` (the plant's hold
torque) before any has; a stall of L ticks holds one command for L ticks.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CommandLag:
    """Ticks every answer is late (``delay``), the fraction of ticks that start a stall
    (``late_fraction``, drawn independently per tick outside a stall), the seed of that draw
    and the stall's length in ticks."""

    delay: int = 0
    late_fraction: float = 0.0
    seed: int = 0
    stall: int = 1

    def __post_init__(self) -> None:
        if self.delay < 0 or not 0.0 <= self.late_fraction <= 1.0 or self.stall < 1:
            raise ValueError("delay must be >= 0, late_fraction in [0, 1] and stall >= 1, "
                             f"got {self}")

    @property
    def none(self) -> bool:
        """Every answer applied at its own tick."""
        return self.delay == 0 and self.late_fraction == 0.0


class LateCommands:
    """The command the plant applies at each tick under a :class:`CommandLag`."""

    def __init__(self, lag: CommandLag, initial: np.ndarray) -> None:
        self.lag = lag
        self.rng = np.random.default_rng(lag.seed)
        self.applied = np.array(initial, dtype=float)
        self.newest = -1                      # index of the answer applied
        self.pending: dict[int, list[tuple[int, np.ndarray]]] = {}   # arrival tick -> answers
        self.tick = 0
        self.stall_end = 0                    # the tick the current stall's answers arrive
        self.late_ticks = 0                   # ticks that applied an answer other than their own

    def __call__(self, tau: np.ndarray) -> np.ndarray:
        """Answer ``tau`` of this tick's state in; the command applied at this tick out."""
        k = self.tick
        if k >= self.stall_end and self.lag.late_fraction \
                and self.rng.random() < self.lag.late_fraction:
            self.stall_end = k + self.lag.stall
        arrival = max(k, self.stall_end) + self.lag.delay
        self.pending.setdefault(arrival, []).append((k, np.array(tau, dtype=float)))
        for j, answer in self.pending.pop(k, []):
            if j > self.newest:
                self.newest, self.applied = j, answer
        self.late_ticks += self.newest != k
        self.tick += 1
        return self.applied
