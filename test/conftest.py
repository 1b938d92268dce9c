"""Shared fixtures of the ROS graph tests: a dedicated rclpy Context (so a DDS domain of its own)
and one in-process executor per test, nodes added to it, helpers to spin it, and a clean
shutdown whose post-conditions are checked (launch_test style): every node destroyed, the
executor and the context shut down, no callback raised."""
import copy
import itertools
import os
import time

import pytest
import rclpy
from rclpy.context import Context
from rclpy.exceptions import InvalidHandle
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
# One BLAS thread in the test process and every process it starts (numpy is not imported
# yet): the tests' matrices are small, and OpenBLAS threads spinning for a core that the
# other processes of a test hold make the weight fit's factorisations many times slower.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
_DOMAINS = itertools.count()
_WARMUP = None


def pytest_sessionstart(session):
    """On a cold numba cache (a fresh clone), compile the kernels in the background, two at
    once, while pytest collects (test/numba_warmup.py); ``COORD_NUMBA_WARMUP=0`` leaves the
    compilation to the first tests that call each kernel, one after the other."""
    global _WARMUP
    if os.environ.get("COORD_NUMBA_WARMUP", "1") != "0":
        from numba_warmup import Warmup
        _WARMUP = Warmup()


def pytest_collection_finish(session):
    """The tests start with the warm-up done (none of them pays or races a compilation)."""
    if _WARMUP is not None and _WARMUP.parts:
        start = time.perf_counter()
        _WARMUP.wait()
        reporter = session.config.pluginmanager.get_plugin("terminalreporter")
        if reporter is not None:
            reporter.write_line(f"numba warm-up ({', '.join(_WARMUP.parts)}): waited "
                                f"{time.perf_counter() - start:.1f} s after collection")
            for failure in _WARMUP.failed:       # the tests then compile what is missing
                reporter.write_line(f"numba warm-up failed: {failure}")


#: The DDS domain ids the graphs of this run use, ``first:last`` (inclusive); give parallel
#: runs on one host disjoint ranges (``COORD_TEST_DOMAINS=0:49 pytest ...``).
DOMAIN_RANGE = tuple(int(v) for v in os.environ.get("COORD_TEST_DOMAINS", "100:199").split(":"))


def next_domain_id() -> int:
    """A DDS domain id unused by the other graphs of this process (and, by the process id,
    unlikely to be used by a parallel run in the same range)."""
    first, last = DOMAIN_RANGE
    return first + (7 * os.getpid() + next(_DOMAINS)) % (last - first + 1)


def overrides(values: dict) -> list[Parameter]:
    return [Parameter(k, value=v) for k, v in values.items()]


def is_destroyed(node) -> bool:
    """True once ``node.destroy_node()`` released its rcl handle."""
    try:
        with node.handle:
            return False
    except InvalidHandle:
        return True


class Graph:
    """A context, an executor and helpers to spin it. Exceptions raised by callbacks while
    spinning are recorded in ``errors`` (and re-raised)."""

    def __init__(self):
        self.domain_id = next_domain_id()
        self.context = Context()
        rclpy.init(context=self.context, domain_id=self.domain_id)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.nodes = []
        self.errors: list[BaseException] = []
        self.closed = False

    def add(self, node):
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def simulator(self, **values):
        from coord_sim.node import SimulatorNode
        return self.add(SimulatorNode(context=self.context, parameter_overrides=overrides(values)))

    def controller(self, node_name: str = "controller", **values):
        from coord_nn_control.node import ControllerNode
        return self.add(ControllerNode(node_name, context=self.context,
                                       parameter_overrides=overrides(values)))

    def spin_once(self, timeout_sec: float = 0.01) -> None:
        try:
            self.executor.spin_once(timeout_sec=timeout_sec)
        except Exception as exc:
            self.errors.append(exc)
            raise

    def spin_until(self, condition, timeout: float = 10.0, what: str = "condition") -> None:
        end = time.monotonic() + timeout
        while not condition():
            assert time.monotonic() < end, f"timed out waiting for {what}"
            self.spin_once()

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.spin_once()

    def wait_future(self, future, timeout: float = 10.0, what: str = "a response"):
        self.spin_until(future.done, timeout, what)
        return future.result()

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        self.executor.shutdown()
        for node in self.nodes:
            node.destroy_node()
        self.context.try_shutdown()

    def assert_clean_shutdown(self) -> None:
        """Post-shutdown checks: nothing raised, nothing left alive."""
        assert self.closed
        assert not self.errors, f"callbacks raised: {self.errors!r}"
        assert self.executor.get_nodes() == []
        assert all(is_destroyed(node) for node in self.nodes)
        assert not self.context.ok()


@pytest.fixture
def graph():
    g = Graph()
    yield g
    g.close()
    g.assert_clean_shutdown()


_BUILT: dict = {}


@pytest.fixture
def cached_controller_build(monkeypatch):
    """ControllerNode builds its core with a copy of one fitted per parameter set (the weight
    fit takes over a second; the copy is the same controller, bit for bit)."""
    import coord_nn_control.node as node_module
    real = node_module.build_controller

    def build(params, *args, **kwargs):
        key = (repr(sorted(params.as_dict().items())), args, tuple(sorted(kwargs.items())))
        if key not in _BUILT:
            _BUILT[key] = real(params, *args, **kwargs)
        return copy.deepcopy(_BUILT[key])

    monkeypatch.setattr(node_module, "build_controller", build)


#: The run arrays in which a graph recording must equal the offline sampled-data loop.
PARITY_KEYS = ("t", "x_o", "dx_o", "x_d", "tau", "F_I", "weight_norm")


def offline_parity(params_file, recording, namespace=None):
    """The recorded run of ``recording`` (the graph under ``namespace`` from ``params_file``)
    and the offline ``run_sampled`` of the same parameters, asserted equal to 1e-9 in every
    :data:`PARITY_KEYS` array; returns both."""
    import numpy as np
    from coord_nn_control.closed_loop import run_sampled
    from coord_nn_control.controller import build_controller
    from coord_nn_control.experiment import load_parameters
    from coord_nn_control.launcher import recorded_run
    from coord_nn_control.params import controller_params
    from coord_sim.params import build_chain

    sim, ctrl_overrides = load_parameters(params_file, namespace)
    graph = recorded_run(recording, sim, namespace)
    ctrl, _ = build_controller(controller_params(ctrl_overrides), sim)
    offline = run_sampled(build_chain(sim), ctrl, sim.initial_pose, sim.initial_velocity,
                          sim.duration).arrays()
    for key in PARITY_KEYS:
        np.testing.assert_allclose(graph[key], offline[key], rtol=0, atol=1e-9, err_msg=key)
    return graph, offline
