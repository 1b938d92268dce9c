"""The spatial Section 5 behind ``python -m coord_nn_control.experiment --scenario ur5-pair``.

Each case of :data:`coord_nn_control.spatial_loop.CASES` runs the law on the MuJoCo UR5 pair
(:func:`coord_nn_control.spatial_loop.run`) with the settings of
:class:`~coord_nn_control.spatial_loop.SpatialScenario`; the box trajectory is checked first
(:func:`coord_nn_control.spatial_feasibility.check_trajectory`). The summaries carry the
planar experiment's keys (:func:`summary`); the figures are :func:`report.plot_run`'s with
six pose components and six wrench components per arm.
"""
from __future__ import annotations

import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from coord_nn_control.report import figures_of_merit, run_status, safety_summary
from coord_nn_control.spatial_loop import CASES, SpatialScenario, run

POSE_AXES = ("x (m)", "y (m)", "z (m)", "roll (rad)", "pitch (rad)", "yaw (rad)")
RATE_AXES = ("x' (m/s)", "y' (m/s)", "z' (m/s)", "roll' (rad/s)", "pitch' (rad/s)",
             "yaw' (rad/s)")
WRENCH_AXES = ("f_x", "f_y", "f_z", "n_x", "n_y", "n_z")

#: What the summary's tracking metrics mean for the box pose ``[p, phi]`` (same keys as
#: :data:`coord_nn_control.report.METRIC_DEFINITIONS`).
METRIC_DEFINITIONS = {
    "e_xy": "position error |p_d - p| of the box centre in 3-D, m",
    "e_theta": "orientation error |phi_d - phi| of the roll-pitch-yaw angles, rad",
    "de_xy": "velocity error |p_d' - p'|, m/s",
    "de_theta": "roll-pitch-yaw rate error |phi_d' - phi'|, rad/s",
    "e_o": "norm of the six pose errors: metres and radians added",
    "de_o": "norm of the six rate errors: m/s and rad/s added",
    "e_I": "internal-force error |P F_Id - F_I| over both wrists' wrenches, N and N m added",
    "tail": "the second half of the run (t >= duration / 2)",
}

#: The planar summary keys without a counterpart here, and why (written into every summary).
NOT_APPLICABLE = {
    "holds, hold_time_s, slowdown_time_s, rate_limit_hits": "a hold of the controller ends "
    "the spatial run (error); the log has no holds, slowdowns or rate limit (off)",
    "torque_clamps": "torque elements the controller clamped to the URDF's effort limits",
    "reference_warnings": "no reference sequences in the spatial scenario (empty)",
    "loop": "always the sampled loop (one law step per 1 ms hold)",
}


def cell_description(cell) -> dict[str, Any]:
    """The cell's settings for the summary (``simulator_parameters``)."""
    from coord_sim.spatial.mujoco_plant import Solver

    return {"urdf": cell.urdf, "tip": cell.tip, "bases": [b.tolist() for b in cell.bases],
            "grasps": [g.tolist() for g in cell.grasps], "box_mass": cell.box.mass,
            "box_half_edges": list(cell.box.half), "box_inertia": cell.box.inertia.tolist(),
            "initial_pose": list(cell.x_o0), "gravity": cell.gravity, "hold_s": 1e-3,
            "mujoco": asdict(Solver())}


def scenario_description(scenario: SpatialScenario) -> dict[str, Any]:
    """The law's settings for the summary (``controller_parameters``)."""
    out = asdict(scenario)
    out.pop("duration")
    return out


def check(scenario: SpatialScenario, duration: float) -> dict:
    """The feasibility report of the scenario's trajectory over ``duration`` s; raises
    :class:`~coord_nn_control.spatial_feasibility.TrajectoryInfeasible`."""
    from coord_nn_control.spatial_feasibility import check_trajectory
    from coord_sim.spatial.cell import ur5_pair
    from coord_sim.spatial.pinocchio_chain import PinocchioChain

    cell = ur5_pair()
    return check_trajectory(PinocchioChain(cell), scenario.trajectory(cell.x_o0), duration)


def arrays(log: dict[str, np.ndarray], m: int) -> dict[str, np.ndarray]:
    """The spatial log in the layout of :meth:`coord_nn_control.closed_loop.RunLog.arrays`."""
    k = len(log["t"])
    out = {key: log[key] for key in ("t", "x_o", "dx_o", "x_d", "dx_d", "weight_norm",
                                     "norms", "clamped")}
    out["tau"] = log["tau"].reshape(k, m, 6)
    out["F_I"] = log["F_I"].reshape(k, m, 6)
    out["e_I"] = (log["F_Id"] - log["F_I"]).reshape(k, m, 6)
    out["holding"], out["speed"] = np.zeros(k), np.ones(k)
    out["rate_limited"] = np.zeros(k)
    return out


class _Progress:
    def __init__(self, label: str):
        self.label, self.next = label, 0.1

    def __call__(self, k: int, steps: int) -> None:
        if k >= self.next * steps:
            print(f"  {self.label}: {int(round(100 * self.next))} %", file=sys.stderr,
                  flush=True)
            self.next += 0.1


def run_case(case: str, scenario: SpatialScenario, duration: float, feasibility: dict,
             progress: bool = False) -> tuple[dict[str, np.ndarray], dict[str, Any], bool]:
    """Run one case; returns its arrays, its summary and whether it was interrupted."""
    from coord_sim.spatial.cell import ur5_pair

    cell = ur5_pair()
    log = run(case, duration, cell, scenario, models=True,
              progress=_Progress(case) if progress else None)
    a = arrays(log, cell.m)
    summary = case_summary(case, a, cell, scenario, feasibility, log["fit_errors"],
                           float(log["seconds"]), log["error"], bool(log["interrupted"]))
    return a, summary, bool(log["interrupted"])


def case_summary(case: str, a: dict[str, np.ndarray], cell, scenario: SpatialScenario,
                 feasibility: dict, fit_errors, wall_time_s: float, error: str | None,
                 interrupted: bool, loop: str = "sampled") -> dict[str, Any]:
    """The summary of one case's arrays ``a`` (:func:`arrays`' layout) on ``cell``: the
    guards, the figures of merit, the settings; ``error`` (a hold that ended the run, or the
    plant's failure) makes it diverged at the last step."""
    diverged_at = float(a["t"][-1]) if error is not None and len(a["t"]) else None
    safety = safety_summary(a, None)
    safety["torque_clamps"] = int(a["clamped"].sum())
    status = run_status(safety, interrupted, error is not None)
    fit = {"fit": {k: {"val_rel_rms": float(v)} for k, v in zip("DCG", fit_errors)}} \
        if case in ("adaptive", "non-adaptive") else {}
    return {"case": case, "note": CASES[case], "scenario": "ur5-pair", "loop": loop,
            "status": status, **safety, **(figures_of_merit(a) if len(a["t"]) else {}),
            "wall_time_s": wall_time_s, "diverged_at": diverged_at,
            "error": error, "reference_warnings": [],
            "metric_definitions": METRIC_DEFINITIONS, "not_applicable": NOT_APPLICABLE,
            **fit, "feasibility": feasibility,
            "simulator_parameters": cell_description(cell),
            "controller_parameters": scenario_description(scenario)}


def write_case(out: Path, a: dict[str, np.ndarray], summary: dict[str, Any]) -> None:
    """The case's figures (:func:`report.plot_run` with the spatial labels) and summary."""
    from coord_nn_control.report import plot_run, write_json

    out.mkdir(parents=True, exist_ok=True)
    summary["figures"] = (plot_run(a, out, summary["case"], POSE_AXES, RATE_AXES, WRENCH_AXES)
                          if len(a["t"]) > 1 else [])
    write_json(out / "summary.json", summary)


def main(args, cases: list[str], prog: str = "experiment") -> int:
    """The ``--scenario ur5-pair`` run of the experiment CLI (its parsed ``args``): bad input
    and an infeasible trajectory end in one line and exit status 2, before any case runs;
    SIGINT or SIGTERM writes what ran and returns 130."""
    from coord_nn_control.experiment import run_cases
    from coord_nn_control.inputs import check_duration, fail, output_directory
    from coord_nn_control.spatial_feasibility import TrajectoryInfeasible
    from msg_config.schema import ParameterError

    try:
        for flag, given in (("--params", args.params is not None),
                            ("--reference", args.reference is not None),
                            ("--path-figure", args.path_figure is not None),
                            ("--loop continuous", args.loop != "sampled")):
            if given:
                raise ParameterError(f"{flag} is not available with --scenario ur5-pair")
        scenario = SpatialScenario()
        if args.amplitude is not None:
            if not all(np.isfinite(args.amplitude)):
                raise ParameterError(f"--amplitude: {args.amplitude} is not finite")
            scenario = SpatialScenario(amplitude=tuple(args.amplitude))
        duration = (check_duration(args.duration, 1e-3, "--duration")
                    if args.duration is not None else scenario.duration)
        try:
            feasibility = check(scenario, duration)
        except TrajectoryInfeasible as exc:
            raise ParameterError(f"the box trajectory cannot be followed: {exc}") from None
        output_directory(args.out)
    except ParameterError as exc:
        return fail(prog, exc)
    def write(case: str, result) -> dict:
        write_case(args.out / case, *result)
        return result[1]
    return run_cases(prog, args.out, cases, "the ur5-pair sampled loop",
                     lambda case: _split(run_case(case, scenario, duration, feasibility, True)),
                     write)


def _split(run: tuple) -> tuple[tuple, bool]:
    """``run_case``'s (arrays, summary, interrupted) as (result, interrupted)."""
    a, summary, interrupted = run
    return (a, summary), interrupted
