"""Offline experiment runner: the Section 5 cases in closed loop, with figures and summaries.

    python -m coord_nn_control.experiment --case CASE [--case CASE ...] --out DIR
        [--params FILE] [--duration S] [--loop sampled|continuous]
        [--reference SEQUENCE.yaml [--path-figure FILE.png]]
    python -m coord_nn_control.experiment --scenario ur5-pair --case CASE --out DIR
        [--duration S] [--amplitude X Y Z ROLL PITCH YAW]

``--case all`` runs every case; the sampled loop runs in compiled blocks
(:mod:`coord_nn_control.fused_loop`). Writes ``DIR/CASE/*.png`` and
``DIR/CASE/summary.json``, and ``DIR/summary.json`` and ``DIR/comparison.md`` over the cases
run. ``--reference`` runs a
sequence of trajectories, targets, holds and paper switches (docs/reference.md) in the sampled
loop and adds ``DIR/CASE/path.png`` (the path in the plane with the arms); ``--path-figure``
also saves the first case's path figure there. Bad input (the parameter file, the sequence,
``--duration``, ``--out``) and a desired path an arm cannot follow are found before any run:
one line, exit status 2. SIGINT or SIGTERM stops the running case: the summaries and figures
of what ran are written (that case with ``status: interrupted``) and the exit status is 130.
``--scenario ur5-pair`` runs the same cases on the spatial cell
(:mod:`coord_nn_control.spatial_experiment`, docs/spatial.md); ``planar`` is the default.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, Callable, Mapping

from coord_nn_control.closed_loop import RunLog, run_continuous, run_sampled
from coord_nn_control.controller import build_controller
from coord_nn_control.fused_loop import SampledLog, run_fused
from coord_nn_control.inputs import (EXIT_INTERRUPTED, Interrupted, StopRequest, check_run, fail,
                                     output_directory)
from coord_nn_control.parameter_file import DEFAULT_PARAMETER_FILE, load_node_parameters
from coord_nn_control.params import CONTROLLER_PARAMS, controller_params
from coord_nn_control.reference_generator import ReferenceRejected, load_sequence
from coord_nn_control.report import (METRIC_DEFINITIONS, figures_of_merit, plot_path,
                                     case_line, run_status, safety_summary, write_case,
                                     write_comparison, write_json)
from coord_sim.params import SIM_PARAMS, build_chain, sim_params
from msg_config.schema import ParameterError, ParamSet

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
             progress: bool = False, schedule=(),
             fused: bool = True) -> tuple[RunLog | SampledLog, dict[str, Any]]:
    """Run one case; returns its log and its summary (figures of merit and parameters).
    ``schedule``: reference items (sampled loop only); ``fused``: the sampled loop in
    compiled blocks (:func:`~coord_nn_control.fused_loop.run_fused`), else the reference loop
    :func:`~coord_nn_control.closed_loop.run_sampled` (the same run). Raises ReferenceRejected
    when the desired path cannot be followed (checked before the loop)."""
    chain = build_chain(sim)
    p = controller_params({**ctrl_overrides, **CASES[case], **(extra or {})})
    ctrl, info = build_controller(p, sim, true_chain=chain if case == "exact-model" else None)
    T = sim.duration if duration is None else duration
    if loop == "sampled":
        log = (run_fused if fused else run_sampled)(
            chain, ctrl, sim.initial_pose, sim.initial_velocity, T, case, progress, schedule)
    elif schedule:
        raise ValueError("a reference sequence needs the sampled loop")
    else:
        log = run_continuous(chain, ctrl, sim.initial_pose, sim.initial_velocity, T, case,
                             progress)
    arrays = log.arrays()
    safety = safety_summary(arrays, log.first_fault())
    status = run_status(safety, log.interrupted,
                        log.diverged_at is not None or log.error is not None)
    summary = {"case": case, "note": CASE_NOTES[case], "loop": loop, "status": status,
               **safety, **figures_of_merit(arrays), "wall_time_s": log.wall_time_s,
               "diverged_at": log.diverged_at, "error": log.error,
               "reference_warnings": list(log.warnings),
               "metric_definitions": METRIC_DEFINITIONS, **info,
               "simulator_parameters": sim.as_dict(), "controller_parameters": p.as_dict()}
    return log, summary


def _path_figures(args, sim: ParamSet, schedule, arrays, summary: dict, first: bool) -> None:
    """The path in the plane with the arms (``path.png``, and ``--path-figure`` for the
    first case), marking the targets and waypoints of the sequence."""
    marks = [it.args[0] for it in schedule if it.kind == "target"] + \
        [p for it in schedule if it.kind == "trajectory" for p in it.args[1]]
    chain = build_chain(sim)
    title = f"{summary['case']}: reference {args.reference.name}"
    plot_path(arrays, chain, args.out / summary["case"] / "path.png", title,
              marks=[m[:2] for m in marks])
    summary["figures"].append("path.png")
    write_json(args.out / summary["case"] / "summary.json", summary)
    if args.path_figure is not None and first:
        plot_path(arrays, chain, args.path_figure, title, marks=[m[:2] for m in marks])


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
    ap.add_argument("--scenario", choices=("planar", "ur5-pair"), default="planar",
                    help="the planar Section 5 (default) or the spatial UR5 pair")
    ap.add_argument("--amplitude", type=float, nargs=6, metavar="A",
                    help="ur5-pair: the box trajectory's amplitude (x y z m, roll pitch yaw rad)")
    args = ap.parse_args(argv)
    cases = list(CASES) if "all" in args.case else args.case
    unknown = [c for c in cases if c not in CASES]
    if unknown:
        ap.error(f"unknown case(s) {unknown}; choose from {list(CASES)}")
    prog = "experiment"
    if args.scenario == "ur5-pair":
        from coord_nn_control import spatial_experiment
        return spatial_experiment.main(args, cases, prog)
    if args.amplitude is not None:
        return fail(prog, "--amplitude needs --scenario ur5-pair")
    schedule = ()
    try:
        sim, ctrl = load_parameters(args.params)
        duration = args.duration
        if args.reference is not None:
            if args.loop != "sampled":
                raise ParameterError("--reference runs in the sampled loop")
            try:
                schedule, seq_duration = load_sequence(args.reference)
            except (OSError, ValueError) as exc:
                raise ParameterError(f"{args.reference}: {exc}") from None
            duration = duration if duration is not None else seq_duration
        duration = check_run(sim, ctrl, {c: CASES[c] for c in cases}, duration)
        output_directory(args.out)
    except ParameterError as exc:
        return fail(prog, exc)
    def run_one(case: str):
        try:
            log, summary = run_case(case, sim, ctrl, args.loop, duration, progress=True,
                                    schedule=schedule)
        except ReferenceRejected as exc:
            raise ParameterError(f"{case}: the desired path cannot be followed: {exc}") from None
        return (log, summary), log.interrupted

    def write(case: str, result) -> dict:
        log, summary = result
        for warning in log.warnings:
            print(f"{case}: warning: {warning}", file=sys.stderr)
        arrays = log.arrays()
        write_case(args.out / case, arrays, summary, case)
        if schedule:
            _path_figures(args, sim, schedule, arrays, summary, case == cases[0])
        return summary
    return run_cases(prog, args.out, cases, f"{args.loop} loop", run_one, write)


def run_cases(prog: str, out: Path, cases: list[str], loop: str,
              run_one: Callable[[str], tuple[Any, bool]],
              write: Callable[[str, Any], dict]) -> int:
    """Run and write each case in turn (``run_one(case)`` gives its result and whether it
    was interrupted; ``write(case, result)`` writes it and gives its summary), a console
    line per case and the comparison of what ran. A ParameterError of a case ends the run
    with exit status 2; SIGINT or SIGTERM lets the running case's files be written, then
    ends it with 130."""
    stop = StopRequest()
    summaries: dict[str, dict] = {}
    try:
        for case in cases:
            print(f"{case}: running {loop}", file=sys.stderr, flush=True)
            try:
                result, interrupted = run_one(case)
            except ParameterError as exc:
                return fail(prog, exc)
            stop.hold()                      # the case's files are written whatever comes
            summary = summaries[case] = write(case, result)
            print(case_line(case, summary, f"rms_e_I={summary.get('rms_e_I', float('nan')):.3e} N",
                            f"wall {summary['wall_time_s']:.1f} s"),
                  file=sys.stderr, flush=True)
            if interrupted or stop.requested:
                raise Interrupted(stop.requested or "SIGINT")
            stop.raise_at_once = True
    except Interrupted:
        stop.hold()
        print(f"{prog}: interrupted; the summaries of what ran are in {out}",
              file=sys.stderr, flush=True)
    finally:
        print(write_comparison(out, summaries))
        stop.restore()
    return EXIT_INTERRUPTED if stop.requested else 0


if __name__ == "__main__":
    sys.exit(main())
