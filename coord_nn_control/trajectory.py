"""Desired object trajectory x_od(t) of Section 5 and the desired internal force F_Id.

Each axis k follows ``x_od,k(t) = offset_k + amplitude_k cos(omega_k t + phase_k)``; Section 5
is ``x = -0.25 cos(pi t)``, ``y = 0.75 - 0.25 cos(pi t)``, ``theta = 0.1 sin(pi t)``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Reference:
    """Desired pose, velocity and acceleration at one instant (each (n,))."""

    x: np.ndarray
    dx: np.ndarray
    ddx: np.ndarray


@dataclass(frozen=True)
class SinusoidTrajectory:
    """Per-axis sinusoids; arrays of length n (rad/s for ``omega``, rad for ``phase``)."""

    offset: np.ndarray
    amplitude: np.ndarray
    omega: np.ndarray
    phase: np.ndarray

    @classmethod
    def section5(cls) -> "SinusoidTrajectory":
        return cls(np.array([0.0, 0.75, 0.0]), np.array([-0.25, -0.25, 0.10]),
                   np.full(3, np.pi), np.array([0.0, 0.0, -np.pi / 2]))

    def __call__(self, t: float | np.ndarray) -> Reference:
        """``x_od(t)``, ``x_od'(t)``, ``x_od''(t)``; for a column of times (k, 1), one row per
        time.

        >>> ref = SinusoidTrajectory.section5()(0.5)
        >>> np.round(ref.x, 12)
        array([-0.  ,  0.75,  0.1 ])
        """
        arg = self.omega * t + self.phase
        c, s = np.cos(arg), np.sin(arg)
        return Reference(self.offset + self.amplitude * c, -self.amplitude * self.omega * s,
                         -self.amplitude * self.omega**2 * c)
