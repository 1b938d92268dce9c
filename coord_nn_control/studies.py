"""Parameter studies of the Section 5 system, each one command writing tables and plots:

    python -m coord_nn_control.studies nodes --out DIR [--nodes 50 200 500] [--duration S]
    python -m coord_nn_control.studies ki --out DIR [--ki 0 0.8 5 20] [--duration S]
    python -m coord_nn_control.studies drift --out DIR [--duration S] [--noise V] [--disturbance T]

``nodes``: the adaptive case against the number of nodes per network (the paper: 50 clearly
worse, 200 much better, more no further gain). ``ki``: the internal-force error against K_I for
the paper's law (33) and the sampled-data ``filtered`` law, in the sampled and the continuous
loop (the paper: the error shrinks like (I + K_I)^-1); it switches the torque guards off
(``torque_limit``, ``torque_rate_limit`` 0), which would otherwise saturate the paper law's
divergence. ``drift``: weight drift of the adaptive laws under measurement noise and a bounded
disturbance torque, for each ``adaptation_robustness`` option (:data:`DRIFT_OPTIONS`).

Bad input is found before any run (one line, exit status 2); SIGINT or SIGTERM stops the
study, which writes its table, JSON and figure of the runs so far (``interrupted`` in the
JSON) and exits 130.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from coord_nn_control.controller import Measurement, build_controller  # noqa: E402
from coord_nn_control.experiment import CASES, load_parameters, run_case  # noqa: E402
from coord_nn_control.inputs import (EXIT_INTERRUPTED, Interrupted, StopRequest,  # noqa: E402
                                     check_duration, check_run, fail, output_directory)
from coord_nn_control.params import controller_params  # noqa: E402
from msg_config.schema import ParameterError  # noqa: E402
from coord_nn_control.report import write_json  # noqa: E402
from coord_sim.integrate import zoh_step  # noqa: E402
from coord_sim.params import build_chain  # noqa: E402

#: The torque guards off: the K_I study measures the laws, not the guards.
NO_TORQUE_GUARDS = {"torque_limit": [0.0], "torque_rate_limit": [0.0]}


def _table(header: list[str], rows: list[list]) -> str:
    def cell(v) -> str:
        return f"{v:.4g}" if isinstance(v, float) else str(v)
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def nodes_study(out: Path, nodes: list[int], duration: float | None, params) -> str:
    sim, ctrl = load_parameters(params)
    rows, results, fig, ax = [], {}, *plt.subplots(figsize=(7, 3.8))
    try:
        for n in nodes:
            for case in ("adaptive", "non-adaptive"):
                print(f"nodes={n} {case}", file=sys.stderr, flush=True)
                log, s = run_case(case, sim, ctrl, duration=duration, progress=True,
                                  extra={"nodes_D": n, "nodes_C": n, "nodes_G": n})
                fit = s.get("fit", {})
                rows.append([n, case, s["status"], s.get("rms_e_xy_tail", np.nan),
                             s.get("rms_e_theta_tail", np.nan), s.get("max_e_xy", np.nan),
                             s.get("rms_de_xy_tail", np.nan),
                             fit.get("D", {}).get("val_rel_rms", float("nan")),
                             fit.get("C", {}).get("val_rel_rms", float("nan")),
                             fit.get("G", {}).get("val_rel_rms", float("nan")),
                             s["wall_time_s"]])
                results[f"{n}/{case}"] = {k: v for k, v in s.items()
                                          if not k.endswith("_parameters")}
                if case == "adaptive":
                    a = log.arrays()
                    err = a["x_d"] - a["x_o"]
                    ax.semilogy(a["t"], np.hypot(err[:, 0], err[:, 1]), lw=1,
                                label=f"{n} nodes")
                _stop_if_interrupted(s)
    except Interrupted:
        results["interrupted"] = True
    ax.set_xlabel("t (s)")
    ax.set_ylabel("|e_xy| (m)")
    ax.set_title("adaptive case: position error against nodes per network")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "nodes_error.png", dpi=110)
    plt.close(fig)
    write_json(out / "nodes.json", results)
    return _table(["nodes", "case", "status", "rms_e_xy_tail (m)", "rms_e_theta_tail (rad)",
                   "max_e_xy (m)", "rms_de_xy_tail (m/s)", "fit D rel", "fit C rel",
                   "fit G rel", "wall_s"], rows)


def _stop_if_interrupted(summary: dict) -> None:
    """End a study after a run that a signal stopped (its row is kept)."""
    if summary["status"] == "interrupted":
        raise Interrupted("SIGINT")


def ki_study(out: Path, gains: list[float], duration: float | None, params) -> str:
    sim, ctrl = load_parameters(params)
    rows, results = [], {}
    fig, ax = plt.subplots(figsize=(7, 4))
    try:
        for loop in ("sampled", "continuous"):
            for law in ("paper", "filtered"):
                tails = []
                for K_I in gains:
                    print(f"{loop} {law} K_I={K_I}", file=sys.stderr, flush=True)
                    _, s = run_case("adaptive", sim, ctrl, loop, duration, progress=True,
                                    extra={"K_I": [K_I], "internal_force_law": law,
                                           **NO_TORQUE_GUARDS})
                    diverged = s["diverged_at"] is not None
                    rows.append([loop, law, K_I, s.get("rms_e_I", np.nan),
                                 s.get("rms_e_I_tail", np.nan), s.get("max_e_I", np.nan),
                                 1.0 / (1.0 + K_I),
                                 f"diverged at {s['diverged_at']:.3f} s" if diverged
                                 else s["status"]])
                    results[f"{loop}/{law}/{K_I}"] = {k: v for k, v in s.items()
                                                      if not k.endswith("_parameters")}
                    tails.append(np.nan if diverged else s.get("rms_e_I_tail", np.nan))
                    _stop_if_interrupted(s)
                ax.loglog(1.0 + np.asarray(gains), tails,
                          "o-" if loop == "sampled" else "s--",
                          label=f"{'paper law (33)' if law == 'paper' else 'filtered law'}, "
                                f"{loop}")
    except Interrupted:
        results["interrupted"] = True
    ref = rows[0][4] if rows else 1.0
    k = 1.0 + np.asarray(gains)
    ax.loglog(k, ref / k, "k:", label="(1 + K_I)^-1")
    ax.set_xlabel("1 + K_I")
    ax.set_ylabel("rms |e_I| over the second half (N)")
    ax.set_title("internal-force error against K_I (diverged runs omitted)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "ki_error.png", dpi=110)
    plt.close(fig)
    write_json(out / "ki.json", results)
    return _table(["loop", "law", "K_I", "rms_e_I", "rms_e_I_tail", "max_e_I",
                   "(1+K_I)^-1", "note"], rows)


#: The drift study's options: each remedy with constants that act in its setting (small
#: networks, noise 0.01 on x_o', 3 N m disturbance; see drift_run).
DRIFT_OPTIONS: dict[str, dict] = {
    "none": {},
    "sigma": {"sigma": 0.2},
    "e_modification": {"e_modification_gain": 1.0},
    "projection": {"weight_bound": [0.5, 0.5, 10.0]},
    "dead_zone": {"dead_zone": 0.4},
}
#: Reduced cost: small networks and dt = 2 ms.
DRIFT_SETUP = {"nodes_D": 27, "nodes_C": 20, "nodes_G": 27, "time_step": 0.002}
#: Frequencies (Hz) of the disturbance torque on each joint (arms x joints).
DRIFT_FREQUENCIES = np.array([[0.37, 0.61, 0.89], [0.43, 0.71, 1.07]])


def drift_run(option: str, duration: float, sim, ctrl_overrides, noise: float = 0.01,
              disturbance: float = 3.0, seed: int = 1, sample: float = 0.5,
              extra: dict | None = None) -> dict:
    """The adaptive Section 5 loop with ``adaptation_robustness = option``: the controller
    sees x_o' plus Gaussian noise (standard deviation ``noise`` per component) and the plant
    gets ``disturbance * sin(2 pi f t + 1)`` N m on every joint on top of the command
    (f from :data:`DRIFT_FREQUENCIES`). Returns time series every ``sample`` s: the weight
    deviations ``|theta_F - theta0_F|`` per family, the total weight norm, the position error
    |e_xy| (m).

    The deviation, not the norm ``|theta|``, shows the drift: the initial fit dominates the
    norm and the drift is nearly orthogonal to it (``|theta|`` changes by 0.03 of 2534 while
    the deviation grows to 5 without a remedy)."""
    sim = sim.replace(time_step=DRIFT_SETUP["time_step"])
    chain = build_chain(sim)
    p = controller_params({**ctrl_overrides, **DRIFT_SETUP, "adaptation_robustness": option,
                           **DRIFT_OPTIONS[option], **(extra or {})})
    ctrl, _ = build_controller(p, sim)
    rng = np.random.default_rng(seed)
    w0, dt = ctrl.weights, ctrl.dt
    omega = 2 * np.pi * DRIFT_FREQUENCIES[:chain.m]
    s = chain.state(sim.initial_pose, sim.initial_velocity)
    F_e = chain.forward_dynamics(s, np.zeros((chain.m, chain.n))).F_e
    steps, every = int(round(duration / dt)), max(int(round(sample / dt)), 1)
    out_t, dev, norm, err, max_tau, sq, n_sq = [], [], [], [], 0.0, 0.0, 0
    for k in range(steps + 1):
        t = k * dt
        out = ctrl.step(Measurement(t, s.q, s.dq, F_e, s.x_o,
                                    s.dx_o + noise * rng.standard_normal(chain.n)))
        max_tau = max(max_tau, float(np.abs(out.tau).max()))
        if k >= steps // 2:
            sq, n_sq = sq + float(out.e_o[:2] @ out.e_o[:2]), n_sq + 1
        if k % every == 0:
            w = ctrl.weights
            out_t.append(t)
            dev.append([float(np.linalg.norm(a - b)) for a, b in
                        zip((w.D, w.C, w.G), (w0.D, w0.C, w0.G))])
            norm.append(w.norm())
            err.append(float(np.linalg.norm(out.e_o[:2])))
        if k == steps:
            break
        step = zoh_step(chain, s.x_o, s.dx_o, out.tau + disturbance * np.sin(omega * t + 1.0),
                        dt)
        s, F_e = step.state, step.dynamics.F_e
    return {"t": np.array(out_t), "dev": np.array(dev), "norm": np.array(norm),
            "e_xy": np.array(err), "max_abs_tau": max_tau,
            "rms_e_xy_second_half": float(np.sqrt(sq / max(n_sq, 1))),
            "faults": dict(ctrl.fault_status.counts), "parameters": DRIFT_OPTIONS[option]}


def drift_rate(t: np.ndarray, values: np.ndarray) -> float:
    """Slope of the least-squares line through ``values`` over the second half of ``t``."""
    half = t >= t[-1] / 2
    return float(np.polyfit(t[half], values[half], 1)[0])


def drift_study(out: Path, duration: float | None, params, noise: float,
                disturbance: float) -> str:
    sim, ctrl = load_parameters(params)
    T = 300.0 if duration is None else duration
    rows, results = [], {}
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7.5, 6.5), sharex=True)
    interrupted = False
    try:
        for option in DRIFT_OPTIONS:
            print(f"drift {option}: {T:g} s", file=sys.stderr, flush=True)
            r = drift_run(option, T, sim, ctrl, noise, disturbance)
            dc = np.hypot(r["dev"][:, 0], r["dev"][:, 1])
            total = np.linalg.norm(r["dev"], axis=1)
            rate = drift_rate(r["t"], dc)
            rows.append([option, ", ".join(f"{k}={v}" for k, v in r["parameters"].items()) or "-",
                         float(r["dev"][-1, 0]), float(r["dev"][-1, 1]), float(r["dev"][-1, 2]),
                         float(total.max()), rate, float(r["norm"][-1] - r["norm"][0]),
                         r["rms_e_xy_second_half"], r["max_abs_tau"]])
            results[option] = {"parameters": r["parameters"], "t": r["t"].tolist(),
                               "deviation_D_C_G": r["dev"].tolist(), "weight_norm": r["norm"].tolist(),
                               "drift_rate_DC": rate, "rms_e_xy_second_half": r["rms_e_xy_second_half"],
                               "max_abs_tau": r["max_abs_tau"], "faults": r["faults"]}
            ax1.plot(r["t"], dc, lw=1.2, label=option)
            ax2.plot(r["t"], total, lw=1.0, label=option)
    except Interrupted:              # the options that finished are kept
        interrupted = True
    ax1.set_ylabel("|theta - theta0|, D and C")
    ax1.set_title(f"weight drift: noise {noise} on x_o', {disturbance} N m disturbance")
    ax2.set_ylabel("|theta - theta0|, all")
    ax2.set_xlabel("t (s)")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
    ax1.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "drift.png", dpi=110)
    plt.close(fig)
    write_json(out / "drift.json", {"duration": T, "noise": noise, "disturbance": disturbance,
                                    "setup": DRIFT_SETUP, "options": results,
                                    "interrupted": interrupted})
    return _table(["option", "parameters", "dev D end", "dev C end", "dev G end",
                   "max dev total", "drift rate D+C (1/s)", "norm change", "rms_e_xy 2nd half (m)",
                   "max_abs_tau"], rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Section 5 parameter studies")
    ap.add_argument("study", choices=("nodes", "ki", "drift"))
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--params", help="ROS parameter YAML (default: the Section 5 file)")
    ap.add_argument("--duration", type=float, help="run length (s); default from the file "
                    "(drift: 300)")
    ap.add_argument("--nodes", type=int, nargs="+", default=[50, 200, 500])
    ap.add_argument("--ki", type=float, nargs="+", default=[0.0, 0.8, 5.0, 20.0])
    ap.add_argument("--noise", type=float, default=0.01,
                    help="drift: standard deviation of the noise on x_o'")
    ap.add_argument("--disturbance", type=float, default=3.0,
                    help="drift: amplitude of the disturbance torque per joint (N m)")
    args = ap.parse_args(argv)
    try:
        sim, ctrl = load_parameters(args.params)
        if args.study == "nodes":
            cases = {f"{n} nodes": {"nodes_D": n, "nodes_C": n, "nodes_G": n}
                     for n in args.nodes}
        elif args.study == "ki":
            cases = {f"K_I {k}": {"K_I": [k], **NO_TORQUE_GUARDS} for k in args.ki}
        else:
            cases = {option: {**DRIFT_SETUP, "adaptation_robustness": option, **extra}
                     for option, extra in DRIFT_OPTIONS.items()}
        check_run(sim, ctrl, {k: {**CASES["adaptive"], **v} for k, v in cases.items()},
                  args.duration)
        if args.study == "drift":
            check_duration(300.0 if args.duration is None else args.duration,
                           DRIFT_SETUP["time_step"], "--duration")
            for name in ("noise", "disturbance"):
                value = getattr(args, name)
                if not (np.isfinite(value) and value >= 0):
                    raise ParameterError(f"--{name}: {value} must be a finite number >= 0")
        output_directory(args.out)
    except ParameterError as exc:
        return fail("studies", exc)
    stop = StopRequest()
    try:
        if args.study == "nodes":
            table = nodes_study(args.out, args.nodes, args.duration, args.params)
        elif args.study == "ki":
            table = ki_study(args.out, args.ki, args.duration, args.params)
        else:
            table = drift_study(args.out, args.duration, args.params, args.noise,
                                args.disturbance)
    except Interrupted:                      # before the first run or while writing
        table = ""
    finally:
        stop.hold()
    if stop.requested:
        table += "\n(interrupted: the runs above are those that finished or were stopped)\n"
    (args.out / f"{args.study}.md").write_text(table)
    print(table)
    stop.restore()
    return EXIT_INTERRUPTED if stop.requested else 0


if __name__ == "__main__":
    sys.exit(main())
