"""ros2_control interoperability and lifecycle hygiene of the controller node, in process:
probes play a ros2_control cell (joint_state_broadcaster,
force_torque_sensor_broadcaster, effort controllers: SystemDefaultsQoS, their own names) or
the simulator.

What each test trips (remove the change and it fails):

* the default state QoS: a deadline or lease requested by default -> the cell's publishers are
  refused (incompatible QoS) and nothing is answered;
* name parameters / matching by name: default names, or an extra joint refused -> the cell's
  messages are dropped as malformed; a command in another joint order -> torques differ;
* the frame check -> a wrench in a sensor frame answered as if in world;
* ``max_future_stamp`` -> a future set answered, later real ones dropped as out of order;
* the ``done`` check -> deadline reports (lock-step) and holds and a latch (real time)
  after the end;
* the cause in a fault -> 'no measurement' while measurements were arriving;
* the incompatible-QoS text -> no parameter named.
"""
import numpy as np
import pytest
from rclpy.node import Node
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile,
                       ReliabilityPolicy)
from sensor_msgs.msg import JointState

from msg_config import topics as T
from msg_config.schema import ParameterError

from probes import CHAIN, MS, SIM, TIMEOUT, Recorder, Sensors, StatusLog, ns_stamp

#: A cell with two ros2_control effort controllers (as in docs/ros_interface.md).
LEFT = ["left_shoulder", "left_elbow", "left_wrist"]
RIGHT = ["right_shoulder", "right_elbow", "right_wrist"]
CELL = dict(joint_names=LEFT + RIGHT, joint_states_topic="/joint_states",
            wrench_topics=["left_ft_sensor_broadcaster/wrench",
                           "right_ft_sensor_broadcaster/wrench"],
            command_topics=["left_arm_effort_controller/commands",
                            "right_arm_effort_controller/commands"],
            object_pose_topic="mocap/object/pose", object_twist_topic="mocap/object/twist")
#: How joint_state_broadcaster may order them, with a joint the controller does not know.
ORDER = ["right_elbow", "gripper_joint", "left_wrist", "left_shoulder", "right_wrist",
         "left_elbow", "right_shoulder"]
#: rclcpp's SystemDefaultsQoS as ros2_control's broadcasters and effort controllers get it:
#: reliable, keep last, volatile, no deadline, automatic liveliness with an infinite lease.
SYSTEM_DEFAULTS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE,
                             liveliness=LivelinessPolicy.AUTOMATIC)
#: The watchdog off: a gap between two of the test's sets is no fault here.
NO_WATCHDOG = dict(stale_timeout=0.0, fault_timeout=0.0)
WATCHDOG = dict(stale_timeout=0.02, fault_timeout=0.15)


def states(count: int):
    """``count`` different states of the Section 5 chain near its start (pose and velocity
    varied) with the wrenches under a varied torque."""
    rng = np.random.default_rng(1)
    out = []
    for _ in range(count):
        s = CHAIN.state(np.asarray(SIM.initial_pose) + rng.uniform(-0.03, 0.03, 3),
                        rng.uniform(-0.2, 0.2, 3))
        out.append((s, CHAIN.forward_dynamics(s, rng.uniform(-5, 5, (2, 3))).F_e))
    return out


class Cell(Node):
    """A ros2_control cell: one JointState of all joints (ORDER, an extra joint whose effort
    is NaN) on /joint_states, a WrenchStamped per force-torque sensor broadcaster, the object
    pose and twist from a motion capture, every publisher with SystemDefaultsQoS; records the
    effort controllers' commands with SystemDefaultsQoS."""

    def __init__(self, context, wrench_frame: str = T.WORLD_FRAME):
        super().__init__("cell", context=context)
        qos = SYSTEM_DEFAULTS
        self.frame = wrench_frame
        self.pubs = {"joints": self.create_publisher(JointState, "/joint_states", qos),
                     "pose": self.create_publisher(T.POSE_TYPE, CELL["object_pose_topic"], qos),
                     "twist": self.create_publisher(T.TWIST_TYPE, CELL["object_twist_topic"],
                                                    qos),
                     **{i: self.create_publisher(T.WRENCH_TYPE, topic, qos)
                        for i, topic in enumerate(CELL["wrench_topics"])}}
        self.commands: list[list[np.ndarray]] = [[], []]
        self.subs = [self.create_subscription(
            T.COMMAND_TYPE, topic, lambda msg, i=i: self.commands[i].append(
                np.array(msg.data)), qos) for i, topic in enumerate(CELL["command_topics"])]

    def matched(self) -> bool:
        return all(p.get_subscription_count() > 0 for p in self.pubs.values()) and \
            all(s.get_publisher_count() > 0 for s in self.subs)

    def send(self, stamp_ns: int, s, F_e) -> None:
        stamp = ns_stamp(stamp_ns)
        by_name = {name: (q, dq) for name, q, dq in zip(LEFT + RIGHT, s.q.ravel(), s.dq.ravel())}
        by_name["gripper_joint"] = (0.01, 0.0)
        msg = JointState(name=ORDER, position=[float(by_name[j][0]) for j in ORDER],
                         velocity=[float(by_name[j][1]) for j in ORDER],
                         effort=[float("nan")] * len(ORDER))
        msg.header.stamp = stamp
        self.pubs["joints"].publish(msg)
        self.pubs["pose"].publish(T.pose_msg(s.x_o, stamp))
        self.pubs["twist"].publish(T.twist_msg(s.dx_o, stamp))
        for i in (0, 1):
            self.pubs[i].publish(T.wrench_msg(F_e[i], stamp, self.frame))


def answer_each(graph, node, send, received, sets) -> None:
    """Send each (state, wrenches) of ``sets`` at 1, 2, .. ms and wait for its answer (both
    arms' commands received) before the next."""
    for k, (s, F_e) in enumerate(sets, 1):
        steps, seen = node.steps, received()
        send(k * MS, s, F_e)
        graph.spin_until(lambda: node.steps == steps + 1 and received() == seen + 1, TIMEOUT,
                         f"the answer to {k} ms")


def test_a_ros2_control_cell_gets_the_torques_of_the_default_named_graph(
        graph, cached_controller_build):
    sets = states(6)
    default = graph.controller(**NO_WATCHDOG)
    sensors = graph.add(Sensors(graph.context))
    graph.spin_until(sensors.matched, TIMEOUT, "default graph matched")
    answer_each(graph, default, sensors.send, lambda: len(sensors.commands()), sets)
    expected = sensors.commands()
    for node in (default, sensors):                  # the next run on the same topics
        graph.executor.remove_node(node)
        node.destroy_node()

    node = graph.controller("cell_controller", **NO_WATCHDOG, **CELL)
    cell = graph.add(Cell(graph.context))
    graph.spin_until(cell.matched, TIMEOUT, "cell matched")
    answer_each(graph, node, cell.send, lambda: min(map(len, cell.commands)), sets)
    got = np.stack([np.array(cell.commands[0]), np.array(cell.commands[1])], axis=1)
    assert node.dropped == {} and node.qos_events == {}
    assert got.shape == expected.shape == (6, 2, 3)
    assert np.array_equal(got, expected)              # the same numbers, bit for bit
    assert np.ptp(got, axis=0).min() > 1e-3           # and they vary with the state
    assert not node.last_output.safety.holding


def test_a_wrench_in_a_sensor_frame_is_dropped(graph, cached_controller_build):
    node = graph.controller(**NO_WATCHDOG, **CELL)
    cell = graph.add(Cell(graph.context, wrench_frame="left_ft_sensor_link"))
    graph.spin_until(cell.matched, TIMEOUT, "cell matched")
    (s, F_e), = states(1)
    cell.send(1 * MS, s, F_e)
    graph.spin_until(lambda: node.dropped["frame"] == 2, TIMEOUT, "both wrenches dropped")
    graph.spin_for(0.1)
    assert node.steps == 0 and cell.commands == [[], []]
    cell.frame = T.WORLD_FRAME
    answer_each(graph, node, cell.send, lambda: min(map(len, cell.commands)), [(s, F_e)])


def test_wrong_joint_names_are_refused(graph, cached_controller_build):
    with pytest.raises(ParameterError, match="joint_names: 5 entries, expected 6"):
        graph.controller(joint_names=LEFT + RIGHT[:2])
    with pytest.raises(ParameterError, match="repeated"):
        graph.controller(joint_names=LEFT + LEFT)
    with pytest.raises(ParameterError, match="command_topics: 1 entries, expected 2"):
        graph.controller(command_topics=["left_arm_effort_controller/commands"])
    with pytest.raises(ParameterError, match="invalid topic name"):
        graph.controller(wrench_topics=["left wrench", "right/wrench"])


def test_a_missing_joint_is_dropped_as_malformed(graph, cached_controller_build):
    node = graph.controller(**NO_WATCHDOG, **{**CELL, "joint_names": LEFT + ["right_shoulder",
                                                                            "right_elbow",
                                                                            "right_hand"]})
    cell = graph.add(Cell(graph.context))
    graph.spin_until(cell.matched, TIMEOUT, "cell matched")
    (s, F_e), = states(1)
    cell.send(1 * MS, s, F_e)
    graph.spin_until(lambda: node.dropped["malformed"] == 1, TIMEOUT, "the joint state dropped")
    assert node.steps == 0


def test_the_simulator_uses_the_names(graph):
    sim = graph.simulator(mode="realtime", duration=5.0, **CELL)
    probe = graph.add(Recorder(graph.context, "cell_probe", [
        (T.JOINT_STATE_TYPE, "/joint_states"), (T.WRENCH_TYPE, CELL["wrench_topics"][1])]))
    graph.spin_until(lambda: probe.msgs["/joint_states"] and probe.msgs[CELL["wrench_topics"][1]]
                     or sim.done, TIMEOUT, "the named topics")
    joints = probe.msgs["/joint_states"][-1]
    assert list(joints.name) == LEFT + RIGHT
    assert probe.msgs[CELL["wrench_topics"][1]][-1].header.frame_id == T.WORLD_FRAME
    assert [s.topic_name for s in sim.command_subscriptions] == ["/" + t for t in CELL["command_topics"]]


@pytest.mark.parametrize("use_sim_time", [False, True])
def test_a_future_stamped_set_is_dropped_and_does_not_block_the_next(
        graph, cached_controller_build, use_sim_time):
    node = graph.controller(use_sim_time=use_sim_time)
    sensors = graph.add(Sensors(graph.context))
    graph.spin_until(lambda: sensors.matched(use_sim_time), TIMEOUT, "matched")
    if use_sim_time:
        sensors.clock.publish(T.clock_msg(ns_stamp(3 * MS)))
        graph.spin_until(lambda: node.get_clock().now().nanoseconds == 3 * MS, TIMEOUT,
                         "the simulation clock")
        future = 3 * MS + 1000 * 10**9
    else:
        future = node.get_clock().now().nanoseconds + 1000 * 10**9
    sensors.send(1 * MS)
    graph.spin_until(lambda: node.steps == 1, TIMEOUT, "the first answer")
    sensors.send(future)                                # 1000 s ahead of the node's clock
    graph.spin_until(lambda: node.dropped["future"] == 5, TIMEOUT, "the future set dropped")
    for k in (2, 3):
        sensors.send(k * MS)
        graph.spin_until(lambda: node.steps == k, TIMEOUT, f"the answer to {k} ms")
    assert node.dropped == {"future": 5}               # none out of order after it


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_no_deadline_or_stale_reports_after_the_plant_is_done(graph, cached_controller_build,
                                                              mode):
    # the strict QoS opted in (the probe offers the simulator's 20 ms deadline)
    node = graph.controller(state_deadline=0.02, **WATCHDOG)
    sensors = graph.add(Sensors(graph.context, mode=mode))
    log = graph.add(StatusLog(graph.context))
    graph.spin_until(lambda: sensors.matched() and node.plant_mode == mode, TIMEOUT, "matched")
    for k in (1, 2, 3):
        sensors.send(k * MS)
        graph.spin_until(lambda: node.steps == k, TIMEOUT, f"the answer to {k} ms")
    sensors.status.publish(T.status_msg("done"))
    graph.spin_until(lambda: log.named("plant_done"), TIMEOUT, "the controller heard done")
    deadlines, holds = dict(node.qos_events), dict(node.holds)
    latched = node.controller.fault_status.latched    # (a loaded machine's gap before done)
    graph.spin_for(0.5)                                # 25 deadlines, 3 fault timeouts
    # what the controller reported after it heard done (one publisher: in order)
    after = [e["event"] for e in log.events[log.events.index(log.named("plant_done")[0]):]]
    assert not {"deadline_missed", "stale", "fault"} & set(after), after
    assert node.qos_events == deadlines and node.holds == holds
    assert node.controller.fault_status.latched == latched
    sensors.status.publish(T.status_msg("configured", mode=mode))   # a new run: watched again
    graph.spin_until(lambda: not node.watch.plant_done, TIMEOUT, "the new run")
    graph.spin_until(lambda: node.qos_events["deadline_missed"] > deadlines.get(
        "deadline_missed", 0), TIMEOUT, "a deadline missed again")


@pytest.mark.parametrize("what", ["out_of_order", "incomplete"])
def test_a_fault_names_why_no_measurement_was_complete(graph, cached_controller_build, what):
    node = graph.controller(**WATCHDOG)
    sensors = graph.add(Sensors(graph.context, mode="realtime"))
    log = graph.add(StatusLog(graph.context))
    graph.spin_until(lambda: sensors.matched() and node.plant_mode == "realtime", TIMEOUT,
                     "matched")
    for k in range(1, 11):
        sensors.send(k * MS)
        graph.spin_until(lambda: node.steps == k, TIMEOUT, f"the answer to {k} ms")
    k = 10
    while not node.controller.fault_status.latched:    # measurements keep arriving
        k += 1
        if what == "out_of_order":
            sensors.send(5 * MS)
        else:
            msgs = sensors.measurement_set(k * MS)
            sensors.publish({key: msgs[key] for key in ("joints", "pose", "twist", 1)})
        graph.spin_for(0.01)
        assert k < 10 + TIMEOUT * 100, "no latch"
    graph.spin_until(lambda: log.named("fault"), TIMEOUT, "the fault event")
    message = log.named("fault")[0]["message"]
    assert message.startswith("no complete measurement for")
    if what == "out_of_order":
        assert "every input since was dropped" in message and "out_of_order" in message
    else:
        assert "instants arrived incomplete (the newest lacks arm2/wrench)" in message


def test_incompatible_qos_names_the_parameter_and_the_offer(graph, cached_controller_build):
    strict = graph.controller("strict", state_deadline=0.02)
    plain = graph.controller("plain")                  # the defaults hear the same publisher
    log = graph.add(StatusLog(graph.context))
    broadcaster = graph.add(Node("joint_state_broadcaster", context=graph.context))
    pub = broadcaster.create_publisher(JointState, T.JOINT_STATES, SYSTEM_DEFAULTS)
    graph.spin_until(lambda: log.named("incompatible_qos"), TIMEOUT, "the incompatible QoS event")
    message = log.named("incompatible_qos")[0]["message"]
    assert "policy DEADLINE" in message and "set state_deadline to 0" in message
    assert "/joint_state_broadcaster offers reliable, volatile" in message and \
        "deadline none" in message
    assert strict.qos_events["incompatible_qos"] >= 1 and "incompatible_qos" not in \
        plain.qos_events
    graph.spin_until(lambda: pub.get_subscription_count() == 1, TIMEOUT, "plain matched")
    assert plain.state_subscriptions[0].get_publisher_count() == 1 and \
        strict.state_subscriptions[0].get_publisher_count() == 0


#: (offered, requested) (state_deadline, liveliness_lease) pairs, matching or not.
QOS_PAIRS = [((0.02, 0.5), (0.0, 0.0)), ((0.02, 0.5), (0.05, 1.0)), ((0.0, 0.0), (0.0, 0.0)),
             ((0.02, 0.5), (0.01, 0.0)), ((0.02, 0.5), (0.0, 0.25)), ((0.0, 0.5), (0.05, 0.0))]


def test_dds_matches_exactly_what_the_state_qos_rule_allows(graph):
    """msg_config.node_params.state_qos_mismatch agrees with DDS: a subscriber with the
    requested state QoS hears a publisher with the offered one iff the rule allows it."""
    from msg_config.node_params import state_qos_mismatch
    node = graph.add(Node("qos_rule", context=graph.context))
    names = ("state_deadline", "liveliness_lease")
    pairs = []
    for k, (offered, requested) in enumerate(QOS_PAIRS):
        pub = node.create_publisher(JointState, f"qos_rule_{k}",
                                    T.state_qos(*offered, T.OFFERED_QOS))
        node.create_subscription(JointState, f"qos_rule_{k}", lambda msg: None,
                                 T.state_qos(*requested))
        allowed = state_qos_mismatch(dict(zip(names, offered)), dict(zip(names, requested)))
        pairs.append((pub, allowed is None))
    assert [ok for _, ok in pairs] == [True, True, True, False, False, False]
    graph.spin_until(lambda: all(p.get_subscription_count() == 1 for p, ok in pairs if ok),
                     TIMEOUT, "the allowed pairs matched")
    graph.spin_for(0.5)
    assert [p.get_subscription_count() for p, _ in pairs] == [1, 1, 1, 0, 0, 0]
