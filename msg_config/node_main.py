"""The ``main()`` of every node of the package (init, build, spin, clean shutdown) and the
base class of the nodes that configure themselves from parameters.

The nodes spin on rclpy's ``EventsExecutor`` (``rclpy.experimental``): it dispatches each
callback from the middleware's events instead of rebuilding a wait set in Python per
``spin_once``, which costs several times more per callback (docs/benchmarks.md, Graph;
``python -m benchmarks --only rclpy_overhead``). It is used through ``spin_once`` only,
which returns on SIGINT (its ``spin`` does not), so that the loop sees a node ``done`` right
after the callback that ended its run (a longer slice of callbacks,
``spin_until_future_complete``, would go on serving it, e.g. the simulator ignoring the
answers to its last state with a warning each). rclpy 7.1's EventsExecutor raises
``SystemError`` for subscription callbacks that take the message info (``callback(msg,
info)``); the nodes' callbacks take the message only.
"""
from __future__ import annotations

import gc
import signal
import sys
from typing import Callable, Sequence

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from msg_config.network import NetworkError, describe_network, prepare_network
from msg_config.schema import ParameterError


class ConfiguredNode(Node):
    """A node that builds everything in ``_configure()`` after ``Node.__init__``; if that
    raises (e.g. ParameterError), the half-built node is destroyed before the error goes on."""

    def __init__(self, node_name: str, **node_kwargs):
        super().__init__(node_name, **node_kwargs)
        try:
            self._configure()
        except BaseException:
            self.destroy_node()
            raise

    def _configure(self) -> None:
        raise NotImplementedError


def run_node(label: str, make_node: Callable[[], Node], args: list[str] | None = None) -> int:
    """Build the node and spin it until it is ``done`` (a node may have that property) or
    the process gets SIGINT or SIGTERM or is shut down (see :func:`run_nodes`). Returns the
    exit status: the node's ``finish()`` if it has one, else 0."""
    return run_nodes(label, [make_node], args,
                     lambda nodes, spin: nodes[0].finish() if hasattr(nodes[0], "finish") else 0)


def run_nodes(label: str, makers: Sequence[Callable[[], Node]], args: list[str] | None,
              finish: Callable[[list[Node], Callable[[], bool]], int]) -> int:
    """Build the nodes of ``makers`` in order, in one process on one executor, and spin them
    until one is ``done`` (a node may have that property) or the process gets SIGINT or
    SIGTERM or is shut down. Returns ``finish(nodes, spin)`` once a node is done or a signal
    came (``spin()`` runs one round of callbacks and returns True; False at once after a
    signal); 2 for
    invalid parameters (the message names the parameter) or for a network it must not start
    on (discovery or security settings, :func:`msg_config.network.prepare_network`). The
    process logs its domain id, discovery range and static peers first. What the start-up
    allocated is frozen out of the garbage collector (``gc.freeze``). The nodes are destroyed
    in the reverse order of their making.

    rclpy's own signal handlers are not installed: they shut the context down under the
    callbacks, which then fail ('[FATAL] Exception in callback'). Here a signal while the
    nodes spin only asks the loop to stop, between callbacks, and the nodes are destroyed in
    order (a shutdown checkpoint included); a signal while a node is being built raises
    KeyboardInterrupt (nothing runs yet), and if that is swallowed (numba compiling through
    a ctypes callback) the request is still seen once the nodes are built."""
    try:
        security_warning = prepare_network(sys.argv if args is None else args)
    except NetworkError as exc:
        print(f"{label}: {exc}", file=sys.stderr)
        return 2
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    logger = rclpy.logging.get_logger(label)
    logger.info(describe_network(rclpy.get_default_context().get_domain_id()))
    if security_warning:
        logger.warning(security_warning)
    requests: list[int] = []
    building = [True]

    def request_stop(signum, frame) -> None:
        requests.append(signum)
        if building[0] and len(requests) == 1:
            raise KeyboardInterrupt
    for s in (signal.SIGINT, signal.SIGTERM):    # kept to the exit: a late signal is ignored
        signal.signal(s, request_stop)
    nodes: list[Node] = []
    executor = None

    def spin() -> bool:
        if not rclpy.ok() or requests:
            return False
        executor.spin_once(timeout_sec=0.1)
        return True
    try:
        for make in makers:
            nodes.append(make())
        building[0] = False
        gc.collect()
        gc.freeze()          # what start-up built is never scanned again by the collector
        executor = EventsExecutor()
        for node in nodes:
            executor.add_node(node)
        watched = [n for n in nodes if hasattr(n, "done")]
        spin_once, ok = executor.spin_once, executor.context.ok
        while not requests and ok() and not any(n.done for n in watched):
            spin_once(0.1)
        return finish(nodes, spin)
    except ParameterError as exc:
        print(f"{label}: invalid parameters: {exc}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    except Exception:
        if not rclpy.ok():
            # the context was shut down (rclpy.shutdown elsewhere) inside a callback, which
            # then failed on the invalid context: that is the shutdown, not an error
            return 0
        raise
    finally:
        building[0] = False
        if executor is not None:
            executor.shutdown()
        for node in reversed(nodes):
            node.destroy_node()
        rclpy.try_shutdown()
