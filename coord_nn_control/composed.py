"""The simulator and the controller composed: both nodes in one process on one executor.

    python -m coord_nn_control.composed [--record FILE] --ros-args --params-file FILE
    ros2 run coord_nn_control composed [--record FILE] --ros-args --params-file FILE

With ``--record FILE`` a third node, ``recorder``, records every topic of the graph to the
MCAP file FILE (as the launcher's recorder, :func:`coord_nn_control.launcher.graph_recorder`);
it is built before the simulator, so a real-time run is recorded from state 0, and a lock-step
simulator should wait for two subscribers (``start_subscribers: 2``).

The nodes are the same as in two processes (:class:`~coord_sim.node.SimulatorNode`,
:class:`~coord_nn_control.node.ControllerNode`), with the same names, so each reads its own
section of the parameter file and the ``/**`` one; ROS arguments (``-r __ns:=/pair1``,
remappings, ``--enclave``) apply to both. Every topic, service and QoS is as for two
processes, so a recorder or a probe in another process sees the same graph; but the control
loop does not go through the state topics: the simulator hands each state, right after
publishing it, to the controller's step in the same callback
(:class:`~coord_nn_control.handoff.StateHandoff`), and the controller's state subscriptions
stay unread (left out of the executor, as the recorder's; their QoS events still come). The
commands go back as DDS messages of the one participant.

The controller is built first (its weight fit takes seconds; a real-time simulator runs from
its construction). The process ends when the simulator's run is done, once the controller
answered the last state (or after :data:`ANSWER_WAIT` s) and its publishers were acknowledged
(and the recorder took what waits for it); exit status as the simulator's (0 done, 1 physics
error, 2 invalid parameters). SIGINT or SIGTERM ends the nodes between callbacks (the
recording closed), exit status 0.
"""
from __future__ import annotations

import msg_config.quiet_start  # noqa: F401  (first: a signal while importing is quiet)

import argparse
import sys
import time
from fractions import Fraction
from pathlib import Path
from typing import Callable

from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.utilities import remove_ros_args

from coord_nn_control.handoff import StateHandoff
from coord_nn_control.node import ControllerNode
from coord_nn_control.tools.recording import RecordingError
from coord_sim.node import SimulatorNode
from msg_config import topics as T
from msg_config.node_main import run_nodes
from msg_config.schema import ParameterError

#: Seconds the controller gets to answer the last state after the simulator is done.
ANSWER_WAIT = 1.0
#: Seconds between two takes of the in-process recorder.
DRAIN_PERIOD = 0.01
#: The recorder's /clock subscription: best effort as the publisher, 100 deep (one take
#: per DRAIN_PERIOD).
CLOCK_QUEUE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                         reliability=ReliabilityPolicy.BEST_EFFORT)


def last_stamp(sim: SimulatorNode) -> int:
    """The stamp (ns) of the simulator's last published state."""
    return T.to_nanoseconds(sim.step * Fraction(sim.dt))


class UnreadSubscriptions:
    """A node mixin: the subscriptions that :meth:`unread` names are left out of
    ``subscriptions``, the list the executor waits on, so their messages cost no callback
    and stay in their queues until the node takes them itself (or never)."""

    def unread(self) -> tuple:
        return ()

    @property
    def subscriptions(self):
        hidden = self.unread()
        yield from (sub for sub in super().subscriptions if sub not in hidden)


class RecorderNode(UnreadSubscriptions, Node):
    """The node ``recorder``: every topic of the graph of ``m`` arms into the MCAP file
    ``path`` (``recorder``, a :class:`~coord_nn_control.tools.recording.TopicRecorder`),
    closed when the node is destroyed.

    The recorder's subscriptions are hidden from the executor (left out of
    ``subscriptions``), so no message costs a callback: a steady timer takes what waits on
    them every ``period`` s (:meth:`~coord_nn_control.tools.recording.TopicRecorder.drain`).
    Their queues hold 100 messages per topic (``/clock`` too), 100 steps of the graph. The
    node's own clock (simulation time, from its time source's ``/clock`` subscription) gives
    each message its ``log_time`` when it is taken, up to ``period`` after it arrived."""

    def unread(self) -> tuple:
        return getattr(getattr(self, "recorder", None), "subscriptions", ())

    def __init__(self, path: Path, m: int, period: float = DRAIN_PERIOD,
                 node_name: str = "recorder"):
        from coord_nn_control.launcher import graph_recorder
        super().__init__(node_name)
        try:
            self.recorder = graph_recorder(self, path, m, CLOCK_QUEUE)
        except RecordingError as exc:
            self.destroy_node()
            raise ParameterError(f"--record: {exc}") from None
        except BaseException:
            self.destroy_node()
            raise
        self.create_timer(period, self.recorder.drain,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))

    def destroy_node(self) -> None:
        """Take what still waits (a run stopped by a signal), close the file, then destroy
        the node."""
        if getattr(self, "recorder", None) is not None:
            self.recorder.drain()
            self.recorder.close()
        super().destroy_node()


class HandoffController(UnreadSubscriptions, ControllerNode):
    """The controller fed by the simulator's handoff (:meth:`offer_instant`): its state
    subscriptions exist (the graph, their QoS and QoS events as in two processes) but are
    left out of the executor, so their messages cost no callback and stay unread."""

    def unread(self) -> tuple:
        return tuple(getattr(self, "state_subscriptions", ()))


class HandoffSimulator(SimulatorNode):
    """The simulator handing each state to ``handoff`` (from its first state on)."""

    def __init__(self, handoff: StateHandoff):
        self.handoff = handoff
        super().__init__()


def handoff_to(controller: ControllerNode) -> StateHandoff:
    """The handoff of a simulator's state to ``controller``."""
    kin = controller.controller.kin
    return StateHandoff(kin.m, kin.n, controller.spatial, controller.offer_instant)


def finish(nodes: list[Node], spin: Callable[[], bool]) -> int:
    """After the simulator's end: spin until the controller answered its last state and a
    recorder's clock heard its ``/clock`` (at most ANSWER_WAIT s), wait until the
    controller's messages are acknowledged, then the simulator's exit status (a recorder
    takes what waits for it last); 0 after a signal."""
    controller, recorders, sim = nodes[0], nodes[1:-1], nodes[-1]
    if not sim.done:
        return 0
    stamp, end = last_stamp(sim), time.monotonic() + ANSWER_WAIT

    def waiting() -> bool:
        return controller.watch.last != stamp or any(
            node.get_clock().now().nanoseconds < stamp for node in recorders)
    while waiting() and time.monotonic() < end and spin():
        pass
    for pub in controller.publishers:
        pub.wait_for_all_acked(Duration(seconds=1))
    code = sim.finish()
    for node in nodes[1:-1]:
        node.recorder.drain()
    return code


def parse_args(args: list[str] | None) -> argparse.Namespace:
    """The composed executable's own options (the ROS arguments left out)."""
    ap = argparse.ArgumentParser(prog="composed", description=__doc__.split("\n")[0])
    ap.add_argument("--record", type=Path, metavar="FILE",
                    help="record every topic of the graph to this MCAP file")
    argv = remove_ros_args(sys.argv if args is None else ["composed", *args])
    return ap.parse_args(argv[1:])


def main(args: list[str] | None = None) -> int:
    """Run the composed graph until the simulator's run is done or a signal comes."""
    options = parse_args(args)
    made: list[Node] = []

    def controller() -> Node:
        made.append(HandoffController())
        return made[0]
    makers: list[Callable[[], Node]] = [controller,
                                        lambda: HandoffSimulator(handoff_to(made[0]))]
    if options.record is not None:
        makers.insert(1, lambda: RecorderNode(options.record, made[0].controller.kin.m))
    return run_nodes("composed", makers, args, finish)


if __name__ == "__main__":
    sys.exit(main())
