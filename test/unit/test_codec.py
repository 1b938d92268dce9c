"""The CDR codec of msg_config against rclpy's own serialization: every per-step message type,
byte for byte but for the alignment padding (which rmw leaves uninitialised), several values
(NaN, infinity, empty names and frames, long arrays), decoded back through the conversions of
msg_config.topics; malformed buffers are rejected with MessageError."""
import math

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message

from msg_config import codec as C
from msg_config import topics as T

M, N = 2, 3
NAMES = T.joint_names(M, N)
FLAT = [name for arm in NAMES for name in arm]
STAMPS = [0, 1, 1_250_000_000, 2**31 * 10**9 - 1]
VALUES = [np.arange(1.0, 7.0), np.array([math.nan, -math.inf, math.inf, -0.0, 1e-300, 1e300])]


def same_bytes(ours: bytes, rmw: bytes, template: C.Template) -> None:
    """Equal but for the padding, and rmw's unused bytes at the end (after an empty
    sequence)."""
    assert len(ours) <= len(rmw) <= len(ours) + C.TRAILING
    pad = set(template.padding)
    assert [i for i in range(len(ours)) if i not in pad and ours[i] != rmw[i]] == []
    assert all(ours[i] == 0 for i in pad)


@pytest.mark.parametrize("stamp", STAMPS)
@pytest.mark.parametrize("v", VALUES, ids=["plain", "nonfinite"])
@pytest.mark.parametrize("frame", ["world", "", "a_long_frame_name/with/slashes"])
def test_stamped_types_serialise_as_rclpy_does(stamp, v, frame):
    sec, nanosec = divmod(stamp, 10**9)
    t = T.time_msg(0)
    t.sec, t.nanosec = sec, nanosec
    cases = [(C.pose_template(frame), T.POSE_TYPE, (v[:3], v[2:6]), C.pose),
             (C.twist_template(frame), T.TWIST_TYPE, (v[:3], v[3:]), C.twist),
             (C.wrench_template(frame), T.WRENCH_TYPE, (v[:3], v[3:]), C.wrench)]
    for template, msg_type, blocks, decode in cases:
        msg = msg_type()
        msg.header.stamp, msg.header.frame_id = t, frame
        body = msg.pose if msg_type is T.POSE_TYPE else msg.twist if msg_type is T.TWIST_TYPE \
            else msg.wrench
        first, second = vars_of(body)
        for part, values in zip((first, second), blocks):
            for name, value in zip(("x", "y", "z", "w"), values):
                setattr(part, name, float(value))
        ours = template.fill(stamp, *blocks)
        same_bytes(ours, serialize_message(msg), template)
        assert str(deserialize_message(ours, msg_type)) == str(msg)
        view = decode(ours)
        assert (view.header.stamp.sec, view.header.stamp.nanosec, view.header.frame_id) == \
            (sec, nanosec, frame)
    clock = T.clock_msg(t)
    ours = C.clock_template().fill(stamp)
    same_bytes(ours, serialize_message(clock), C.clock_template())
    assert (C.clock(ours).clock.sec, C.clock(ours).clock.nanosec) == (sec, nanosec)


def vars_of(body):
    """The two sub-messages of a pose (position, orientation), twist or wrench."""
    return [getattr(body, f) for f in body.get_fields_and_field_types()]


@pytest.mark.parametrize("names", [FLAT, [], ["j"], [f"joint_{i}" * 3 for i in range(40)],
                                   ["", "x", "ü"]], ids=["graph", "empty", "one", "long", "odd"])
@pytest.mark.parametrize("v", VALUES, ids=["plain", "nonfinite"])
def test_joint_states_serialise_as_rclpy_does(names, v):
    k = len(names)
    q, dq, tau = (np.resize(v * s, k) for s in (1.0, -2.0, 3.0))
    msg = T.JOINT_STATE_TYPE(name=names, position=q.tolist(), velocity=dq.tolist(),
                             effort=tau.tolist())
    msg.header.stamp = T.time_msg(0.125)
    template = C.joint_state_template(names)
    ours = template.fill(125_000_000, q, dq, tau)
    same_bytes(ours, serialize_message(msg), template)
    for view in (C.joint_state(ours), C.joint_state(serialize_message(msg))):
        assert view.name == names
        for got, want in zip((view.position, view.velocity, view.effort), (q, dq, tau)):
            np.testing.assert_array_equal(got, want)


def test_joint_state_view_converts_as_the_message():
    z = np.arange(6.0)
    msg = T.joint_state_msg(NAMES, z, -z, 2 * z, T.time_msg(0.5))
    view = C.joint_state(serialize_message(msg))
    for a, b in zip(T.joint_state_arrays(view, NAMES), T.joint_state_arrays(msg, NAMES)):
        np.testing.assert_array_equal(a, b)
    pose = T.pose_msg([0.1, -0.2, 2.5], T.time_msg(0.5))
    np.testing.assert_array_equal(T.pose_array(C.pose(serialize_message(pose))),
                                  T.pose_array(pose))


@pytest.mark.parametrize("count", [0, 3, 1000])
@pytest.mark.parametrize("v", VALUES, ids=["plain", "nonfinite"])
def test_commands_and_diagnostics_serialise_as_rclpy_does(count, v):
    data = np.resize(v, count)
    template = C.multi_array_template([], count)
    ours = template.fill(None, data)
    same_bytes(ours, serialize_message(T.command_msg(data)), template)
    np.testing.assert_array_equal(C.multi_array(ours).data, data)
    layout = T.diagnostics_layout(M, N)
    size = sum(d.size for d in layout.dim)
    values = np.resize(v, size)
    msg = T.DIAGNOSTICS_TYPE(layout=layout, data=values.tolist())
    template = C.multi_array_template([(d.label, d.size, d.stride) for d in layout.dim], size)
    ours = template.fill(None, values)
    same_bytes(ours, serialize_message(msg), template)
    back = T.diagnostics_arrays(C.multi_array(ours))
    want = T.diagnostics_arrays(msg)
    assert back.keys() == want.keys()
    for key in want:
        np.testing.assert_array_equal(back[key], want[key])


def test_a_command_view_is_checked_as_the_message():
    good = C.multi_array_template([], 3).fill(None, [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(T.command_array(C.multi_array(good), 3), [1.0, 2.0, 3.0])
    with pytest.raises(T.MessageError, match="4 values, expected 3"):
        T.command_array(C.multi_array(C.multi_array_template([], 4).fill(None, np.ones(4))), 3)
    with pytest.raises(T.MessageError, match="non-finite"):
        T.command_array(C.multi_array(C.multi_array_template([], 3).fill(
            None, [1.0, math.nan, 0.0])), 3)


def test_malformed_buffers_are_rejected():
    good = serialize_message(T.joint_state_msg(NAMES, np.zeros((M, N)), np.zeros((M, N)),
                                               np.zeros((M, N)), T.time_msg(1.0)))
    bad = {"empty": b"", "big endian": b"\x00\x00" + good[2:], "truncated": good[:-9],
           "one byte short": good[:-1], "trailing": good + bytes(9),
           "huge count": good[:16] + b"\xff\xff\xff\x7f" + good[20:],
           "no NUL": good[:12] + b"\x01\x00\x00\x00x" + good[17:]}
    for what, data in bad.items():
        with pytest.raises(T.MessageError):
            C.joint_state(data)
        for decode in (C.pose, C.twist, C.wrench, C.multi_array, C.clock):
            with pytest.raises(T.MessageError):
                decode(data[:10])
    cmd = C.multi_array_template([], 3).fill(None, np.ones(3))
    with pytest.raises(T.MessageError, match="truncated"):
        C.multi_array(cmd[:-8])
    with pytest.raises(T.MessageError, match="not UTF-8"):
        C.joint_state(C.joint_state_template(["\x7f"]).fill(0, [0.0], [0.0], [0.0])
                      .replace(b"\x7f\x00", b"\xff\x00"))
    with pytest.raises(T.MessageError):
        C.pose_template("world").fill(0, [1.0, 2.0], [0.0, 0.0, 0.0, 1.0])


def test_spatial_state_messages_serialise_as_rclpy_does():
    """The ur5-pair simulator's messages: 12 joints with URDF names, a 3-D pose with a
    general unit quaternion, full twists and wrenches."""
    from msg_config.step_messages import StateMessages
    urdf = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
            "wrist_2_joint", "wrist_3_joint")
    names = [[f"arm{i}_{j}" for j in urdf] for i in (1, 2)]
    out, stamp = StateMessages(names, "world"), 1_234_000_000
    t = T.time_msg(1.234)
    q, dq, tau = (np.linspace(-1.0, 1.0, 12) * s for s in (1.0, 2.0, 30.0))
    js = T.joint_state_msg(names, q.reshape(2, 6), dq.reshape(2, 6), tau.reshape(2, 6), t)
    same_bytes(out.joint_state(stamp, q, dq, tau), serialize_message(js),
               C.joint_state_template([name for arm in names for name in arm]))
    quat = np.array([0.1, -0.2, 0.3, 0.9])
    quat /= np.linalg.norm(quat)
    pose = T.POSE_TYPE()
    pose.header.stamp, pose.header.frame_id = t, "world"
    p, o = pose.pose.position, pose.pose.orientation
    p.x, p.y, p.z = 0.1, -0.2, 0.35
    o.x, o.y, o.z, o.w = (float(v) for v in quat)
    ours = out.pose_quaternion(stamp, (0.1, -0.2, 0.35), quat)
    same_bytes(ours, serialize_message(pose), C.pose_template("world"))
    assert np.array_equal(T.pose3_arrays(C.pose(ours))[1], quat)
    v = np.array([1.0, -2.0, 3.0, 0.4, -0.5, 0.6])
    for kind, fill, template in (("twist", out.twist6, C.twist_template("world")),
                                 ("wrench", out.wrench6, C.wrench_template("world"))):
        msg = (T.TWIST_TYPE if kind == "twist" else T.WRENCH_TYPE)()
        msg.header.stamp, msg.header.frame_id = t, "world"
        first, second = vars_of(msg.twist if kind == "twist" else msg.wrench)
        for part, values in ((first, v[:3]), (second, v[3:])):
            part.x, part.y, part.z = (float(x) for x in values)
        ours = fill(stamp, v)
        same_bytes(ours, serialize_message(msg), template)
        back = T.twist6_array(C.twist(ours)) if kind == "twist" else \
            T.wrench6_array(C.wrench(ours))
        assert np.array_equal(back, v)


def as_tree(view):
    """A decoded view as plain data (arrays as lists), to compare two views."""
    if isinstance(view, np.ndarray):
        return [repr(v) for v in view.tolist()]
    if isinstance(view, list):
        return [as_tree(v) for v in view]
    if hasattr(view, "__dict__"):
        return {k: as_tree(v) for k, v in vars(view).items()}
    return repr(view)


@pytest.mark.parametrize("v", VALUES, ids=["plain", "nonfinite"])
def test_a_known_layout_reads_as_a_full_read(v):
    """The second buffer of a layout is read at the offsets the first one's full read found:
    the same view as a full read; a buffer of the same length that differs elsewhere is read
    in full (and a malformed one rejected)."""
    layout = T.diagnostics_layout(M, N)
    size = sum(d.size for d in layout.dim)
    cases = [(C.pose, lambda k: C.pose_template("world").fill(k, v[:3] + k, v[2:6])),
             (C.twist, lambda k: C.twist_template("world").fill(k, v[:3] + k, v[3:])),
             (C.wrench, lambda k: C.wrench_template("w").fill(k, v[:3], v[3:] - k)),
             (C.joint_state, lambda k: C.joint_state_template(FLAT).fill(k, v + k, -v, v)),
             (C.joint_state, lambda k: C.joint_state_template([]).fill(k, [], [], [])),
             (C.multi_array, lambda k: C.multi_array_template([], 3).fill(None, v[:3] + k)),
             (C.multi_array, lambda k: C.multi_array_template(
                 [(d.label, d.size, d.stride) for d in layout.dim], size).fill(
                 None, np.resize(v, size) + k))]
    for decode, make in cases:
        decode(make(1))                                   # the full read: layout known
        fast = decode(make(2_000_000_123))
        C._LAYOUTS.clear()
        assert as_tree(fast) == as_tree(decode(make(2_000_000_123)))
    C.joint_state(C.joint_state_template(FLAT).fill(0, v, v, v))
    other = C.joint_state_template(FLAT[::-1]).fill(5, v, v, v)   # same length, other names
    assert C.joint_state(other).name == FLAT[::-1]
    template = C.joint_state_template(FLAT[::-1])
    bad = bytearray(template.fill(5, v, v, v))
    at = template.blocks[2][0]                            # the effort values
    count_at = at - 4 if bad[at - 4:at] == (6).to_bytes(4, "little") else at - 8
    bad[count_at] = 7                                     # the effort count: 7, not 6
    with pytest.raises(T.MessageError):
        C.joint_state(bytes(bad))
    C.pose(C.pose_template("world").fill(0, v[:3], v[2:6]))
    with pytest.raises(T.MessageError):
        C.pose(C.pose_template("world").fill(0, v[:3], v[2:6])[:-8] + bytes(8)[:4])
