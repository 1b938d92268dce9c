"""The simulator and the controller composed: both nodes in one process on one executor.

    python -m coord_nn_control.composed --ros-args --params-file FILE [-p simulator:NAME:=V]
    ros2 run coord_nn_control composed --ros-args --params-file FILE

The nodes are the same as in two processes (:class:`~coord_sim.node.SimulatorNode`,
:class:`~coord_nn_control.node.ControllerNode`), with the same names, so each reads its own
section of the parameter file and the ``/**`` one; ROS arguments (``-r __ns:=/pair1``,
remappings, ``--enclave``) apply to both. The messages between them stay DDS messages of the
one participant (the middleware delivers them within the process), so a recorder or a probe in
another process sees the same topics, services and QoS as for two processes.

The controller is built first (its weight fit takes seconds; a real-time simulator runs from
its construction). The process ends when the simulator's run is done, once the controller
answered the last state (or after :data:`ANSWER_WAIT` s) and its publishers were acknowledged;
exit status as the simulator's (0 done, 1 physics error, 2 invalid parameters). SIGINT or
SIGTERM ends both nodes between callbacks, exit status 0.
"""
from __future__ import annotations

import msg_config.quiet_start  # noqa: F401  (first: a signal while importing is quiet)

import sys
import time
from fractions import Fraction
from typing import Callable

from rclpy.duration import Duration
from rclpy.node import Node

from coord_nn_control.node import ControllerNode
from coord_sim.node import SimulatorNode
from msg_config import topics as T
from msg_config.node_main import run_nodes

#: Seconds the controller gets to answer the last state after the simulator is done.
ANSWER_WAIT = 1.0


def last_stamp(sim: SimulatorNode) -> int:
    """The stamp (ns) of the simulator's last published state."""
    return T.to_nanoseconds(sim.step * Fraction(sim.dt))


def finish(nodes: list[Node], spin: Callable[[], bool]) -> int:
    """After the simulator's end: spin until the controller answered its last state (at most
    ANSWER_WAIT s), wait until the controller's messages are acknowledged, then the
    simulator's exit status; 0 after a signal."""
    controller, sim = nodes
    if not sim.done:
        return 0
    stamp, end = last_stamp(sim), time.monotonic() + ANSWER_WAIT
    while controller.watch.last != stamp and time.monotonic() < end and spin():
        pass
    for pub in controller.publishers:
        pub.wait_for_all_acked(Duration(seconds=1))
    return sim.finish()


def main(args: list[str] | None = None) -> int:
    """Run the composed graph until the simulator's run is done or a signal comes."""
    return run_nodes("composed", [ControllerNode, SimulatorNode], args, finish)


if __name__ == "__main__":
    sys.exit(main())
