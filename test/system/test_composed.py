"""The composed graph (coord_nn_control.composed): the launcher's ``--compose`` run under a
namespace equals the offline sampled-data loop as the two processes do, also with the recorder
a node of the composed process (``--recorder composed``), whose recording holds every state
and command published; and SIGINT ends both nodes of the one process in order (the
controller's shutdown checkpoint written, exit status 0)."""
import os
import signal

import pytest
import yaml
from rclpy.node import Node

from coord_nn_control.experiment import load_parameters
from coord_nn_control.launcher import case_parameter_file, main, start_node, stop_process
from coord_nn_control.parameter_file import DEFAULT_PARAMETER_FILE
from coord_nn_control.tools.recording import read_messages, summary
from msg_config import topics as T

from conftest import next_domain_id, offline_parity

UP_TIMEOUT = 120.0       # the controller fits its networks first, on loaded cores
NAMESPACE = "/composed"


STEPS = 300             # 0.3 s of 1 ms steps: states 0..300


def launch_composed(out, *options):
    os.environ["ROS_DOMAIN_ID"] = str(next_domain_id())
    try:
        assert main(["--compose", *options, "--namespace", NAMESPACE, "--case", "adaptive",
                     "--duration", str(STEPS / 1000), "--out", str(out)]) == 0
    finally:
        os.environ.pop("ROS_DOMAIN_ID")
    return out / "adaptive"


@pytest.fixture(scope="module")
def composed(tmp_path_factory):
    return launch_composed(tmp_path_factory.mktemp("composed"))


@pytest.fixture(scope="module")
def composed_recording(tmp_path_factory):
    """The same run with the recorder inside the composed process."""
    return launch_composed(tmp_path_factory.mktemp("composed_recording"), "--recorder",
                           "composed")


def test_composed_run_records_every_state_and_answer(composed):
    counts = {topic: t["count"] for topic, t in summary(composed / "run.mcap")["topics"].items()}
    for topic in ("joint_states", "arm2/wrench", "controller/diagnostics",
                  "arm1/effort_controller/commands", "arm2/effort_controller/commands"):
        assert counts[f"{NAMESPACE}/{topic}"] == 301, topic
    assert (composed / "composed.log").is_file()
    assert not (composed / "simulator.log").exists()


def test_composed_run_equals_the_offline_sampled_loop(composed):
    offline_parity(composed / "params.yaml", composed / "run.mcap", NAMESPACE)


def test_sigint_ends_both_composed_nodes(graph, monkeypatch, tmp_path):
    monkeypatch.setenv("ROS_DOMAIN_ID", str(graph.domain_id))
    sim, _ = load_parameters(DEFAULT_PARAMETER_FILE)
    params = case_parameter_file(DEFAULT_PARAMETER_FILE, "adaptive", sim, tmp_path, 60.0,
                                 "realtime")
    weights = tmp_path / "weights.npz"
    data = yaml.safe_load(params.read_text())
    data["controller"]["ros__parameters"]["weights_file"] = str(weights)
    params.write_text(yaml.safe_dump(data))
    probe = graph.add(Node("probe", context=graph.context))
    proc, log = start_node("composed", params, tmp_path)
    try:
        graph.spin_until(lambda: probe.count_publishers(T.CONTROLLER_DIAGNOSTICS) > 0
                         and probe.count_publishers(T.JOINT_STATES) > 0
                         or proc.poll() is not None, UP_TIMEOUT, "the composed graph")
        graph.spin_until(lambda: weights.exists() or proc.poll() is not None, UP_TIMEOUT,
                         "the first periodic checkpoint (the controller answers)")
        assert proc.poll() is None, (tmp_path / "composed.log").read_text()
        before = weights.stat().st_mtime_ns
        proc.send_signal(signal.SIGINT)
        code = proc.wait(timeout=30)
    finally:
        stop_process(proc)
        log.close()
    text = (tmp_path / "composed.log").read_text()
    assert code == 0, text
    assert "Traceback" not in text and "FATAL" not in text
    assert weights.stat().st_mtime_ns > before          # the controller's shutdown checkpoint


def test_recorder_inside_the_composed_process_records_what_was_published(composed_recording):
    stamps: dict[str, list[int]] = {}
    commands = {f"{NAMESPACE}/arm{i}/effort_controller/commands": [] for i in (1, 2)}
    answered = []
    log_times = []
    for topic, log_time, msg in read_messages(composed_recording / "run.mcap"):   # mcap_ros2
        log_times.append(log_time)
        if topic in commands:
            commands[topic].append(list(msg.data))
        elif topic == f"{NAMESPACE}/controller/diagnostics":
            t = next(d.stride for d in msg.layout.dim if d.label == "t")
            answered.append(T.to_nanoseconds(msg.data[t]))
        elif hasattr(msg, "header"):
            stamps.setdefault(topic, []).append(T.time_nanoseconds(msg.header.stamp))
    published = [k * 1_000_000 for k in range(STEPS + 1)]
    for topic in ("joint_states", "object/pose", "object/twist", "arm1/wrench", "arm2/wrench"):
        assert stamps[f"{NAMESPACE}/{topic}"] == published, topic
    assert answered == published                     # each state answered once, in order
    assert 0 <= min(log_times) and max(log_times) == published[-1]   # simulation time
    for topic, taus in commands.items():
        assert len(taus) == STEPS + 1 and all(len(tau) == 3 for tau in taus), topic
    log = (composed_recording / "composed.log").read_text()
    assert "Traceback" not in log and not (composed_recording / "simulator.log").exists()


def test_recorded_inside_equals_the_offline_sampled_loop(composed_recording):
    offline_parity(composed_recording / "params.yaml", composed_recording / "run.mcap",
                   NAMESPACE)


def test_the_recorder_inside_needs_the_composed_process(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["--recorder", "composed", "--case", "adaptive"])
    assert exit_.value.code == 2 and "--recorder composed needs --compose" in \
        capsys.readouterr().err


def test_the_composed_options_leave_the_ros_arguments_out(tmp_path):
    from pathlib import Path

    from coord_nn_control.composed import parse_args
    params = tmp_path / "p.yaml"
    params.write_text("/**:\n  ros__parameters: {use_sim_time: true}\n")
    assert parse_args(["--record", "run.mcap", "--ros-args", "-r", "__ns:=/a", "-p",
                       "x:=1"]).record == Path("run.mcap")
    assert parse_args(["--ros-args", "--params-file", str(params)]).record is None
