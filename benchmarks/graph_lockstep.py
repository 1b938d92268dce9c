"""ROS graph in lock-step: the Section 5 ``adaptive`` case through the launcher
(``coord_nn_control.launcher.main --case adaptive --duration T --out TMP``: simulator and
controller as processes, the launcher's recorder in this one), 10 s simulated (1 s with
``--quick``). Figures from its ``summary.json``: ``steps_per_second`` and ``real_time_factor``
(from the first state to the simulator's exit), and the wall time with start-up.
"""
from __future__ import annotations

import contextlib
import json
import tempfile
from pathlib import Path

from benchmarks import Figure, figure, ros_environment

NAME = "graph_lockstep"
DESCRIPTION = "Section 5 adaptive case through the launcher (lock-step), steps/s and RTF"


def run(quick: bool) -> list[Figure]:
    from coord_nn_control.launcher import main as launcher
    env = ros_environment()
    duration, repeats = (1.0, 3) if quick else (10.0, 3)
    sps, rtf, wall = [], [], []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory(prefix="bench_lockstep_") as tmp:
            with open(Path(tmp) / "launcher.log", "w") as log, \
                    contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
                code = launcher(["--case", "adaptive", "--duration", str(duration),
                                 "--out", tmp])
            if code != 0:
                raise RuntimeError(f"launcher exited with {code}: "
                                   f"{(Path(tmp) / 'launcher.log').read_text()[-2000:]}")
            summary = json.loads((Path(tmp) / "adaptive" / "summary.json").read_text())
        sps.append(summary["steps_per_second"])
        rtf.append(summary["real_time_factor"])
        wall.append(summary["wall_time_s"])
    info = {"duration_s": duration, **env}
    return [figure(f"{NAME}.steps_per_second", f"lock-step graph, {duration:g} s: steps per "
                   "second", "1/s", sps, **info),
            figure(f"{NAME}.real_time_factor", f"lock-step graph, {duration:g} s: real-time "
                   "factor", "x", rtf, **info),
            figure(f"{NAME}.wall_time", "  wall time with start-up", "s", wall, **info)]
