"""Parameter studies of the Section 5 system, each one command writing tables and plots:

    python -m coord_nn_control.studies nodes --out DIR [--nodes 50 200 500] [--duration S]
    python -m coord_nn_control.studies ki --out DIR [--ki 0 0.8 5 20] [--duration S]

``nodes``: the adaptive case against the number of nodes per network (the paper: 50 clearly
worse, 200 much better, more no further gain). ``ki``: the internal-force error against K_I for
the paper's law (33) and the sampled-data ``filtered`` law, in the sampled and the continuous
loop (the paper: the error shrinks like (I + K_I)^-1).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from coord_nn_control.experiment import load_parameters, run_case  # noqa: E402
from coord_nn_control.report import write_json  # noqa: E402


def _table(header: list[str], rows: list[list]) -> str:
    def cell(v) -> str:
        return f"{v:.4g}" if isinstance(v, float) else str(v)
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def nodes_study(out: Path, nodes: list[int], duration: float | None, params) -> str:
    sim, ctrl = load_parameters(params)
    rows, results, fig, ax = [], {}, *plt.subplots(figsize=(7, 3.8))
    for n in nodes:
        for case in ("adaptive", "non-adaptive"):
            print(f"nodes={n} {case}", file=sys.stderr, flush=True)
            log, s = run_case(case, sim, ctrl, duration=duration, progress=True,
                              extra={"nodes_D": n, "nodes_C": n, "nodes_G": n})
            fit = s.get("fit", {})
            rows.append([n, case, s["rms_e_o"], s["rms_e_o_tail"], s["rms_de_o_tail"],
                         s["max_e_o"], fit.get("D", {}).get("val_rel_rms", float("nan")),
                         fit.get("C", {}).get("val_rel_rms", float("nan")),
                         fit.get("G", {}).get("val_rel_rms", float("nan")), s["wall_time_s"]])
            results[f"{n}/{case}"] = {k: v for k, v in s.items()
                                      if not k.endswith("_parameters")}
            if case == "adaptive":
                a = log.arrays()
                ax.semilogy(a["t"], np.linalg.norm(a["x_d"] - a["x_o"], axis=1), lw=1,
                            label=f"{n} nodes")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("|e_o| (m)")
    ax.set_title("adaptive case: position error against nodes per network")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "nodes_error.png", dpi=110)
    plt.close(fig)
    write_json(out / "nodes.json", results)
    return _table(["nodes", "case", "rms_e_o", "rms_e_o_tail", "rms_de_o_tail", "max_e_o",
                   "fit D rel", "fit C rel", "fit G rel", "wall_s"], rows)


def ki_study(out: Path, gains: list[float], duration: float | None, params) -> str:
    sim, ctrl = load_parameters(params)
    rows, results = [], {}
    fig, ax = plt.subplots(figsize=(7, 4))
    for loop in ("sampled", "continuous"):
        for law in ("paper", "filtered"):
            tails = []
            for K_I in gains:
                print(f"{loop} {law} K_I={K_I}", file=sys.stderr, flush=True)
                _, s = run_case("adaptive", sim, ctrl, loop, duration, progress=True,
                                extra={"K_I": [K_I], "internal_force_law": law})
                diverged = s["diverged_at"] is not None
                rows.append([loop, law, K_I, s["rms_e_I"], s["rms_e_I_tail"], s["max_e_I"],
                             1.0 / (1.0 + K_I),
                             f"diverged at {s['diverged_at']:.3f} s" if diverged else ""])
                results[f"{loop}/{law}/{K_I}"] = {k: v for k, v in s.items()
                                                  if not k.endswith("_parameters")}
                tails.append(np.nan if diverged else s["rms_e_I_tail"])
            ax.loglog(1.0 + np.asarray(gains), tails, "o-" if loop == "sampled" else "s--",
                      label=f"{'paper law (33)' if law == 'paper' else 'filtered law'}, {loop}")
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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Section 5 parameter studies")
    ap.add_argument("study", choices=("nodes", "ki"))
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--params", help="ROS parameter YAML (default: the Section 5 file)")
    ap.add_argument("--duration", type=float, help="run length (s); default from the file")
    ap.add_argument("--nodes", type=int, nargs="+", default=[50, 200, 500])
    ap.add_argument("--ki", type=float, nargs="+", default=[0.0, 0.8, 5.0, 20.0])
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.study == "nodes":
        table = nodes_study(args.out, args.nodes, args.duration, args.params)
    else:
        table = ki_study(args.out, args.ki, args.duration, args.params)
    (args.out / f"{args.study}.md").write_text(table)
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
