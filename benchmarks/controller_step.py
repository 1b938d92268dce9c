"""Controller step (core, no ROS): seconds per ``AdaptiveController.step`` (full law and weight
update) for the Section 5 system (2 arms, 21 networks: 9 D, 9 C, 3 G) at 50, 200, 500 and 1000
nodes per network, and beside it in the same run the per-element ``ReferenceController`` at
the same sizes, with the ratio. Inputs: the measurements of the first 200 steps of the
sampled Section 5 loop, cycled. All controllers are built first; then their timed batches
are interleaved (round r: batch r of every controller), so a slow spell of the machine hits
every size and both implementations alike. Beside the median, the fastest batch: on a shared
machine the median follows the other processes' load, the fastest batch much less.
"""
from __future__ import annotations

import time

from benchmarks import STEP_CACHE, Figure, build, figure, multi_arm, ratio, \
    recorded_measurements, time_interleaved

NAME = "controller_step"
DESCRIPTION = "AdaptiveController.step and ReferenceController.step per call"
SIZES = (50, 200, 500, 1000)
QUICK_SIZES = (50, 200)


def repeats(quick: bool, nodes: int, reference: bool) -> tuple[int, int]:
    """(repeats, calls per repeat)."""
    if not reference:
        return (7, 100) if quick else (25, 200)
    if quick:
        return (5, 5)
    return (15, 20) if nodes <= 200 else (9, 5)


def measure(keys, quick: bool, with_reference: bool = True) -> dict:
    """Time the controllers (and their references) of ``keys`` = [(nodes per network, arms)]
    interleaved; results (also earlier ones) are kept in STEP_CACHE."""
    from benchmarks.reference_controller import ReferenceController
    todo = [k for k in keys if k not in STEP_CACHE
            or with_reference and STEP_CACHE[k]["reference"] is None]
    inputs_of: dict[int, list] = {}
    jobs, built = {}, {}
    for nodes, m in todo:
        if m not in inputs_of:
            sim, overrides = multi_arm(m)
            inputs_of[m] = [mz for mz, _ in recorded_measurements(sim, overrides)[0]]
        sim, overrides = multi_arm(m)
        start = time.perf_counter()
        ctrl, _ = build(sim, overrides, nodes_D=nodes, nodes_C=nodes, nodes_G=nodes)
        built[(nodes, m)] = (ctrl, time.perf_counter() - start)
        meas = inputs_of[m]
        jobs[("fast", nodes, m)] = (lambda i, c=ctrl, ms=meas: c.step(ms[i % len(ms)]),
                                    *repeats(quick, nodes, False))
        if with_reference:
            ref = ReferenceController(ctrl)
            jobs[("reference", nodes, m)] = (lambda i, c=ref, ms=meas: c.step(ms[i % len(ms)]),
                                             *repeats(quick, nodes, True))
    samples = time_interleaved(jobs, warmup=2) if jobs else {}
    for key in todo:
        ctrl, build_s = built[key]
        STEP_CACHE[key] = {"nodes": key[0], "m": key[1], "build_s": build_s,
                           "actual_nodes": [f.n_nodes for f in ctrl.estimator.families],
                           "fast": samples[("fast", *key)],
                           "reference": samples.get(("reference", *key))}
    return {k: STEP_CACHE[k] for k in keys}


def run(quick: bool) -> list[Figure]:
    sizes = QUICK_SIZES if quick else SIZES
    results = measure([(n, 2) for n in sizes], quick)
    out = []
    for nodes in sizes:
        r = results[(nodes, 2)]
        nodes_text = "/".join(map(str, r["actual_nodes"]))
        info = {"nodes_D_C_G": r["actual_nodes"], "build_s": r["build_s"]}
        fast = figure(f"{NAME}.vectorised.n{nodes}",
                      f"AdaptiveController.step, {nodes_text} nodes (D/C/G), 2 arms", "us",
                      r["fast"], 1e6, **info)
        slow = figure(f"{NAME}.reference.n{nodes}",
                      f"ReferenceController.step, {nodes_text} nodes (D/C/G), 2 arms", "us",
                      r["reference"], 1e6, **info)
        best = figure(f"{NAME}.vectorised_best.n{nodes}", "  its fastest batch (what the "
                      "machine gives when nothing else runs)", "us", [min(r["fast"])], 1e6)
        out += [fast, best, slow, ratio(f"{NAME}.speedup.n{nodes}",
                                        f"reference / vectorised at {nodes_text} nodes", slow,
                                        fast)]
    return out
