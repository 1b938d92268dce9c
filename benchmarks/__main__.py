"""Run the benchmark suite, print a table and write JSON.

    python -m benchmarks [--quick] [--out FILE] [--only NAME ...] [--soak-seconds S]
                         [--docs PAGE]

``--quick`` runs every benchmark shorter (fewer sizes and repeats, shorter runs) and writes
to ``results/bench-quick.json`` unless ``--out`` says otherwise; the full suite (``make
bench``) writes ``results/bench.json``. ``--docs`` writes the run's machine, date and table
into the generated section of that page (``make bench``: docs/benchmarks.md;
:mod:`benchmarks.markdown`).
"""
from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import platform
import sys
import time
import traceback
from pathlib import Path

from benchmarks import MODULES, Figure

#: The issue's targets: (figure name, "<=" or ">=" or "<", value, text).
TARGETS = (
    ("controller_step.vectorised.n200", "<=", 20.0, "controller step at 200 nodes <= 20 us"),
    ("controller_step.speedup.n200", ">=", 5.0, "controller step >= 5x the per-element one"),
    ("offline.real_time_factor", ">=", 30.0, "offline 10 s adaptive case: real-time factor "
     ">= 30"),
    ("graph_lockstep.real_time_factor", ">=", 1.0, "lock-step, two processes: RTF >= 1"),
    ("graph_lockstep.composed.real_time_factor", ">=", 3.0, "lock-step, composed: RTF >= 3"),
    *((f"graph_realtime.{v}.r1000.latency_p99_ms", "<", 1.0,
       f"real time 1 kHz, {what}: latency p99 < 1 ms") for v, what in
      (("composed", "composed"), ("composed_recorded", "composed, recorder apart"),
       ("composed_recorder_inside", "composed, recorder inside"))),
    *((f"graph_realtime.{v}.r1000.miss_percent", "<", 0.1,
       f"real time 1 kHz, {what}: < 0.1 % misses") for v, what in
      (("composed", "composed"), ("composed_recorded", "composed, recorder apart"),
       ("composed_recorder_inside", "composed, recorder inside"))),
    ("graph_realtime.r500.miss_percent", "<", 1.0, "real time 500 Hz, two processes: < 1 % "
     "misses"),
    ("graph_realtime.r500.latency_p99_ms", "<", 2.0, "real time 500 Hz, two processes: "
     "latency p99 < 2 ms"),
    ("soak.miss_percent", "<", 0.1, "soak, composed 1 kHz: < 0.1 % misses"),
    ("soak.weight_norm_growth", "<=", 2.0, "soak: weight norm bounded (largest <= 2x first)"),
    ("soak.latched", "<", 0.5, "soak: no fault latched"),
)
#: Benchmarks run only when named (``--only``), not by the full suite.
ON_REQUEST = ("soak",)


def fmt(v: float) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if v == 0:
        return "0"
    a = abs(v)
    if a >= 1e5 or a < 1e-3:
        return f"{v:.3e}"
    return f"{v:.4g}" if a < 1000 else f"{v:.0f}"


def table(figures: list[Figure]) -> str:
    rows = [("name", "figure", "unit", "median", "spread (q1..q3)", "n")]
    for f in figures:
        rows.append((f.name, f.figure, f.unit, fmt(f.median), f"{fmt(f.q1)}..{fmt(f.q3)}",
                     str(f.n)))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def targets(figures: list[Figure]) -> list[dict]:
    by_name = {f.name: f for f in figures}
    out = []
    for name, op, value, text in TARGETS:
        f = by_name.get(name)
        if f is None:
            continue
        met = {"<=": f.median <= value, ">=": f.median >= value, "<": f.median < value}[op]
        out.append({"target": text, "figure": name, "median": f.median, "unit": f.unit,
                    "op": op, "value": value, "met": bool(met),
                    "missed_by": 0.0 if met else abs(f.median - value)})
    return out


def target_line(t: dict) -> str:
    """``met`` / ``NOT MET`` with the figure, and by how much a target is missed."""
    line = f"{'met    ' if t['met'] else 'NOT MET'}  {t['target']}: " \
        f"{fmt(t['median'])} {t['unit']}"
    if not t["met"] and t["value"]:
        line += (f" (missed by {fmt(t['missed_by'])} {t['unit']}, "
                 f"{100 * t['missed_by'] / abs(t['value']):.0f} % of the target)")
    return line


def revision() -> dict:
    """The commit measured and the files that differ from it."""
    import subprocess

    def git(*args):
        try:
            return subprocess.run(["git", *args], capture_output=True, text=True,
                                  timeout=10).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return ""
    commit = git("rev-parse", "HEAD")
    if not commit:                  # not a work tree, e.g. an exported snapshot
        return {"commit": os.environ.get("BENCH_REVISION", "unknown"), "subject": "",
                "changed": []}
    return {"commit": commit, "subject": git("log", "-1", "--format=%s"),
            "changed": git("status", "--short", "--untracked-files=no").splitlines()}


def machine() -> dict:
    import numpy
    import scipy
    cpu = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"platform": platform.platform(), "python": sys.version.split()[0],
            "numpy": numpy.__version__, "scipy": scipy.__version__, "cpu": cpu,
            "cpu_count": os.cpu_count(), "load_average": os.getloadavg(),
            "affinity": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
            else None}


def write(path: Path, report: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(report, indent=1, default=str))
    tmp.replace(path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="shorter runs, fewer repeats")
    ap.add_argument("--out", type=Path, help="JSON output (default results/bench.json, "
                    "results/bench-quick.json with --quick)")
    ap.add_argument("--only", nargs="+", choices=MODULES + ON_REQUEST, metavar="NAME",
                    help=f"run only these benchmarks: {', '.join(MODULES + ON_REQUEST)}")
    ap.add_argument("--soak-seconds", type=float, help="length of the soak (default 600 s)")
    ap.add_argument("--docs", type=Path, metavar="PAGE",
                    help="write the measured section of this page (docs/benchmarks.md)")
    args = ap.parse_args(argv)
    out = args.out or Path("results/bench-quick.json" if args.quick else "results/bench.json")
    names = [n for n in MODULES + ON_REQUEST if n in (args.only or MODULES)]
    figures: list[Figure] = []
    report = {"quick": args.quick, "argv": sys.argv[1:] if argv is None else argv,
              "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "machine": machine(),
              "revision": revision(),
              "benchmarks": {}}
    suite_start = time.perf_counter()
    failed = []
    for name in names:
        module = importlib.import_module(f"benchmarks.{name}")
        if name == "soak" and args.soak_seconds is not None:
            module.SECONDS = args.soak_seconds
        print(f"[bench] {name}: {module.DESCRIPTION} ...", file=sys.stderr, flush=True)
        start = time.perf_counter()
        try:
            result = module.run(args.quick)
            error = None
        except Exception as exc:                       # keep the others' results
            result, error = [], f"{type(exc).__name__}: {exc}"
            failed.append(name)
            traceback.print_exc()
        elapsed = time.perf_counter() - start
        figures += result
        report["benchmarks"][name] = {"description": module.DESCRIPTION,
                                      "elapsed_s": elapsed, "error": error,
                                      "figures": [f.as_dict() for f in result]}
        write(out, report)                              # a long run keeps what it has
        print(f"[bench] {name}: {'FAILED ' + error if error else 'done'} in {elapsed:.1f} s",
              file=sys.stderr, flush=True)
    report["elapsed_s"] = time.perf_counter() - suite_start
    report["load_average_end"] = os.getloadavg()
    report["targets"] = targets(figures)
    print(table(figures))
    write(out, report)
    if report["targets"]:
        print()
        for t in report["targets"]:
            print(target_line(t))
    if args.docs is not None:
        from benchmarks.markdown import update_docs
        update_docs(args.docs, report)
    print(f"\n{len(figures)} figures from {len(names)} benchmark(s) in "
          f"{report['elapsed_s']:.0f} s; JSON: {out}"
          + (f"; Markdown: {args.docs}" if args.docs is not None else ""))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
