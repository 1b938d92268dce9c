"""Whether the box trajectory of a spatial cell can be followed, checked before a run.

The path is sampled every ``Limits.spacing`` seconds; at every sample each arm's joints come
from Newton inverse kinematics on its grasp (continued from the previous sample's joints, so
the branch of the cell's initial pose is kept), and the run is refused if the box leaves any
arm's reach (no solution), a joint leaves its URDF limits or jumps (a branch change), the
tool Jacobian ``J_ei`` (eq 11) comes near a singularity (smallest singular value or condition
number beyond :class:`Limits`), or the pitch nears +-pi/2, where the roll-pitch-yaw rate map
``E`` of the pose coordinates is singular (docs/spatial.md).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from coord_sim.errors import UnreachablePoseError


class TrajectoryInfeasible(ValueError):
    """The desired box trajectory leaves the cell's workspace or nears a singularity."""


@dataclass(frozen=True)
class Limits:
    """Thresholds of the check: ``sigma_min`` (smallest singular value of every ``J_ei``),
    ``condition`` (its largest condition number), ``pitch`` (largest |pitch|, rad),
    ``jump`` (largest joint change between samples, rad) and the sample ``spacing`` (s)."""

    sigma_min: float = 0.05
    condition: float = 100.0
    pitch: float = 1.2
    jump: float = 0.5
    spacing: float = 0.02


def check_trajectory(chain, trajectory, duration: float, limits: Limits = Limits()) -> dict:
    """Check ``trajectory`` (``t -> (x_od, x_od', x_od'')``) over ``[0, duration]`` on the
    arms of ``chain`` (a :class:`~coord_sim.spatial.pinocchio_chain.PinocchioChain`).
    Returns the worst values met (``sigma_min``, ``condition``, ``pitch`` and their times);
    raises :class:`TrajectoryInfeasible` naming the first violation."""
    times = np.linspace(0.0, duration, max(2, math.ceil(duration / limits.spacing) + 1))
    lower = [arm.model.lowerPositionLimit for arm in chain.arms]
    upper = [arm.model.upperPositionLimit for arm in chain.arms]
    worst = {"sigma_min": math.inf, "condition": 0.0, "pitch": 0.0}
    at = {"sigma_min": 0.0, "condition": 0.0, "pitch": 0.0}
    q_prev = None
    for t in times:
        x = np.asarray(trajectory(float(t))[0], dtype=float)
        where = f"at t = {t:.3f} s (box at {np.array2string(x, precision=3)})"
        if abs(x[4]) > limits.pitch:
            raise TrajectoryInfeasible(f"{where}: |pitch| {abs(x[4]):.3f} rad exceeds "
                                       f"{limits.pitch} rad (roll-pitch-yaw singular at pi/2)")
        try:
            q = chain.joint_positions(x, q_prev)
        except UnreachablePoseError:
            raise TrajectoryInfeasible(f"{where}: out of reach of the arms (inverse "
                                       "kinematics has no solution)") from None
        for i, (arm, qi) in enumerate(zip(chain.arms, q), start=1):
            if np.any(qi < lower[i - 1]) or np.any(qi > upper[i - 1]):
                raise TrajectoryInfeasible(f"{where}: arm {i} outside its joint limits")
            if q_prev is not None and np.abs(qi - q_prev[i - 1]).max() > limits.jump:
                raise TrajectoryInfeasible(
                    f"{where}: arm {i} changes inverse-kinematics branch (a joint moves "
                    f"{np.abs(qi - q_prev[i - 1]).max():.2f} rad in {limits.spacing} s)")
            s = np.linalg.svd(arm.jacobian(qi), compute_uv=False)
            if s[-1] < limits.sigma_min or s[0] / s[-1] > limits.condition:
                raise TrajectoryInfeasible(
                    f"{where}: arm {i} near a singularity (smallest singular value of J_e "
                    f"{s[-1]:.3g}, limit {limits.sigma_min}; condition number "
                    f"{s[0] / s[-1]:.3g}, limit {limits.condition})")
            for key, value in (("sigma_min", s[-1]), ("condition", s[0] / s[-1])):
                if (value < worst[key]) if key == "sigma_min" else (value > worst[key]):
                    worst[key], at[key] = float(value), float(t)
        if abs(x[4]) > worst["pitch"]:
            worst["pitch"], at["pitch"] = float(abs(x[4])), float(t)
        q_prev = q
    return {**worst, **{f"{k}_at_s": v for k, v in at.items()}, "samples": int(times.size),
            "limits": {"sigma_min": limits.sigma_min, "condition": limits.condition,
                       "pitch": limits.pitch, "jump": limits.jump, "spacing": limits.spacing}}
