"""A fault-injecting relay: the graph's topics forwarded between a plant namespace and a
controller namespace, with messages dropped and delayed at random (a lossy link).

    python -m coord_nn_control.tools.fault_relay --plant /plant --controller /control [--arms 2]
        [--drop 0.05] [--delay 0.05] [--max-delay 0.005] [--seed 0] [--ros-args ...]

State topics (joint states, wrenches, object pose and twist) go from the plant to the
controller, commands from the controller to the plant; each message is dropped with
probability ``drop``, else held back with probability ``delay`` for a uniform time in
(0, ``max_delay``] s (so it may arrive after later ones), else forwarded at once. Messages are
forwarded serialized (never decoded). ``simulator/status`` is forwarded unharmed (it says
which mode the plant runs in). The relay offers on the state topics the QoS the simulator
offers (:func:`msg_config.topics.state_qos`), so a controller requesting a deadline hears it.
``counts[topic]`` has received / dropped / delayed / forwarded per topic.
"""
from __future__ import annotations

import msg_config.quiet_start  # noqa: F401  (first: a signal while importing is quiet)

import argparse
import heapq
import itertools
import random
import sys
from collections import Counter, defaultdict

from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from msg_config import topics as T
from msg_config.node_main import run_node
from msg_config.node_params import SIMULATOR_NODE_PARAMS
from msg_config.schema import ParameterError, ParamSet

#: Seconds between two checks for delayed messages that are due.
DELAY_TICK = 0.0005


def relayed_topics(m: int) -> dict[str, list[tuple[str, type]]]:
    """Topics by direction: 'state' (plant to controller) and 'command' (the other way)."""
    return {"state": [(T.JOINT_STATES, T.JOINT_STATE_TYPE), (T.OBJECT_POSE, T.POSE_TYPE),
                      (T.OBJECT_TWIST, T.TWIST_TYPE),
                      *((T.wrench_topic(i), T.WRENCH_TYPE) for i in range(1, m + 1))],
            "command": [(T.command_topic(i), T.COMMAND_TYPE) for i in range(1, m + 1)]}


class FaultRelay(Node):
    """The relay (see the module docstring); ``counts`` per topic."""

    def __init__(self, plant: str, controller: str, arms: int = 2, drop: float = 0.05,
                 delay: float = 0.05, max_delay: float = 0.005, seed: int = 0,
                 node_name: str = "fault_relay", **node_kwargs):
        for name, p in (("drop", drop), ("delay", delay)):
            if not 0.0 <= p <= 1.0:
                raise ParameterError(f"{name} must be a probability in [0, 1], got {p}")
        if not max_delay >= 0:
            raise ParameterError(f"max_delay must be >= 0, got {max_delay}")
        super().__init__(node_name, **node_kwargs)
        self.drop, self.delay, self.max_delay = drop, delay, max_delay
        self.counts: dict[str, Counter] = defaultdict(Counter)
        self._random = random.Random(seed)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._due: list = []                        # heap of (due ns, sequence, publisher, data)
        self._sequence = itertools.count()
        sim = ParamSet(SIMULATOR_NODE_PARAMS)
        offered = T.state_qos(sim.state_deadline, sim.liveliness_lease)
        plant, controller = plant.rstrip("/"), controller.rstrip("/")
        self._links = []
        for direction, topics in relayed_topics(arms).items():
            source, target = (plant, controller) if direction == "state" else (controller, plant)
            qos = offered if direction == "state" else T.COMMAND_QOS
            for topic, msg_type in topics:
                self._link(msg_type, f"{source}/{topic}", f"{target}/{topic}", qos, True)
        self._link(T.STATUS_TYPE, f"{plant}/{T.SIMULATOR_STATUS}",
                   f"{controller}/{T.SIMULATOR_STATUS}", T.STATUS_QOS, False, T.STATUS_QOS)
        self.create_timer(DELAY_TICK, self._release, clock=self._steady)

    def _link(self, msg_type, source: str, target: str, qos, faulty: bool,
              sub_qos=T.STATE_QOS) -> None:
        """Forward ``source`` to ``target`` (published with ``qos``), faults if ``faulty``."""
        pub = self.create_publisher(msg_type, target, qos)
        self._links.append((pub, self.create_subscription(
            msg_type, source, lambda data: self._forward(source, pub, data, faulty), sub_qos,
            raw=True)))

    def _forward(self, topic: str, pub, data: bytes, faulty: bool) -> None:
        counts = self.counts[topic]
        counts["received"] += 1
        if faulty and self._random.random() < self.drop:
            counts["dropped"] += 1
        elif faulty and self.max_delay > 0 and self._random.random() < self.delay:
            counts["delayed"] += 1
            due = self._steady.now().nanoseconds + int(self._random.uniform(0, self.max_delay)
                                                       * 1e9) + 1
            heapq.heappush(self._due, (due, next(self._sequence), pub, data, counts))
        else:
            counts["forwarded"] += 1
            pub.publish(data)

    def _release(self) -> None:
        now = self._steady.now().nanoseconds
        while self._due and self._due[0][0] <= now:
            _, _, pub, data, counts = heapq.heappop(self._due)
            counts["forwarded"] += 1
            pub.publish(data)


    def summary(self) -> str:
        """Per direction: messages received, dropped and delayed."""
        parts = []
        for topic, c in sorted(self.counts.items()):
            parts.append(f"{topic}: {c['received']} received, {c['dropped']} dropped, "
                         f"{c['delayed']} delayed")
        return "; ".join(parts)

    def destroy_node(self) -> None:
        """Print the summary (on stdout: at SIGINT the context, and /rosout, are gone)."""
        print(f"fault_relay: {self.summary()}", flush=True)
        super().destroy_node()


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    ours, ros = (argv[:argv.index("--ros-args")], argv[argv.index("--ros-args"):]) \
        if "--ros-args" in argv else (argv, [])
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--plant", required=True, help="namespace of the simulator, e.g. /plant")
    ap.add_argument("--controller", required=True, help="namespace of the controller")
    ap.add_argument("--arms", type=int, default=2)
    ap.add_argument("--drop", type=float, default=0.05, help="probability of a drop")
    ap.add_argument("--delay", type=float, default=0.05, help="probability of a delay")
    ap.add_argument("--max-delay", type=float, default=0.005, help="longest delay, s")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(ours)
    return run_node("fault_relay", lambda: FaultRelay(
        args.plant, args.controller, args.arms, args.drop, args.delay, args.max_delay,
        args.seed), ["fault_relay", *ros])


if __name__ == "__main__":
    sys.exit(main())
