"""Soak of the composed graph: simulator and controller in one process
(:mod:`coord_nn_control.composed`) in real time at 1 kHz for 600 s of simulated time
(``python -m benchmarks --only soak [--soak-seconds S]``; not in ``make bench``; a graph that
falls behind real time takes longer on the wall clock), the
controller holding the object at its start pose as in :mod:`benchmarks.graph_realtime`,
observed by its probe: deadline misses, state-to-command latency (p99, worst), the composed
process's resident memory at the start and the end, the weight norm (bounded: its largest
value over its first) and whether the controller latched a fault.
"""
from __future__ import annotations

from benchmarks import Figure, figure, ros_environment
from benchmarks.graph_realtime import attempt

NAME = "soak"
DESCRIPTION = "composed graph in real time at 1 kHz for 600 s simulated: misses, worst latency, " \
              "RSS, weight norm, latch"
RATE = 1000.0
SECONDS = 600.0           #: simulated length (``--soak-seconds``)


def run(quick: bool) -> list[Figure]:
    env = ros_environment()
    r = attempt(RATE, SECONDS, tries=1, compose=True)
    info = {"duration_s": SECONDS, **env, "run": r}
    growth = r["norm_weights_max"] / r["norm_weights_first"]
    return [figure(f"{NAME}.miss_percent", f"soak, composed, {RATE:g} Hz, {SECONDS:g} s: "
                   "deadline misses", "%", [r["miss_percent"]], **info),
            figure(f"{NAME}.latency_p99_ms", "  state-to-command latency p99", "ms",
                   [r["latency_p99_ms"]]),
            figure(f"{NAME}.latency_max_ms", "  worst state-to-command latency", "ms",
                   [r["latency_max_ms"]]),
            figure(f"{NAME}.rss_start_mb", "  resident memory at the start", "MB",
                   [r["rss_start_mb"]]),
            figure(f"{NAME}.rss_end_mb", "  resident memory at the end", "MB",
                   [r["rss_end_mb"]]),
            figure(f"{NAME}.weight_norm_growth", "  weight norm, largest over first", "x",
                   [growth]),
            figure(f"{NAME}.latched", "  fault latched (diagnostics 'latched')", "",
                   [r["latched"]])]
