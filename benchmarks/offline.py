"""Offline experiment: wall time of the Section 5 ``adaptive`` case in the sampled loop at
dt = 1 ms through ``coord_nn_control.experiment.run_case`` (10 s simulated; 2 s with
``--quick``), as real-time factor (simulated s per wall s) and as seconds per loop step. The
wall time is the loop's own (``RunLog.wall_time_s``: controller step, plant step and the
run log, which evaluates the true model at every step); the controller's weight fit before
the loop is reported separately.
"""
from __future__ import annotations

import time

from benchmarks import Figure, figure, section5

NAME = "offline"
DESCRIPTION = "Section 5 adaptive case offline (run_case), real-time factor"


def run(quick: bool) -> list[Figure]:
    from coord_nn_control.experiment import run_case
    duration, repeats = (2.0, 3) if quick else (10.0, 3)
    sim, ctrl = section5()
    rtf, per_step, setup = [], [], []
    for _ in range(repeats):
        start = time.perf_counter()
        log, summary = run_case("adaptive", sim, ctrl, duration=duration)
        total = time.perf_counter() - start
        if log.error or log.diverged_at is not None:
            raise RuntimeError(f"offline run failed: {log.error or log.diverged_at}")
        steps = len(log.t) - 1
        rtf.append(duration / log.wall_time_s)
        per_step.append(log.wall_time_s / steps)
        setup.append(total - log.wall_time_s)
    info = {"duration_s": duration, "dt": sim.time_step}
    return [figure(f"{NAME}.real_time_factor",
                   f"offline adaptive case, {duration:g} s at dt = 1 ms (simulated s / wall s)",
                   "x", rtf, **info),
            figure(f"{NAME}.loop_step", "  offline loop time per step", "us", per_step, 1e6,
                   **info),
            figure(f"{NAME}.setup", "  set-up before the loop (weight fit)", "s", setup,
                   **info)]
