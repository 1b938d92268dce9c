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

    def tip_pose(self, q: np.ndarray) -> np.ndarray:
        """Tip frame in the world (4 x 4)."""
        self.pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[self.frame].homogeneous.copy()

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        return self.pin.computeFrameJacobian(self.model, self.data, q, self.frame, self._lwa)

    def jacobian_dot(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        self.pin.computeJointJacobiansTimeVariation(self.model, self.data, q, dq)
        self.pin.updateFramePlacements(self.model, self.data)
        return self.pin.getFrameJacobianTimeVariation(self.model, self.data, self.frame,
                                                      self._lwa)

    def object_pose(self, q: np.ndarray) -> np.ndarray:
        """``[p, phi]`` of the object frame ``T_tip grasp^-1``."""
        return rigid_body.pose_coordinates(self.tip_pose(q) @ self._grasp_inv)

    def inverse_kinematics(self, target: np.ndarray, q_guess, tol: float = 1e-13,
                           iterations: int = 100) -> np.ndarray:
        """Joint angles putting the tip at ``target`` (4 x 4), by Newton steps on the tip
        frame's SE(3) error from ``q_guess`` (which picks the branch)."""
        pin = self.pin
        goal = pin.SE3(np.asarray(target, dtype=float))
        q = np.array(q_guess, dtype=float)
        for _ in range(iterations):
            pin.framesForwardKinematics(self.model, self.data, q)
            err = pin.log6(self.data.oMf[self.frame].actInv(goal)).vector
            if np.abs(err).max() < tol:
                return q
            J = pin.computeFrameJacobian(self.model, self.data, q, self.frame,
                                         pin.ReferenceFrame.LOCAL)
            q = q + np.linalg.lstsq(J, err, rcond=None)[0]
        raise RuntimeError(f"inverse kinematics did not converge (error {np.abs(err).max():.1e})")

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
