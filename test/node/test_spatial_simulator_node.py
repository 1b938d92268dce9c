"""The simulator node with the MuJoCo backend (``scenario: ur5-pair``) in a real ROS graph:
its messages, the rejection of wrong commands, lock-step parity with the offline MujocoPlant
stepped with the same torques, and the controller node on the same scenario: the graph in
lock-step equals the offline spatial loop; what the spatial controller node refuses."""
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

from probes import SimulatorProbe as Probe

URDF_JOINTS = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
               "wrist_2_joint", "wrist_3_joint")
NAMES = tuple(tuple(f"arm{i}_{j}" for j in URDF_JOINTS) for i in (1, 2))
#: Largest deviation from the offline plant the parity test found (for the report).
PARITY: dict[str, float] = {}


def offline_plant():
    """The offline plant as coord_nn_control.spatial_loop.run builds and starts it."""
    cell = ur5_pair()
    chain = PinocchioChain(cell)
    plant = MujocoPlant(cell)
    return plant, chain.static_torque(np.array(cell.x_o0), plant.start(chain))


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


class Listener(Node):
    """Records the graph's state and the controller's outputs (publishes nothing)."""

    def __init__(self, context: Context):
        super().__init__("listener", context=context)
        self.msgs = defaultdict(list)
        for msg_type, topic in [(T.JOINT_STATE_TYPE, T.JOINT_STATES), (T.POSE_TYPE, T.OBJECT_POSE),
                                (T.DIAGNOSTICS_TYPE, T.CONTROLLER_DIAGNOSTICS),
                                *((T.COMMAND_TYPE, T.command_topic(i)) for i in (1, 2))]:
            self.create_subscription(msg_type, topic,
                                     lambda msg, topic=topic: self.msgs[topic].append(msg),
                                     T.STATE_QOS)

    def hears_controller(self) -> bool:
        return all(self.count_publishers(t) for t in (T.CONTROLLER_DIAGNOSTICS,
                                                      T.command_topic(1), T.command_topic(2)))


def box_coordinates(msg) -> np.ndarray:
    """``[p, roll, pitch, yaw]`` of a 3-D PoseStamped."""
    from coord_sim.spatial.rigid_body import roll_pitch_yaw
    position, (x, y, z, w) = T.pose3_arrays(msg)
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    return np.concatenate([position, roll_pitch_yaw(R)])


def test_lockstep_graph_equals_the_offline_loop(graph):
    """The simulator node and the controller node (adaptive from zero weights) in lock-step
    equal coord_nn_control.spatial_loop.run to 1e-9: the controller's pose x_o (Remark 4.1),
    torques, weight norm and internal forces; the simulator's box pose equals the offline plant
    stepped with the offline torques."""
    from coord_nn_control.spatial_loop import run
    from coord_sim.spatial.rigid_body import pose_coordinates
    steps = 100
    controller = graph.controller(scenario="ur5-pair", initial_weights="zero")
    listener = graph.add(Listener(graph.context))
    graph.spin_until(listener.hears_controller, 30.0, "the controller's publishers")
    sim = graph.simulator(scenario="ur5-pair", duration=steps * 1e-3,
                          actuator_torque_limit=[0.0], actuator_rate_limit=[0.0])
    graph.spin_until(lambda: sim.done, 120.0, "the end of the run")
    graph.spin_until(lambda: len(listener.msgs[T.CONTROLLER_DIAGNOSTICS]) >= steps
                     and len(listener.msgs[T.OBJECT_POSE]) > steps, 30.0, "every message")
    diags = [T.diagnostics_arrays(m) for m in listener.msgs[T.CONTROLLER_DIAGNOSTICS][:steps]]
    assert [round(d["t"][0] * 1e3) for d in diags] == list(range(steps))
    graph_log = {
        "x_o": np.array([d["x_od"] - d["e_o"] for d in diags]),
        "tau": np.array([np.concatenate([T.command_array(listener.msgs[T.command_topic(i)][k], 6)
                                         for i in (1, 2)]) for k in range(steps)]),
        "weight_norm": np.array([d["norm_weights"][0] for d in diags]),
        "F_I": np.array([d["F_I"] for d in diags])}
    offline = run("adaptive-zero", duration=steps * 1e-3)
    assert offline["error"] is None and len(offline["t"]) == steps
    worst = {key: float(np.abs(v - offline[key].reshape(v.shape)).max())
             for key, v in graph_log.items()}
    plant, _ = offline_plant()
    box = []
    for k in range(steps):
        plant.step(offline["tau"][k].reshape(2, 6))
        box.append(box_coordinates(listener.msgs[T.OBJECT_POSE][k + 1])
                   - pose_coordinates(plant.box_pose))
    worst["box pose"] = float(np.abs(box).max())
    PARITY.update({f"graph {key}": v for key, v in worst.items()})
    print("graph parity (max abs deviation):", worst)
    assert max(worst.values()) <= 1e-9, worst
    assert offline["weight_norm"][-1] > 0 and np.abs(offline["tau"]).max() > 1.0
    assert sim.error is None and controller.steps >= steps
    assert not controller.dropped and controller.controller.fault_status.first is None


def test_spatial_controller_node_refuses_what_the_fixed_trajectory_excludes(graph):
    """The parameters select the case; no case without model and learning; the reference
    hold and reference messages are refused (the box follows its fixed trajectory)."""
    from std_srvs.srv import Trigger
    with pytest.raises(ParameterError, match="initial_weights 'zero' with adapt false"):
        graph.controller(scenario="ur5-pair", initial_weights="zero", adapt=False)
    controller = graph.controller(scenario="ur5-pair", estimator="gravity")
    assert controller.interface.joint_names == NAMES and controller.fit is None
    client = controller.create_client(Trigger, "/controller/hold")
    assert client.wait_for_service(timeout_sec=10.0)
    response = graph.wait_future(client.call_async(Trigger.Request()))
    assert not response.success and "fixed trajectory" in response.message
    events = []
    controller.create_subscription(T.STATUS_TYPE, T.CONTROLLER_STATUS,
                                   lambda msg: events.append(T.status_fields(msg)), T.STATUS_QOS)
    target = controller.create_publisher(T.TARGET_TYPE, controller.settings.target_topic,
                                         T.STATE_QOS)
    graph.spin_until(lambda: target.get_subscription_count() > 0, what="target matched")
    target.publish(T.TARGET_TYPE())
    graph.spin_until(lambda: any(e["event"] == "reference_rejected" for e in events),
                     what="the rejection")
    (rejected,) = [e for e in events if e["event"] == "reference_rejected"]
    assert rejected["source"] == "target" and "fixed trajectory" in rejected["reason"]
