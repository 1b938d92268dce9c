"""SIGINT shuts each node down within 2 s: the simulator running in real
time, the simulator in lock-step waiting for a controller, and the controller waiting for a
simulator, each a process of its own, signalled once its publishers are visible; the time is
measured from the signal to the exit."""
import signal
import subprocess
import sys
import textwrap
import time

import pytest
from rclpy.node import Node

from coord_nn_control.experiment import load_parameters
from coord_nn_control.launcher import case_parameter_file, start_node, stop_process
from msg_config import topics as T
from coord_nn_control.parameter_file import DEFAULT_PARAMETER_FILE

SHUTDOWN_LIMIT = 2.0     # s, the requirement
NAMESPACE = "/shutdown"
UP_TIMEOUT = 120.0       # generous: the controller fits its networks first, on loaded cores

#: (node, simulator mode, a topic the node publishes once it is up)
CASES = [("simulator", "realtime", T.JOINT_STATES), ("simulator", "lockstep", T.JOINT_STATES),
         ("controller", "lockstep", T.CONTROLLER_DIAGNOSTICS)]


@pytest.mark.parametrize("name, mode, topic", CASES, ids=[f"{n}-{m}" for n, m, _ in CASES])
def test_sigint_stops_the_node_within_2_s(graph, monkeypatch, tmp_path, name, mode, topic):
    monkeypatch.setenv("ROS_DOMAIN_ID", str(graph.domain_id))
    sim, _ = load_parameters(DEFAULT_PARAMETER_FILE)
    params = case_parameter_file(DEFAULT_PARAMETER_FILE, "adaptive", sim, tmp_path, 60.0, mode,
                                 NAMESPACE)
    probe = graph.add(Node("probe", namespace=NAMESPACE, context=graph.context))
    proc, log = start_node(name, params, tmp_path, NAMESPACE)
    try:
        graph.spin_until(lambda: probe.count_publishers(topic) > 0 or proc.poll() is not None,
                         UP_TIMEOUT, f"the {name} to come up")
        assert proc.poll() is None, (tmp_path / f"{name}.log").read_text()
        start = time.perf_counter()
        proc.send_signal(signal.SIGINT)
        code = proc.wait(timeout=30)
        elapsed = time.perf_counter() - start
    finally:
        stop_process(proc)
        log.close()
    print(f"{name} ({mode}): exit {code} {elapsed:.3f} s after SIGINT")
    assert code == 0, (tmp_path / f"{name}.log").read_text()
    assert elapsed < SHUTDOWN_LIMIT


#: A node whose timer callback shuts the context down (as SIGINT's handler does) and then
#: publishes (RCLError: context invalid), or raises an error of its own while running.
CALLBACK_NODE = textwrap.dedent("""
    import sys
    import rclpy
    from rclpy.node import Node
    from std_msgs.msg import String
    from msg_config.node_main import run_node

    class Failing(Node):
        def __init__(self):
            super().__init__("failing")
            self.pub = self.create_publisher(String, "out", 1)
            self.create_timer(0.01, self.tick)

        def tick(self):
            if sys.argv[1] == "shutdown":
                rclpy.shutdown()
                self.pub.publish(String())
            raise RuntimeError("a bug in a callback")

    sys.exit(run_node("failing", Failing))
""")


@pytest.mark.parametrize("case, code", [("shutdown", 0), ("bug", 1)])
def test_a_callback_failing_on_the_shut_down_context_is_a_clean_exit(case, code):
    """SIGINT shut the context down inside a callback whose KeyboardInterrupt was swallowed
    (numba compiling): the callback's failure on the invalid context exits 0; a callback's
    own error while the context is up still fails the process."""
    done = subprocess.run([sys.executable, "-c", CALLBACK_NODE, case], capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == code, done.stderr
    assert ("a bug in a callback" in done.stderr) == (case == "bug")
