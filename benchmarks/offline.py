"""Offline experiment: wall time of the Section 5 ``adaptive`` case in the sampled loop at
dt = 1 ms through ``coord_nn_control.experiment.run_case`` (10 s simulated; 3 repeats with
``--quick``, 5 without), in the fused loop (``coord_nn_control.fused_loop``, the default) and
the reference loop (``run_sampled``) in the same run, repeats alternating, as real-time
factor (simulated s per wall s), seconds per loop step and their ratio. The wall time is the
loop's own (``wall_time_s``: controller step, plant step and the run log, which keeps the true
model at every step), and beside it the loop thread's CPU time (``cpu_time_s``; on a shared
machine less dependent on the load); the weight fit before the loop is reported separately.
"""
from __future__ import annotations

import time

from benchmarks import Figure, figure, ratio, section5

NAME = "offline"
DESCRIPTION = "Section 5 adaptive case offline (run_case), fused and reference loop, RTF"
DURATION = 10.0
WARM_UP = {"nodes_D": 27, "nodes_C": 20, "nodes_G": 27}


def run(quick: bool) -> list[Figure]:
    from coord_nn_control.experiment import run_case
    repeats = 3 if quick else 5
    sim, ctrl = section5()
    rtf, per_step, setup = {True: [], False: []}, {True: [], False: []}, []
    cpu_rtf = {True: [], False: []}
    # compile (or load from numba's cache) both loops' kernels first: small networks, same types
    for fused in (True, False):
        run_case("adaptive", sim, ctrl, duration=0.01, fused=fused, extra=WARM_UP)
    for _ in range(repeats):
        for fused in (True, False):
            start = time.perf_counter()
            log, _ = run_case("adaptive", sim, ctrl, duration=DURATION, fused=fused)
            total = time.perf_counter() - start
            if log.error or log.diverged_at is not None:
                raise RuntimeError(f"offline run failed: {log.error or log.diverged_at}")
            steps = len(log.t) - 1
            rtf[fused].append(DURATION / log.wall_time_s)
            cpu_rtf[fused].append(DURATION / log.cpu_time_s)
            per_step[fused].append(log.wall_time_s / steps)
            setup.append(total - log.wall_time_s)
    info = {"duration_s": DURATION, "dt": sim.time_step}
    fused_step = figure(f"{NAME}.loop_step", "  fused loop time per step", "us", per_step[True],
                        1e6, **info)
    ref_step = figure(f"{NAME}.reference.loop_step", "  reference loop time per step", "us",
                      per_step[False], 1e6, **info)
    return [figure(f"{NAME}.real_time_factor",
                   f"offline adaptive case, {DURATION:g} s at dt = 1 ms, fused loop "
                   "(simulated s / wall s)", "x", rtf[True], **info),
            fused_step,
            figure(f"{NAME}.reference.real_time_factor",
                   "  the same in the reference loop (run_sampled)", "x", rtf[False], **info),
            ref_step,
            ratio(f"{NAME}.speedup", "  reference / fused loop time per step", ref_step,
                  fused_step),
            figure(f"{NAME}.cpu_real_time_factor", "  fused loop, simulated s / CPU s of the "
                   "loop's thread", "x", cpu_rtf[True], **info),
            figure(f"{NAME}.reference.cpu_real_time_factor", "  reference loop, simulated s / "
                   "CPU s", "x", cpu_rtf[False], **info),
            figure(f"{NAME}.setup", "  set-up before the loop (weight fit)", "s", setup,
                   **info)]
