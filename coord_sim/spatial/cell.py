"""The spatial cell: m arms from one URDF, their base poses, the box and the grasps.

Pure data, shared by the MuJoCo plant and the Pinocchio model so that both build the same
scene. Poses are 4 x 4 homogeneous matrices. The box is a solid cuboid; its frame sits at the
centre of mass with the principal axes along the edges. Grasp ``i`` is the pose of arm i's tip
frame in the box frame (eq 12's constant offset); a grasp is rigid, so the tip frame stays at
that pose while the chain moves.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from coord_sim.spatial.urdf import UR5, rpy_matrix


def pose(position=(0.0, 0.0, 0.0), rpy=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Homogeneous transform from a position and URDF roll-pitch-yaw angles."""
    T = np.eye(4)
    T[:3, :3] = rpy_matrix(rpy)
    T[:3, 3] = position
    return T


@dataclass(frozen=True)
class Box:
    """A solid cuboid of ``mass`` (kg) and half edge lengths ``half`` (m)."""

    mass: float
    half: tuple[float, float, float]

    @property
    def inertia(self) -> np.ndarray:
        """Principal moments about the centre of mass, ``m / 3 (b^2 + c^2)`` etc. (kg m^2)."""
        a, b, c = (v * v for v in self.half)
        return self.mass / 3.0 * np.array([b + c, a + c, a + b])


@dataclass(frozen=True)
class SpatialCell:
    """m copies of one URDF arm (fixed bases) rigidly holding a :class:`Box`.

    ``urdf``: path relative to example-robot-data's robots/ (or absolute); ``tip``: the link
    whose frame is welded to the box; ``bases``: base poses in the world (m of them);
    ``grasps``: tip poses in the box frame; ``x_o0``: initial box pose (x, y, z, roll, pitch,
    yaw); ``q_guess``: joint angles (m, n) near the wanted inverse-kinematics branch;
    ``gravity``: m/s^2 along -z.
    """

    box: Box
    bases: tuple[np.ndarray, ...]
    grasps: tuple[np.ndarray, ...]
    x_o0: tuple[float, ...]
    q_guess: tuple[tuple[float, ...], ...]
    urdf: str = UR5
    tip: str = "tool0"
    gravity: float = 9.81

    @property
    def m(self) -> int:
        return len(self.bases)


#: Half edge lengths of the UR5 pair's box: 0.30 x 0.20 x 0.20 m.
BOX_HALF = (0.15, 0.10, 0.10)


def ur5_pair() -> SpatialCell:
    """Two UR5s facing each other along x, 1.4 m apart, holding a 3 kg box 0.35 m above the
    bases' plane by its two end faces; each tool's z axis points into the box."""
    return SpatialCell(
        box=Box(3.0, BOX_HALF),
        bases=(pose((-0.7, 0.0, 0.0)), pose((0.7, 0.0, 0.0), (0.0, 0.0, np.pi))),
        grasps=(pose((-BOX_HALF[0], 0.0, 0.0), (0.0, np.pi / 2, 0.0)),
                pose((BOX_HALF[0], 0.0, 0.0), (0.0, -np.pi / 2, 0.0))),
        x_o0=(0.0, 0.0, 0.35, 0.0, 0.0, 0.0),
        q_guess=((0.0, -1.0, 1.5, -0.5, 1.57, 0.0), (0.0, -1.0, 1.5, -0.5, 1.57, 0.0)),
    )
