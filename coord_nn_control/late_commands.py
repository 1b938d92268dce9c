"""Commands that reach the plant late, as in a real-time graph: the simulator applies at each
tick the newest answer it has received, so an answer that misses its tick leaves the previous
one applied for that tick.

Answer ``j`` (computed from state ``j``) arrives ``delay`` ticks late, one tick more with
probability ``late_fraction`` (independent, seeded); tick ``k`` applies the newest answer
that has arrived by then, and ``initial`` (the plant's hold torque) before any has.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CommandLag:
    """Ticks every answer is late (``delay``), the fraction of answers one tick later still
    (``late_fraction``, drawn independently per answer) and the seed of that draw."""

    delay: int = 0
    late_fraction: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.delay < 0 or not 0.0 <= self.late_fraction <= 1.0:
            raise ValueError(f"delay must be >= 0 and late_fraction in [0, 1], got {self}")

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
        self.late_ticks = 0                   # ticks that applied an answer other than their own

    def __call__(self, tau: np.ndarray) -> np.ndarray:
        """Answer ``tau`` of this tick's state in; the command applied at this tick out."""
        k = self.tick
        extra = int(self.rng.random() < self.lag.late_fraction) if self.lag.late_fraction else 0
        self.pending.setdefault(k + self.lag.delay + extra, [])
        self.pending[k + self.lag.delay + extra].append((k, np.array(tau, dtype=float)))
        for j, answer in self.pending.pop(k, []):
            if j > self.newest:
                self.newest, self.applied = j, answer
        self.late_ticks += self.newest != k
        self.tick += 1
        return self.applied
