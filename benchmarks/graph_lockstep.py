"""ROS graph in lock-step: the Section 5 ``adaptive`` case through the launcher
(``coord_nn_control.launcher.main --case adaptive --duration T --out TMP``: simulator and
controller as processes, the launcher's recorder in this one; composed: ``--compose
--recorder composed``, both nodes and the recorder in one process, since a recorder in
another process can fall behind the composed graph on a loaded machine and lose messages),
10 s simulated (1 s with ``--quick``), the two variants interleaved. Figures
from its ``summary.json``: ``steps_per_second`` and ``real_time_factor`` (from the first state
to the simulator's exit), and the wall time with start-up.
"""
from __future__ import annotations

import contextlib
import json
import tempfile
from pathlib import Path

from benchmarks import Figure, figure, ros_environment

NAME = "graph_lockstep"
DESCRIPTION = "Section 5 adaptive case through the launcher (lock-step), two processes " \
              "and composed: steps/s and RTF"


def run(quick: bool) -> list[Figure]:
    from coord_nn_control.launcher import main as launcher
    env = ros_environment()
    duration, repeats = (1.0, 3) if quick else (10.0, 3)
    variants = {"": [], "composed.": ["--compose", "--recorder", "composed"]}
    samples = {prefix: ([], [], []) for prefix in variants}
    for _ in range(repeats):
        for prefix, extra in variants.items():
            with tempfile.TemporaryDirectory(prefix="bench_lockstep_") as tmp:
                with open(Path(tmp) / "launcher.log", "w") as log, \
                        contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
                    code = launcher(["--case", "adaptive", "--duration", str(duration),
                                     "--out", tmp, *extra])
                if code != 0:
                    raise RuntimeError(f"launcher exited with {code}: "
                                       f"{(Path(tmp) / 'launcher.log').read_text()[-2000:]}")
                summary = json.loads((Path(tmp) / "adaptive" / "summary.json").read_text())
            for x, key in zip(samples[prefix], ("steps_per_second", "real_time_factor",
                                                "wall_time_s")):
                x.append(summary[key])
    info = {"duration_s": duration, **env}
    out = []
    for prefix, (sps, rtf, wall) in samples.items():
        what = "composed (its recorder inside)" if prefix else "two processes"
        out += [figure(f"{NAME}.{prefix}steps_per_second", f"lock-step graph, {what}, "
                       f"{duration:g} s: steps per second", "1/s", sps, **info),
                figure(f"{NAME}.{prefix}real_time_factor", f"lock-step graph, {what}: "
                       "real-time factor", "x", rtf, **info),
                figure(f"{NAME}.{prefix}wall_time", "  wall time with start-up", "s", wall,
                       **info)]
    return out
