"""The ROS interface of the nodes: topic names, message types, QoS profiles, frame and joint
names, and the conversions between messages and numpy arrays.

This is the only module that names a topic or builds a message; the numerical cores
(:mod:`coord_sim`, :mod:`coord_nn_control`) never import it. Topic names are relative, so a
namespace moves the whole graph, except ``/clock`` (global by ROS convention). Arms and joints
are numbered from 1 in names. Every message of one simulation instant carries the same stamp.

Conversions from messages raise :class:`MessageError` (a ValueError) on malformed content and
return float arrays; the state conversions take ``finite=False`` to pass NaN and infinity
through (the controller holds on them in the same cycle instead of dropping the message);
conversions to messages take array-likes.
"""
from __future__ import annotations

import array
import json
import math
from dataclasses import dataclass
from fractions import Fraction
from typing import Any, Mapping, Sequence

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import (Point, PoseStamped, Transform, Twist, TwistStamped,
                               WrenchStamped)
from rclpy.duration import Duration
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile,
                       ReliabilityPolicy)
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import ColorRGBA, Float64MultiArray, MultiArrayDimension, MultiArrayLayout, String
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint
from visualization_msgs.msg import Marker, MarkerArray

from msg_config.schema import ParameterError

# --- names ------------------------------------------------------------------------------
WORLD_FRAME = "world"

JOINT_STATES = "joint_states"            #: sensor_msgs/JointState, every joint of every arm
OBJECT_POSE = "object/pose"              #: geometry_msgs/PoseStamped (planar: yaw only)
OBJECT_TWIST = "object/twist"            #: geometry_msgs/TwistStamped, world frame
CLOCK = "/clock"                         #: rosgraph_msgs/Clock, the simulation time
MARKERS = "markers"                      #: visualization_msgs/MarkerArray
SIMULATOR_STATUS = "simulator/status"    #: std_msgs/String, one JSON object per event
CONTROLLER_DIAGNOSTICS = "controller/diagnostics"   #: std_msgs/Float64MultiArray, see below
CONTROLLER_STATUS = "controller/status"  #: std_msgs/String, one JSON object per event
OBJECT_TRAJECTORY = "object/trajectory"  #: trajectory_msgs/MultiDOFJointTrajectory, the object
OBJECT_TARGET = "object/target"          #: geometry_msgs/PoseStamped, a pose to reach

# message type of each topic
JOINT_STATE_TYPE, POSE_TYPE, TWIST_TYPE = JointState, PoseStamped, TwistStamped
WRENCH_TYPE, CLOCK_TYPE, MARKER_TYPE = WrenchStamped, Clock, MarkerArray
COMMAND_TYPE, STATUS_TYPE, DIAGNOSTICS_TYPE = Float64MultiArray, String, Float64MultiArray
TRAJECTORY_TYPE, TARGET_TYPE = MultiDOFJointTrajectory, PoseStamped


def wrench_topic(arm: int) -> str:
    """``armI/wrench`` (WrenchStamped): the wrench arm ``I`` (1-based) exerts on the object."""
    return f"arm{arm}/wrench"


def command_topic(arm: int) -> str:
    """``armI/effort_controller/commands`` (Float64MultiArray): arm ``I``'s joint torques,
    the topic of a ros2_control effort controller."""
    return f"arm{arm}/effort_controller/commands"


def joint_names(m: int, n: int) -> tuple[tuple[str, ...], ...]:
    """Joint names per arm, ``arm1_joint1`` .. ``armM_jointN``.

    >>> joint_names(2, 2)
    (('arm1_joint1', 'arm1_joint2'), ('arm2_joint1', 'arm2_joint2'))
    """
    return tuple(tuple(f"arm{i}_joint{j}" for j in range(1, n + 1)) for i in range(1, m + 1))


@dataclass(frozen=True)
class Interface:
    """The names one system's nodes use (from the ``INTERFACE_PARAMS`` of
    :mod:`msg_config.node_params`): joint names (m, n), the state topics, one wrench and one
    command topic per arm, and the frame of the pose, twist and wrenches."""

    joint_names: tuple[tuple[str, ...], ...]
    joint_states: str
    wrenches: tuple[str, ...]
    commands: tuple[str, ...]
    object_pose: str
    object_twist: str
    world_frame: str


def interface(settings: Mapping[str, Any], m: int, n: int,
              default_joints: Sequence[Sequence[str]] | None = None) -> Interface:
    """The :class:`Interface` of ``settings`` (validated ``INTERFACE_PARAMS`` values) for m
    arms of n joints; an empty list means today's names (``default_joints`` if given, else
    :func:`joint_names`; :func:`wrench_topic`, :func:`command_topic`). Raises ParameterError
    when a list has not one entry per joint or per arm.

    >>> interface({"joint_names": (), "joint_states_topic": "joint_states",
    ...            "wrench_topics": ("l/wrench", "r/wrench"), "command_topics": (),
    ...            "object_pose_topic": "object/pose", "object_twist_topic": "object/twist",
    ...            "world_frame": "world"}, 2, 1).commands
    ('arm1/effort_controller/commands', 'arm2/effort_controller/commands')
    """
    def listed(name: str, default: tuple[str, ...], count: int, what: str) -> tuple[str, ...]:
        values = tuple(settings[name]) or default
        if len(values) != count:
            raise ParameterError(f"{name}: {len(values)} entries, expected {count} ({what})")
        return values
    defaults = joint_names(m, n) if default_joints is None else default_joints
    flat = listed("joint_names", tuple(j for arm in defaults for j in arm), m * n,
                  f"{m} arms of {n} joints, arm after arm")
    return Interface(
        joint_names=tuple(flat[i * n:(i + 1) * n] for i in range(m)),
        joint_states=settings["joint_states_topic"],
        wrenches=listed("wrench_topics", tuple(wrench_topic(i) for i in range(1, m + 1)), m,
                        "one per arm"),
        commands=listed("command_topics", tuple(command_topic(i) for i in range(1, m + 1)),
                        m, "one per arm"),
        object_pose=settings["object_pose_topic"], object_twist=settings["object_twist_topic"],
        world_frame=settings["world_frame"])


# --- QoS --------------------------------------------------------------------------------
def _reliable(depth: int, durability: DurabilityPolicy) -> QoSProfile:
    """Reliable, keep last ``depth``."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE, durability=durability)


#: What subscribers of the state, command, marker and diagnostics topics request: reliable,
#: keep last 10, volatile (so they hear a volatile publisher, e.g. ros2_control's
#: SystemDefaultsQoS, as well as a transient local one).
STATE_QOS = _reliable(10, DurabilityPolicy.VOLATILE)
COMMAND_QOS = STATE_QOS
#: What the nodes offer on those topics: the same, transient local, so that a subscriber
#: asking for it (the launcher's recorder) gets the last 10 messages it missed while it was
#: being matched; volatile subscribers get no history.
OFFERED_QOS = _reliable(10, DurabilityPolicy.TRANSIENT_LOCAL)
#: What a recorder requests on those topics: transient local (the first messages are not
#: lost to discovery), keep last 100.
RECORDER_QOS = _reliable(100, DurabilityPolicy.TRANSIENT_LOCAL)


def state_qos(deadline: float = 0.0, lease: float = 0.0,
              base: QoSProfile = STATE_QOS) -> QoSProfile:
    """``base`` (STATE_QOS to subscribe, OFFERED_QOS to publish) with a deadline (the longest
    gap between two messages, s) and an automatic liveliness lease (s); 0 leaves either
    unbounded. A publisher offers them, a subscriber requests them; DDS connects the two only
    if the offer is at most the request (so a subscriber that requests neither hears every
    publisher), and reports a missed deadline and a lost liveliness to both sides as QoS
    events."""
    def duration(seconds: float) -> Duration:
        return Duration(nanoseconds=to_nanoseconds(seconds)) if seconds > 0 else \
            Duration(seconds=0)      # rmw's "infinite" (the default)
    return QoSProfile(history=base.history, depth=base.depth, reliability=base.reliability,
                      durability=base.durability, deadline=duration(deadline),
                      liveliness=LivelinessPolicy.AUTOMATIC,
                      liveliness_lease_duration=duration(lease))

def describe_qos(profile: QoSProfile) -> str:
    """A QoS profile in words, e.g. ``reliable, volatile, keep last 10, deadline none,
    liveliness automatic lease infinite`` (the history is left out where unknown, as in the
    profiles the graph reports for other nodes' endpoints)."""
    def seconds(duration: Duration, unbounded: str) -> str:
        ns = duration.nanoseconds
        return unbounded if ns <= 0 or ns >= 2**62 else f"{ns / 1e9:g} s"
    history = {HistoryPolicy.KEEP_LAST: f"keep last {profile.depth}, ",
               HistoryPolicy.KEEP_ALL: "keep all, "}.get(profile.history, "")  # graph: unknown
    return (f"{profile.reliability.name.lower().replace('_', ' ')}, "
            f"{profile.durability.name.lower().replace('_', ' ')}, {history}deadline "
            f"{seconds(profile.deadline, 'none')}, liveliness "
            f"{profile.liveliness.name.lower().replace('_', ' ')} lease "
            f"{seconds(profile.liveliness_lease_duration, 'infinite')}")


#: /clock as rclcpp's ClockQoS and rclpy's time source: best effort, keep last 1.
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.BEST_EFFORT,
                       durability=DurabilityPolicy.VOLATILE)
#: Status events are latched: a late subscriber still sees the last ones (e.g. ``done``).
STATUS_QOS = _reliable(10, DurabilityPolicy.TRANSIENT_LOCAL)


class MessageError(ValueError):
    """A message does not have the content its topic promises; the text says what is wrong."""


class FrameError(MessageError):
    """A stamped message in another frame than the one its topic promises."""


def _floats(values) -> array.array:
    return array.array("d", np.asarray(values, dtype=float).ravel().tobytes())


def _finite(values, what: str, finite: bool = True) -> np.ndarray:
    """``values`` as a float array; MessageError if ``finite`` and any is NaN or infinite."""
    arr = np.array(values, dtype=float)
    if finite and not np.isfinite(arr).all():
        raise MessageError(f"{what}: non-finite values {arr.tolist()}")
    return arr


# --- time -------------------------------------------------------------------------------
def to_nanoseconds(seconds: float | Fraction) -> int:
    """``seconds`` as whole nanoseconds, rounded exactly (no floating-point product).

    >>> to_nanoseconds(0.001) * 3 == to_nanoseconds(3 * Fraction(0.001))
    True
    """
    return round(Fraction(seconds) * 1_000_000_000)


def time_msg(seconds: float | Fraction) -> Time:
    """builtin_interfaces/Time of a simulation time in seconds (nearest nanosecond)."""
    sec, nanosec = divmod(to_nanoseconds(seconds), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


def time_nanoseconds(stamp: Time) -> int:
    """A builtin_interfaces/Time as integer nanoseconds."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def time_seconds(stamp: Time) -> float:
    """A builtin_interfaces/Time in seconds.

    >>> time_seconds(time_msg(1.25))
    1.25
    """
    return time_nanoseconds(stamp) / 1e9


def clock_msg(stamp: Time) -> Clock:
    return Clock(clock=stamp)


# --- joint states -----------------------------------------------------------------------
def joint_state_msg(names: Sequence[Sequence[str]], q, dq, tau, stamp: Time) -> JointState:
    """JointState of all arms: ``names`` (m, n) as from :func:`joint_names`, joint angles
    ``q``, rates ``dq`` and applied torques ``tau`` (m, n), arm after arm."""
    flat = [name for arm in names for name in arm]
    msg = JointState(name=flat, position=_floats(q), velocity=_floats(dq), effort=_floats(tau))
    msg.header.stamp = stamp
    if not len(msg.position) == len(msg.velocity) == len(msg.effort) == len(flat):
        raise MessageError(f"joint_state_msg: {len(flat)} names but arrays of "
                           f"{len(msg.position)}, {len(msg.velocity)}, {len(msg.effort)} values")
    return msg


def joint_state_arrays(msg: JointState, names: Sequence[Sequence[str]], finite: bool = True,
                       fields: Sequence[str] = ("position", "velocity", "effort")):
    """One (m, n) array per entry of ``fields`` (default ``(q, dq, effort)``) in the order of
    ``names`` (m, n), from a JointState holding them in any order, and maybe other joints
    (ignored, as are the fields not asked for: joint_state_broadcaster fills what a joint
    lacks with NaN). Raises MessageError on missing or repeated names, an asked-for array
    whose length is not the number of names, and (with ``finite``) non-finite values of the
    named joints."""
    expected = [name for arm in names for name in arm]
    got = list(msg.name)
    if len(set(got)) != len(got):
        raise MessageError(f"joint_states: repeated joint names in {got}")
    missing = [name for name in expected if name not in set(got)]
    if missing:
        raise MessageError(f"joint_states: missing joints {missing} (it has {got})")
    position = {name: k for k, name in enumerate(got)}
    index = [position[name] for name in expected]
    shape = (len(names), len(expected) // max(len(names), 1))
    out = []
    for field in fields:
        values = getattr(msg, field)
        if len(values) != len(got):
            raise MessageError(f"joint_states: {field} has {len(values)} values for "
                               f"{len(got)} joints")
        out.append(_finite(np.asarray(values, dtype=float)[index], f"joint_states {field}",
                           finite).reshape(shape))
    return tuple(out)


def check_frame(msg, frame: str, what: str) -> None:
    """MessageError unless the header's frame_id is ``frame`` (this package transforms
    nothing: a pose, twist or wrench in another frame would be read wrong)."""
    if msg.header.frame_id != frame:
        raise FrameError(f"{what} is in frame {msg.header.frame_id!r}, expected {frame!r}")


# --- object pose, twist, wrenches --------------------------------------------------------
def pose_msg(x_o, stamp: Time, frame_id: str = WORLD_FRAME) -> PoseStamped:
    """PoseStamped of a planar pose ``(x, y, theta)``: z = 0, yaw ``theta`` as a quaternion."""
    x, y, theta = (float(v) for v in x_o)
    msg = PoseStamped()
    msg.header.stamp, msg.header.frame_id = stamp, frame_id
    msg.pose.position.x, msg.pose.position.y = x, y
    msg.pose.orientation.z, msg.pose.orientation.w = math.sin(theta / 2), math.cos(theta / 2)
    return msg


def pose_array(msg: PoseStamped, tol: float = 1e-6, finite: bool = True) -> np.ndarray:
    """``(x, y, theta)`` of a planar PoseStamped, theta in [-pi, pi]. Raises MessageError
    unless the quaternion is a unit rotation about z (within ``tol``) and (with ``finite``)
    values are finite; without, a non-finite quaternion gives theta = nan."""
    p, o = msg.pose.position, msg.pose.orientation
    position = _finite([p.x, p.y], "pose position", finite)
    qx, qy, qz, qw = _finite([o.x, o.y, o.z, o.w], "pose orientation", finite)
    if not math.isfinite(qx + qy + qz + qw):
        return np.array([*position, math.nan])
    if abs(math.hypot(qx, qy, qz, qw) - 1.0) > tol or math.hypot(qx, qy) > tol:
        raise MessageError(f"pose orientation {[qx, qy, qz, qw]} is not a unit yaw rotation")
    if qw < 0:                           # q and -q are the same rotation
        qz, qw = -qz, -qw
    return np.array([*position, 2.0 * math.atan2(qz, qw)])


def twist_msg(dx_o, stamp: Time, frame_id: str = WORLD_FRAME) -> TwistStamped:
    """TwistStamped of a planar velocity ``(x', y', theta')``."""
    msg = TwistStamped()
    msg.header.stamp, msg.header.frame_id = stamp, frame_id
    msg.twist.linear.x, msg.twist.linear.y, msg.twist.angular.z = (float(v) for v in dx_o)
    return msg


def twist_array(msg: TwistStamped, finite: bool = True) -> np.ndarray:
    """``(x', y', theta')`` of a TwistStamped (the out-of-plane components are ignored)."""
    t = msg.twist
    return _finite([t.linear.x, t.linear.y, t.angular.z], "twist", finite)


def wrench_msg(F, stamp: Time, frame_id: str = WORLD_FRAME) -> WrenchStamped:
    """WrenchStamped of a planar wrench ``(fx, fy, mz)``."""
    msg = WrenchStamped()
    msg.header.stamp, msg.header.frame_id = stamp, frame_id
    msg.wrench.force.x, msg.wrench.force.y, msg.wrench.torque.z = (float(v) for v in F)
    return msg


def wrench_array(msg: WrenchStamped, finite: bool = True) -> np.ndarray:
    """``(fx, fy, mz)`` of a WrenchStamped (the out-of-plane components are ignored)."""
    w = msg.wrench
    return _finite([w.force.x, w.force.y, w.torque.z], "wrench", finite)


def pose3_arrays(msg: PoseStamped, tol: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Position (3,) and unit quaternion ``(x, y, z, w)`` (4,) of a 3-D PoseStamped (the
    spatial scenario's box); MessageError on non-finite values or a quaternion whose norm is
    not 1 within ``tol``."""
    p, o = msg.pose.position, msg.pose.orientation
    quat = _finite([o.x, o.y, o.z, o.w], "pose orientation")
    if abs(float(np.linalg.norm(quat)) - 1.0) > tol:
        raise MessageError(f"pose orientation {quat.tolist()} is not a unit quaternion")
    return _finite([p.x, p.y, p.z], "pose position"), quat


def twist6_array(msg: TwistStamped, finite: bool = True) -> np.ndarray:
    """``[v, omega]`` (6,) of a TwistStamped."""
    t = msg.twist
    return _finite([t.linear.x, t.linear.y, t.linear.z, t.angular.x, t.angular.y,
                    t.angular.z], "twist", finite)


def wrench6_array(msg: WrenchStamped, finite: bool = True) -> np.ndarray:
    """``[f, n]`` (6,) of a WrenchStamped."""
    w = msg.wrench
    return _finite([w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z],
                   "wrench", finite)


def state_arrays(msg, kind: str, names: Interface, what: str):
    """The arrays of a state message for the controller, NaN and infinity passed through (it
    holds on them in that cycle): of ``kind`` ``joints`` (q, dq) in the order of
    ``names.joint_names``, else one array of a ``pose``, ``twist``, ``wrench`` (planar) or
    ``wrench6`` in ``names.world_frame`` (FrameError otherwise; ``what`` names the message).
    MessageError when malformed."""
    if kind == "joints":
        return joint_state_arrays(msg, names.joint_names, finite=False,
                                  fields=("position", "velocity"))
    check_frame(msg, names.world_frame, what)
    return _STATE_ARRAYS[kind](msg, finite=False)


_STATE_ARRAYS = {"pose": pose_array, "twist": twist_array, "wrench": wrench_array,
                 "wrench6": wrench6_array}


# --- object references -----------------------------------------------------------------
def _yaw(rotation, what: str, tol: float = 1e-6) -> float:
    """The yaw of a quaternion that is a unit rotation about z; MessageError otherwise."""
    qx, qy, qz, qw = _finite([rotation.x, rotation.y, rotation.z, rotation.w], what)
    if abs(math.hypot(qx, qy, qz, qw) - 1.0) > tol or math.hypot(qx, qy) > tol:
        raise MessageError(f"{what} {[qx, qy, qz, qw]} is not a unit yaw rotation")
    return 2.0 * math.atan2(qz, qw) if qw >= 0 else 2.0 * math.atan2(-qz, -qw)


def target_array(msg: PoseStamped, frame: str = WORLD_FRAME) -> np.ndarray:
    """``(x, y, theta)`` of an ``object/target`` pose: in ``frame``, z = 0 (within 1e-6 m),
    a yaw rotation, finite; MessageError otherwise."""
    check_frame(msg, frame, "target")
    if abs(msg.pose.position.z) > 1e-6 or not math.isfinite(msg.pose.position.z):
        raise MessageError(f"target z = {msg.pose.position.z}: the object moves in the plane z = 0")
    p = msg.pose.position
    return np.array([*_finite([p.x, p.y], "target position"),
                     _yaw(msg.pose.orientation, "target orientation")])


def trajectory_msg(times, poses, vels=None, accs=None, frame_id: str = WORLD_FRAME,
                   joint: str = "object") -> MultiDOFJointTrajectory:
    """An ``object/trajectory`` message: one joint (the object), per point its pose
    ``(x, y, theta)`` as a transform and, if given, its velocity and acceleration as twists."""
    msg = MultiDOFJointTrajectory(joint_names=[joint])
    msg.header.frame_id = frame_id
    for k, (t, x) in enumerate(zip(times, np.asarray(poses, dtype=float))):
        point = MultiDOFJointTrajectoryPoint()
        point.transforms = [_transform(x)]
        for values, field in ((vels, "velocities"), (accs, "accelerations")):
            if values is not None:
                twist = Twist()
                twist.linear.x, twist.linear.y, twist.angular.z = (float(v) for v in values[k])
                setattr(point, field, [twist])
        point.time_from_start = Duration(nanoseconds=to_nanoseconds(t)).to_msg()
        msg.points.append(point)
    return msg


def _transform(x) -> Transform:
    tf = Transform()
    tf.translation.x, tf.translation.y = float(x[0]), float(x[1])
    tf.rotation.z, tf.rotation.w = math.sin(x[2] / 2), math.cos(x[2] / 2)
    return tf


def trajectory_arrays(msg: MultiDOFJointTrajectory, frame: str = WORLD_FRAME):
    """``(times, poses, vels, accs)`` of an ``object/trajectory`` message: times (k,) from
    ``time_from_start`` (s), poses (k, 3) with the yaw unwrapped along the points, and
    velocities and accelerations (k, 3) or None when no point gives them (all points or none).
    MessageError on another frame, not exactly one joint, a point without exactly one
    transform, an out-of-plane pose, a non-yaw rotation or non-finite values. Times are
    checked by the reference's feasibility check (empty, unordered), not here."""
    check_frame(msg, frame, "trajectory")
    if len(msg.joint_names) != 1:
        raise MessageError(f"trajectory has joints {list(msg.joint_names)}: expected one, the "
                           f"object")
    times, poses, derivatives = [], [], {"velocities": [], "accelerations": []}
    for k, point in enumerate(msg.points):
        if len(point.transforms) != 1:
            raise MessageError(f"trajectory point {k}: {len(point.transforms)} transforms, "
                               f"expected 1")
        tr = point.transforms[0].translation
        if abs(tr.z) > 1e-6 or not math.isfinite(tr.z):
            raise MessageError(f"trajectory point {k}: z = {tr.z}, the object moves in z = 0")
        poses.append([*_finite([tr.x, tr.y], f"trajectory point {k} position"),
                      _yaw(point.transforms[0].rotation, f"trajectory point {k} rotation")])
        times.append(point.time_from_start.sec + point.time_from_start.nanosec * 1e-9)
        for field, values in derivatives.items():
            given = getattr(point, field)
            if len(given) > 1:
                raise MessageError(f"trajectory point {k}: {len(given)} {field}, expected 0 "
                                   f"or 1")
            values.append(None if not given else _finite(
                [given[0].linear.x, given[0].linear.y, given[0].angular.z],
                f"trajectory point {k} {field}"))
    out = []
    for field, values in derivatives.items():
        given = [v is not None for v in values]
        if any(given) and not all(given):
            raise MessageError(f"trajectory: {field} given for some points only")
        out.append(np.array(values) if values and all(given) else None)
    poses = np.array(poses, dtype=float).reshape(-1, 3)
    if len(poses):
        poses[:, 2] = np.unwrap(poses[:, 2])
    return np.array(times, dtype=float), poses, out[0], out[1]


# --- commands ---------------------------------------------------------------------------
def command_msg(tau) -> Float64MultiArray:
    """Effort command of one arm: its n joint torques."""
    return Float64MultiArray(data=_floats(tau))


def command_array(msg: Float64MultiArray, n: int) -> np.ndarray:
    """The (n,) torques of a command; MessageError on another length or non-finite values."""
    if len(msg.data) != n:
        raise MessageError(f"command has {len(msg.data)} values, expected {n}")
    return _finite(msg.data, "command")


# --- status -----------------------------------------------------------------------------
def status_msg(event: str, **fields: Any) -> String:
    """One status event as a JSON object ``{"event": event, **fields}``."""
    return String(data=json.dumps({"event": event, **fields}, sort_keys=True))


def status_fields(msg: String) -> dict[str, Any]:
    """The JSON object of a status message."""
    try:
        fields = json.loads(msg.data)
    except json.JSONDecodeError as exc:
        raise MessageError(f"status is not JSON: {exc}") from None
    if not isinstance(fields, dict) or "event" not in fields:
        raise MessageError(f"status is not an event object: {msg.data!r}")
    return fields


# --- markers ----------------------------------------------------------------------------
_ARM_COLOR = ColorRGBA(r=0.2, g=0.4, b=0.9, a=1.0)
_OBJECT_COLOR = ColorRGBA(r=0.9, g=0.5, b=0.1, a=1.0)


def _line_strip(ns: str, index: int, points, color: ColorRGBA, width: float, stamp: Time,
                frame_id: str) -> Marker:
    marker = Marker(ns=ns, id=index, type=Marker.LINE_STRIP, action=Marker.ADD, color=color,
                    points=[Point(x=float(p[0]), y=float(p[1]),
                                  z=float(p[2]) if len(p) > 2 else 0.0) for p in points])
    marker.header.stamp, marker.header.frame_id = stamp, frame_id
    marker.pose.orientation.w = 1.0
    marker.scale.x = width
    return marker


def markers_msg(arm_points: Sequence, object_points, stamp: Time,
                frame_id: str = WORLD_FRAME) -> MarkerArray:
    """Arms as LINE_STRIPs through their joints and tip (each (k, 2) points in the plane or
    (k, 3) in space), the object as a closed LINE_STRIP through its grasp points ((m, 2) or
    (m, 3))."""
    obj = np.asarray(object_points, dtype=float)
    outline = obj if len(obj) < 3 else np.vstack([obj, obj[:1]])
    return MarkerArray(markers=[
        *(_line_strip("arms", i, pts, _ARM_COLOR, 0.04, stamp, frame_id)
          for i, pts in enumerate(arm_points, 1)),
        _line_strip("object", 0, outline, _OBJECT_COLOR, 0.08, stamp, frame_id)])


# --- controller diagnostics --------------------------------------------------------------
#: Segments of ``controller/diagnostics``, in order: (label, size) with size "n" (object
#: coordinates), "mn" (stacked per arm) or 1. ``norm_*`` are Frobenius norms of the
#: estimates D^_M, C^_M, G^_M and of all network weights; ``holding`` and ``latched`` are 1
#: while the command is the safe hold / a fault is latched, else 0; ``speed`` is the
#: reference clock's rate (the singularity guard's s, 0 while holding); ``clamped`` and
#: ``rate_limited`` count the torque elements the torque limit and the rate limit changed.
DIAGNOSTICS_SEGMENTS: tuple[tuple[str, str | int], ...] = (
    ("t", 1), ("e_o", "n"), ("de_o", "n"), ("r_o", "n"), ("u_M", "n"), ("F_I", "mn"),
    ("e_I", "mn"), ("F_Ic", "mn"), ("norm_D_hat", 1), ("norm_C_hat", 1), ("norm_G_hat", 1),
    ("norm_weights", 1), ("holding", 1), ("latched", 1), ("speed", 1), ("clamped", 1),
    ("rate_limited", 1), ("x_od", "n"))


def _segment_sizes(m: int, n: int) -> list[tuple[str, int]]:
    return [(label, {"n": n, "mn": m * n}.get(size, size)) for label, size in DIAGNOSTICS_SEGMENTS]


def diagnostics_layout(m: int, n: int) -> MultiArrayLayout:
    """The layout of ``controller/diagnostics``: one dimension per segment of
    :data:`DIAGNOSTICS_SEGMENTS`, labelled by name, with ``size`` its length and ``stride``
    its offset in ``data`` (the segments follow each other; not a nested array)."""
    dims, offset = [], 0
    for label, size in _segment_sizes(m, n):
        dims.append(MultiArrayDimension(label=label, size=size, stride=offset))
        offset += size
    return MultiArrayLayout(dim=dims, data_offset=0)


def diagnostics_msg(values: Mapping[str, Any], m: int, n: int) -> Float64MultiArray:
    """``controller/diagnostics`` from one array-like per segment label."""
    parts = []
    for label, size in _segment_sizes(m, n):
        part = np.asarray(values[label], dtype=float).ravel()
        if part.size != size:
            raise MessageError(f"diagnostics {label}: {part.size} values, expected {size}")
        parts.append(part)
    return Float64MultiArray(layout=diagnostics_layout(m, n), data=_floats(np.concatenate(parts)))


def diagnostics_arrays(msg: Float64MultiArray) -> dict[str, np.ndarray]:
    """The segments of a ``controller/diagnostics`` message by label."""
    data = np.array(msg.data, dtype=float)
    out = {}
    for dim in msg.layout.dim:
        if dim.stride + dim.size > data.size:
            raise MessageError(f"diagnostics {dim.label}: segment beyond the data")
        out[dim.label] = data[dim.stride:dim.stride + dim.size]
    return out
