"""The closed chain of a :class:`SpatialCell` in object coordinates, from Pinocchio (Section 3).

Independent of MuJoCo: each arm's ``D_i, C_i, G_i`` come from Pinocchio's CRBA, Coriolis
matrix and generalised gravity, its ``J_ei`` and ``J_ei'`` from the URDF's tip frame; the box
is :func:`rigid_body.box_dynamics`. With ``A_i = J_ei^-1 J_oi`` (eq 14) the object-space model
is, as in :class:`coord_sim.closed_chain.ClosedChain`,
``D_M = D_o + sum A_i^T D_i A_i`` (18), ``C_M = C_o + sum A_i^T (D_i A_i' + C_i A_i)`` (19),
``G_M = G_o + sum A_i^T G_i`` (20), ``u_M = sum A_i^T tau_i`` (21).

Unlike the planar chain there is no closed-form inverse kinematics: the state carries the joint
angles ``q`` (m, n) next to ``x_o, x_o'`` and integrates ``q_i' = A_i x_o'`` (eq 14), started
from Newton inverse kinematics; :meth:`PinocchioChain.closure_error` measures how far the
integrated joints drift from the grasps.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from coord_sim.closed_chain import ChainState, ObjectSpaceModel, distribute
from coord_sim.spatial import rigid_body
from coord_sim.spatial.arm_kinematics import PinocchioArm
from coord_sim.spatial.cell import SpatialCell
from coord_sim.spatial.urdf import urdf_path


class PinocchioChain:
    """m Pinocchio arms of the cell rigidly holding its box; ``link_scale`` multiplies every
    link's mass and rotational inertia (a nominal model with the links off, 1 = the URDF)."""

    def __init__(self, cell: SpatialCell, link_scale: float = 1.0) -> None:
        self.cell = cell
        path = urdf_path(cell.urdf)
        self.arms = tuple(PinocchioArm(path, cell.tip, base, grasp, cell.gravity)
                          for base, grasp in zip(cell.bases, cell.grasps))
        if link_scale != 1.0:
            for arm in self.arms:
                for j, inertia in enumerate(arm.model.inertias):
                    arm.model.inertias[j] = arm.pin.Inertia(
                        link_scale * inertia.mass, inertia.lever, link_scale * inertia.inertia)
                arm.data = arm.model.createData()
        self.m, self.n = cell.m, self.arms[0].n
        self.points = np.array([g[:3, 3] for g in cell.grasps])

    def joint_positions(self, x_o, q_guess=None) -> np.ndarray:
        """Joint angles (m, n) holding the box at ``x_o`` (Newton IK from ``q_guess``, by
        default the cell's); UnreachablePoseError when an arm's Newton iteration does not
        converge (out of reach)."""
        T = rigid_body.pose_matrix(np.asarray(x_o, dtype=float))
        guess = self.cell.q_guess if q_guess is None else q_guess
        return np.array([arm.inverse_kinematics(T @ arm.grasp, g)
                         for arm, g in zip(self.arms, guess)])

    def warm_inverse_kinematics(self) -> Callable[[np.ndarray], np.ndarray]:
        """Inverse kinematics ``x_o -> q`` (m, n) by :meth:`joint_positions` from the last
        solution (the cell's guess the first time; a failed call leaves it), so a path keeps
        its branch from one pose to the next; UnreachablePoseError as
        :meth:`joint_positions`."""
        last = [None]

        def joint_positions(x_o) -> np.ndarray:
            last[0] = self.joint_positions(x_o, last[0])
            return last[0]
        return joint_positions

    def state(self, x_o, dx_o, q) -> ChainState:
        """Arm Jacobians at ``q``, grasp Jacobians at ``x_o``, ``q' = A x_o'`` (eq 14) and
        ``A' = J_e^-1 (J_o' - J_e' A)``."""
        x_o, dx_o = np.asarray(x_o, dtype=float), np.asarray(dx_o, dtype=float)
        J_e = np.array([arm.jacobian(qi) for arm, qi in zip(self.arms, q)])
        J_o = np.array([rigid_body.grasp_jacobian(x_o, r) for r in self.points])
        dJ_o = np.array([rigid_body.grasp_jacobian_dot(x_o, dx_o, r) for r in self.points])
        A = np.linalg.solve(J_e, J_o)
        dq = A @ dx_o
        dJ_e = np.array([arm.jacobian_dot(qi, dqi) for arm, qi, dqi in zip(self.arms, q, dq)])
        dA = np.linalg.solve(J_e, dJ_o - dJ_e @ A)
        return ChainState(x_o, dx_o, np.asarray(q, dtype=float), dq, J_e, dJ_e, J_o, dJ_o,
                            A, dA)

    def _arm_terms(self, s: ChainState):
        D = np.array([arm.inertia(qi) for arm, qi in zip(self.arms, s.q)])
        C = np.array([arm.coriolis(qi, dqi) for arm, qi, dqi in zip(self.arms, s.q, s.dq)])
        G = np.array([arm.gravity(qi) for arm, qi in zip(self.arms, s.q)])
        return D, C, G

    def box_terms(self, s: ChainState):
        """The box's ``D_o, C_o, G_o`` at the state's ``x_o, x_o'``
        (:func:`rigid_body.box_dynamics`)."""
        b = self.cell.box
        return rigid_body.box_dynamics(b.mass, b.inertia, self.cell.gravity, s.x_o, s.dx_o)

    def model(self, s: ChainState) -> ObjectSpaceModel:
        """``D_M``, ``C_M``, ``G_M`` of eqs (18)-(20) (6 x 6, 6 x 6, 6)."""
        D, C, G = self._arm_terms(s)
        D_o, C_o, G_o = self.box_terms(s)
        At = s.A.transpose(0, 2, 1)
        return ObjectSpaceModel(D_o + (At @ D @ s.A).sum(axis=0),
                                C_o + (At @ (D @ s.dA + C @ s.A)).sum(axis=0),
                                G_o + (At @ G[..., None]).sum(axis=0)[:, 0])

    def object_force(self, s: ChainState, tau) -> np.ndarray:
        """``u_M = sum A_i^T tau_i`` (21)."""
        return np.einsum("ikj,ik->j", s.A, np.asarray(tau, dtype=float))

    def forward_dynamics(self, s: ChainState, tau) -> tuple[np.ndarray, np.ndarray]:
        """``x_o''`` from eq (17) and the wrench each tip exerts on the box, ``F_ei =
        J_ei^-T (tau_i - D_i q_i'' - C_i q_i' - G_i)`` (eq 5) with ``q'' = A x_o'' + A' x_o'``
        (eq 15); world axes at the tip origin, (m, 6)."""
        tau = np.asarray(tau, dtype=float)
        D = np.array([arm.inertia(qi) for arm, qi in zip(self.arms, s.q)])
        bias = np.array([arm.bias(qi, dqi) for arm, qi, dqi in zip(self.arms, s.q, s.dq)])
        D_o, C_o, G_o = self.box_terms(s)
        At = s.A.transpose(0, 2, 1)
        D_M = D_o + (At @ D @ s.A).sum(axis=0)
        drift = s.dA @ s.dx_o
        rhs = np.einsum("ikj,ik->j", s.A, tau - bias - (D @ drift[..., None])[..., 0]) \
            - G_o - C_o @ s.dx_o
        ddx = np.linalg.solve(D_M, rhs)
        ddq = s.A @ ddx + drift
        wrench = tau - (D @ ddq[..., None])[..., 0] - bias
        return ddx, np.linalg.solve(s.J_e.transpose(0, 2, 1), wrench[..., None])[..., 0]

    def static_torque(self, x_o, q) -> np.ndarray:
        """Joint torques (m, n) holding the chain still at ``x_o`` with zero internal force:
        ``F_e = (J_o^T)^+ G_o``, ``tau_i = G_i + J_ei^T F_ei``."""
        s = self.state(x_o, np.zeros(6), q)
        F_e = distribute(s.J_o_stacked, self.box_terms(s)[2]).reshape(self.m, 6)
        G = np.array([arm.gravity(qi) for arm, qi in zip(self.arms, q)])
        return G + np.einsum("ikj,ik->ij", s.J_e, F_e)

    # --- time integration: y = [x_o (6), x_o' (6), q (m n)] -------------------------------
    def derivative(self, y: np.ndarray, tau) -> np.ndarray:
        """``y'`` with ``q' = A x_o'`` (eq 14) and ``x_o''`` from eq (17)."""
        s = self.state(y[:6], y[6:12], y[12:].reshape(self.m, self.n))
        return np.concatenate([y[6:12], self.forward_dynamics(s, tau)[0], s.dq.reshape(-1)])

    def rk4(self, y: np.ndarray, tau, dt: float) -> np.ndarray:
        """One classical RK4 step of ``dt`` with ``tau`` held."""
        k1 = self.derivative(y, tau)
        k2 = self.derivative(y + 0.5 * dt * k1, tau)
        k3 = self.derivative(y + 0.5 * dt * k2, tau)
        k4 = self.derivative(y + dt * k3, tau)
        return y + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)

    def unpack(self, y: np.ndarray) -> ChainState:
        """The :class:`ChainState` of an integration state."""
        return self.state(y[:6], y[6:12], y[12:].reshape(self.m, self.n))

    def closure_error(self, y: np.ndarray) -> float:
        """Largest distance (m, or rad for orientation) between an arm's tip frame and its
        grasp on the box at ``y``."""
        T_o = rigid_body.pose_matrix(y[:6])
        worst = 0.0
        for arm, qi in zip(self.arms, y[12:].reshape(self.m, self.n)):
            T = np.linalg.inv(T_o @ arm.grasp) @ arm.tip_pose(qi)
            angle = np.arccos(np.clip((np.trace(T[:3, :3]) - 1.0) / 2.0, -1.0, 1.0))
            worst = max(worst, float(np.linalg.norm(T[:3, 3])), float(angle))
        return worst
