"""The arm kinematics the controller needs, behind one protocol with two implementations.

The law (32)-(37) is model-free: per arm it needs the tip Jacobian ``J_ei`` (eq 11, for the
torque (32)), its rate, and the object pose an arm's joints imply through its grasp
(Remark 4.1). :class:`PlanarKinematics` wraps today's :class:`coord_sim.arm.PlanarArm`;
:class:`PinocchioArm` builds a fixed-base arm from a URDF and a tip frame and also gives the
joint-space dynamics (eq 5) for the exact- and nominal-model cases and the reference model.
Spatial twists and wrenches are in world axes at the tip-frame origin (LOCAL_WORLD_ALIGNED).
"""
from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from coord_sim.arm import PlanarArm, wrap_angle
from coord_sim.errors import UnreachablePoseError, check_singular_values
from coord_sim.rigid_object import Grasp
from coord_sim.spatial import rigid_body


@runtime_checkable
class ArmKinematics(Protocol):
    """Kinematics of one arm of a closed chain in an object space of ``dim`` coordinates."""

    n: int
    dim: int

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """``J_e`` (dim x n): tip velocity ``= J_e q'`` (eq 11)."""

    def jacobian_dot(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """``J_e'`` along ``q'``."""

    def object_pose(self, q: np.ndarray) -> np.ndarray:
        """Object pose coordinates ``x_o`` (dim,) this arm's tip holds (Remark 4.1)."""


class PlanarKinematics:
    """:class:`ArmKinematics` of a planar arm (``dim = 3``) holding the object at ``grasp``."""

    dim = 3

    def __init__(self, arm: PlanarArm, grasp: Grasp) -> None:
        self.arm, self.grasp, self.n = arm, grasp, arm.n

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        return self.arm.jacobian(q)

    def jacobian_dot(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        return self.arm.jacobian_dot(q, dq)

    def object_pose(self, q: np.ndarray) -> np.ndarray:
        """``[x, y, theta]`` with ``theta = phi - alpha`` and the centre at tip minus
        ``R(theta) r``."""
        tip = self.arm.forward_kinematics(q)
        theta = float(wrap_angle(tip[2] - self.grasp.angle))
        c, s = np.cos(theta), np.sin(theta)
        rx, ry = self.grasp.point
        return np.array([tip[0] - (c * rx - s * ry), tip[1] - (s * rx + c * ry), theta])


class PinocchioArm:
    """A fixed-base arm from a URDF: ``base`` (4 x 4) places the URDF's root in the world,
    ``grasp`` (4 x 4) is the tip frame ``tip`` in the object frame; gravity along -z."""

    dim = 6

    def __init__(self, urdf: str, tip: str, base: np.ndarray, grasp: np.ndarray,
                 gravity: float = 9.81) -> None:
        import pinocchio as pin

        self.pin = pin
        self.model = pin.buildModelFromUrdf(str(urdf))
        self.model.jointPlacements[1] = pin.SE3(np.asarray(base, dtype=float)) \
            * self.model.jointPlacements[1]
        self.model.gravity.linear = np.array([0.0, 0.0, -float(gravity)])
        self.data = self.model.createData()
        self.frame = self.model.getFrameId(tip)
        if self.frame >= self.model.nframes:
            raise ValueError(f"no frame {tip!r} in {urdf}")
        self.n = self.model.nv
        self.grasp = np.asarray(grasp, dtype=float)
        self._grasp_inv = np.linalg.inv(self.grasp)
        self.joint_names = [str(name) for name in self.model.names[1:]]
        self._lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        self._lower = np.tril_indices(self.n, -1)
        self._at: tuple[bytes, np.ndarray, np.ndarray] | None = None   # (q, pose, J_e)

    def kinematics(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tip pose (4 x 4) and ``J_e`` (6 x n, eq 11) at ``q`` from one Pinocchio pass
        (``computeJointJacobians``), kept (read-only) for further calls at the same ``q``."""
        q = np.asarray(q, dtype=float)
        key = q.tobytes()
        if self._at is None or self._at[0] != key:
            pin = self.pin
            pin.computeJointJacobians(self.model, self.data, q)
            pin.updateFramePlacements(self.model, self.data)
            pose = self.data.oMf[self.frame].homogeneous.copy()
            J = pin.getFrameJacobian(self.model, self.data, self.frame, self._lwa)
            pose.flags.writeable = J.flags.writeable = False
            self._at = (key, pose, J)
        return self._at[1], self._at[2]

    def tip_pose(self, q: np.ndarray) -> np.ndarray:
        """Tip frame in the world (4 x 4)."""
        return self.kinematics(q)[0].copy()

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """``J_e`` (read-only: shared with :meth:`kinematics`)."""
        return self.kinematics(q)[1]

    def jacobian_dot(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        self.pin.computeJointJacobiansTimeVariation(self.model, self.data, q, dq)
        self.pin.updateFramePlacements(self.model, self.data)
        return self.pin.getFrameJacobianTimeVariation(self.model, self.data, self.frame,
                                                      self._lwa)

    def object_pose(self, q: np.ndarray) -> np.ndarray:
        """``[p, phi]`` of the object frame ``T_tip grasp^-1``."""
        return rigid_body.pose_coordinates(self.kinematics(q)[0] @ self._grasp_inv)

    def inverse_kinematics(self, target: np.ndarray, q_guess, tol: float = 1e-13,
                           iterations: int = 100) -> np.ndarray:
        """Joint angles putting the tip at ``target`` (4 x 4), by Newton steps on the tip
        frame's SE(3) error from ``q_guess`` (which picks the branch); one Pinocchio pass
        per step gives the pose and the Jacobian, a square one is solved directly.
        UnreachablePoseError when Newton does not converge (the target out of reach)."""
        pin, model, data = self.pin, self.model, self.data
        goal = pin.SE3(np.asarray(target, dtype=float))
        q = np.array(q_guess, dtype=float)
        local = pin.ReferenceFrame.LOCAL
        for _ in range(iterations):
            pin.computeJointJacobians(model, data, q)
            pin.updateFramePlacements(model, data)
            err = pin.log6(data.oMf[self.frame].actInv(goal)).vector
            if np.abs(err).max() < tol:
                return q
            J = pin.getFrameJacobian(model, data, self.frame, local)
            try:
                step = np.linalg.solve(J, err) if J.shape[0] == J.shape[1] else None
            except np.linalg.LinAlgError:
                step = None
            q = q + (step if step is not None else np.linalg.lstsq(J, err, rcond=None)[0])
        raise UnreachablePoseError(f"inverse kinematics did not converge (error "
                                   f"{np.abs(err).max():.1e})")

    # --- joint-space dynamics, eq (5) ---------------------------------------------------
    def inertia(self, q: np.ndarray) -> np.ndarray:
        """``D(q)`` by CRBA (symmetrised: CRBA fills the upper triangle)."""
        M = self.pin.crba(self.model, self.data, q).copy()
        M[self._lower] = M.T[self._lower]
        return M

    def coriolis(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """``C(q, q')`` with ``D' - 2 C`` skew-symmetric."""
        return self.pin.computeCoriolisMatrix(self.model, self.data, q, dq).copy()

    def bias(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """``C(q, q') q' + G(q)`` by RNEA."""
        return self.pin.nonLinearEffects(self.model, self.data, q, dq).copy()

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """``G(q)``."""
        return self.pin.computeGeneralizedGravity(self.model, self.data, q).copy()


class ChainKinematics:
    """What a controller knows of m arms rigidly holding one object (Assumption 3.3), in any
    dimension: the arms (:class:`ArmKinematics`, square ``J_ei``: n joints = ``dim`` object
    coordinates), the grasp Jacobians ``J_oi(x_o)`` (eq 12) and the smallest singular value of
    a ``J_ei`` accepted as regular. ``angles`` are the indices of the pose's angle coordinates
    (wrapped in pose differences); ``joint_positions(x_o)`` (optional) is inverse kinematics
    for the singularity guard's look-ahead. ``tip_jacobians`` and ``grasp_maps`` may be given
    as vectorised or compiled versions of the per-arm defaults (the planar chain's kernels).

    :meth:`planar` builds it for a :class:`coord_sim.closed_chain.ClosedChain`,
    :meth:`spatial` for a :class:`coord_sim.spatial.pinocchio_chain.PinocchioChain`.
    """

    def __init__(self, arms, grasp_jacobians, min_singular_value: float = 1e-3,
                 angles: tuple[int, ...] = (), joint_positions=None, tip_jacobians=None,
                 grasp_maps=None) -> None:
        self.arms = tuple(arms)
        self.m, self.n, self.dim = len(self.arms), self.arms[0].n, self.arms[0].dim
        if any(arm.n != self.n or arm.dim != self.dim for arm in self.arms):
            raise ValueError("every arm needs the same joints and object dimension")
        if self.n != self.dim:
            raise ValueError(f"J_e must be square: {self.n} joints, {self.dim} coordinates")
        self._grasp_jacobians = grasp_jacobians
        self.min_singular_value = float(min_singular_value)
        self.angles = tuple(angles)
        self._joint_positions = joint_positions
        self._tip_jacobians = tip_jacobians
        self._grasp_maps = grasp_maps

    @classmethod
    def planar(cls, chain) -> "ChainKinematics":
        """The kinematics of a planar closed chain (pose ``(x, y, theta)``, angle 2), with its
        vectorised tip Jacobians and compiled grasp maps."""
        from coord_sim import kernels
        from coord_sim.arm import tip_jacobians

        obj, lengths = chain.obj, chain.lengths
        points = np.ascontiguousarray(obj.points, dtype=float)

        def maps(x):
            mn = chain.m * chain.n
            pinv_T, P = np.empty((mn, chain.n)), np.empty((mn, mn))
            if not kernels.grasp_maps(points, float(x[2]), pinv_T, P):
                raise np.linalg.LinAlgError("singular grasp matrix J_o^T J_o")
            return pinv_T, P

        arms = [PlanarKinematics(arm, grasp) for arm, grasp in zip(chain.arms, obj.grasps)]
        return cls(arms, obj.grasp_jacobians, chain.min_singular_value, (2,),
                   chain.joint_positions, lambda q: tip_jacobians(lengths, q), maps)

    @classmethod
    def spatial(cls, chain, min_singular_value: float = 1e-3) -> "ChainKinematics":
        """The kinematics of a Pinocchio chain (pose ``[p, phi]``, roll-pitch-yaw angles 3-5;
        inverse kinematics from the last solution, ``chain.warm_inverse_kinematics()``; the
        grasp Jacobians of the last pose kept for the next call at the same pose, not to
        be modified)."""
        at = [b"", None]

        def grasp_jacobians(x):
            key = np.asarray(x, dtype=float).tobytes()
            if at[0] != key:
                at[0], at[1] = key, rigid_body.grasp_jacobians(x, chain.points)
            return at[1]

        return cls(chain.arms, grasp_jacobians, min_singular_value, (3, 4, 5),
                   chain.warm_inverse_kinematics())

    def tip_jacobians(self, q: np.ndarray) -> np.ndarray:
        """``J_e`` of every arm (m, dim, n) at joints ``q`` (m, n)."""
        if self._tip_jacobians is not None:
            return self._tip_jacobians(q)
        return np.array([arm.jacobian(qi) for arm, qi in zip(self.arms, q)])

    def grasp_jacobians(self, x: np.ndarray) -> np.ndarray:
        """``J_oi`` of every grasp (m, dim, dim) at object pose ``x`` (eq 12)."""
        return self._grasp_jacobians(x)

    def grasp_maps(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(J_o^T)^+`` (mn, n) and ``P`` (9) at object pose ``x``
        (:func:`coord_sim.closed_chain.grasp_maps`); LinAlgError if J_o^T J_o is singular."""
        if self._grasp_maps is not None:
            return self._grasp_maps(x)
        from coord_sim.closed_chain import grasp_maps
        return grasp_maps(self.grasp_jacobians(x).reshape(-1, self.dim))

    def object_state_from_arm(self, i: int, q_i, dq_i) -> tuple[np.ndarray, np.ndarray]:
        """``x_o`` and ``x_o'`` from arm ``i``'s joint state alone (Remark 4.1): the pose its
        tip holds and ``x_o' = J_oi^-1 J_ei q_i'`` (eq 13)."""
        arm = self.arms[i]
        x = arm.object_pose(q_i)
        J_oi = self.grasp_jacobians(x)[i]
        return x, np.linalg.solve(J_oi, arm.jacobian(q_i) @ np.asarray(dq_i, dtype=float))

    def joint_positions(self, x: np.ndarray) -> np.ndarray:
        """Joint angles (m, n) holding the object at ``x``; UnreachablePoseError when out of
        reach or without inverse kinematics."""
        if self._joint_positions is None:
            raise UnreachablePoseError("no inverse kinematics for this chain")
        return self._joint_positions(x)

    def wrap(self, dx: np.ndarray) -> np.ndarray:
        """A pose difference with its angle coordinates wrapped to [-pi, pi)."""
        out = np.array(dx, dtype=float)
        for k in self.angles:
            out[k] = wrap_angle(out[k])
        return out

    def check_singular(self, J_e: np.ndarray) -> None:
        """SingularConfigurationError if an arm's smallest singular value of J_e is below
        ``min_singular_value``."""
        check_singular_values(J_e, self.min_singular_value)
