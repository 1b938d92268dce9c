"""The launcher with ``--scenario ur5-pair``: the case file gives both nodes the scenario, the
graph runs a case end to end and its summary from the recording equals the offline spatial
experiment's, and the simulator process runs the MuJoCo cell from that file in lock-step with a scripted torque
source."""
import json
import os

import numpy as np
import pytest
import yaml
from rclpy.node import Node

from coord_nn_control.experiment import load_parameters
from coord_nn_control.launcher import case_parameter_file, file_scenario, main, start_node, \
    stop_process
from coord_nn_control.parameter_file import SCENARIO_FILES
from coord_sim.spatial.cell import ur5_pair
from coord_sim.spatial.pinocchio_chain import PinocchioChain
from msg_config import topics as T
from msg_config.schema import ParameterError

from conftest import next_domain_id

UP_TIMEOUT = 60.0
#: Largest deviation of the launcher's summary from the offline one (for the report).
SUMMARY_PARITY: dict[str, float] = {}


def test_launcher_summary_equals_the_offline_experiment(tmp_path, capsys):
    """``--scenario ur5-pair --case adaptive --duration 0.2`` through the graph in lock-step:
    the summary has the offline experiment's keys and numbers (to 1e-9; times aside), the
    figures are written, both nodes got the scenario from the case file."""
    from coord_nn_control.spatial_experiment import check, run_case
    from coord_nn_control.spatial_loop import SpatialScenario
    case, duration = "adaptive", 0.2
    os.environ["ROS_DOMAIN_ID"] = str(next_domain_id())
    try:
        code = main(["--scenario", "ur5-pair", "--case", case, "--duration", str(duration),
                     "--out", str(tmp_path), "--discovery-wait", "0"])
    finally:
        os.environ.pop("ROS_DOMAIN_ID")
    assert code == 0, capsys.readouterr().err
    data = yaml.safe_load((tmp_path / case / "params.yaml").read_text())
    assert data["/**"]["ros__parameters"]["scenario"] == "ur5-pair"
    graph = json.loads((tmp_path / case / "summary.json").read_text())
    scenario = SpatialScenario()
    _, offline, _ = run_case(case, scenario, duration, check(scenario, duration))
    offline = json.loads(json.dumps(offline))
    assert set(offline) <= set(graph) and graph["loop"] == "ros-graph-lockstep"
    assert graph["status"] == offline["status"] == "ok"
    worst = {}
    for key, value in offline.items():
        if key in ("wall_time_s", "loop"):
            continue
        if isinstance(value, float):
            worst[key] = abs(graph[key] - value)
        else:
            assert graph[key] == value, key
    SUMMARY_PARITY.update(worst)
    print("summary parity (max abs deviation):", max(worst.values()), {
        k: (graph[k], offline[k]) for k in ("rms_e_xy", "rms_e_theta_tail", "max_abs_tau",
                                           "rms_e_I", "weight_norm_final")})
    assert max(worst.values()) <= 1e-9, worst
    assert offline["fit"]["C"]["val_rel_rms"] > 0 and graph["duration_s"] == offline["duration_s"]
    assert {"position.png", "model_norms.png"} <= set(graph["figures"])
    assert all((tmp_path / case / name).exists() for name in graph["figures"])
    for name in ("controller", "simulator"):
        assert "Traceback" not in (tmp_path / case / f"{name}.log").read_text()


def test_file_and_flag_must_agree(tmp_path, capsys):
    assert file_scenario(SCENARIO_FILES["ur5-pair"]).scenario == "ur5-pair"
    assert file_scenario(SCENARIO_FILES["planar"]).scenario == "planar"
    with pytest.raises(ParameterError, match="--scenario planar: .* sets scenario 'ur5-pair'"):
        file_scenario(SCENARIO_FILES["ur5-pair"], "planar")
    assert main(["--scenario", "planar", "--params", str(SCENARIO_FILES["ur5-pair"]),
                 "--out", str(tmp_path), "--discovery-wait", "0"]) == 2
    assert "sets scenario 'ur5-pair'" in capsys.readouterr().err


def test_simulator_process_runs_the_case_file(graph, monkeypatch, tmp_path):
    """The simulator as the launcher starts it, from the ur5-pair case file, commanded in
    lock-step by a probe (standing in for the controller): its joint states carry the 12
    URDF joints and it ends after the run's steps with exit status 0."""
    monkeypatch.setenv("ROS_DOMAIN_ID", str(graph.domain_id))
    base = SCENARIO_FILES["ur5-pair"]
    sim, _ = load_parameters(base)
    params = case_parameter_file(base, "adaptive", sim, tmp_path, 0.02, "lockstep",
                                 scenario="ur5-pair")
    states = []
    probe = graph.add(Node("controller", context=graph.context))
    probe.create_subscription(T.JOINT_STATE_TYPE, T.JOINT_STATES, states.append, T.STATE_QOS)
    for i in (1, 2):
        probe.create_subscription(T.WRENCH_TYPE, T.wrench_topic(i), lambda msg: None,
                                  T.STATE_QOS)
    commands = [probe.create_publisher(T.COMMAND_TYPE, T.command_topic(i), T.COMMAND_QOS)
                for i in (1, 2)]
    cell = ur5_pair()
    chain = PinocchioChain(cell)
    x0 = np.array(cell.x_o0)
    static = chain.static_torque(x0, chain.joint_positions(x0))
    proc, log = start_node("simulator", params, tmp_path)
    try:
        answered = 0
        while proc.poll() is None:
            graph.spin_until(lambda: len(states) > answered or proc.poll() is not None,
                             UP_TIMEOUT, f"state {answered}")
            if len(states) > answered:
                for pub, tau in zip(commands, static):
                    pub.publish(T.command_msg(tau))
                answered += 1
        code = proc.wait(timeout=30)
    finally:
        stop_process(proc)
        log.close()
    text = (tmp_path / "simulator.log").read_text()
    assert code == 0, text
    assert "Traceback" not in text
    assert len(states) == 21 and len(states[0].name) == 12
    assert states[-1].name[6] == "arm2_shoulder_pan_joint"
    assert np.array_equal(np.reshape(states[-1].effort, (2, 6)), static)
