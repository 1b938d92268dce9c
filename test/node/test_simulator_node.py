"""The simulator node in a real ROS graph: the node under test and a probe node share one
in-process executor on a context (and DDS domain) of their own per test (the ``graph``
fixture of conftest.py)."""
import math
import time

import numpy as np
import pytest
from rclpy.node import Node

from coord_nn_control.params import CONTROLLER_PARAMS, controller_params
from coord_sim.integrate import zoh_step
from coord_sim.hold import hold_torque
from coord_sim.node import SimulatorNode
from coord_sim.params import build_chain, sim_params
from msg_config import topics as T
from coord_nn_control.parameter_file import DEFAULT_PARAMETER_FILE
from msg_config.ros_parameters import declare_table
from msg_config.schema import ParameterError

from probes import SimulatorProbe as Probe

NAMES = T.joint_names(2, 3)


def start(graph, **overrides):
    """A probe and a simulator that takes its commands, commands matched and state 0
    received."""
    probe = graph.add(Probe(graph.context))
    sim = graph.simulator(command_authority="probe", **overrides)
    graph.spin_until(lambda: all(p.get_subscription_count() for p in probe.commands),
                     what="command publishers matched")
    graph.spin_until(lambda: probe.has_state(0), what="state 0")
    return probe, sim


def test_initial_state_on_every_topic(graph):
    probe, sim = start(graph)
    chain = build_chain(sim_params())
    s0 = chain.state(sim_params().initial_pose, np.zeros(3))
    joints = probe.msgs[T.JOINT_STATES][0]
    assert list(joints.name) == [name for arm in NAMES for name in arm]
    q, dq, effort = T.joint_state_arrays(joints, NAMES)
    assert np.array_equal(q, s0.q) and np.array_equal(dq, s0.dq) and not effort.any()
    pose = T.pose_array(probe.msgs[T.OBJECT_POSE][0])
    assert np.allclose(pose, sim_params().initial_pose, rtol=0, atol=1e-12)
    assert not T.twist_array(probe.msgs[T.OBJECT_TWIST][0]).any()
    for arm, q_i, grasp in zip(chain.arms, q, chain.obj.grasp_poses(pose)):
        tip = arm.forward_kinematics(q_i)
        assert np.allclose(tip[:2], grasp[:2], rtol=0, atol=1e-12)
        assert abs(math.remainder(tip[2] - grasp[2], 2 * math.pi)) < 1e-12
    F_e = chain.forward_dynamics(s0, np.zeros((2, 3))).F_e
    for i in (1, 2):
        msg = probe.msgs[T.wrench_topic(i)][0]
        assert msg.header.frame_id == T.WORLD_FRAME
        assert np.array_equal(T.wrench_array(msg), F_e[i - 1])
    assert probe.msgs[T.OBJECT_POSE][0].header.frame_id == T.WORLD_FRAME
    graph.spin_until(lambda: probe.msgs[T.CLOCK] and probe.msgs[T.MARKERS], what="clock, markers")
    assert T.time_nanoseconds(probe.msgs[T.CLOCK][0].clock) == 0
    markers = probe.msgs[T.MARKERS][0].markers
    assert [m.type for m in markers] == [T.Marker.LINE_STRIP] * 3
    for marker, grasp in zip(markers[:2], chain.obj.grasp_poses(pose)):
        assert len(marker.points) == 4 and marker.header.frame_id == T.WORLD_FRAME
        assert np.allclose([marker.points[-1].x, marker.points[-1].y], grasp[:2], atol=1e-12)
    graph.spin_until(lambda: probe.events("started"), what="started status")
    graph.spin_for(0.2)
    assert sim.step == 0 and len(probe.msgs[T.JOINT_STATES]) == 1 and not sim.done


def test_lockstep_equals_offline_zoh_loop(graph):
    steps, period = 30, 7
    probe, sim = start(graph, duration=steps * 1e-3, marker_period=period)
    chain = build_chain(sim_params())
    s = chain.state(sim_params().initial_pose, np.zeros(3))
    for k in range(steps):
        tau = hold_torque(chain, s, 0.0) + 0.5 * np.sin(k + np.arange(6)).reshape(2, 3)
        probe.send_all(tau)
        graph.spin_until(lambda: probe.has_state(k + 1), what=f"state {k + 1}")
        out = zoh_step(chain, s.x_o, s.dx_o, tau, 1e-3)
        s = out.state
        q, dq, effort = T.joint_state_arrays(probe.msgs[T.JOINT_STATES][k + 1], NAMES)
        assert np.array_equal(q, s.q) and np.array_equal(dq, s.dq)
        assert np.array_equal(effort, tau)
        pose = T.pose_array(probe.msgs[T.OBJECT_POSE][k + 1])
        assert np.array_equal(pose[:2], s.x_o[:2]) and abs(pose[2] - s.x_o[2]) < 1e-12
        assert np.array_equal(T.twist_array(probe.msgs[T.OBJECT_TWIST][k + 1]), s.dx_o)
        for i in (1, 2):
            assert np.array_equal(T.wrench_array(probe.msgs[T.wrench_topic(i)][k + 1]),
                                  out.dynamics.F_e[i - 1])
    assert sim.step == steps and sim.done and sim.error is None
    graph.spin_until(lambda: probe.events("done"), what="done status")
    graph.spin_until(lambda: len(probe.msgs[T.MARKERS]) == steps // period + 1, what="markers")
    assert [T.time_nanoseconds(m.markers[0].header.stamp) for m in probe.msgs[T.MARKERS]] == \
        [k * 1_000_000 for k in range(0, steps + 1, period)]
    probe.send_all(np.zeros((2, 3)))
    graph.spin_until(lambda: sim.ignored_commands == 2, what="commands after the end ignored")
    assert len(probe.msgs[T.JOINT_STATES]) == steps + 1


def test_lockstep_start_waits_for_start_subscribers(graph):
    """With ``start_subscribers`` 2 (the launcher's, for its recorder) state 0 waits for a
    second joint_states subscriber, then comes."""
    probe = graph.add(Probe(graph.context))
    sim = graph.simulator(start_subscribers=2, command_authority="probe")
    graph.spin_until(lambda: all(p.get_subscription_count() for p in probe.commands),
                     what="command publishers matched")
    graph.spin_for(0.3)
    assert sim.step == -1 and not probe.msgs[T.JOINT_STATES]
    second = graph.add(Node("second", context=graph.context))
    second.create_subscription(T.JOINT_STATE_TYPE, T.JOINT_STATES, lambda msg: None,
                               T.STATE_QOS)
    graph.spin_until(lambda: probe.has_state(0), what="state 0")


def test_lockstep_steps_once_per_command_set(graph):
    probe, sim = start(graph)
    first, extra, other = np.full(3, 1.0), np.full(3, 2.0), np.full(3, 3.0)
    probe.send(1, first)
    graph.spin_for(0.3)
    assert sim.step == 0 and len(probe.msgs[T.JOINT_STATES]) == 1
    probe.send(1, extra)
    graph.spin_until(lambda: sim.ignored_commands == 1, what="second command of arm 1 ignored")
    probe.send(2, other)
    graph.spin_until(lambda: probe.has_state(1), what="state 1")
    assert np.array_equal(T.joint_state_arrays(probe.msgs[T.JOINT_STATES][1], NAMES)[2],
                          [first, other])
    graph.spin_for(0.2)
    assert sim.step == 1 and probe.events("command_ignored")[0]["arm"] == 1


def test_malformed_commands_rejected_and_counted(graph):
    probe, sim = start(graph)
    probe.send(1, [0.0, math.nan, 0.0])
    probe.send(2, [0.0, 0.0])
    graph.spin_until(lambda: sim.rejected_commands == 2, what="two rejections")
    graph.spin_for(0.2)
    assert sim.step == 0
    graph.spin_until(lambda: len(probe.events("command_rejected")) == 2, what="statuses")
    assert sorted(e["arm"] for e in probe.events("command_rejected")) == [1, 2]
    good = np.arange(6.0).reshape(2, 3)
    probe.send_all(good)
    graph.spin_until(lambda: probe.has_state(1), what="state 1")
    assert np.array_equal(T.joint_state_arrays(probe.msgs[T.JOINT_STATES][1], NAMES)[2], good)
    assert sim.rejected_commands == 2


def test_physics_error_stops_cleanly(graph):
    probe, sim = start(graph)
    while not sim.done:
        k = sim.step
        probe.send_all(np.full((2, 3), 2e3))
        graph.spin_until(lambda: sim.step > k or sim.done, what=f"step {k + 1} or the error")
    assert sim.error and "physics failed" in sim.error
    graph.spin_until(lambda: probe.events("error"), what="error status")
    assert probe.events("error")[0]["step"] == sim.step
    probe.send_all(np.zeros((2, 3)))
    graph.spin_until(lambda: sim.ignored_commands == 2, what="commands after the error ignored")


@pytest.mark.parametrize("overrides, match", [
    ({"mode": "bogus"}, "mode: 'bogus' is not one of"),
    ({"time_step": -1.0}, "time_step.*out of range"),
    ({"duration": 1}, "duration: an integer where a float is expected"),
    ({"marker_period": 0}, "marker_period.*out of range"),
    ({"arm_bases": [-1.3, 0.0, 1.3]}, "arm_bases"),
    ({"elbows": [0.5, 1.0]}, "elbows must be -1 or \\+1"),
    ({"initial_pose": [3.0, 3.0, 0.0]}, "no valid initial state.*out of reach"),
    ({"initial_pose": [0.0, 0.55]}, "initial_pose: length 2"),
])
def test_invalid_parameters_raise_at_construction(graph, overrides, match):
    with pytest.raises(ParameterError, match=match):
        graph.simulator(**overrides)


def test_parameter_file_is_read_by_ros(graph):
    """rcl's YAML parser reads the generated file into both nodes' declared parameters."""
    args = ["--ros-args", "--params-file", str(DEFAULT_PARAMETER_FILE)]
    sim = graph.add(SimulatorNode(context=graph.context, cli_args=args))
    assert sim.params == sim_params()
    controller = graph.add(Node("controller", context=graph.context, cli_args=args))
    assert declare_table(controller, CONTROLLER_PARAMS) == controller_params()
    descriptor = sim.describe_parameter("time_step")
    assert descriptor.read_only and descriptor.floating_point_range[0].to_value == 0.1


def test_realtime_holds_on_command_timeout(graph):
    damping = 10.0
    probe = graph.add(Probe(graph.context))
    sim = graph.simulator(mode="realtime", rate=200.0, command_timeout=0.3, duration=100.0,
                          hold_damping=damping, command_authority="probe")
    chain = build_chain(sim_params())
    s0 = chain.state(sim_params().initial_pose, np.zeros(3))
    graph.spin_until(lambda: sim.step >= 1, what="first tick")
    assert np.array_equal(sim.tau, hold_torque(chain, s0, damping))   # no command yet: hold
    graph.spin_until(lambda: all(p.get_subscription_count() for p in probe.commands),
                     what="command publishers matched")
    command = hold_torque(chain, s0, 0.0) + 0.25
    end = time.monotonic() + 0.5
    while time.monotonic() < end:
        probe.send_all(command)
        graph.spin_for(0.02)
    assert np.array_equal(sim.tau, command) and sim.command_timeouts == 0
    graph.spin_until(lambda: sim.command_timeouts == 2, what="both arms time out")
    graph.spin_until(lambda: len(probe.events("command_timeout")) == 2, what="timeout statuses")
    assert sorted(e["arm"] for e in probe.events("command_timeout")) == [1, 2]
    state, k = sim.state, sim.step
    graph.spin_until(lambda: sim.step > k, what="a held step")
    assert sim.step == k + 1
    held, stamp = sim.tau.copy(), sim.step * 1_000_000
    assert np.array_equal(held, hold_torque(sim.chain, state, damping))
    published = lambda: [m for m in probe.msgs[T.JOINT_STATES]  # noqa: E731
                         if T.time_nanoseconds(m.header.stamp) == stamp]
    graph.spin_until(published, what="the held state")
    assert np.array_equal(T.joint_state_arrays(published()[0], NAMES)[2], held)
    assert not sim.done and sim.rejected_commands == 0
