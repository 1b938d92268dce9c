"""Offline experiment runner: the Section 5 cases in closed loop, with figures and summaries.

    python -m coord_nn_control.experiment --case CASE [--case CASE ...] --out DIR
        [--params FILE] [--duration S] [--loop sampled|continuous]
        [--reference SEQUENCE.yaml [--path-figure FILE.png]]

``--case all`` runs every case. Writes ``DIR/CASE/*.png`` and ``DIR/CASE/summary.json``, and
``DIR/summary.json`` and ``DIR/comparison.md`` over the cases run. ``--reference`` runs a
sequence of trajectories, targets, holds and paper switches (docs/reference.md) in the sampled
loop and adds ``DIR/CASE/path.png`` (the path in the plane with the arms); ``--path-figure``
also saves the first case's path figure there. The whole desired path is checked up front: a
path an arm cannot follow refuses the run (one line on stderr, exit status 2).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, Mapping

from coord_nn_control.closed_loop import RunLog, run_continuous, run_sampled
from coord_nn_control.controller import build_controller
from coord_nn_control.params import CONTROLLER_PARAMS, controller_params
from coord_nn_control.reference_generator import ReferenceRejected, load_sequence
from coord_nn_control.report import (figures_of_merit, plot_path, write_case, write_comparison,
                                     write_json)
from coord_sim.params import SIM_PARAMS, build_chain, sim_params
from msg_config.parameter_file import DEFAULT_PARAMETER_FILE
from msg_config.schema import ParamSet, load_node_parameters

SIM_NAMES = {p.name for p in SIM_PARAMS}
CONTROLLER_NAMES = {p.name for p in CONTROLLER_PARAMS}

#: Controller overrides of each case (on top of the parameter file's controller section).
CASES: dict[str, dict[str, Any]] = {
    "adaptive": {},
    "non-adaptive": {"adapt": False},
    "exact-model": {"estimator": "model"},
    "nominal-model": {"estimator": "model"},
    "pd-gravity": {"estimator": "gravity"},
    "adaptive-zero": {"initial_weights": "zero"},
}
CASE_NOTES = {
    "adaptive": "Section 5.2: networks fitted to the nominal model, adaptation on",
    "non-adaptive": "Section 5.1: networks fitted to the nominal model, Gamma = 0",
    "exact-model": "the same law with the true D_M, C_M, G_M (the ideal)",
    "nominal-model": "the same law with the analytic nominal model (P^, m^_o, I^_o)",
    "pd-gravity": "PD (K_D r_o) plus the nominal G_M",
    "adaptive-zero": "adaptive from zero weights (no model knowledge)",
}


def load_parameters(path: str | Path | None = None,
                    namespace: str | None = None) -> tuple[ParamSet, dict[str, Any]]:
    """Simulator parameters and controller overrides of a ROS parameter file, for nodes under
    ``namespace`` if given (the nodes' own settings, such as the simulator's mode, are not the
    cores' and are left out)."""
    path = path or DEFAULT_PARAMETER_FILE
    sim = load_node_parameters(path, "simulator", namespace)
    ctrl = load_node_parameters(path, "controller", namespace)
    return sim_params({k: v for k, v in sim.items() if k in SIM_NAMES}), \
        {k: v for k, v in ctrl.items() if k in CONTROLLER_NAMES}


def run_case(case: str, sim: ParamSet, ctrl_overrides: Mapping[str, Any], loop: str = "sampled",
             duration: float | None = None, extra: Mapping[str, Any] | None = None,
             progress: bool = False, schedule=()) -> tuple[RunLog, dict[str, Any]]:
    """Run one case; returns its log and its summary (figures of merit and parameters).
    ``schedule``: reference items (sampled loop only). Raises ReferenceRejected when the
    desired path cannot be followed (checked before the loop)."""
    chain = build_chain(sim)
    p = controller_params({**ctrl_overrides, **CASES[case], **(extra or {})})
    ctrl, info = build_controller(p, sim, true_chain=chain if case == "exact-model" else None)
    T = sim.duration if duration is None else duration
    if loop == "sampled":
        log = run_sampled(chain, ctrl, sim.initial_pose, sim.initial_velocity, T, case,
                          progress, schedule)
    elif schedule:
        raise ValueError("a reference sequence needs the sampled loop")
    else:
        log = run_continuous(chain, ctrl, sim.initial_pose, sim.initial_velocity, T, case,
                             progress)
    summary = {"case": case, "note": CASE_NOTES[case], "loop": loop,
               **figures_of_merit(log.arrays()), "wall_time_s": log.wall_time_s,
               "diverged_at": log.diverged_at, "error": log.error,
               "reference_warnings": list(log.warnings), **info,
               "simulator_parameters": sim.as_dict(), "controller_parameters": p.as_dict()}
    return log, summary


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--case", action="append", required=True,
                    help=f"one of {', '.join(CASES)} or 'all' (repeatable)")
    ap.add_argument("--out", required=True, type=Path, help="output directory")
    ap.add_argument("--params", help="ROS parameter YAML (default: the Section 5 file)")
    ap.add_argument("--duration", type=float, help="override the run length (s)")
    ap.add_argument("--loop", choices=("sampled", "continuous"), default="sampled")
    ap.add_argument("--reference", type=Path, help="reference sequence YAML (docs/reference.md)")
    ap.add_argument("--path-figure", type=Path, help="with --reference: also save the first "
                    "case's path figure here")
    args = ap.parse_args(argv)
    cases = list(CASES) if "all" in args.case else args.case
    unknown = [c for c in cases if c not in CASES]
    if unknown:
        ap.error(f"unknown case(s) {unknown}; choose from {list(CASES)}")
    schedule, duration = (), args.duration
    if args.reference is not None:
        if args.loop != "sampled":
            ap.error("--reference runs in the sampled loop")
        try:
            schedule, seq_duration = load_sequence(args.reference)
        except (OSError, ValueError) as exc:
            print(f"error: {args.reference}: {exc}", file=sys.stderr)
            return 2
        duration = duration if duration is not None else seq_duration
    sim, ctrl = load_parameters(args.params)
    summaries = {}
    for case in cases:
        print(f"{case}: running {args.loop} loop", file=sys.stderr, flush=True)
        try:
            log, summary = run_case(case, sim, ctrl, args.loop, duration, progress=True,
                                    schedule=schedule)
        except ReferenceRejected as exc:
            print(f"error: {case}: the desired path cannot be followed: {exc}",
                  file=sys.stderr)
            return 2
        for warning in log.warnings:
            print(f"{case}: warning: {warning}", file=sys.stderr)
        arrays = log.arrays()
        write_case(args.out / case, arrays, summary, case)
        if schedule:
            marks = [it.args[0] for it in schedule if it.kind == "target"] + \
                [p for it in schedule if it.kind == "trajectory" for p in it.args[1]]
            chain = build_chain(sim)
            plot_path(arrays, chain, args.out / case / "path.png", f"{case}: reference "
                      f"{args.reference.name}", marks=[m[:2] for m in marks])
            summary["figures"].append("path.png")
            write_json(args.out / case / "summary.json", summary)
            if args.path_figure is not None and case == cases[0]:
                plot_path(arrays, chain, args.path_figure, f"{case}: reference "
                          f"{args.reference.name}", marks=[m[:2] for m in marks])
        summaries[case] = summary
        print(f"{case}: rms_e_o_tail={summary['rms_e_o_tail']:.3e} m, "
              f"rms_e_I={summary['rms_e_I']:.3e} N, wall {summary['wall_time_s']:.1f} s",
              file=sys.stderr, flush=True)
    print(write_comparison(args.out, summaries))
    return 0


if __name__ == "__main__":
    sys.exit(main())
