"""The rigid object held by the arms: its dynamics (eq 7) and grasp Jacobians (eqs 8, 12).

The object pose is ``x_o = [x, y, theta]`` of its centre of mass. Grasp i sits at ``r_i`` in the
object frame; the end-effector frame there is turned by ``alpha_i`` from the object frame, so the
i-th tip pose is ``[p_o + R(theta) r_i, theta + alpha_i]``. Section 5's grasps are
``r_1 = (-a1, 0), alpha_1 = 0`` and ``r_2 = (a2, 0), alpha_2 = pi``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from coord_sim.errors import InvalidInputError, finite_array


@dataclass(frozen=True)
class Grasp:
    """Grasp point ``(x, y)`` in the object frame and the tip's angle relative to the object."""

    point: tuple[float, float]
    angle: float = 0.0


class RigidObject:
    """A planar rigid body of ``mass`` and ``inertia`` (about its centre) held at ``grasps``."""

    def __init__(self, mass: float, inertia: float, grasps, gravity: float = 9.81):
        if not (np.isfinite(mass) and mass > 0 and np.isfinite(inertia) and inertia > 0):
            raise InvalidInputError(f"object mass and inertia must be positive, got {mass}, {inertia}")
        self.grasps = tuple(grasps)
        if len(self.grasps) < 2:
            raise InvalidInputError(f"a closed chain needs at least 2 grasps, got {len(self.grasps)}")
        self.mass, self.inertia, self.gravity = float(mass), float(inertia), float(gravity)
        self.points = finite_array([g.point for g in self.grasps], (len(self.grasps), 2),
                                   "grasp points")
        self.angles = finite_array([g.angle for g in self.grasps], (len(self.grasps),),
                                   "grasp angles")
        self.m = len(self.grasps)
        self._eye = np.tile(np.eye(3), (self.m, 1, 1))

    def inertia_matrix(self) -> np.ndarray:
        """``D_o = diag(m_o, m_o, I_o)``."""
        return np.diag([self.mass, self.mass, self.inertia])

    def coriolis_matrix(self, x_o=None, dx_o=None) -> np.ndarray:
        """``C_o = 0``: a planar body described at its centre of mass has no velocity terms."""
        return np.zeros((3, 3))

    def gravity_vector(self) -> np.ndarray:
        """``G_o = [0, m_o g, 0]`` (gravity along -y)."""
        return np.array([0.0, self.mass * self.gravity, 0.0])

    def potential_energy(self, x_o) -> float:
        return self.mass * self.gravity * float(x_o[1])

    def kinetic_energy(self, dx_o) -> float:
        dx_o = np.asarray(dx_o, dtype=float)
        return 0.5 * float(dx_o @ self.inertia_matrix() @ dx_o)

    def _lever(self, theta: float) -> np.ndarray:
        """``R(theta) r_i`` for every grasp, (m, 2)."""
        c, s = math.cos(theta), math.sin(theta)
        return self.points @ np.array([[c, s], [-s, c]])

    def grasp_poses(self, x_o) -> np.ndarray:
        """Tip poses ``x_ei`` (m, 3) that hold the object at ``x_o``."""
        return self._grasp_poses(finite_array(x_o, (3,), "x_o"))

    def grasp_jacobians(self, x_o) -> np.ndarray:
        """``J_oi`` (m, 3, 3) with ``x_ei' = J_oi x_o'`` (eq 12); stacked they form ``J_o``."""
        return self._grasp_jacobians(self._lever(finite_array(x_o, (3,), "x_o")[2]))

    def grasp_jacobians_dot(self, x_o, dx_o) -> np.ndarray:
        """``J_oi'`` (m, 3, 3) along the object velocity."""
        lever = self._lever(finite_array(x_o, (3,), "x_o")[2])
        return self._grasp_jacobians_dot(lever, finite_array(dx_o, (3,), "dx_o")[2])

    def _grasp_poses(self, x_o: np.ndarray) -> np.ndarray:
        poses = np.empty((self.m, 3))
        poses[:, :2] = x_o[:2] + self._lever(x_o[2])
        poses[:, 2] = x_o[2] + self.angles
        return poses

    def _grasp_jacobians(self, lever: np.ndarray) -> np.ndarray:
        J = self._eye.copy()
        J[:, 0, 2] = -lever[:, 1]
        J[:, 1, 2] = lever[:, 0]
        return J

    def _grasp_jacobians_dot(self, lever: np.ndarray, omega: float) -> np.ndarray:
        Jd = np.zeros((self.m, 3, 3))
        Jd[:, :2, 2] = -omega * lever
        return Jd


def section5_grasps(a1: float = 0.2, a2: float = 0.2) -> tuple[Grasp, Grasp]:
    """The two grasps of Section 5: grasp 1 at ``-a1`` on the object's x axis facing it,
    grasp 2 at ``+a2`` facing back (tip angle ``theta + pi``)."""
    return Grasp((-a1, 0.0), 0.0), Grasp((a2, 0.0), np.pi)
