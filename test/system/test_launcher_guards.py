"""The launcher's guards: a second launcher on the same ``--out`` is refused
(an exclusive lock, released with its process), and so is a graph in which foreign nodes
already publish on the launcher's topics or subscribe to its commands; each refusal is one line
naming the culprit and exit status 2, before any node starts."""
import os
import subprocess
import sys
from pathlib import Path

import pytest
import rclpy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from coord_nn_control.launcher import (LOCK_FILE, LaunchRefused, foreign_endpoints,
                                       lock_output, main)
from msg_config import topics as T

from conftest import Graph

ROOT = Path(__file__).resolve().parents[2]
#: Holds the lock of argv[1] as a launcher does, says so, and waits to be killed.
HOLDER = ("import sys, time; from pathlib import Path; "
          "from coord_nn_control.launcher import lock_output; "
          "lock = lock_output(Path(sys.argv[1])); print('locked', flush=True); time.sleep(600)")


#: The launcher's discovery wait where a test needs it to find the stray nodes: its default
#: (1 s) with room for a loaded machine, where discovery of a fresh participant takes longer.
DISCOVERY_WAIT = ["--discovery-wait", "3"]


def refusal(capsys, argv: list[str]) -> str:
    """The launcher's one-line refusal for ``argv`` (it must exit with status 2)."""
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("launcher: ") and "\n" not in err, err
    return err


def test_a_second_launcher_on_the_same_out_is_refused(tmp_path, capsys):
    holder = subprocess.Popen([sys.executable, "-c", HOLDER, str(tmp_path)], cwd=ROOT,
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        err = refusal(capsys, ["--case", "adaptive", "--out", str(tmp_path),
                               "--discovery-wait", "0"])
        assert f"another launcher (pid {holder.pid}) is writing to {tmp_path}" in err
        assert not (tmp_path / "adaptive").exists()
    finally:
        holder.kill()
        holder.wait()
    # the holder is gone: its lock file stays, its lock does not; held again here, it
    # refuses another process
    assert (tmp_path / LOCK_FILE).read_text().strip() == str(holder.pid)
    with lock_output(tmp_path):
        assert (tmp_path / LOCK_FILE).read_text().strip() == str(os.getpid())
        other = subprocess.run([sys.executable, "-c", HOLDER, str(tmp_path)], cwd=ROOT,
                               capture_output=True, text=True, timeout=60)
        assert other.returncode != 0
        assert f"LaunchRefused: another launcher (pid {os.getpid()})" in other.stderr


@pytest.fixture
def stray(monkeypatch):
    """A graph in a domain of its own, which the launcher of the test joins."""
    graph = Graph()
    monkeypatch.setenv("ROS_DOMAIN_ID", str(graph.domain_id))
    yield graph
    graph.close()


def test_a_stray_command_publisher_is_named_and_refused(stray, tmp_path, capsys):
    node = stray.add(rclpy.create_node("stray", context=stray.context))
    node.create_publisher(Float64MultiArray, T.command_topic(1), 10)
    err = refusal(capsys, ["--case", "adaptive", "--out", str(tmp_path), *DISCOVERY_WAIT])
    assert f"/stray publishes /{T.command_topic(1).lstrip('/')}" in err
    assert not (tmp_path / "adaptive").exists()
    lock_output(tmp_path).close()                     # the refusal released the lock


def test_a_second_simulator_and_a_command_listener_are_named(stray, tmp_path, capsys):
    sim = stray.add(rclpy.create_node("simulator", namespace="/lab", context=stray.context))
    sim.create_publisher(JointState, f"/{T.JOINT_STATES.lstrip('/')}", 10)
    listener = stray.add(rclpy.create_node("listener", context=stray.context))
    listener.create_subscription(Float64MultiArray, T.command_topic(2), lambda msg: None, 10)
    err = refusal(capsys, ["--case", "adaptive", "--out", str(tmp_path), *DISCOVERY_WAIT])
    assert f"/lab/simulator publishes /{T.JOINT_STATES.lstrip('/')}" in err
    assert f"/listener subscribes to /{T.command_topic(2).lstrip('/')}" in err


def test_nodes_of_other_namespaces_and_topics_do_not_count(stray):
    other = stray.add(rclpy.create_node("simulator", namespace="/pair2", context=stray.context))
    other.create_publisher(JointState, T.JOINT_STATES, 10)
    viewer = stray.add(rclpy.create_node("viewer", context=stray.context))
    viewer.create_subscription(JointState, T.JOINT_STATES, lambda msg: None, 10)
    states = f"/pair2/{T.JOINT_STATES.lstrip('/')}"
    stray.spin_until(lambda: viewer.get_publishers_info_by_topic(states), what="discovery")
    assert foreign_endpoints(viewer, 2, None) == []
    assert foreign_endpoints(viewer, 2, "/pair2") == [f"/pair2/simulator publishes {states}"]
