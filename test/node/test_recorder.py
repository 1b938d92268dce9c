"""coord_nn_control.tools.recording: complete message definitions that mcap_ros2 parses, and
MCAP files recorded from real rclpy topics that read back field for field, with rosbag2's
conventions."""
import array
import errno
import shutil
import time
import uuid
from types import SimpleNamespace

import numpy as np
import pytest
import rclpy
import yaml
from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import (Point, Pose, PoseStamped, Quaternion, Twist, TwistStamped,
                               Vector3, Wrench, WrenchStamped)
from lifecycle_msgs.msg import Transition
from mcap.reader import make_reader
from mcap_ros2._dynamic import generate_dynamic
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.context import Context
from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rmw_dds_common.msg import Gid, NodeEntitiesInfo
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CompressedImage, JointState
from std_msgs.msg import (ColorRGBA, Float64MultiArray, Header, MultiArrayDimension,
                          MultiArrayLayout, String)
from visualization_msgs.msg import Marker, MarkerArray, MeshFile, UVCoordinate

from coord_nn_control.tools.recording import (DEFINITION_DELIMITER, RecordingError,
                                              TopicRecorder, _interface_file,
                                              message_definition, read_messages, summary,
                                              type_hash, type_name)

RELIABLE = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
BEST_EFFORT = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)


# --- sample messages (float32 fields hold float32-exact values) ---------------------------
def header(sec: int, frame: str = "world") -> Header:
    return Header(stamp=Time(sec=sec, nanosec=123_456_789), frame_id=frame)


def joint_state(k: int) -> JointState:
    return JointState(header=header(k), name=["arm1_joint1", "arm1_joint2", "arm2_joint1"],
                      position=[0.1 * k, -1.25, 3.0e-9], velocity=[1.0, 2.0, -3.5 * k],
                      effort=[])


def pose(k: int) -> PoseStamped:
    return PoseStamped(header=header(k, "object"), pose=Pose(
        position=Point(x=0.3, y=-0.55 * k, z=0.0),
        orientation=Quaternion(x=0.0, y=0.0, z=0.2588190451025208, w=0.9659258262890683)))


def twist(k: int) -> TwistStamped:
    return TwistStamped(header=header(k), twist=Twist(linear=Vector3(x=0.01 * k, y=-2.0),
                                                      angular=Vector3(z=1e300)))


def wrench(k: int) -> WrenchStamped:
    return WrenchStamped(header=header(k, "arm2_tip"), wrench=Wrench(
        force=Vector3(x=-4.5, y=0.1 * k, z=7.0), torque=Vector3(x=0.0, y=-0.0, z=2.25)))


def diagnostics(k: int) -> Float64MultiArray:
    return Float64MultiArray(layout=MultiArrayLayout(dim=[
        MultiArrayDimension(label="arm", size=2, stride=6),
        MultiArrayDimension(label="joint", size=3, stride=3)], data_offset=k),
        data=[float(i) / 7.0 + k for i in range(6)])


def clock(k: int) -> Clock:
    return Clock(clock=Time(sec=1000 + k, nanosec=999_999_999))


def markers(k: int) -> MarkerArray:
    cube = Marker(header=header(k), ns="object", id=k, type=Marker.CUBE, action=Marker.ADD,
                  pose=pose(k).pose, scale=Vector3(x=0.1, y=0.2, z=0.3),
                  color=ColorRGBA(r=1.0, g=0.5, b=0.25, a=0.75),
                  lifetime=Duration(sec=1, nanosec=500), frame_locked=True,
                  text=f"cube {k}", mesh_resource="package://x/mesh.stl",
                  mesh_use_embedded_materials=True)
    strip = Marker(header=header(k), ns="arm1", id=2, type=Marker.LINE_STRIP,
                   points=[Point(x=0.0, y=0.0, z=0.0), Point(x=0.5, y=0.25, z=-1.0)],
                   colors=[ColorRGBA(r=0.125, g=0.0, b=1.0, a=1.0)] * 2,
                   texture_resource="embedded://tex",
                   texture=CompressedImage(header=header(k), format="png",
                                           data=bytes([0, 1, 2, 255])),
                   uv_coordinates=[UVCoordinate(u=0.5, v=0.75)],
                   mesh_file=MeshFile(filename="m.dae", data=bytes([9, 8, 7])))
    return MarkerArray(markers=[cube, strip, Marker(action=Marker.DELETEALL)])


SAMPLES = {JointState: joint_state, PoseStamped: pose, TwistStamped: twist,
           WrenchStamped: wrench, Float64MultiArray: diagnostics, Clock: clock,
           MarkerArray: markers, String: lambda k: String(data=f"event {k}: ü ✓")}
# Bounded arrays and strings, fixed arrays, constants: from packages the rclpy wheels ship.
EXTRA = {ParameterDescriptor: lambda k: ParameterDescriptor(
             name="gain", type=3, description="d", read_only=True, dynamic_typing=False,
             floating_point_range=[FloatingPointRange(from_value=0.0, to_value=2.0, step=0.5)]),
         NodeEntitiesInfo: lambda k: NodeEntitiesInfo(
             node_namespace="/ns", node_name="n",
             reader_gid_seq=[Gid(data=list(range(16)))], writer_gid_seq=[]),
         Transition: lambda k: Transition(id=Transition.TRANSITION_ACTIVATE, label="activate")}


def plain(value):
    """A message (rclpy or mcap_ros2's dynamic one) as nested dicts and lists, for comparison."""
    if hasattr(value, "get_fields_and_field_types"):
        return {f: plain(getattr(value, f)) for f in value.get_fields_and_field_types()}
    if isinstance(value, SimpleNamespace):
        return {f: plain(getattr(value, f)) for f in type(value).__slots__}
    if isinstance(value, (bytes, bytearray)):
        return list(value)
    if isinstance(value, (list, tuple, array.array, np.ndarray)):
        return [plain(v) for v in value]
    return value.item() if isinstance(value, np.generic) else value


# --- message definitions --------------------------------------------------------------
def blocks(definition: str) -> list[tuple[str, str]]:
    """Split a ros2msg definition into (name, text), the root named ''."""
    parts = definition.split("\n" + DEFINITION_DELIMITER)
    out = [("", parts[0])]
    for part in parts[1:]:
        first, _, text = part.partition("\n")
        assert first.startswith("MSG: ")
        out.append((first[5:], text))
    return out


@pytest.mark.parametrize("msg_type", list(SAMPLES) + list(EXTRA), ids=lambda t: t.__name__)
def test_definition_is_complete_and_mcap_ros2_decodes_with_it(msg_type):
    name = type_name(msg_type)
    definition = message_definition(msg_type)
    parts = blocks(definition)
    # each block is an installed .msg file, verbatim; every type appears once
    assert parts[0][1] == _interface_file(name, ".msg").read_text()
    for dep, text in parts[1:]:
        assert text == _interface_file(dep, ".msg").read_text()
    names = [dep for dep, _ in parts[1:]]
    assert len(names) == len(set(names))
    # the dependencies are exactly the referenced types of rosidl's own type description
    described = _interface_file(name, ".json").read_text()
    referenced = {t["type_name"].replace("/msg/", "/") for t in yaml.safe_load(described)[
        "type_description_msg"]["referenced_type_descriptions"]}
    assert set(names) == referenced
    # mcap_ros2 parses it and decodes rclpy's CDR to the same field values
    sample = (SAMPLES | EXTRA)[msg_type](3)
    decoded = generate_dynamic(name, definition)[name](serialize_message(sample))
    assert plain(decoded) == plain(sample)
    assert type_hash(msg_type).startswith("RIHS01_") and len(type_hash(msg_type)) == 71


def test_definition_layout_is_rosbag2s():
    """Root text first; then depth first, sorted, each once: 80 '=' and 'MSG: pkg/Type'."""
    def msg(name):
        return _interface_file(name, ".msg").read_text()
    bar = "=" * 80
    expected = (msg("geometry_msgs/TwistStamped")
                + f"\n{bar}\nMSG: geometry_msgs/Twist\n" + msg("geometry_msgs/Twist")
                + f"\n{bar}\nMSG: geometry_msgs/Vector3\n" + msg("geometry_msgs/Vector3")
                + f"\n{bar}\nMSG: std_msgs/Header\n" + msg("std_msgs/Header")
                + f"\n{bar}\nMSG: builtin_interfaces/Time\n" + msg("builtin_interfaces/Time"))
    assert message_definition(TwistStamped) == expected
    assert message_definition("geometry_msgs/msg/TwistStamped") == expected
    assert message_definition(String) == msg("std_msgs/String")   # no dependencies


def test_definition_errors():
    with pytest.raises(TypeError, match="not a generated ROS 2 message class"):
        message_definition(dict)
    with pytest.raises(LookupError, match="NoSuchType"):
        message_definition("std_msgs/msg/NoSuchType")
    with pytest.raises(ValueError, match="not a ROS message type name"):
        message_definition("std_msgs")


# --- recording ------------------------------------------------------------------------
@pytest.fixture
def ros():
    """A dedicated rclpy context, a talker and a recorder node, and a unique namespace."""
    ctx = Context()
    rclpy.init(context=ctx)
    ns = "/test_recorder_" + uuid.uuid4().hex[:8]
    nodes = []

    def node(name, **kw):
        nodes.append(Node(name, namespace=ns, context=ctx, **kw))
        return nodes[-1]

    yield SimpleNamespace(ctx=ctx, ns=ns, node=node)
    for n in nodes:
        n.destroy_node()
    rclpy.try_shutdown(context=ctx)


def spin_until(executor, condition, timeout=10.0):
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        executor.spin_once(timeout_sec=0.01)


STREAMS = [  # (topic, type, publisher QoS, sample factory)
    ("joint_states", JointState, RELIABLE, joint_state),
    ("object/pose", PoseStamped, RELIABLE, pose),
    ("arm1/wrench", WrenchStamped, RELIABLE, wrench),
    ("controller/diagnostics", Float64MultiArray, RELIABLE, diagnostics),
    ("clock", Clock, BEST_EFFORT, clock),
    ("markers", MarkerArray, RELIABLE, markers),
    ("status", String, QoSProfile(depth=10, durability=DurabilityPolicy.TRANSIENT_LOCAL),
     SAMPLES[String]),
    ("object/twist", TwistStamped, RELIABLE, twist),   # recorded, never published
]


def test_recorded_file_reads_back_exactly_with_rosbag2_conventions(ros, tmp_path):
    talker, listener = ros.node("talker"), ros.node("recorder")
    path = tmp_path / "run.mcap"
    recorder = TopicRecorder(listener, path, [(t, m) for t, m, _, _ in STREAMS],
                             qos=RELIABLE, qos_overrides={"clock": BEST_EFFORT})
    executor = SingleThreadedExecutor(context=ros.ctx)
    executor.add_node(talker)
    executor.add_node(listener)
    pubs = {f"{ros.ns}/{t}": talker.create_publisher(m, t, q) for t, m, q, _ in STREAMS[:-1]}
    spin_until(executor, lambda: all(p.get_subscription_count() for p in pubs.values()))
    sent = {topic: [] for topic in pubs}
    before = listener.get_clock().now().nanoseconds
    for k in range(3):
        for (t, _, _, make), (topic, pub) in zip(STREAMS, pubs.items()):
            sent[topic].append(make(k))
            pub.publish(sent[topic][-1])
            spin_until(executor, lambda: recorder.counts[topic] == k + 1)
    after = listener.get_clock().now().nanoseconds
    recorder.close()
    recorder.close()
    pubs[f"{ros.ns}/joint_states"].publish(joint_state(9))   # after close: not recorded
    executor.spin_once(timeout_sec=0.1)
    executor.shutdown()
    twist_topic = f"{ros.ns}/object/twist"
    assert recorder.counts == {**{t: 3 for t in pubs}, twist_topic: 0}
    assert recorder.dropped == 0

    native = list(read_messages(path, native=True))
    dynamic = list(read_messages(path))
    assert [(t, ns) for t, ns, _ in native] == [(t, ns) for t, ns, _ in dynamic]
    log_times = [ns for _, ns, _ in native]
    assert log_times == sorted(log_times) and before <= log_times[0] and log_times[-1] <= after
    for topic, messages in sent.items():
        assert [m for t, _, m in native if t == topic] == messages
        assert [plain(m) for t, _, m in dynamic if t == topic] == [plain(m) for m in messages]
    assert list(read_messages(path, topics=[twist_topic])) == []

    with open(path, "rb") as stream:
        reader = make_reader(stream)
        assert reader.get_header().profile == "ros2"
        info = reader.get_summary()
        rosbag2_meta = [m for m in reader.iter_metadata() if m.name == "rosbag2"]
    assert info is not None and info.statistics.message_count == 21
    assert info.statistics.chunk_count >= 1 and info.chunk_indexes
    channels = {c.topic: c for c in info.channels.values()}
    assert set(channels) == set(pubs) | {twist_topic}
    for topic, msg_type, qos, _ in ((f"{ros.ns}/{t}", m, q, f) for t, m, q, f in STREAMS):
        channel, schema = channels[topic], info.schemas[channels[topic].schema_id]
        assert (schema.name, schema.encoding) == (type_name(msg_type), "ros2msg")
        assert schema.data.decode() == message_definition(msg_type)
        assert channel.message_encoding == "cdr"
        assert info.statistics.channel_message_counts.get(channel.id, 0) == recorder.counts[topic]
        offered = yaml.safe_load(channel.metadata["offered_qos_profiles"])
        assert offered[0]["reliability"] == qos.reliability.name.lower()
        assert offered[0]["durability"] == qos.durability.name.lower()
        # what discovery reports of the publisher (infinite deadline, unknown history), or the
        # subscription's own profile for a topic that nobody published on
        assert offered[0]["deadline"] == ({"sec": 9223372036, "nsec": 854775807}
                                          if topic in pubs else {"sec": 0, "nsec": 0})
        assert offered[0]["history"] == ("unknown" if topic in pubs else "keep_last")
        assert set(offered[0]) == {"history", "depth", "reliability", "durability", "deadline",
                                   "lifespan", "liveliness", "liveliness_lease_duration",
                                   "avoid_ros_namespace_conventions"}
        assert channel.metadata["topic_type_hash"] == type_hash(msg_type)
        endpoints = talker.get_publishers_info_by_topic(topic)
        assert all(str(e.topic_type_hash) == type_hash(msg_type) for e in endpoints)

    # the bag metadata rosbag2 reads its version (and so the QoS format) from
    assert len(rosbag2_meta) == 1
    bag = yaml.safe_load(rosbag2_meta[0].metadata["serialized_metadata"])
    assert bag["version"] == 9 and bag["storage_identifier"] == "mcap"
    assert bag["message_count"] == 21 and bag["relative_file_paths"] == ["run.mcap"]
    assert {"compression_format", "compression_mode", "files", "custom_data", "ros_distro",
            "duration", "starting_time"} <= set(bag)
    topics = {t["topic_metadata"]["name"]: t for t in bag["topics_with_message_count"]}
    assert {t: v["message_count"] for t, v in topics.items()} == recorder.counts
    assert all(set(v["topic_metadata"]) == {"name", "type", "serialization_format",
                                            "offered_qos_profiles", "type_description_hash"}
               for v in topics.values())

    info_dict = summary(path)
    assert info_dict["profile"] == "ros2" and info_dict["message_count"] == 21
    assert (info_dict["start_ns"], info_dict["end_ns"]) == (log_times[0], log_times[-1])
    assert info_dict["topics"][f"{ros.ns}/joint_states"]["type"] == "sensor_msgs/msg/JointState"
    assert {t: v["count"] for t, v in info_dict["topics"].items()} == recorder.counts


def test_log_time_is_the_node_clock_so_sim_time_under_use_sim_time(ros, tmp_path):
    talker = ros.node("talker")
    listener = ros.node("recorder", parameter_overrides=[Parameter("use_sim_time", value=True)])
    recorder = TopicRecorder(listener, tmp_path / "sim.mcap", {"status": String})
    executor = SingleThreadedExecutor(context=ros.ctx)
    executor.add_node(talker)
    executor.add_node(listener)
    clock_pub = talker.create_publisher(Clock, "/clock", BEST_EFFORT)
    status_pub = talker.create_publisher(String, "status", RELIABLE)
    spin_until(executor, lambda: status_pub.get_subscription_count() > 0)
    sim_ns = 42 * 1_000_000_000 + 7

    def clock_is_set():
        clock_pub.publish(Clock(clock=Time(sec=42, nanosec=7)))
        return listener.get_clock().now().nanoseconds == sim_ns

    spin_until(executor, clock_is_set)
    status_pub.publish(String(data="at 42 s"))
    spin_until(executor, lambda: recorder.counts[f"{ros.ns}/status"] == 1)
    recorder.close()
    executor.shutdown()
    [(topic, log_time, message)] = read_messages(tmp_path / "sim.mcap")
    assert (topic, log_time, message.data) == (f"{ros.ns}/status", sim_ns, "at 42 s")


def test_concurrent_callbacks_on_a_multithreaded_executor(ros, tmp_path):
    talker, listener = ros.node("talker"), ros.node("recorder")
    names = [f"stream{i}" for i in range(3)]
    recorder = TopicRecorder(listener, tmp_path / "mt.mcap", {n: String for n in names},
                             callback_group=ReentrantCallbackGroup(), chunk_size=2048)
    executor = MultiThreadedExecutor(num_threads=4, context=ros.ctx)
    executor.add_node(talker)
    executor.add_node(listener)
    pubs = [talker.create_publisher(String, n, RELIABLE) for n in names]
    spin_until(executor, lambda: all(p.get_subscription_count() for p in pubs))
    for k in range(40):
        for name, pub in zip(names, pubs):
            pub.publish(String(data=f"{name} {k}"))
    spin_until(executor, lambda: sum(recorder.counts.values()) == 120, timeout=20)
    recorder.close()
    executor.shutdown()
    got = list(read_messages(tmp_path / "mt.mcap"))
    for name in names:
        assert [m.data for t, _, m in got if t == f"{ros.ns}/{name}"] == [
            f"{name} {k}" for k in range(40)]
    assert summary(tmp_path / "mt.mcap")["message_count"] == 120


def test_completed_chunks_survive_a_crash_before_close(ros, tmp_path):
    node = ros.node("recorder")
    path = tmp_path / "crash.mcap"
    recorder = TopicRecorder(node, path, {"status": String})
    executor = SingleThreadedExecutor(context=ros.ctx)
    executor.add_node(node)
    pub = node.create_publisher(String, "status", RELIABLE)
    spin_until(executor, lambda: pub.get_subscription_count() > 0)
    for k in range(3):
        pub.publish(String(data=str(k)))
        spin_until(executor, lambda: recorder.counts[f"{ros.ns}/status"] == k + 1)
    recorder.flush()
    shutil.copy(path, tmp_path / "copy.mcap")   # the file as a crash would leave it
    recorder.close()
    executor.shutdown()
    assert [m.data for _, _, m in read_messages(tmp_path / "copy.mcap")] == ["0", "1", "2"]
    with pytest.raises(ValueError, match="no summary"):
        summary(tmp_path / "copy.mcap")


def test_bad_path_or_type_raises_before_recording(ros, tmp_path):
    node = ros.node("recorder")
    with pytest.raises(RecordingError, match="cannot create MCAP file .*missing") as err:
        TopicRecorder(node, tmp_path / "missing" / "x.mcap", {"status": String})
    assert isinstance(err.value, OSError) and err.value.errno == errno.ENOENT
    with pytest.raises(RecordingError, match="cannot create MCAP file"):
        TopicRecorder(node, tmp_path, {"status": String})   # a directory
    with pytest.raises(TypeError):
        TopicRecorder(node, tmp_path / "t.mcap", {"status": dict})
    with pytest.raises(ValueError, match="given twice"):
        TopicRecorder(node, tmp_path / "t.mcap", [("status", String), (f"{ros.ns}/status",
                                                                       String)])
    assert not (tmp_path / "t.mcap").exists()
    assert list(node.subscriptions) == []


def test_close_finishes_the_file_even_after_the_node_is_gone(tmp_path):
    ctx = Context()
    rclpy.init(context=ctx)
    node = Node("recorder", namespace="/test_recorder_gone", context=ctx)
    recorder = TopicRecorder(node, tmp_path / "gone.mcap", {"status": String}, qos=5)
    node.destroy_node()
    rclpy.shutdown(context=ctx)
    recorder.close()
    info = summary(tmp_path / "gone.mcap")
    assert info["message_count"] == 0
    offered = yaml.safe_load(info["topics"]["/test_recorder_gone/status"]["offered_qos_profiles"])
    assert (offered[0]["history"], offered[0]["depth"]) == ("keep_last", 5)   # its own QoS
