"""m arms rigidly holding one object: the closed-chain model in object coordinates (Section 3).

With the object pose ``x_o`` as the only independent coordinate, the joint states follow from
inverse kinematics and eq (14), and the whole chain obeys eq (17):
``D_M(x_o) x_o'' + C_M(x_o, x_o') x_o' + G_M(x_o) = u_M``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from coord_sim import kernels
from coord_sim.arm import (PaperArm, PhysicalArm, PlanarArm, inverse_kinematics_3r,
                           paper_parameters, tip_jacobians, tip_jacobians_dot, wrap_angle)
from coord_sim.errors import (InvalidInputError, SingularConfigurationError, check_singular_values,
                              finite_array)
from coord_sim.rigid_object import RigidObject


@dataclass(frozen=True)
class ChainState:
    """Everything kinematic at one object state; arrays are stacked per arm (index i).

    q, dq: joint angles and rates (m, n); J_e, dJ_e: arm Jacobians and their rates (m, n, n);
    J_o, dJ_o: grasp Jacobians and rates (m, n, n); A = J_e^-1 J_o (eq 14) and its rate dA.
    """

    x_o: np.ndarray
    dx_o: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    J_e: np.ndarray
    dJ_e: np.ndarray
    J_o: np.ndarray
    dJ_o: np.ndarray
    A: np.ndarray
    dA: np.ndarray

    @property
    def J_o_stacked(self) -> np.ndarray:
        """``J_o = [J_o1; ...; J_om]`` (mn x n) of Section 3.3."""
        return self.J_o.reshape(-1, self.J_o.shape[-1])


@dataclass(frozen=True)
class ObjectSpaceModel:
    """``D_M``, ``C_M``, ``G_M`` of eqs (18)-(20) at one state."""

    D_M: np.ndarray
    C_M: np.ndarray
    G_M: np.ndarray


@dataclass(frozen=True)
class ChainDynamics:
    """Result of the forward dynamics: object acceleration, joint accelerations (m, n),
    the force each end-effector exerts on the object ``F_e`` (m, n) and its internal part
    ``F_I`` (m, n) (eq 9)."""

    ddx_o: np.ndarray
    ddq: np.ndarray
    F_e: np.ndarray
    F_I: np.ndarray


def distribute(J_o_stacked: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``(J_o^T)^+ u = J_o (J_o^T J_o)^-1 u`` (stacked mn-vector): the end-effector forces of
    least norm whose resultant on the object is ``u`` (J_o has full column rank)."""
    J = J_o_stacked
    return J @ np.linalg.solve(J.T @ J, u)


def grasp_maps(J_o_stacked: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(J_o^T)^+ = J_o (J_o^T J_o)^-1`` (mn x n), which distributes an object force over the
    end-effectors (32), and ``I - (J_o^T)^+ J_o^T``, which maps end-effector forces to their
    internal part (eq 9), as matrices, for any m and n (the compiled
    :func:`coord_sim.kernels.stacked_grasp_maps`); LinAlgError if J_o^T J_o is singular."""
    J = np.ascontiguousarray(J_o_stacked, dtype=float)
    pinv_T, P = np.empty(J.shape), np.empty((J.shape[0], J.shape[0]))
    if not kernels.stacked_grasp_maps(J, pinv_T, P):
        raise np.linalg.LinAlgError("singular grasp matrix J_o^T J_o")
    return pinv_T, P


def internal_force(J_o_stacked: np.ndarray, F_e) -> np.ndarray:
    """Internal part of the end-effector forces, ``F_I = (I - (J_o^T)^+ J_o^T) F_e`` (eq 9).

    ``F_e`` is the stacked mn-vector (or an (m, n) array, returned in the same shape).
    """
    F = np.asarray(F_e, dtype=float)
    flat = F.reshape(-1)
    return (flat - distribute(J_o_stacked, J_o_stacked.T @ flat)).reshape(F.shape)


class ClosedChain:
    """m planar arms with n = 3 joints each rigidly holding one :class:`RigidObject`.

    ``min_singular_value`` is the smallest singular value of an arm Jacobian accepted before
    a state counts as singular (SingularConfigurationError).
    """

    def __init__(self, arms, obj: RigidObject, min_singular_value: float = 1e-3):
        self.arms: tuple[PlanarArm, ...] = tuple(arms)
        self.obj = obj
        if len(self.arms) != obj.m:
            raise InvalidInputError(f"{len(self.arms)} arms but {obj.m} grasps")
        if any(arm.n != 3 for arm in self.arms):
            raise InvalidInputError("every arm must have 3 joints (non-redundant in the plane)")
        self.m, self.n = len(self.arms), 3
        self.min_singular_value = float(min_singular_value)
        self._lengths = np.array([arm.lengths for arm in self.arms])
        self._bases = np.array([arm.base for arm in self.arms])
        self._elbows = np.array([float(arm.elbow) for arm in self.arms])
        self._kernel_args = self._kernel_parameters()

    @property
    def lengths(self) -> np.ndarray:
        """Link lengths (m, 3)."""
        return self._lengths

    @property
    def bases(self) -> np.ndarray:
        """Arm bases (m, 2)."""
        return self._bases

    @property
    def elbows(self) -> np.ndarray:
        """Elbow branches (m,), +1 or -1."""
        return self._elbows

    @property
    def kernel_parameters(self) -> tuple | None:
        """The compiled kernels' view of the chain (:mod:`coord_sim.kernels`' leading
        arguments), or None when the chain has no compiled form (numpy integration)."""
        return self._kernel_args

    def _kernel_parameters(self) -> tuple | None:
        """The compiled kernels' view of the chain: every arm in P form with p7..p9 at its
        gravity (None if an arm is neither model, then integration stays in numpy)."""
        P, printed = [], []
        for arm in self.arms:
            if isinstance(arm, PaperArm):
                P.append(np.concatenate([arm.P[:6], arm._pg]))
                printed.append(arm.coriolis == "printed")
            elif isinstance(arm, PhysicalArm):
                P.append(paper_parameters(arm.links, arm.gravity))
                printed.append(False)
            else:
                return None
        o = self.obj
        return (np.array(P), np.array(printed), self._lengths, self._bases, self._elbows,
                o.points, o.angles, o.mass, o.inertia, o.gravity, self.min_singular_value)

    # --- kinematics ---------------------------------------------------------------------
    def joint_positions(self, x_o) -> np.ndarray:
        """Joint angles (m, n) of every arm holding the object at ``x_o`` (inverse kinematics)."""
        return inverse_kinematics_3r(self._lengths, self._bases, self._elbows,
                                     self.obj.grasp_poses(x_o))

    def state(self, x_o, dx_o) -> ChainState:
        """Joint states from the object state: IK and ``q' = J_e^-1 J_o x_o'`` (eq 14)."""
        return self._state(finite_array(x_o, (3,), "x_o"), finite_array(dx_o, (3,), "dx_o"))

    def _state(self, x_o: np.ndarray, dx_o: np.ndarray) -> ChainState:
        poses, J_o, dJ_o = self.obj.grasp_frames(x_o, dx_o)
        q = inverse_kinematics_3r(self._lengths, self._bases, self._elbows, poses)
        J_e = tip_jacobians(self._lengths, q)
        self.check_singular(J_e)
        A = np.linalg.solve(J_e, J_o)
        dq = A @ dx_o
        dJ_e = tip_jacobians_dot(self._lengths, q, dq)
        # d/dt (J_e^-1 J_o) = J_e^-1 (J_o' - J_e' J_e^-1 J_o)
        dA = np.linalg.solve(J_e, dJ_o - dJ_e @ A)
        return ChainState(x_o, dx_o, q, dq, J_e, dJ_e, J_o, dJ_o, A, dA)

    def object_state_from_arm(self, i: int, q_i, dq_i) -> tuple[np.ndarray, np.ndarray]:
        """``x_o`` and ``x_o'`` from arm ``i``'s joint state alone (Remark 4.1): forward
        kinematics of its tip, and ``x_o' = J_oi^-1 J_ei q_i'`` from eq (13)."""
        arm = self.arms[i]
        tip = arm.forward_kinematics(q_i)
        theta = float(wrap_angle(tip[2] - self.obj.angles[i]))
        lx, ly = kernels.grasp_lever(self.obj.points[i], np.cos(theta), np.sin(theta))
        x_o = np.array([tip[0] - lx, tip[1] - ly, theta])
        J_oi = self.obj.grasp_jacobians(x_o)[i]
        return x_o, np.linalg.solve(J_oi, arm.jacobian(q_i) @ finite_array(dq_i, (3,), "dq_i"))

    def check_singular(self, J_e: np.ndarray) -> None:
        """Raise SingularConfigurationError if an arm Jacobian is (nearly) singular.

        The cheap bound ``sigma_min >= 2 |det J| / |J|_F^2`` (n = 3) settles most calls
        without an SVD."""
        bound = 2.0 * np.abs(np.linalg.det(J_e)) / np.einsum("ijk,ijk->i", J_e, J_e)
        if np.all(bound >= self.min_singular_value):
            return
        check_singular_values(J_e, self.min_singular_value)

    def min_singular_values(self, x_o) -> np.ndarray:
        """Smallest singular value of each arm's J_e at ``x_o``."""
        J_e = tip_jacobians(self._lengths, self.joint_positions(x_o))
        return np.linalg.svd(J_e, compute_uv=False).min(axis=-1)

    # --- dynamics -----------------------------------------------------------------------
    def _arm_terms(self, s: ChainState):
        D = np.array([arm._inertia(qi) for arm, qi in zip(self.arms, s.q)])
        C = np.array([arm._coriolis(qi, dqi) for arm, qi, dqi in zip(self.arms, s.q, s.dq)])
        G = np.array([arm._gravity(qi) for arm, qi in zip(self.arms, s.q)])
        return D, C, G

    def model(self, s: ChainState) -> ObjectSpaceModel:
        """``D_M``, ``C_M``, ``G_M`` of eqs (18)-(20), written per arm with ``A_i = J_ei^-1 J_oi``:
        ``D_M = D_o + sum A_i^T D_i A_i``, ``C_M = C_o + sum A_i^T (D_i A_i' + C_i A_i)``,
        ``G_M = G_o + sum A_i^T G_i``."""
        D, C, G = self._arm_terms(s)
        At = s.A.transpose(0, 2, 1)
        D_M = self.obj.inertia_matrix() + (At @ D @ s.A).sum(axis=0)
        C_M = self.obj.coriolis_matrix() + (At @ (D @ s.dA + C @ s.A)).sum(axis=0)
        G_M = self.obj.gravity_vector() + (At @ G[..., None]).sum(axis=0)[:, 0]
        return ObjectSpaceModel(D_M, C_M, G_M)

    def object_force(self, s: ChainState, tau) -> np.ndarray:
        """``u_M = J_o^T J_e^-T tau = sum A_i^T tau_i`` (eq 21); ``tau`` is (m, n)."""
        tau = finite_array(tau, (self.m, self.n), "tau")
        return (s.A.transpose(0, 2, 1) @ tau[..., None]).sum(axis=0)[:, 0]

    def forward_dynamics(self, s: ChainState, tau) -> ChainDynamics:
        """Object and joint accelerations and end-effector forces under joint torques ``tau``.

        Solves eq (17) for ``x_o''``, then eq (15) for ``q''`` and eq (5) for
        ``F_ei = J_ei^-T (tau_i - D_i q_i'' - C_i q_i' - G_i)``.
        """
        return self._forward_dynamics(s, finite_array(tau, (self.m, self.n), "tau"))

    def _object_acceleration(self, s: ChainState, tau: np.ndarray):
        """``x_o''`` from eq (17), with the arm terms the end-effector forces need."""
        D, C, G = self._arm_terms(s)
        At = s.A.transpose(0, 2, 1)
        D_M = self.obj.inertia_matrix() + (At @ D @ s.A).sum(axis=0)
        drift = s.dA @ s.dx_o                                  # q'' = A x_o'' + drift (eq 15)
        bias = (C @ s.dq[..., None])[..., 0] + G               # C_i q_i' + G_i, (m, n)
        rhs = (At @ (tau - bias - (D @ drift[..., None])[..., 0])[..., None]).sum(axis=0)[:, 0] \
            - self.obj.gravity_vector() - self.obj.coriolis_matrix() @ s.dx_o
        ddx = np.linalg.solve(D_M, rhs)
        if not np.isfinite(ddx).all():
            raise SingularConfigurationError(f"non-finite dynamics at x_o={s.x_o.tolist()}")
        return ddx, D, bias, drift

    def _forward_dynamics(self, s: ChainState, tau: np.ndarray) -> ChainDynamics:
        ddx, D, bias, drift = self._object_acceleration(s, tau)
        ddq = s.A @ ddx + drift
        wrench = tau - (D @ ddq[..., None])[..., 0] - bias
        F_e = np.linalg.solve(s.J_e.transpose(0, 2, 1), wrench[..., None])[..., 0]
        return ChainDynamics(ddx, ddq, F_e, internal_force(s.J_o_stacked, F_e))

    # --- compiled evaluation (coord_sim.kernels) ----------------------------------------------
    def sampled(self, y: np.ndarray, tau: np.ndarray):
        """State, dynamics and object-space model at ``y = [x_o, x_o']`` under ``tau`` in one
        compiled call (``state``, ``forward_dynamics`` and ``model`` give the same to
        rounding)."""
        if self._kernel_args is None:
            return self._numpy_sampled(y, tau)
        buffers = self._kernel_buffers()
        if kernels.sampled(*self._kernel_args, y, tau, *buffers) != kernels.OK:
            return self._numpy_sampled(y, tau)     # raises the detailed error
        return self._kernel_results(*buffers)

    def zoh(self, y: np.ndarray, tau: np.ndarray, dt: float):
        """``sampled(rk4(y, tau, dt), tau)`` in one compiled call: state, dynamics and model
        at the end of one RK4 step with ``tau`` held."""
        if self._kernel_args is None:
            return self._numpy_sampled(self._rk4_numpy(y, tau, dt), tau)
        buffers = self._kernel_buffers()
        if kernels.zoh(*self._kernel_args, y, tau, dt, *buffers) != kernels.OK:
            with np.errstate(all="ignore"):      # the detailed error (non-finite input: the
                return self._numpy_sampled(self.rk4(y, tau, dt), tau)   # caller's check)
        return self._kernel_results(*buffers)

    def _kernel_buffers(self) -> tuple[np.ndarray, ...]:
        """The stacked result buffers of :func:`kernels.sampled` and :func:`kernels.zoh`."""
        return (np.empty((4, 3)), np.empty((5, self.m, 3)), np.empty((6, self.m, 3, 3)),
                np.empty((2, 3, 3)))

    @staticmethod
    def _kernel_results(vectors, arms, mats, model):
        """State, dynamics and model as views of the stacked buffers."""
        x_o, dx_o, ddx, G_M = vectors
        q, dq, ddq, F_e, F_I = arms
        D_M, C_M = model
        return (ChainState(x_o, dx_o, q, dq, *mats), ChainDynamics(ddx, ddq, F_e, F_I),
                ObjectSpaceModel(D_M, C_M, G_M))

    def _numpy_sampled(self, y: np.ndarray, tau: np.ndarray):
        s = self._state(y[:3], y[3:])
        return s, self._forward_dynamics(s, tau), self.model(s)

    def rk4(self, y: np.ndarray, tau: np.ndarray, dt: float) -> np.ndarray:
        """One compiled RK4 step of ``dt`` from ``y`` with ``tau`` held."""
        out = np.empty(6)
        if self._kernel_args is not None and \
                kernels.rk4(*self._kernel_args, y, tau, dt, out) == kernels.OK:
            return out
        return self._rk4_numpy(y, tau, dt)         # no kernel, or raise the detailed error

    def _rk4_numpy(self, y: np.ndarray, tau: np.ndarray, dt: float) -> np.ndarray:
        def f(z):
            return np.concatenate([z[3:], self._object_acceleration(
                self._state(z[:3], z[3:]), tau)[0]])
        k1 = f(y)
        k2 = f(y + 0.5 * dt * k1)
        k3 = f(y + 0.5 * dt * k2)
        k4 = f(y + dt * k3)
        out = y + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        if not np.isfinite(out).all():
            raise SingularConfigurationError(f"non-finite state after a step from {y.tolist()}")
        return out

    # --- energy -------------------------------------------------------------------------
    def kinetic_energy(self, s: ChainState) -> float:
        """Kinetic energy of all arms plus the object."""
        return sum(arm.kinetic_energy(qi, dqi) for arm, qi, dqi in zip(self.arms, s.q, s.dq)) \
            + self.obj.kinetic_energy(s.dx_o)

    def potential_energy(self, s: ChainState) -> float:
        """Gravitational potential energy of all arms plus the object."""
        return sum(arm.potential_energy(qi) for arm, qi in zip(self.arms, s.q)) \
            + self.obj.potential_energy(s.x_o)
