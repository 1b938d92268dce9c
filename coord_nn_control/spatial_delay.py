"""Late commands on the spatial cell: the cases of :data:`coord_nn_control.spatial_loop.CASES`
with every command applied ``d`` ticks late, and with a fraction of the ticks starting a stall
of L ticks at random (L = 1: that answer one tick late), as a real-time graph applies them
(:class:`~coord_nn_control.late_commands.CommandLag`; docs/spatial.md, "Real time").

    python -m coord_nn_control.spatial_delay --out DIR [--case CASE ...] [--delay 0 1 2]
        [--late 0.2 0.5] [--stall L] [--duration S] [--seed N] [--gain NAME=VALUE ...]

writes ``DIR/delay.md`` (the table) and ``DIR/delay.json``: per case and lag the rms position
and roll-pitch-yaw errors over the second half of the run, their largest values, and how the
run ended (``ok``, or the hold that ended it). ``--gain`` replaces a field of
:class:`~coord_nn_control.spatial_loop.SpatialGains` (a number, or comma-separated numbers for
the per-coordinate ones), e.g. ``--gain gamma_G=400 --gain k_s=1`` for other gains.
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import fields, replace
from pathlib import Path

import numpy as np

from coord_nn_control.late_commands import CommandLag
from coord_nn_control.spatial_loop import CASES, SpatialGains, SpatialScenario, run


def parse_gain(text: str) -> tuple[str, float | tuple[float, ...]]:
    """``NAME=VALUE`` of a :class:`SpatialGains` field; ValueError otherwise."""
    name, _, value = text.partition("=")
    known = {f.name: f for f in fields(SpatialGains)}
    if name not in known or not value:
        raise ValueError(f"--gain {text!r}: NAME=VALUE with NAME one of {sorted(known)}")
    numbers = tuple(float(v) for v in value.split(","))
    if isinstance(getattr(SpatialGains(), name), tuple):
        return name, numbers if len(numbers) == 6 else numbers * 6
    return name, numbers[0]


def lags(delays: list[int], late: list[float], seed: int, stall: int = 1) -> list[CommandLag]:
    """Every command ``d`` ticks late for each delay, then each fraction of stalls at
    random."""
    return [CommandLag(d) for d in delays] + [CommandLag(0, p, seed, stall) for p in late]


def label(lag: CommandLag) -> str:
    if not lag.late_fraction:
        return f"d = {lag.delay}"
    return f"{lag.late_fraction:.0%} late" if lag.stall == 1 else \
        f"stalls of {lag.stall} at {lag.late_fraction:.0%}"


def measure(case: str, lag: CommandLag, scenario: SpatialScenario,
            duration: float) -> dict:
    """One run: rms and largest position (m) and rpy (rad) errors over the second half of
    ``duration``, the ticks that applied an older answer, and how it ended."""
    log = run(case, duration, scenario=scenario, lag=lag)
    e = log["x_d"] - log["x_o"]
    tail = log["t"] >= duration / 2.0
    pos, rpy = np.linalg.norm(e[:, :3], axis=1), np.linalg.norm(e[:, 3:], axis=1)

    def rms(v: np.ndarray) -> float:
        return float(np.sqrt(np.mean(v[tail] ** 2))) if tail.any() else float("nan")
    return {"case": case, "lag": label(lag), "delay": lag.delay,
            "late_fraction": lag.late_fraction, "seed": lag.seed, "stall": lag.stall,
            "rms_position_tail_m": rms(pos), "rms_rpy_tail_rad": rms(rpy),
            "max_position_m": float(pos.max()) if pos.size else float("nan"),
            "max_rpy_rad": float(rpy.max()) if rpy.size else float("nan"),
            "late_ticks": int(log["late_ticks"]), "steps": int(len(log["t"])),
            "status": ": ".join(log["error"].split(": ")[:2]) if log["error"] else
            ("interrupted" if log["interrupted"] else "ok")}


def table(rows: list[dict]) -> str:
    out = ["| case | lag | rms position tail (m) | rms rpy tail (rad) | max position (m) "
           "| late ticks | status |", "|---|---|---|---|---|---|---|"]
    out += [f"| {r['case']} | {r['lag']} | {r['rms_position_tail_m']:.2e} | "
            f"{r['rms_rpy_tail_rad']:.2e} | {r['max_position_m']:.2e} | "
            f"{r['late_ticks']} of {r['steps']} | {r['status']} |" for r in rows]
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--case", action="append", choices=sorted(CASES),
                    help="a case (repeatable; default: adaptive, non-adaptive, exact-model)")
    ap.add_argument("--delay", type=int, nargs="*", default=[0, 1, 2])
    ap.add_argument("--late", type=float, nargs="*", default=[0.2, 0.5])
    ap.add_argument("--stall", type=int, default=1,
                    help="ticks of each random stall (1: one answer one tick late)")
    ap.add_argument("--duration", type=float, default=2.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--gain", action="append", default=[], help="NAME=VALUE (repeatable)")
    args = ap.parse_args(argv)
    try:
        gains = replace(SpatialGains(), **dict(parse_gain(g) for g in args.gain))
        runs = lags(args.delay, args.late, args.seed, args.stall)
        if not (np.isfinite(args.duration) and args.duration > 0.0):
            raise ValueError(f"--duration {args.duration} must be a positive number")
    except ValueError as exc:
        print(f"spatial_delay: error: {exc}", file=sys.stderr)
        return 2
    scenario = SpatialScenario(gains=gains)
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for case in args.case or ("adaptive", "non-adaptive", "exact-model"):
        for lag in runs:
            rows.append(measure(case, lag, scenario, args.duration))
            print(table(rows[-1:]).splitlines()[-1], file=sys.stderr, flush=True)
    (args.out / "delay.md").write_text(table(rows))
    (args.out / "delay.json").write_text(json.dumps(
        {"duration_s": args.duration, "gains": gains.__dict__, "runs": rows}, indent=2) + "\n")
    print(table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
