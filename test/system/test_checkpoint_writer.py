"""A checkpoint writer killed with SIGKILL while it saves in a loop leaves a whole checkpoint
(coord_nn_control.checkpoint: temporary file, fsync, rename). How the guard was checked: in
test/unit/test_checkpoint.py's module docstring."""
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from coord_nn_control import checkpoint as ck
from coord_nn_control.controller import build_controller
from coord_nn_control.params import controller_params
from coord_sim.params import sim_params

SMALL = {"nodes_D": 27, "nodes_C": 20, "nodes_G": 27, "initial_weights": "zero"}
ROOT = Path(__file__).resolve().parents[2]

WRITER = textwrap.dedent("""
    import sys
    import numpy as np
    from coord_nn_control import checkpoint as ck
    from coord_nn_control.controller import build_controller
    from coord_nn_control.estimators import Weights
    from coord_nn_control.params import controller_params
    from coord_sim.params import sim_params
    ctrl = build_controller(controller_params({small!r}), sim_params())[0]
    w0 = ctrl.estimator.initial
    base = [np.random.default_rng(0).normal(size=a.shape) for a in (w0.D, w0.C, w0.G)]
    k = 0
    while True:
        k += 1
        ck.save(sys.argv[1], ctrl.estimator, Weights(*(k * a for a in base)),
                extra={{"k": k, "pad": "x" * 4_000_000}})
        print(k, flush=True)
""")


@pytest.fixture(scope="module")
def ctrl():
    return build_controller(controller_params(SMALL), sim_params())[0]


def test_killed_writer_leaves_a_whole_checkpoint(ctrl, tmp_path):
    """A subprocess saves in a loop, printing each version it has saved, and is killed with
    SIGKILL at several moments after its second save: every time the checkpoint loads, its
    weights are those of the version its metadata names (k times the base weights), and that
    version is at least the last one the writer reported. The metadata carries 4 MB of
    padding so that a write takes long enough for the kills to land inside it. Temporary
    files of the killed write may remain; they are never read."""
    path = tmp_path / "w.npz"
    base = [np.random.default_rng(0).normal(size=a.shape) for a in
            (ctrl.estimator.initial.D, ctrl.estimator.initial.C, ctrl.estimator.initial.G)]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    versions = []
    for delay in (0.05, 0.11, 0.17, 0.23, 0.31, 0.37):
        proc = subprocess.Popen([sys.executable, "-c", WRITER.format(small=SMALL), str(path)],
                                stdout=subprocess.PIPE, env=env, cwd=tmp_path)
        saved = [int(proc.stdout.readline()) for _ in range(2)]   # blocks until it has saved
        assert saved == [1, 2]
        time.sleep(delay)                                         # into a later write
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        proc.stdout.close()
        weights, extra = ck.load(path, ctrl.estimator)
        k = extra["k"]
        for a, b in zip((weights.D, weights.C, weights.G), base):
            np.testing.assert_array_equal(a, k * b)
        assert k >= saved[-1]
        versions.append(k)
    assert max(versions) > 1                 # the kills did land while it kept saving
