"""The simulator's parameter table (Section 5 defaults) and the closed chain it describes.

Per-arm lists hold the arms one after another; a list of one arm's length applies to every arm.
The number of arms m is ``len(arm_bases) / 2``.
"""
from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from coord_sim.arm import PAPER_P, Link, PaperArm, PhysicalArm
from coord_sim.closed_chain import ClosedChain
from coord_sim.errors import InvalidInputError
from coord_sim.rigid_object import Grasp, RigidObject
from msg_config.schema import Param, ParamSet

PHYSICAL_LINKS = (Link(2.0, 1.0, 0.5, 0.1667), Link(1.5, 1.0, 0.5, 0.125),
                  Link(0.5, 0.2, 0.1, 0.0017))

SIM_PARAMS: tuple[Param, ...] = (
    Param("arm_model", "paper", "arm dynamics: 'paper' (P vector of Section 5) or 'physical' "
          "(link masses, centres of mass, inertias)", choices=("paper", "physical"),
          read_only=True),
    Param("coriolis", "christoffel", "Coriolis matrix of the paper model: 'christoffel' "
          "(consistent with D) or 'printed' (Section 5 as printed, not energy-consistent)",
          choices=("christoffel", "printed"), read_only=True),
    Param("arm_bases", [-1.3, 0.0, 1.3, 0.0], "base (x, y) of each arm in world",
          read_only=True, unit="m"),
    Param("elbows", [-1.0, 1.0], "elbow branch of each arm: sign of q2 (-1 arm 1 and +1 arm 2 "
          "are both elbow-up)", low=-1.0, high=1.0, read_only=True),
    Param("link_lengths", [1.0, 1.0, 0.2], "link lengths l1, l2, l3 (one arm or every arm)",
          low=1e-6, read_only=True, unit="m"),
    Param("paper_p", PAPER_P.tolist(), "P = p1..p9 of Section 5 at g = 9.81 (one arm or every "
          "arm); p7..p9 scale with gravity", read_only=True),
    Param("link_masses", [k.mass for k in PHYSICAL_LINKS], "physical model: link masses",
          low=1e-9, read_only=True, unit="kg"),
    Param("link_coms", [k.com for k in PHYSICAL_LINKS], "physical model: centre of mass of each "
          "link from its joint", read_only=True, unit="m"),
    Param("link_inertias", [k.inertia for k in PHYSICAL_LINKS], "physical model: link inertia "
          "about its centre of mass", low=0.0, read_only=True, unit="kg m^2"),
    Param("object_mass", 5.0, "object mass m_o", low=1e-9, read_only=True, unit="kg"),
    Param("object_inertia", 1.0, "object inertia I_o about its centre", low=1e-9,
          read_only=True, unit="kg m^2"),
    Param("grasp_points", [-0.2, 0.0, 0.2, 0.0], "grasp point (x, y) of each arm in the object "
          "frame", read_only=True, unit="m"),
    Param("grasp_angles", [0.0, math.pi], "tip angle of each arm relative to the object",
          read_only=True, unit="rad"),
    Param("gravity", 9.81, "gravitational acceleration along -y", low=0.0,
          read_only=True, unit="m/s^2"),
    Param("initial_pose", [-0.30, 0.55, -0.06], "object pose x_o(0) = (x, y, theta)",
          lengths=(3,), read_only=True, unit="m, m, rad"),
    Param("initial_velocity", [0.0, 0.0, 0.0], "object velocity x_o'(0)", lengths=(3,),
          read_only=True, unit="m/s, m/s, rad/s"),
    Param("min_singular_value", 1e-3, "smallest singular value of J_e accepted before a state "
          "counts as singular", low=0.0, read_only=True),
    Param("time_step", 1e-3, "physics and control period dt", low=1e-6, high=0.1,
          read_only=True, unit="s"),
    Param("duration", 10.0, "run length", low=0.0, read_only=True, unit="s"),
)


def sim_params(overrides: Mapping[str, Any] | None = None) -> ParamSet:
    """Validated simulator parameters: Section 5 defaults with ``overrides`` applied."""
    return ParamSet(SIM_PARAMS, overrides)


def per_arm(p: ParamSet, name: str, width: int, m: int) -> np.ndarray:
    """``p[name]`` as an (m, width) array; a single arm's values are repeated."""
    values = np.asarray(p[name], dtype=float)
    if values.size == width:
        values = np.tile(values, m)
    if values.size != width * m:
        raise InvalidInputError(f"{name}: expected {width} or {width * m} values for {m} arms, "
                                f"got {values.size}")
    return values.reshape(m, width)


#: Joint angles q2, q3 at which the arms' inertia matrices are checked (D_i depends on them
#: only): every 10 degrees of the full turn.
INERTIA_GRID = np.linspace(-math.pi, math.pi, 37)


def check_inertia(arm, name: str) -> None:
    """Raise InvalidInputError unless ``arm``'s inertia matrix D_i(q) is positive definite at
    every (q2, q3) of :data:`INERTIA_GRID` (a planar arm's D_i does not depend on q1)."""
    grid = [(a, b) for a in INERTIA_GRID for b in INERTIA_GRID]
    smallest = np.linalg.eigvalsh(np.array([arm.inertia_matrix(np.array([0.0, a, b]))
                                            for a, b in grid]))[:, 0]
    k = int(np.argmin(smallest))
    worst = (float(smallest[k]), *grid[k])
    if not worst[0] > 0:
        raise InvalidInputError(f"{name}: the arm's inertia matrix D_i is not positive definite "
                                f"(smallest eigenvalue {worst[0]:.3g} at q2 = {worst[1]:.2f}, "
                                f"q3 = {worst[2]:.2f} rad): masses and inertias must be positive")


def check_paper_p(P: np.ndarray, name: str) -> None:
    """Raise InvalidInputError unless every arm's p1..p6 (inertia terms, kg m^2) are positive
    and D_i(q) of :class:`PaperArm` is positive definite over the joint space."""
    for i, row in enumerate(np.atleast_2d(P)):
        bad = [f"p{j + 1} = {v:g}" for j, v in enumerate(row[:6]) if not v > 0]
        if bad:
            raise InvalidInputError(f"{name} (arm {i + 1}): {', '.join(bad)}: the inertia "
                                    f"terms p1..p6 must be positive")
        check_inertia(PaperArm(row), f"{name} (arm {i + 1})")


def build_chain(p: ParamSet) -> ClosedChain:
    """The closed chain described by simulator parameters ``p``, after the physical checks:
    positive masses and inertias (every arm's D_i positive definite over the joint space),
    grasp points away from the object's centre."""
    bases = np.asarray(p.arm_bases, dtype=float)
    if bases.size < 4 or bases.size % 2:
        raise InvalidInputError(f"arm_bases: need (x, y) for at least 2 arms, got {bases.size}")
    m = bases.size // 2
    bases = bases.reshape(m, 2)
    elbows = per_arm(p, "elbows", 1, m)[:, 0]
    if not np.all(np.isin(elbows, (-1.0, 1.0))):
        raise InvalidInputError(f"elbows must be -1 or +1, got {elbows.tolist()}")
    lengths = per_arm(p, "link_lengths", 3, m)
    points = per_arm(p, "grasp_points", 2, m)
    angles = per_arm(p, "grasp_angles", 1, m)[:, 0]
    offsets = np.hypot(points[:, 0], points[:, 1])
    if not np.all(offsets > 0):
        raise InvalidInputError(f"grasp_points: arm {int(np.argmin(offsets)) + 1} grasps the "
                                f"object at its centre; every grasp offset must be positive")
    if p.arm_model == "paper":
        P = per_arm(p, "paper_p", 9, m)
        check_paper_p(P, "paper_p")
        arms = [PaperArm(P[i], lengths[i], bases[i], int(elbows[i]), p.gravity, p.coriolis)
                for i in range(m)]
    else:
        masses, coms, inertias = (per_arm(p, k, 3, m)
                                  for k in ("link_masses", "link_coms", "link_inertias"))
        if not np.all(inertias > 0):
            raise InvalidInputError(f"link_inertias: {inertias.ravel().tolist()}: every link "
                                    f"inertia must be positive")
        arms = [PhysicalArm([Link(masses[i, j], lengths[i, j], coms[i, j], inertias[i, j])
                             for j in range(3)], bases[i], int(elbows[i]), p.gravity)
                for i in range(m)]
        for i, arm in enumerate(arms):
            check_inertia(arm, f"arm {i + 1} (physical model)")
    obj = RigidObject(p.object_mass, p.object_inertia,
                      [Grasp(tuple(points[i]), float(angles[i])) for i in range(m)], p.gravity)
    return ClosedChain(arms, obj, p.min_singular_value)
