"""What rclpy costs per message, apart from the numerics: the graph's message types published
and taken, the executors' overhead per callback, the effect of a node's idle entities, of
``start_parameter_services``, of the ``/clock`` subscription (``use_sim_time``) and of the
messages per step, in one process and across two.

Sections (figure names ``rclpy_overhead.SECTION.CASE``):

* ``build``, ``publish``, ``take``, ``take_raw``: per message of each graph type, us. The
  message is built by :mod:`msg_config.topics` from Section 5 sized arrays; ``publish`` is
  ``Publisher.publish`` with one matched subscriber in this process; ``take`` is the
  subscription's ``take_message`` (deserialised), ``take_raw`` the same as bytes. The lean
  path of :mod:`msg_config.step_messages` beside them (per-step types): ``encode`` (the CDR
  bytes from the same arrays), ``publish_raw`` (publishing those bytes), ``take_decode``
  (``take_raw`` and the codec's view of the bytes).
* ``burst``: a burst of joint states already delivered, handled by ``spin_once`` callbacks of
  SingleThreadedExecutor (``single``), ``rclpy.experimental.EventsExecutor`` (``events``) and
  MultiThreadedExecutor (``multi``, 2 threads): us per callback (take included).
* ``step``: one lock-step step in one process: a simulator-like node publishes the state
  messages (clock, pose, twist, 2 wrenches, joint states), a controller-like node in the same
  executor takes its messages; us per step, for entity sets (``lean``: only the state
  subscriptions, no parameter services; ``node``: plus rclpy's default parameter services;
  ``controller``: plus 3 services, 3 timers and the status subscription, as the controller
  node), with ``kinematics`` (joint states and wrenches only) and with ``sim_time``.
* ``pingpong``: a joint state echoed back by a second node, in this process (same executor)
  and in a second process (``python -m benchmarks.rclpy_overhead echo EXECUTOR``): round
  trip, us.
"""
from __future__ import annotations

import subprocess
import sys
import time
from typing import Callable

import numpy as np

from benchmarks import Figure, domain_id, figure, ros_environment

NAME = "rclpy_overhead"
DESCRIPTION = "rclpy per message: build, publish, take, executors, entities, two processes"
EXECUTORS = ("single", "events", "multi")
BURST = 200
DEEP = 1000          # history depth of the burst and take topics (nothing dropped)


def executor(kind: str, context):
    """An executor of ``kind`` (EXECUTORS) on ``context``."""
    from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
    from rclpy.experimental import EventsExecutor
    if kind == "events":
        return EventsExecutor(context=context)
    if kind == "multi":
        return MultiThreadedExecutor(num_threads=2, context=context)
    return SingleThreadedExecutor(context=context)


def messages() -> dict[str, tuple[type, Callable[[], object]]]:
    """The graph's message types with builders of Section 5 sized messages (2 arms, 3 joints)."""
    from msg_config import topics as T
    m, n = 2, 3
    stamp = T.time_msg(1.25)
    z = np.zeros((m, n))
    names = T.joint_names(m, n)
    diag = {d.label: np.zeros(d.size) for d in T.diagnostics_layout(m, n).dim}
    arms = [np.zeros((n + 1, 2))] * m
    return {
        "clock": (T.CLOCK_TYPE, lambda: T.clock_msg(stamp)),
        "pose": (T.POSE_TYPE, lambda: T.pose_msg(np.zeros(3), stamp)),
        "twist": (T.TWIST_TYPE, lambda: T.twist_msg(np.zeros(3), stamp)),
        "wrench": (T.WRENCH_TYPE, lambda: T.wrench_msg(np.zeros(3), stamp)),
        "joint_states": (T.JOINT_STATE_TYPE, lambda: T.joint_state_msg(names, z, z, z, stamp)),
        "command": (T.COMMAND_TYPE, lambda: T.command_msg(np.zeros(n))),
        "diagnostics": (T.DIAGNOSTICS_TYPE, lambda: T.diagnostics_msg(diag, m, n)),
        "markers": (T.MARKER_TYPE, lambda: T.markers_msg(arms, np.zeros((m, 2)), stamp)),
    }


class Session:
    """A context of its own (the benchmark's domain) with helpers to spin it."""

    def __init__(self, kind: str = "single", domain: int | None = None):
        import rclpy
        from rclpy.context import Context
        self.domain = domain_id() if domain is None else domain
        self.context = Context()
        rclpy.init(context=self.context, domain_id=self.domain)
        self.executor = executor(kind, self.context)
        self.nodes: list = []

    def node(self, name: str, **kwargs):
        from rclpy.node import Node
        node = Node(name, context=self.context, **kwargs)
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def spin_until(self, cond: Callable[[], bool], timeout: float = 30.0) -> None:
        end = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > end:
                raise TimeoutError("rclpy_overhead: timed out (discovery?)")
            self.executor.spin_once(timeout_sec=0.01)

    def close(self) -> None:
        import rclpy
        self.executor.shutdown()
        for node in self.nodes:
            node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def lean() -> dict[str, tuple[Callable[[], bytes], Callable[[bytes], object]]]:
    """The codec's encoder (from the arrays of :func:`messages`) and decoder per per-step
    type."""
    from msg_config import codec
    from msg_config import topics as T
    from msg_config.step_messages import ControllerMessages, StateMessages
    m, n = 2, 3
    state, ctrl = StateMessages(T.joint_names(m, n), T.WORLD_FRAME), ControllerMessages(m, n)
    z, ns = np.zeros((m, n)), 1_250_000_000
    diag = {d.label: np.zeros(d.size) for d in T.diagnostics_layout(m, n).dim}
    return {"clock": (lambda: state.clock(ns), codec.clock),
            "pose": (lambda: state.pose(ns, np.zeros(3)), codec.pose),
            "twist": (lambda: state.twist(ns, np.zeros(3)), codec.twist),
            "wrench": (lambda: state.wrench(ns, np.zeros(3)), codec.wrench),
            "joint_states": (lambda: state.joint_state(ns, z, z, z), codec.joint_state),
            "command": (lambda: ctrl.command(np.zeros(n)), codec.multi_array),
            "diagnostics": (lambda: ctrl.diagnostics(diag), codec.multi_array)}


def deep_qos():
    from rclpy.qos import QoSProfile
    from msg_config import topics as T
    return QoSProfile(depth=DEEP, reliability=T.STATE_QOS.reliability)


def per_message(repeats: int) -> list[Figure]:
    """build, publish, take and take_raw per message type (SingleThreadedExecutor session)."""
    out = []
    s = Session()
    codecs = lean()
    try:
        pub_node, sub_node = s.node("bench_pub"), s.node("bench_sub")
        for key, (msg_type, build) in messages().items():
            encode, decode = codecs.get(key, (None, None))
            topic = f"bench/{key}"
            pub = pub_node.create_publisher(msg_type, topic, deep_qos())
            sub = sub_node.create_subscription(msg_type, topic, lambda msg: None, deep_qos())
            raw = sub_node.create_subscription(msg_type, topic, lambda msg: None, deep_qos(),
                                               raw=True)
            s.spin_until(lambda: pub.get_subscription_count() == 2)
            msg = build()
            names = ["build", "publish", "take", "take_raw"]
            names += ["encode", "publish_raw", "take_decode"] if encode else []
            samples: dict[str, list[float]] = {name: [] for name in names}
            for _ in range(repeats):
                t0 = time.perf_counter()
                for _ in range(BURST):
                    build()
                t1 = time.perf_counter()
                for _ in range(BURST):
                    pub.publish(msg)
                t2 = time.perf_counter()
                samples["build"].append((t1 - t0) / BURST)
                samples["publish"].append((t2 - t1) / BURST)
                time.sleep(0.02)                            # delivered
                for name, handle, is_raw in (("take", sub, False), ("take_raw", raw, True)):
                    samples[name].append(take_all(handle, msg_type, is_raw))
                if encode is None:
                    continue
                t0 = time.perf_counter()
                for _ in range(BURST):
                    encode()
                t1 = time.perf_counter()
                data = encode()
                for _ in range(BURST):
                    pub.publish(data)
                samples["encode"].append((t1 - t0) / BURST)
                samples["publish_raw"].append((time.perf_counter() - t1) / BURST)
                time.sleep(0.02)
                take_all(sub, msg_type, False)
                samples["take_decode"].append(take_all(raw, msg_type, True, decode))
            for name, x in samples.items():
                out.append(figure(f"{NAME}.{name}.{key}", f"{name} {key}", "us", x, 1e6))
            pub_node.destroy_publisher(pub)
            sub_node.destroy_subscription(sub)
            sub_node.destroy_subscription(raw)
    finally:
        s.close()
    return out


def take_all(handle, msg_type: type, raw: bool, decode: Callable | None = None) -> float:
    """Seconds per message to take (and ``decode``) every waiting message of a subscription."""
    t0, got = time.perf_counter(), 0
    with handle.handle:
        while (data := handle.handle.take_message(msg_type, raw)) is not None:
            if decode is not None:
                decode(data[0])
            got += 1
    return (time.perf_counter() - t0) / max(got, 1)


def burst(kind: str, repeats: int) -> Figure:
    """us per callback of a burst of BURST joint states handled by ``spin_once``."""
    from msg_config import topics as T
    s = Session(kind)
    try:
        msg_type, build = messages()["joint_states"]
        got = [0]
        pub = s.node("bench_pub").create_publisher(msg_type, "bench/burst", deep_qos())
        s.node("bench_sub").create_subscription(msg_type, "bench/burst",
                                                lambda msg: got.__setitem__(0, got[0] + 1),
                                                deep_qos())
        s.spin_until(lambda: pub.get_subscription_count() == 1)
        msg, x = build(), []
        for _ in range(repeats):
            got[0] = 0
            for _ in range(BURST):
                pub.publish(msg)
            time.sleep(0.02)
            t0 = time.perf_counter()
            s.spin_until(lambda: got[0] >= BURST)
            x.append((time.perf_counter() - t0) / BURST)
        return figure(f"{NAME}.burst.{kind}", f"burst of {T.JOINT_STATES}: {kind} executor, "
                      "per callback", "us", x, 1e6)
    finally:
        s.close()


STEP_CASES = {   # name: (executor, entities, kinematics, use_sim_time)
    "lean.single": ("single", "lean", False, False),
    "node.single": ("single", "node", False, False),
    "controller.single": ("single", "controller", False, False),
    "controller.single.kinematics": ("single", "controller", True, False),
    "controller.single.sim_time": ("single", "controller", False, True),
    "controller.single.idle20": ("single", "idle20", False, False),
    "lean.events": ("events", "lean", False, False),
    "controller.events": ("events", "controller", False, False),
    "controller.events.sim_time": ("events", "controller", False, True),
    "controller.multi": ("multi", "controller", False, False),
}


def step(case: str, steps: int, repeats: int) -> Figure:
    """us per lock-step step in one process (see STEP_CASES and the module docstring)."""
    from rclpy.parameter import Parameter
    from std_srvs.srv import Trigger
    from msg_config import topics as T
    kind, entities, kinematics, sim_time = STEP_CASES[case]
    s = Session(kind)
    try:
        msgs = messages()
        sim = s.node("bench_sim", start_parameter_services=False)
        ctrl = s.node("bench_ctrl", start_parameter_services=entities != "lean",
                      parameter_overrides=[Parameter("use_sim_time", value=sim_time)])
        state = [("clock", T.CLOCK, T.CLOCK_QOS), ("pose", T.OBJECT_POSE, T.STATE_QOS),
                 ("twist", T.OBJECT_TWIST, T.STATE_QOS), ("wrench", "arm1/wrench", T.STATE_QOS),
                 ("wrench", "arm2/wrench", T.STATE_QOS),
                 ("joint_states", T.JOINT_STATES, T.STATE_QOS)]
        wanted = {"arm1/wrench", "arm2/wrench", T.JOINT_STATES} | (
            set() if kinematics else {T.OBJECT_POSE, T.OBJECT_TWIST})
        pubs = [(sim.create_publisher(msgs[key][0], topic, qos), msgs[key][1](),
                 int(topic in wanted or sim_time and topic == T.CLOCK))
                for key, topic, qos in state]
        taken = [0]
        for key, topic, qos in state[1:]:
            if topic in wanted:
                ctrl.create_subscription(msgs[key][0], topic,
                                         lambda msg: taken.__setitem__(0, taken[0] + 1), qos)
        if entities in ("controller", "idle20"):
            ctrl.create_subscription(T.STATUS_TYPE, T.SIMULATOR_STATUS, lambda msg: None,
                                     T.STATUS_QOS)
            for name in ("reset_weights", "save_weights", "rearm"):
                ctrl.create_service(Trigger, f"~/{name}", lambda req, res: res)
            for period in (0.05, 0.5, 1.0):       # match poll (cancelled), watchdog, status
                ctrl.create_timer(period, lambda: None)
        if entities == "idle20":
            for i in range(20):
                ctrl.create_subscription(T.COMMAND_TYPE, f"bench/idle{i}", lambda msg: None,
                                         T.STATE_QOS)
        s.spin_until(lambda: all(p.get_subscription_count() >= k for p, _, k in pubs))
        need = len(wanted)

        def one_step(_i: int) -> None:
            taken[0] = 0
            for pub, msg, _ in pubs:
                pub.publish(msg)
            while taken[0] < need:
                s.executor.spin_once(timeout_sec=0.1)

        for i in range(20):
            one_step(i)
        x = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            for i in range(steps):
                one_step(i)
            x.append((time.perf_counter() - t0) / steps)
        return figure(f"{NAME}.step.{case}", f"lock-step step in one process: {kind} "
                      f"executor, {entities}{', kinematics' if kinematics else ''}"
                      f"{', use_sim_time' if sim_time else ''}", "us", x, 1e6,
                      taken_per_step=need + sim_time)
    finally:
        s.close()


def pingpong(kind: str, remote: bool, rounds: int, repeats: int) -> list[Figure]:
    """Round trip of a joint state through an echo node (this process or a second one),
    and the time of the ``publish`` call in it."""
    from coord_nn_control.launcher import stop_process
    from msg_config import topics as T
    s = Session(kind)
    child = None
    try:
        msg_type, build = messages()["joint_states"]
        back = [0]
        node = s.node("bench_ping", start_parameter_services=False)
        pub = node.create_publisher(msg_type, "bench/ping", T.STATE_QOS)
        node.create_subscription(msg_type, "bench/pong",
                                 lambda msg: back.__setitem__(0, back[0] + 1), T.STATE_QOS)
        if remote:
            child = subprocess.Popen([sys.executable, "-m", __name__, "echo", kind,
                                      str(s.domain)])
        else:
            echo_node(s.node("bench_echo", start_parameter_services=False))
        s.spin_until(lambda: pub.get_subscription_count() == 1 and
                     node.count_publishers("bench/pong") == 1)
        msg, x, x_pub = build(), [], []

        def trip() -> float:
            want = back[0] + 1
            t0 = time.perf_counter()
            pub.publish(msg)
            published = time.perf_counter() - t0
            while back[0] < want:
                s.executor.spin_once(timeout_sec=0.1)
            return published
        for _ in range(20):
            trip()
        for _ in range(repeats):
            t0 = time.perf_counter()
            published = sum(trip() for _ in range(rounds))
            x.append((time.perf_counter() - t0) / rounds)
            x_pub.append(published / rounds)
        where, key = ("two processes", "remote") if remote else ("one process", "local")
        return [figure(f"{NAME}.pingpong.{key}.{kind}",
                       f"joint_states round trip, {where}, {kind} executor", "us", x, 1e6),
                figure(f"{NAME}.pingpong.{key}.{kind}.publish", "  of which the publish call",
                       "us", x_pub, 1e6)]
    finally:
        if child is not None:
            stop_process(child, 10.0)            # SIGINT, SIGKILL if it does not end
        s.close()


def echo_node(node) -> None:
    """Make ``node`` answer every ``bench/ping`` with the same message on ``bench/pong``."""
    from msg_config import topics as T
    pong = node.create_publisher(T.JOINT_STATE_TYPE, "bench/pong", T.STATE_QOS)
    node.create_subscription(T.JOINT_STATE_TYPE, "bench/ping", pong.publish, T.STATE_QOS)


def echo(kind: str, domain: int) -> None:
    """The second process of ``pingpong``: an echo node spun until SIGINT."""
    from rclpy.executors import ExternalShutdownException
    s = Session(kind, domain)
    echo_node(s.node("bench_echo", start_parameter_services=False))
    try:
        while s.context.ok():
            s.executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        s.close()


def slow(kind: str, count: int) -> int:
    """A tenth of ``count`` for the MultiThreadedExecutor, whose ``spin_once`` waits out its
    timeout while the callback runs on a worker (its group is busy, so the subscription is
    left out of the wait set; docs/benchmarks.md, Graph)."""
    return count // 10 if kind == "multi" else count


def run(quick: bool) -> list[Figure]:
    ros_environment()
    repeats, steps, rounds = (5, 300, 300) if quick else (15, 1000, 1000)
    out = per_message(repeats)
    out += [burst(kind, repeats) for kind in EXECUTORS]
    out += [step(case, slow(STEP_CASES[case][0], steps), repeats) for case in STEP_CASES]
    for remote in (False, True):
        for kind in EXECUTORS:
            out += pingpong(kind, remote, slow(kind, rounds), repeats)
    return out


if __name__ == "__main__" and sys.argv[1:2] == ["echo"]:
    echo(sys.argv[2], int(sys.argv[3]))
