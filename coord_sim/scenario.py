"""The scenario parameters both nodes read: which plant (``planar``: the closed chain of
:mod:`coord_sim`; ``ur5-pair``: the MuJoCo cell of :mod:`coord_sim.spatial`) and the spatial
cell's description. No engine is imported here.

A spatial pose parameter holds ``(x, y, z, roll, pitch, yaw)`` per arm (m, then rad; URDF's
``R = Rz(yaw) Ry(pitch) Rx(roll)``), arm after arm; the number of arms is
``len(base_poses) / 6``. The defaults are :func:`coord_sim.spatial.cell.ur5_pair`'s.
"""
from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from coord_sim.spatial.cell import BOX_HALF, Box, SpatialCell, pose, ur5_pair
from coord_sim.spatial.urdf import UR5, movable_joints, urdf_path
from msg_config.schema import Param, ParamSet, Rule, Table

SCENARIOS = ("planar", "ur5-pair")


def _pose_lists(v: Mapping[str, Any]) -> str | None:
    bases, grasps = len(v["base_poses"]), len(v["grasp_poses"])
    if bases % 6 or bases < 12:
        return f"base_poses: {bases} values, expected 6 per arm for at least 2 arms"
    if grasps != bases:
        return f"grasp_poses: {grasps} values, expected 6 per arm ({bases // 6} arms)"
    return None


SCENARIO_PARAMS: Table = Table((
    Param("scenario", "planar", "the plant: 'planar' (the paper's planar closed chain, the "
          "physics parameters of Section 5) or 'ur5-pair' (two URDF arms welded to a box in "
          "3-D, MuJoCo, the parameters below)", choices=SCENARIOS, read_only=True),
    Param("urdf", UR5, "ur5-pair: the arms' URDF, relative to example-robot-data's robots/ "
          "directory or absolute", read_only=True),
    Param("tip_frame", "tool0", "ur5-pair: the URDF link (attached by a fixed joint) whose "
          "frame is welded to the box", read_only=True),
    Param("base_poses", [-0.7, 0.0, 0.0, 0.0, 0.0, 0.0, 0.7, 0.0, 0.0, 0.0, 0.0, math.pi],
          "ur5-pair: each arm's base in the world, (x, y, z, roll, pitch, yaw) per arm",
          read_only=True, unit="m, m, m, rad, rad, rad"),
    Param("grasp_poses", [-BOX_HALF[0], 0.0, 0.0, 0.0, math.pi / 2, 0.0,
                          BOX_HALF[0], 0.0, 0.0, 0.0, -math.pi / 2, 0.0],
          "ur5-pair: each arm's tip frame in the box frame, (x, y, z, roll, pitch, yaw) per "
          "arm", read_only=True, unit="m, m, m, rad, rad, rad"),
    Param("box_mass", 3.0, "ur5-pair: mass of the box (a solid cuboid)", low=1e-9,
          read_only=True, unit="kg"),
    Param("box_half_extents", list(BOX_HALF), "ur5-pair: half edge lengths of the box along "
          "its frame's axes", low=1e-9, lengths=(3,), read_only=True, unit="m"),
    Param("box_initial_pose", [0.0, 0.0, 0.35, 0.0, 0.0, 0.0], "ur5-pair: the box's initial "
          "pose coordinates x_o(0) = (x, y, z, roll, pitch, yaw) of its centre of mass, at "
          "rest", lengths=(6,), read_only=True, unit="m, m, m, rad, rad, rad"),
    Param("nominal_box_scale", 0.8, "ur5-pair, controller: its nominal model's box mass is "
          "box_mass times this (with nominal_link_scale 1: the exact model)", low=1e-9,
          read_only=True),
    Param("nominal_link_scale", 1.1, "ur5-pair, controller: its nominal model's link masses "
          "and inertias are the URDF's times this", low=1e-9, read_only=True),
), (Rule(("base_poses", "grasp_poses"), "`base_poses` and `grasp_poses` have 6 values per "
         "arm each, for the same m >= 2 arms", _pose_lists),))


def scenario_params(overrides: Mapping[str, Any] | None = None) -> ParamSet:
    """Validated scenario parameters: the defaults with ``overrides`` applied."""
    return ParamSet(SCENARIO_PARAMS, overrides)


def spatial_cell(p: ParamSet, gravity: float = 9.81) -> SpatialCell:
    """The :class:`SpatialCell` of scenario parameters ``p`` (joint guesses for the inverse
    kinematics: the UR5 pair's, arm 1's for every arm)."""
    bases = np.asarray(p.base_poses, dtype=float).reshape(-1, 6)
    grasps = np.asarray(p.grasp_poses, dtype=float).reshape(-1, 6)
    guess = ur5_pair().q_guess[0]
    return SpatialCell(
        box=Box(float(p.box_mass), tuple(float(v) for v in p.box_half_extents)),
        bases=tuple(pose(b[:3], b[3:]) for b in bases),
        grasps=tuple(pose(g[:3], g[3:]) for g in grasps),
        x_o0=tuple(float(v) for v in p.box_initial_pose),
        q_guess=(guess,) * len(bases), urdf=p.urdf, tip=p.tip_frame, gravity=float(gravity))


def joint_names(p: ParamSet) -> tuple[tuple[str, ...], ...] | None:
    """The default joint names of scenario parameters ``p``: None for planar (the interface's
    ``armI_jointJ``), else ``armI_<URDF joint>`` per arm, the URDF's movable joints in its
    order (the simulator's MuJoCo joints)."""
    if p.scenario == "planar":
        return None
    names = movable_joints(urdf_path(p.urdf).read_text())
    return tuple(tuple(f"arm{i}_{name}" for name in names)
                 for i in range(1, len(p.base_poses) // 6 + 1))
