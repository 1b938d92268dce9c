"""The rigid object held by the arms: its dynamics (eq 7) and grasp Jacobians (eqs 8, 12).

The object pose is ``x_o = [x, y, theta]`` of its centre of mass. Grasp i sits at ``r_i`` in the
object frame; the end-effector frame there is turned by ``alpha_i`` from the object frame, so the
i-th tip pose is ``[p_o + R(theta) r_i, theta + alpha_i]``. Section 5's grasps are
``r_1 = (-a1, 0), alpha_1 = 0`` and ``r_2 = (a2, 0), alpha_2 = pi``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from coord_sim import kernels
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

    def grasp_frames(self, x_o, dx_o) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """At the object state ``x_o``, ``dx_o``: the tip poses ``x_ei`` (m, 3) that hold it,
        ``J_oi`` (m, 3, 3) with ``x_ei' = J_oi x_o'`` (eq 12; stacked they form ``J_o``) and
        ``J_oi'`` (m, 3, 3) (the compiled :func:`coord_sim.kernels.grasp_frames`, which the
        compiled chain uses too)."""
        x_o, dx_o = finite_array(x_o, (3,), "x_o"), finite_array(dx_o, (3,), "dx_o")
        poses, J, dJ = np.empty((self.m, 3)), np.empty((self.m, 3, 3)), np.empty((self.m, 3, 3))
        kernels.grasp_frames(self.points, self.angles, x_o, float(dx_o[2]), poses, J, dJ)
        return poses, J, dJ

    def grasp_poses(self, x_o) -> np.ndarray:
        """Tip poses ``x_ei`` (m, 3) that hold the object at ``x_o``."""
        return self.grasp_frames(x_o, _AT_REST)[0]

    def grasp_jacobians(self, x_o) -> np.ndarray:
        """``J_oi`` (m, 3, 3) with ``x_ei' = J_oi x_o'`` (eq 12); stacked they form ``J_o``."""
        return self.grasp_frames(x_o, _AT_REST)[1]

    def grasp_jacobians_dot(self, x_o, dx_o) -> np.ndarray:
        """``J_oi'`` (m, 3, 3) along the object velocity."""
        return self.grasp_frames(x_o, dx_o)[2]


_AT_REST = np.zeros(3)


def section5_grasps(a1: float = 0.2, a2: float = 0.2) -> tuple[Grasp, Grasp]:
    """The two grasps of Section 5: grasp 1 at ``-a1`` on the object's x axis facing it,
    grasp 2 at ``+a2`` facing back (tip angle ``theta + pi``)."""
    return Grasp((-a1, 0.0), 0.0), Grasp((a2, 0.0), np.pi)
