"""Fill numba's cache of a fresh clone before the tests, on both cores.

The kernels are ``@njit(cache=True)``: the first call of each compiles it (a minute or more on
a 2-core machine) and writes it beside its module (``__pycache__/*.nbi``, ``*.nbc``), where
every later process of this tree loads it in a fraction of a second. In one test process the
first compilations run one after the other; here the plant's kernels and the controller's
step compile at the same time in two processes, then the fused loop (which calls both) in
one, while pytest collects. The calls are the ones the nodes and loops make (float arrays of
the shapes they use), so the entries are the ones the tests load; the tests themselves are
unchanged (a missing entry only means that a test compiles it, as without this module).

``python test/numba_warmup.py plant|controller|fused`` compiles one part.
"""
from __future__ import annotations

import os
import re
import subprocess
import sys
import threading
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: The compiled entry points the parts call, as (source file, function): the cache is warm when
#: each has an index newer than its source.
ENTRY_POINTS = {
    "plant": [("coord_sim/kernels.py", "zoh"), ("coord_sim/kernels.py", "sampled"),
              ("coord_sim/kernels.py", "rk4")],
    "controller": [("coord_nn_control/kernels.py", "control_step")],
    "fused": [("coord_nn_control/fused_loop.py", "_block")],
}
#: A small network (the compiled signatures do not depend on the node counts): a quick fit.
SMALL = {"nodes_D": 27, "nodes_C": 20, "nodes_G": 27}


def index_file(source: Path, function: str) -> Path | None:
    """Where numba's in-tree cache keeps the index of ``function`` of ``source``:
    ``__pycache__/<module>.<function>-<first line>.pyXY.nbi``, the first line being the one of
    the decorator (``co_firstlineno``); None if ``source`` has no such function."""
    lines = source.read_text().splitlines()
    for k, line in enumerate(lines):
        if re.match(rf"def {re.escape(function)}\(", line):
            while k > 0 and lines[k - 1].startswith("@"):
                k -= 1
            version = f"py{sys.version_info[0]}{sys.version_info[1]}{getattr(sys, 'abiflags', '')}"
            return source.parent / "__pycache__" / f"{source.stem}.{function}-{k + 1}.{version}.nbi"
    return None


def cold(part: str) -> bool:
    """Whether some entry point of ``part`` has no index written after its source changed."""
    for rel, function in ENTRY_POINTS[part]:
        source = ROOT / rel
        index = index_file(source, function)
        if index is None or not index.is_file() or \
                index.stat().st_mtime < source.stat().st_mtime:
            return True
    return False


def compile_part(part: str) -> None:
    import numpy as np
    from coord_sim.params import build_chain, sim_params
    sim = sim_params()
    chain = build_chain(sim)
    if part == "plant":
        from coord_sim.integrate import zoh_step
        state = chain.state(sim.initial_pose, sim.initial_velocity)
        tau = np.zeros((chain.m, chain.n))
        zoh_step(chain, state.x_o, state.dx_o, tau, sim.time_step)
        y = np.concatenate([state.x_o, state.dx_o])
        chain.sampled(y, tau)
        chain.rk4(y, tau, sim.time_step)
        return
    from coord_nn_control.controller import build_controller
    from coord_nn_control.params import controller_params
    ctrl, _ = build_controller(controller_params(SMALL), sim)
    if part == "controller":
        ctrl.warm_up()
    else:
        from coord_nn_control.fused_loop import run_fused
        run_fused(chain, ctrl, sim.initial_pose, sim.initial_velocity, 0.01)


class Warmup:
    """The parts a cold cache lacks, compiled in the background: ``plant`` and ``controller``
    at once, then ``fused``; :meth:`wait` blocks until they are done."""

    def __init__(self):
        self.parts = [part for part in ENTRY_POINTS if cold(part)]
        self.thread = None
        self.failed: list[str] = []
        if self.parts:
            self.thread = threading.Thread(target=self._run, daemon=True)
            self.thread.start()

    def _start(self, part: str) -> subprocess.Popen:
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(
            [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}
        return subprocess.Popen([sys.executable, str(Path(__file__)), part], cwd=ROOT, env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)

    def _run(self) -> None:
        first = [self._start(part) for part in ("plant", "controller") if part in self.parts]
        rest = [self._start("fused")] if "fused" in self.parts and not first else []
        for proc in first:
            self._check(proc)
        if "fused" in self.parts and first:
            rest = [self._start("fused")]
        for proc in rest:
            self._check(proc)

    def _check(self, proc: subprocess.Popen) -> None:
        _, err = proc.communicate()
        if proc.returncode != 0:
            self.failed.append(f"{proc.args[-1]}: exit {proc.returncode}: {err[-2000:]}")

    def wait(self) -> None:
        if self.thread is not None:
            self.thread.join()


if __name__ == "__main__":
    compile_part(sys.argv[1])
