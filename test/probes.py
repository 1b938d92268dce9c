"""Probes for the node tests: a recorder of the controller's output and a fake simulator
(Sensors) that publishes measurement sets over the real topics with the simulator's QoS."""
import time
from collections import defaultdict

import numpy as np
from builtin_interfaces.msg import Time
from rclpy.context import Context
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_srvs.srv import Trigger

from coord_sim.params import build_chain, sim_params
from msg_config import topics as T
from msg_config.node_params import SIMULATOR_NODE_PARAMS
from msg_config.schema import ParamSet

from conftest import Graph

M, N = 2, 3
NAMES = T.joint_names(M, N)
FLAT_NAMES = [name for arm in NAMES for name in arm]
SIM = sim_params()
CHAIN = build_chain(SIM)
S0 = CHAIN.state(SIM.initial_pose, SIM.initial_velocity)
F0 = CHAIN.forward_dynamics(S0, np.zeros((M, N))).F_e
TIMEOUT = 30.0          # generous: only reached when something is wrong
MS = 1_000_000
_SIM_SETTINGS = ParamSet(SIMULATOR_NODE_PARAMS)
#: The QoS the simulator offers on its state topics (a deadline and a liveliness lease).
SIM_STATE_QOS = T.state_qos(_SIM_SETTINGS.state_deadline, _SIM_SETTINGS.liveliness_lease)
#: The probes' subscriptions: STATE_QOS with a queue deep enough that a test process which
#: falls behind for a while (a loaded machine) still records every message.
PROBE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                       reliability=ReliabilityPolicy.RELIABLE)


def ns_stamp(ns: int) -> Time:
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


class Recorder(Node):
    """Records object pose, joint states, both arms' commands and the controller's
    diagnostics, each with its receive time (steady clock, ns)."""

    CONTROLLER_TOPICS = [(T.COMMAND_TYPE, T.command_topic(1)),
                         (T.COMMAND_TYPE, T.command_topic(2)),
                         (T.DIAGNOSTICS_TYPE, T.CONTROLLER_DIAGNOSTICS)]
    TOPICS = [(T.POSE_TYPE, T.OBJECT_POSE), (T.JOINT_STATE_TYPE, T.JOINT_STATES),
              *CONTROLLER_TOPICS]

    def __init__(self, context, name: str = "recorder", topics=TOPICS):
        super().__init__(name, context=context)
        self.msgs = defaultdict(list)
        self.received = defaultdict(list)
        self.subs = {topic: self.create_subscription(
            msg_type, topic, lambda msg, topic=topic: self._record(topic, msg), PROBE_QOS)
            for msg_type, topic in topics}

    def _record(self, topic, msg) -> None:
        self.received[topic].append(time.monotonic_ns())
        self.msgs[topic].append(msg)

    def commands(self) -> np.ndarray:
        """(k, m, n) commands received so far on both arms (as many as the slower arm)."""
        arms = [[T.command_array(msg, N) for msg in self.msgs[T.command_topic(i)]]
                for i in (1, 2)]
        k = min(map(len, arms))
        return np.array([[arms[0][j], arms[1][j]] for j in range(k)]).reshape(k, M, N)

    def diagnostics(self) -> list[dict]:
        return [T.diagnostics_arrays(msg) for msg in self.msgs[T.CONTROLLER_DIAGNOSTICS]]

    def count(self, topic) -> int:
        return len(self.msgs[topic])

    def hears_controller(self) -> bool:
        """Our subscriptions to the controller's topics are matched."""
        return all(self.subs[topic].get_publisher_count() > 0
                   for _, topic in self.CONTROLLER_TOPICS if topic in self.subs)


class Sensors(Recorder):
    """Plays a lock-step simulator: says so on simulator/status (so the controller's
    wall-clock watchdog stays quiet between the probe's messages), publishes measurement sets
    and /clock with the simulator's QoS, records the controller."""

    def __init__(self, context, topics=Recorder.CONTROLLER_TOPICS, mode: str = "lockstep"):
        super().__init__(context, "fake_sensors", topics)
        qos = SIM_STATE_QOS
        self.pubs = {
            "joints": self.create_publisher(T.JOINT_STATE_TYPE, T.JOINT_STATES, qos),
            "pose": self.create_publisher(T.POSE_TYPE, T.OBJECT_POSE, qos),
            "twist": self.create_publisher(T.TWIST_TYPE, T.OBJECT_TWIST, qos),
            1: self.create_publisher(T.WRENCH_TYPE, T.wrench_topic(1), qos),
            2: self.create_publisher(T.WRENCH_TYPE, T.wrench_topic(2), qos)}
        self.clock = self.create_publisher(T.CLOCK_TYPE, T.CLOCK, T.CLOCK_QOS)
        self.status = self.create_publisher(T.STATUS_TYPE, T.SIMULATOR_STATUS, T.STATUS_QOS)
        self.status.publish(T.status_msg("configured", mode=mode))

    def measurement_set(self, stamp_ns: int, s=S0, F_e=F0) -> dict:
        stamp = ns_stamp(stamp_ns)
        msgs = {"joints": T.joint_state_msg(NAMES, s.q, s.dq, np.zeros((M, N)), stamp),
                "pose": T.pose_msg(s.x_o, stamp), "twist": T.twist_msg(s.dx_o, stamp)}
        msgs.update({i: T.wrench_msg(F_e[i - 1], stamp) for i in (1, 2)})
        return msgs

    def publish(self, msgs: dict) -> None:
        for key, msg in msgs.items():
            self.pubs[key].publish(msg)

    def send(self, stamp_ns: int, s=S0, F_e=F0) -> None:
        self.publish(self.measurement_set(stamp_ns, s, F_e))

    def matched(self, sim_time: bool = False) -> bool:
        """Every publisher of ours reaches the controller (/clock too under sim time), and
        we hear the controller."""
        return (all(p.get_subscription_count() > 0 for p in self.pubs.values())
                and self.status.get_subscription_count() > 0
                and (not sim_time or self.clock.get_subscription_count() > 0)
                and self.hears_controller())



def controller_with_sensors(graph: Graph, **values):
    node = graph.controller(**values)
    sensors = graph.add(Sensors(graph.context))
    graph.spin_until(lambda: sensors.matched(values.get("use_sim_time", False)), TIMEOUT,
                     "sensors and controller matched")
    return node, sensors



def call(graph, client, what):
    graph.spin_until(client.service_is_ready, TIMEOUT, f"{what} service")
    return graph.wait_future(client.call_async(Trigger.Request()), TIMEOUT, what)




class StatusLog(Node):
    """Collects the JSON events of the status topics (``controller/status`` by default)."""

    def __init__(self, context, topics=(T.CONTROLLER_STATUS,), name: str = "status_log"):
        super().__init__(name, context=context)
        self.events: list[dict] = []
        self.subs = [self.create_subscription(
            T.STATUS_TYPE, topic, lambda msg, topic=topic: self.events.append(
                {"topic": topic, **T.status_fields(msg)}), T.STATUS_QOS) for topic in topics]

    def named(self, event: str) -> list[dict]:
        return [e for e in self.events if e["event"] == event]


#: The simulator's state topics, one message each per state.
SIMULATOR_SENSORS = [T.JOINT_STATES, T.OBJECT_POSE, T.OBJECT_TWIST, T.wrench_topic(1),
                     T.wrench_topic(2)]


class SimulatorProbe(Node):
    """Records every simulator topic (by relative name) and publishes arm commands."""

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
        self.commands = [self.create_publisher(T.COMMAND_TYPE, T.command_topic(i), T.COMMAND_QOS)
                         for i in (1, 2)]

    def send(self, arm: int, tau) -> None:
        self.commands[arm - 1].publish(T.command_msg(tau))

    def send_all(self, tau) -> None:
        for arm, tau_i in enumerate(tau, 1):
            self.send(arm, tau_i)

    def has_state(self, k: int, dt_ns: int = 1_000_000) -> bool:
        """Every sensor topic has its message of state k."""
        return all(len(self.msgs[t]) > k and
                   T.time_nanoseconds(self.msgs[t][k].header.stamp) == k * dt_ns
                   for t in SIMULATOR_SENSORS)

    def events(self, event: str) -> list[dict]:
        fields = (T.status_fields(m) for m in self.msgs[T.SIMULATOR_STATUS])
        return [f for f in fields if f["event"] == event]
