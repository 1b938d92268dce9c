"""Several systems on one machine do not cross-talk: four simulator and
controller pairs run at once as processes in lock-step, in one DDS domain, each under a
namespace of its own (its ``/clock`` remapped too) with its own case and run length. Each
pair's recording holds only its own topics, equals its own offline run, and differs from the
others'; each controller served exactly its own simulator's steps."""
import itertools
import os
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from coord_nn_control.experiment import load_parameters
from coord_nn_control.launcher import case_parameter_file, graph_topics, run_graph, topic_name
from msg_config import topics as T
from coord_nn_control.parameter_file import DEFAULT_PARAMETER_FILE

from conftest import next_domain_id, offline_parity

#: namespace: (case, duration in s); the cases differ in the controller, the lengths in steps
PAIRS = {"/pair1": ("adaptive", 0.20), "/pair2": ("non-adaptive", 0.21),
         "/pair3": ("pd-gravity", 0.22), "/pair4": ("adaptive-zero", 0.23)}
M = 2
#: generous (eight processes start at once on a machine maybe loaded): only reached when
#: something is wrong
TIMEOUT = 240.0


@pytest.fixture(scope="module")
def pairs(tmp_path_factory):
    """The four pairs' parameter files and run_graph results, run at once."""
    out = tmp_path_factory.mktemp("namespaces")
    sim, _ = load_parameters(DEFAULT_PARAMETER_FILE)
    files = {}
    for ns, (case, duration) in PAIRS.items():
        (out / ns.strip("/")).mkdir()
        files[ns] = case_parameter_file(DEFAULT_PARAMETER_FILE, case, sim, out / ns.strip("/"),
                                        duration, "lockstep", ns)
    os.environ["ROS_DOMAIN_ID"] = str(next_domain_id())
    start = time.perf_counter()
    try:
        with ThreadPoolExecutor(len(PAIRS)) as pool:
            runs = {ns: pool.submit(run_graph, path, path.parent, M, TIMEOUT, ns)
                    for ns, path in files.items()}
            infos = {ns: run.result() for ns, run in runs.items()}
    finally:
        os.environ.pop("ROS_DOMAIN_ID")
    print(f"four pairs at once: {time.perf_counter() - start:.1f} s wall time")
    return files, infos


def test_each_recording_holds_only_its_own_graph(pairs):
    _, infos = pairs
    for ns, info in infos.items():
        assert info["exit_codes"] == {"simulator": 0, "controller": 0}, ns
        assert set(info["recording"]["topics"]) == {topic_name(t, ns) for t, _ in graph_topics(M)}


def test_each_controller_served_its_own_steps(pairs):
    files, infos = pairs
    for ns, info in infos.items():
        steps = round(PAIRS[ns][1] / load_parameters(files[ns], ns)[0].time_step) + 1
        counts = {t: c["count"] for t, c in info["recording"]["topics"].items()}
        for topic in (T.CONTROLLER_DIAGNOSTICS, T.command_topic(1), T.command_topic(2),
                      T.JOINT_STATES):
            assert counts[topic_name(topic, ns)] == steps, (ns, topic)
        assert counts[topic_name(T.CLOCK, ns)] > 0, ns      # depth 1: not every tick recorded


def test_each_pair_equals_its_own_offline_run_and_differs_from_the_others(pairs):
    files, _ = pairs
    runs = {ns: offline_parity(path, path.parent / "run.mcap", ns) for ns, path in files.items()}
    deviation = max(np.abs(graph[k] - offline[k]).max() for graph, offline in runs.values()
                    for k in ("x_o", "tau"))
    print(f"max deviation from the offline runs: {deviation:.1e}")
    for (a, (x, _)), (b, (y, _)) in itertools.combinations(runs.items(), 2):
        steps = min(len(x["t"]), len(y["t"]))
        assert np.abs(x["tau"][:steps] - y["tau"][:steps]).max() > 1e-3, (a, b)
