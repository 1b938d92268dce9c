"""Message conversions of msg_config.topics and the generated parameter file (no ROS graph)."""
import math
from fractions import Fraction

import numpy as np
import pytest
import yaml

from coord_nn_control.parameter_file import (DEFAULT_PARAMETER_FILE, load_node_parameters,
                                             read_parameter_file)
from coord_nn_control.params import SHARED_PARAMS, controller_params
from coord_nn_control.tools.parameter_file import default_parameters, write_default_parameter_file
from coord_sim.params import sim_params
from msg_config import topics as T
from msg_config.node_params import INTERFACE_PARAMS
from msg_config.schema import ParameterError, ParamSet

NAMES = T.joint_names(2, 3)
RNG = np.random.default_rng(0)


def test_time_stamps_are_exact_nanoseconds():
    for k in (0, 1, 7, 12345, 10**7):
        stamp = T.time_msg(k * Fraction(1e-3))
        assert T.time_nanoseconds(stamp) == k * 1_000_000
        assert stamp.nanosec < 1_000_000_000
    assert T.time_nanoseconds(T.time_msg(-0.25)) == -250_000_000
    assert T.time_seconds(T.time_msg(3.5)) == 3.5


def test_joint_state_round_trip_in_any_order():
    q, dq, tau = (RNG.normal(size=(2, 3)) for _ in range(3))
    msg = T.joint_state_msg(NAMES, q, dq, tau, T.time_msg(0.5))
    assert list(msg.name) == ["arm1_joint1", "arm1_joint2", "arm1_joint3",
                              "arm2_joint1", "arm2_joint2", "arm2_joint3"]
    for got, want in zip(T.joint_state_arrays(msg, NAMES), (q, dq, tau)):
        assert np.array_equal(got, want)
    perm = [4, 0, 5, 2, 1, 3]
    shuffled = type(msg)(name=[msg.name[i] for i in perm],
                         position=[msg.position[i] for i in perm],
                         velocity=[msg.velocity[i] for i in perm],
                         effort=[msg.effort[i] for i in perm])
    for got, want in zip(T.joint_state_arrays(shuffled, NAMES), (q, dq, tau)):
        assert np.array_equal(got, want)


@pytest.mark.parametrize("change, match", [
    (lambda m: setattr(m, "name", [*m.name[:5], "arm3_joint1"]), "missing joints"),
    (lambda m: setattr(m, "name", [*m.name[:5], m.name[0]]), "repeated"),
    (lambda m: setattr(m, "velocity", list(m.velocity)[:5]), "velocity has 5 values"),
    (lambda m: setattr(m, "effort", []), "effort has 0 values"),
    (lambda m: setattr(m, "position", [math.nan] + list(m.position)[1:]), "non-finite"),
])
def test_joint_state_errors(change, match):
    msg = T.joint_state_msg(NAMES, np.zeros((2, 3)), np.zeros((2, 3)), np.zeros((2, 3)),
                            T.time_msg(0.0))
    change(msg)
    with pytest.raises(T.MessageError, match=match):
        T.joint_state_arrays(msg, NAMES)


@pytest.mark.parametrize("theta", [0.0, 0.3, -1.2, math.pi - 1e-9, -math.pi + 1e-9])
def test_planar_pose_twist_wrench_round_trip(theta):
    stamp = T.time_msg(1.0)
    pose = T.pose_msg([0.1, -0.2, theta], stamp)
    assert pose.header.frame_id == T.WORLD_FRAME and pose.pose.position.z == 0.0
    assert np.allclose(T.pose_array(pose), [0.1, -0.2, theta], rtol=0, atol=1e-12)
    pose.pose.orientation.z, pose.pose.orientation.w = (-pose.pose.orientation.z,
                                                        -pose.pose.orientation.w)
    assert np.allclose(T.pose_array(pose), [0.1, -0.2, theta], rtol=0, atol=1e-12)
    assert np.array_equal(T.twist_array(T.twist_msg([1.0, 2.0, 3.0], stamp)), [1.0, 2.0, 3.0])
    wrench = T.wrench_msg([4.0, 5.0, 6.0], stamp)
    assert wrench.wrench.force.z == wrench.wrench.torque.x == 0.0
    assert np.array_equal(T.wrench_array(wrench), [4.0, 5.0, 6.0])


def test_non_planar_pose_rejected():
    pose = T.pose_msg([0.0, 0.0, 0.0], T.time_msg(0.0))
    pose.pose.orientation.x = 0.1
    with pytest.raises(T.MessageError, match="yaw"):
        T.pose_array(pose)


def test_command_validation():
    assert np.array_equal(T.command_array(T.command_msg([1.0, 2.0, 3.0]), 3), [1.0, 2.0, 3.0])
    with pytest.raises(T.MessageError, match="2 values, expected 3"):
        T.command_array(T.command_msg([1.0, 2.0]), 3)
    with pytest.raises(T.MessageError, match="non-finite"):
        T.command_array(T.command_msg([1.0, math.inf, 3.0]), 3)


def test_diagnostics_layout_labels_every_segment():
    m, n = 2, 3
    sizes = {label: {"n": n, "mn": m * n}.get(size, size)
             for label, size in T.DIAGNOSTICS_SEGMENTS}
    values = {label: RNG.normal(size=size) for label, size in sizes.items()}
    msg = T.diagnostics_msg(values, m, n)
    assert [d.label for d in msg.layout.dim] == list(sizes)
    assert len(msg.data) == sum(sizes.values())
    back = T.diagnostics_arrays(msg)
    assert all(np.array_equal(back[k], values[k]) for k in values)
    with pytest.raises(T.MessageError, match="e_o"):
        T.diagnostics_msg({**values, "e_o": [0.0]}, m, n)


def test_status_json():
    fields = T.status_fields(T.status_msg("done", step=3))
    assert fields == {"event": "done", "step": 3}


def test_parameter_file_equals_the_tables(tmp_path):
    """The committed file is what the tables generate (regenerate with
    ``python -m coord_nn_control.tools.parameter_file``)."""
    assert yaml.safe_load(DEFAULT_PARAMETER_FILE.read_text()) == default_parameters()
    path = write_default_parameter_file(tmp_path / "p.yaml")
    assert path.read_text() == DEFAULT_PARAMETER_FILE.read_text()
    assert set(read_parameter_file(path)["/**"]) == {p.name for p in SHARED_PARAMS}
    assert sim_params(load_node_parameters(path, "simulator")) == sim_params()
    assert controller_params(load_node_parameters(path, "controller")) == controller_params()


def test_node_section_overrides_shared_section(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text("/**:\n  ros__parameters:\n    time_step: 0.002\n    gravity: 1.0\n"
                    "simulator:\n  ros__parameters:\n    gravity: 2.0\n")
    assert load_node_parameters(path, "simulator") == {"time_step": 0.002, "gravity": 2.0}
    assert load_node_parameters(path, "controller") == {"time_step": 0.002, "gravity": 1.0}
    with pytest.raises(ParameterError, match="not found"):
        load_node_parameters(tmp_path / "missing.yaml", "simulator")


def test_joint_state_extra_joints_are_ignored_and_names_matched_in_any_order():
    q, dq = RNG.normal(size=(2, 3)), RNG.normal(size=(2, 3))
    flat = [name for arm in NAMES for name in arm]
    values = dict(zip(flat, zip(q.ravel(), dq.ravel())))
    values["gripper_joint"] = (math.nan, math.nan)        # another joint, NaN: not ours
    order = ["arm2_joint2", "gripper_joint", "arm1_joint3", "arm1_joint1", "arm2_joint3",
             "arm1_joint2", "arm2_joint1"]
    msg = T.JOINT_STATE_TYPE(name=order, position=[values[j][0] for j in order],
                             velocity=[values[j][1] for j in order])      # no effort
    got_q, got_dq = T.joint_state_arrays(msg, NAMES, fields=("position", "velocity"))
    assert np.array_equal(got_q, q) and np.array_equal(got_dq, dq)
    with pytest.raises(T.MessageError, match="effort has 0 values"):
        T.joint_state_arrays(msg, NAMES)
    msg.name = [j if j != "arm1_joint3" else "arm1_wrist" for j in order]
    with pytest.raises(T.MessageError, match=r"missing joints \['arm1_joint3'\]"):
        T.joint_state_arrays(msg, NAMES, fields=("position",))


INTERFACE_DEFAULTS = ParamSet(INTERFACE_PARAMS)


def test_interface_defaults_are_the_default_graph_names():
    names = T.interface(INTERFACE_DEFAULTS, 3, 2)
    assert names.joint_names == T.joint_names(3, 2)
    assert names.wrenches == ("arm1/wrench", "arm2/wrench", "arm3/wrench")
    assert names.commands == tuple(T.command_topic(i) for i in (1, 2, 3))
    assert (names.joint_states, names.object_pose, names.object_twist, names.world_frame) == (
        T.JOINT_STATES, T.OBJECT_POSE, T.OBJECT_TWIST, T.WORLD_FRAME)
    cell = T.interface(INTERFACE_DEFAULTS.replace(joint_names=["a1", "a2", "b1", "b2"]), 2, 2)
    assert cell.joint_names == (("a1", "a2"), ("b1", "b2"))
    with pytest.raises(ParameterError, match="joint_names: 4 entries, expected 6"):
        T.interface(INTERFACE_DEFAULTS.replace(joint_names=["a1", "a2", "b1", "b2"]), 2, 3)
    with pytest.raises(ParameterError, match="wrench_topics: 1 entries, expected 2"):
        T.interface(INTERFACE_DEFAULTS.replace(wrench_topics=["w"]), 2, 3)


@pytest.mark.parametrize("value, match", [
    (["a", "a"], "repeated"), (["a", ""], "non-empty strings"), ([1, 2], "non-empty strings"),
    ("a", "a list of strings")])
def test_string_list_parameters_are_validated(value, match):
    with pytest.raises(ParameterError, match=match):
        INTERFACE_DEFAULTS.replace(joint_names=value)


def test_qos_in_words():
    assert T.describe_qos(T.state_qos(0.02, 0.5, T.OFFERED_QOS)) == (
        "reliable, transient local, keep last 10, deadline 0.02 s, liveliness automatic lease "
        "0.5 s")
    assert T.describe_qos(T.state_qos()) == ("reliable, volatile, keep last 10, deadline none, "
                                             "liveliness automatic lease infinite")


def test_trajectory_message_round_trip_and_yaw_unwrapped():
    times = [0.5, 1.0, 2.0]
    poses = np.array([[0.0, 0.7, 3.1], [0.1, 0.75, -3.1], [0.05, 0.8, 0.0]])
    vels = np.array([[0.1, 0.0, 0.0], [0.0, 0.1, 0.0], [0.0, 0.0, 0.0]])
    t, x, v, a = T.trajectory_arrays(T.trajectory_msg(times, poses, vels))
    np.testing.assert_allclose(t, times)
    np.testing.assert_allclose(x[:, :2], poses[:, :2])
    # -3.1 follows 3.1 as 2 pi - 3.1, not as a turn back through zero
    np.testing.assert_allclose(x[:, 2], [3.1, 2 * np.pi - 3.1, 2 * np.pi], atol=1e-12)
    np.testing.assert_allclose(v, vels)
    assert a is None


@pytest.mark.parametrize("mutate, message", [
    (lambda m: setattr(m.header, "frame_id", "map"), "frame 'map'"),
    (lambda m: m.joint_names.append("other"), "expected one, the object"),
    (lambda m: m.points[0].transforms.clear(), "0 transforms"),
    (lambda m: setattr(m.points[1].transforms[0].translation, "z", 0.3), "z = 0.3"),
    (lambda m: setattr(m.points[1].transforms[0].rotation, "x", 0.5), "not a unit yaw"),
    (lambda m: setattr(m.points[0].transforms[0].translation, "x", float("nan")), "non-finite"),
    (lambda m: m.points[0].velocities.append(T.Twist()), "velocities given for some points"),
])
def test_malformed_trajectory_messages_are_refused(mutate, message):
    msg = T.trajectory_msg([0.5, 1.0], [[0.0, 0.7, 0.0], [0.1, 0.7, 0.0]])
    mutate(msg)
    with pytest.raises(T.MessageError, match=message):
        T.trajectory_arrays(msg)


def test_target_pose_is_read_in_the_world_frame_only():
    stamp = T.time_msg(0.0)
    np.testing.assert_allclose(T.target_array(T.pose_msg([0.1, 0.8, -0.05], stamp)),
                               [0.1, 0.8, -0.05])
    with pytest.raises(T.MessageError, match="frame 'tool'"):
        T.target_array(T.pose_msg([0.1, 0.8, 0.0], stamp, frame_id="tool"))
    msg = T.pose_msg([0.1, 0.8, 0.0], stamp)
    msg.pose.position.z = 0.2
    with pytest.raises(T.MessageError, match="plane z = 0"):
        T.target_array(msg)


def test_ur5_pair_parameter_file_configures_both_nodes(tmp_path):
    """The committed ur5-pair file is what the tables generate and gives both nodes the same
    scenario (the cell's defaults), the time step and gravity."""
    from coord_nn_control.parameter_file import SCENARIO_FILES
    from coord_nn_control.tools.parameter_file import (ur5_pair_parameters,
                                                       write_ur5_pair_parameter_file)
    from coord_sim.scenario import SCENARIO_PARAMS, scenario_params
    path = SCENARIO_FILES["ur5-pair"]
    assert yaml.safe_load(path.read_text()) == ur5_pair_parameters()
    assert write_ur5_pair_parameter_file(tmp_path / "u.yaml").read_text() == path.read_text()
    names = {p.name for p in SCENARIO_PARAMS}
    expected = scenario_params({"scenario": "ur5-pair"})
    for node in ("simulator", "controller"):
        values = load_node_parameters(path, node)
        assert scenario_params({k: v for k, v in values.items() if k in names}) == expected
        assert values["time_step"] == 1e-3 and values["gravity"] == 9.81
    assert load_node_parameters(path, "simulator")["duration"] == 6.0


def test_scenario_rules_hold_in_parameter_files(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text("/**:\n  ros__parameters:\n    scenario: ur5-pair\n"
                    "    base_poses: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]\n")
    with pytest.raises(ParameterError, match="simulator: base_poses: 6 values"):
        read_parameter_file(path)
    path.write_text("controller:\n  ros__parameters:\n    scenario: spatial\n")
    with pytest.raises(ParameterError, match="scenario: 'spatial' is not one of"):
        read_parameter_file(path)


def test_spatial_pose_twist_and_wrench_conversions():
    stamp = T.time_msg(0.5)
    msg = T.pose_msg([0.0, 0.0, 0.0], stamp)
    msg.pose.position.z = 0.35
    msg.pose.orientation.x, msg.pose.orientation.w = math.sin(0.1), math.cos(0.1)
    position, quat = T.pose3_arrays(msg)
    assert np.array_equal(position, [0.0, 0.0, 0.35])
    assert np.array_equal(quat, [math.sin(0.1), 0.0, 0.0, math.cos(0.1)])
    msg.pose.orientation.w = 2.0
    with pytest.raises(T.MessageError, match="unit quaternion"):
        T.pose3_arrays(msg)
    w = T.wrench_msg([1.0, 2.0, 3.0], stamp)
    w.wrench.force.z, w.wrench.torque.x, w.wrench.torque.y = 4.0, 5.0, 6.0
    assert np.array_equal(T.wrench6_array(w), [1.0, 2.0, 4.0, 5.0, 6.0, 3.0])
    t = T.twist_msg([1.0, 2.0, 3.0], stamp)
    t.twist.linear.z = 7.0
    assert np.array_equal(T.twist6_array(t), [1.0, 2.0, 7.0, 0.0, 0.0, 3.0])
    w.wrench.force.x = math.nan
    with pytest.raises(T.MessageError, match="wrench"):
        T.wrench6_array(w)


def test_state_arrays_pass_non_finite_values_and_name_a_foreign_frame():
    names, stamp = T.interface(INTERFACE_DEFAULTS, 2, 3), T.time_msg(0.5)
    q = np.array([[0.1, 0.2, 0.3], [0.4, 0.5, math.nan]])
    js = T.joint_state_msg(names.joint_names, q, -q, np.zeros((2, 3)), stamp)
    got_q, got_dq = T.state_arrays(js, "joints", names, T.JOINT_STATES)
    assert np.array_equal(got_q, q, equal_nan=True) and np.array_equal(got_dq, -q, equal_nan=True)
    w = T.wrench_msg([1.0, math.inf, 3.0], stamp)
    assert np.array_equal(T.state_arrays(w, "wrench", names, "arm1/wrench"), [1.0, math.inf, 3.0])
    assert T.state_arrays(w, "wrench6", names, "arm1/wrench").shape == (6,)
    assert np.allclose(T.state_arrays(T.pose_msg([0.1, 0.2, 0.3], stamp), "pose", names, "p"),
                       [0.1, 0.2, 0.3], rtol=0, atol=1e-12)
    twist = T.twist_msg([1.0, 2.0, 3.0], stamp, frame_id="base")
    with pytest.raises(T.FrameError, match="object/twist is in frame 'base', expected 'world'"):
        T.state_arrays(twist, "twist", names, T.OBJECT_TWIST)
    js.velocity = js.velocity[:-1]
    with pytest.raises(T.MessageError, match="velocity has 5 values for 6 joints") as err:
        T.state_arrays(js, "joints", names, T.JOINT_STATES)
    assert not isinstance(err.value, T.FrameError)
