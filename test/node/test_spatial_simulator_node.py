"""The simulator node with the MuJoCo backend (``scenario: ur5-pair``) in a real ROS graph:
its messages, the rejection of wrong commands, and lock-step parity with the offline
MujocoPlant stepped with the same torques."""
import math
from collections import defaultdict

import numpy as np
import pytest
from rclpy.context import Context
from rclpy.node import Node

from coord_sim.spatial.cell import ur5_pair
from coord_sim.spatial.mujoco_plant import MujocoPlant
from coord_sim.spatial.pinocchio_chain import PinocchioChain
from msg_config import topics as T
from msg_config.schema import ParameterError

URDF_JOINTS = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
               "wrist_2_joint", "wrist_3_joint")
NAMES = tuple(tuple(f"arm{i}_{j}" for j in URDF_JOINTS) for i in (1, 2))
SENSORS = [T.JOINT_STATES, T.OBJECT_POSE, T.OBJECT_TWIST, T.wrench_topic(1), T.wrench_topic(2)]
#: Largest deviation from the offline plant the parity test found (for the report).
PARITY: dict[str, float] = {}


class Probe(Node):
    """Records the simulator's topics and publishes arm commands."""

    def __init__(self, context: Context):
        super().__init__("probe", context=context)
        self.msgs = defaultdict(list)
        for msg_type, topic, qos in [
                (T.JOINT_STATE_TYPE, T.JOINT_STATES, T.STATE_QOS),
                (T.POSE_TYPE, T.OBJECT_POSE, T.STATE_QOS),
                (T.TWIST_TYPE, T.OBJECT_TWIST, T.STATE_QOS),
                (T.WRENCH_TYPE, T.wrench_topic(1), T.STATE_QOS),
                (T.WRENCH_TYPE, T.wrench_topic(2), T.STATE_QOS),
                (T.CLOCK_TYPE, T.CLOCK, T.CLOCK_QOS),
                (T.MARKER_TYPE, T.MARKERS, T.STATE_QOS),
                (T.STATUS_TYPE, T.SIMULATOR_STATUS, T.STATUS_QOS)]:
            self.create_subscription(msg_type, topic,
                                     lambda msg, topic=topic: self.msgs[topic].append(msg), qos)
        self.commands = [self.create_publisher(T.COMMAND_TYPE, T.command_topic(i),
                                               T.COMMAND_QOS) for i in (1, 2)]

    def send(self, arm: int, tau) -> None:
        self.commands[arm - 1].publish(T.command_msg(tau))

    def send_all(self, tau) -> None:
        for arm, tau_i in enumerate(tau, 1):
            self.send(arm, tau_i)

    def has_state(self, k: int) -> bool:
        return all(len(self.msgs[t]) > k and
                   T.time_nanoseconds(self.msgs[t][k].header.stamp) == k * 1_000_000
                   for t in SENSORS)

    def events(self, event: str) -> list[dict]:
        fields = (T.status_fields(m) for m in self.msgs[T.SIMULATOR_STATUS])
        return [f for f in fields if f["event"] == event]


def offline_plant():
    """The offline plant as coord_nn_control.spatial_loop.run builds and starts it."""
    cell = ur5_pair()
    chain = PinocchioChain(cell)
    x0 = np.array(cell.x_o0)
    plant = MujocoPlant(cell)
    q0 = chain.joint_positions(x0)
    plant.reset(q0, x0)
    return plant, chain.static_torque(x0, q0)


def start(graph, **overrides):
    probe = graph.add(Probe(graph.context))
    sim = graph.simulator(scenario="ur5-pair", command_authority="probe", **overrides)
    graph.spin_until(lambda: all(p.get_subscription_count() for p in probe.commands),
                     what="command publishers matched")
    graph.spin_until(lambda: probe.has_state(0), what="state 0")
    return probe, sim


def published(probe, k: int):
    """State k as received: q, dq, effort (2, 6), position, quaternion, twist, wrenches."""
    q, dq, effort = T.joint_state_arrays(probe.msgs[T.JOINT_STATES][k], NAMES)
    position, quat = T.pose3_arrays(probe.msgs[T.OBJECT_POSE][k])
    twist = T.twist6_array(probe.msgs[T.OBJECT_TWIST][k])
    F = np.array([T.wrench6_array(probe.msgs[T.wrench_topic(i)][k]) for i in (1, 2)])
    return q, dq, effort, position, quat, twist, F


def plant_state(plant):
    d = plant.data
    w, x, y, z = d.xquat[plant.box_body]
    v, R = d.qvel[plant.box_dofs:plant.box_dofs + 6], d.xmat[plant.box_body].reshape(3, 3)
    return (plant.q, plant.dq, d.xpos[plant.box_body], np.array([x, y, z, w]),
            np.concatenate([v[:3], R @ v[3:]]), plant.wrenches())


def test_state_0_messages(graph):
    probe, sim = start(graph)
    plant, _ = offline_plant()
    msg = probe.msgs[T.JOINT_STATES][0]
    assert list(msg.name) == [n for arm in NAMES for n in arm]
    assert len(msg.position) == len(msg.velocity) == len(msg.effort) == 12
    q, dq, effort, position, quat, twist, F = published(probe, 0)
    q_ref, _, p_ref, quat_ref, _, F_ref = plant_state(plant)
    assert np.array_equal(q, q_ref) and not dq.any() and not effort.any()
    assert np.array_equal(position, p_ref) and np.array_equal(quat, quat_ref)
    assert np.allclose(position, [0.0, 0.0, 0.35], atol=1e-12)
    assert np.allclose(quat, [0.0, 0.0, 0.0, 1.0], atol=1e-12) and not twist.any()
    assert np.array_equal(F, F_ref)
    for topic in (T.OBJECT_POSE, T.OBJECT_TWIST, T.wrench_topic(1), T.wrench_topic(2)):
        assert probe.msgs[topic][0].header.frame_id == T.WORLD_FRAME
    graph.spin_until(lambda: probe.msgs[T.CLOCK] and probe.msgs[T.MARKERS], what="clock")
    assert T.time_nanoseconds(probe.msgs[T.CLOCK][0].clock) == 0
    arms = probe.msgs[T.MARKERS][0].markers
    assert len(arms) == 3 and any(abs(p.z) > 0.1 for p in arms[0].points)
    graph.spin_until(lambda: probe.events("started"), what="started")
    (configured,) = probe.events("configured")
    assert configured["steps"] == 10_000 and configured["scenario"] == "ur5-pair"
    assert sim.step == 0


def test_lockstep_equals_offline_mujoco_plant(graph):
    """Each state published over ROS equals the offline plant stepped with the torque the
    node reports as applied, to 1e-9 (pose, twist, wrenches, joints)."""
    steps = 40
    probe, sim = start(graph, duration=steps * 1e-3)
    plant, static = offline_plant()
    worst = defaultdict(float)
    for k in range(steps):
        tau = static + 2.0 * np.sin(0.3 * k + np.arange(12)).reshape(2, 6)
        probe.send_all(tau)
        graph.spin_until(lambda: probe.has_state(k + 1), what=f"state {k + 1}")
        q, dq, effort, position, quat, twist, F = published(probe, k + 1)
        assert np.array_equal(effort, tau)
        plant.step(effort)
        q_ref, dq_ref, p_ref, quat_ref, twist_ref, F_ref = plant_state(plant)
        for key, a, b in (("q", q, q_ref), ("dq", dq, dq_ref), ("position", position, p_ref),
                          ("quaternion", quat, quat_ref), ("twist", twist, twist_ref),
                          ("wrench", F, F_ref)):
            worst[key] = max(worst[key], float(np.abs(a - b).max()))
    PARITY.update(worst)
    print("parity (max abs deviation):", dict(worst))
    assert max(worst.values()) <= 1e-9, dict(worst)
    assert np.abs(position - np.array([0.0, 0.0, 0.35])).max() > 1e-6   # it moved
    assert sim.step == steps and sim.done and sim.error is None


def test_wrong_commands_rejected(graph):
    probe, sim = start(graph)
    probe.send(1, [0.0, 0.0, 0.0])                      # a planar arm's command
    probe.send(2, [0.0, math.nan, 0.0, 0.0, 0.0, 0.0])
    graph.spin_until(lambda: sim.rejected_commands == 2, what="two rejections")
    graph.spin_until(lambda: len(probe.events("command_rejected")) == 2, what="statuses")
    texts = sorted(e["arm"] for e in probe.events("command_rejected"))
    assert texts == [1, 2] and sim.step == 0
    _, static = offline_plant()
    probe.send_all(static)
    graph.spin_until(lambda: probe.has_state(1), what="state 1")
    assert np.array_equal(published(probe, 1)[2], static)


def test_realtime_holds_then_follows_commands(graph):
    probe = graph.add(Probe(graph.context))
    sim = graph.simulator(scenario="ur5-pair", mode="realtime", rate=200.0, duration=100.0,
                          command_authority="probe")
    graph.spin_until(lambda: sim.step >= 3, what="held ticks")
    assert probe.events("holding") and sim.error is None
    graph.spin_until(lambda: all(p.get_subscription_count() for p in probe.commands),
                     what="command publishers matched")
    _, static = offline_plant()
    graph.spin_until(lambda: probe.send_all(static) or np.array_equal(sim.tau, static),
                     what="the command applied")
    assert not sim.done


@pytest.mark.parametrize("overrides, match", [
    ({"scenario": "ur5"}, "scenario: 'ur5' is not one of"),
    ({"base_poses": [0.0] * 6}, "base_poses: 6 values"),
    ({"tip_frame": "no_such_link"}, "no valid cell.*no_such_link"),
    ({"time_step": 1.05e-3}, "no valid cell.*multiple"),
])
def test_invalid_scenario_parameters_raise(graph, overrides, match):
    with pytest.raises(ParameterError, match=match):
        graph.simulator(**{"scenario": "ur5-pair", **overrides})


def test_ur5_pair_parameter_file_is_read_by_ros(graph):
    """rcl's YAML parser reads the ur5-pair file into both nodes' scenario parameters."""
    from coord_nn_control.parameter_file import SCENARIO_FILES
    from coord_sim.node import SimulatorNode
    from coord_sim.scenario import SCENARIO_PARAMS, scenario_params
    from msg_config.ros_parameters import declare_table
    args = ["--ros-args", "--params-file", str(SCENARIO_FILES["ur5-pair"])]
    sim = graph.add(SimulatorNode(context=graph.context, cli_args=args))
    expected = scenario_params({"scenario": "ur5-pair"})
    assert sim.scenario == expected and sim.backend.scenario == "ur5-pair"
    assert sim.steps == 6000 and sim.interface.joint_names == NAMES
    controller = graph.add(Node("controller", context=graph.context, cli_args=args))
    assert declare_table(controller, SCENARIO_PARAMS) == expected


def test_controller_refuses_ur5_pair_without_a_spatial_builder(graph, monkeypatch):
    import coord_nn_control.controller as controller_module
    monkeypatch.delattr(controller_module, "build_spatial_controller", raising=False)
    with pytest.raises(ParameterError, match="scenario 'ur5-pair': this controller has no "
                                             "spatial controller yet"):
        graph.controller(scenario="ur5-pair")


def test_lockstep_with_the_spatial_law_equals_the_offline_loop(graph):
    """The parity harness of the spatial graph: the test answers each state with the law of
    coord_nn_control.spatial_loop (adaptive from zero weights) computed from the messages it
    received, and the run equals spatial_loop.run to 1e-9 (the controller node takes the
    test's place once a spatial controller exists)."""
    from coord_nn_control.spatial_loop import SpatialLaw, SpatialScenario, run
    steps, case = 60, "adaptive-zero"
    probe, sim = start(graph, duration=steps * 1e-3, actuator_torque_limit=[0.0],
                       actuator_rate_limit=[0.0])
    law = SpatialLaw(case, ur5_pair(), SpatialScenario())
    log = {key: [] for key in ("x_o", "tau", "F_I", "weight_norm")}
    for k in range(steps):
        q, dq, _, _, _, _, F = published(probe, k)
        used = law.weight_norm()
        tau = law.step(k * 1e-3, q, dq, F, 1e-3).copy()
        for key, value in (("x_o", law.x), ("tau", tau), ("F_I", law.F_I),
                           ("weight_norm", used)):
            log[key].append(value)
        probe.send_all(tau)
        graph.spin_until(lambda: probe.has_state(k + 1), what=f"state {k + 1}")
    offline = run(case, duration=steps * 1e-3)
    worst = {key: float(np.abs(np.array(log[key]) - offline[key]).max()) for key in log}
    PARITY.update({f"law {key}": v for key, v in worst.items()})
    print("law parity (max abs deviation):", worst)
    assert max(worst.values()) <= 1e-9, worst
    assert offline["weight_norm"][-1] > 0 and sim.done and sim.error is None
