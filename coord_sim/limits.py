"""The actuators' own limits (no rclpy): what the simulator applies is clamped per joint to
``|tau| <= torque_limit`` and ``|tau(k) - tau(k-1)| <= rate_limit * dt`` between consecutive
applied torques, whatever a controller commands."""
from __future__ import annotations

from typing import Sequence

import numpy as np


def per_joint(values: Sequence[float], m: int, n: int, name: str) -> np.ndarray:
    """(m, n) from one value, one per joint (n) or one per joint of every arm (m n); 0 means
    no limit (infinity). ValueError naming ``name`` for another length or a negative value."""
    v = np.asarray(values, dtype=float)
    if v.ndim != 1 or v.size not in (1, n, m * n):
        raise ValueError(f"{name}: {v.size} values, expected 1, {n} or {m * n}")
    if (v < 0).any():
        raise ValueError(f"{name}: negative limits {v.tolist()}")
    v = np.where(v == 0, np.inf, v)
    return np.broadcast_to(v if v.size != m * n else v.reshape(m, n), (m, n)).copy()


class ActuatorLimits:
    """Clamps every applied torque; the first has no rate limit (nothing applied before it).
    ``limited`` counts the elements changed so far."""

    def __init__(self, torque_limit: np.ndarray, rate_limit: np.ndarray, dt: float):
        self.torque_limit, self.step = torque_limit, rate_limit * dt
        self._lowest = -torque_limit
        self.limited = 0
        self._previous: np.ndarray | None = None

    def apply(self, tau: np.ndarray) -> tuple[np.ndarray, int]:
        """The torque to apply (clipped to the previous one +- step, then to +-limit) and how
        many of its elements were changed."""
        out = tau        # np.minimum(np.maximum(...)) is np.clip without its wrapper's cost
        if self._previous is not None:
            out = np.minimum(np.maximum(out, self._previous - self.step),
                             self._previous + self.step)
        out = np.minimum(np.maximum(out, self._lowest), self.torque_limit)
        changed = int(np.count_nonzero(out != tau))
        self.limited += changed
        self._previous = out
        return out, changed
