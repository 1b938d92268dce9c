"""Status events of a node: one JSON object per event on its status topic (latched, so a late
subscriber still sees the last ones) and the same text in its log."""
from __future__ import annotations

from typing import Any, Callable

from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from msg_config import topics as T

#: Minimum wall-clock seconds between two reports of the same repeated event.
REPORT_PERIOD = 1.0


class StatusReporter:
    """Publishes ``{"event": ..., "message": ..., **counters(), **fields}`` on ``topic``.

    ``counters`` gives the fields every event carries (e.g. the node's counters, so a
    throttled event's repeats are still accounted for). A throttled event (per event name and
    fields) goes out at most every :data:`REPORT_PERIOD` wall-clock seconds.
    """

    def __init__(self, node: Node, topic: str, counters: Callable[[], dict[str, Any]]):
        self._node, self._counters = node, counters
        self._pub = node.create_publisher(T.STATUS_TYPE, topic, T.STATUS_QOS)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._last: dict[tuple, int] = {}

    @property
    def publisher(self):
        return self._pub

    def report(self, event: str, text: str, level: str = "warning", throttle: bool = True,
               **fields: Any) -> None:
        """Log ``text`` at ``level`` ('debug', 'info', 'warning' or 'error') and publish the
        event."""
        now, key = self._steady.now().nanoseconds, (event, *sorted(fields.items()))
        last = self._last.get(key)
        if throttle and last is not None and now - last < REPORT_PERIOD * 1e9:
            return
        self._last[key] = now
        log = self._node.get_logger()      # rclpy needs one severity per logging call site
        if level == "error":
            log.error(text)
        elif level == "info":
            log.info(text)
        elif level == "debug":
            log.debug(text)
        else:
            log.warning(text)
        self._pub.publish(T.status_msg(event, message=text, **self._counters(), **fields))
