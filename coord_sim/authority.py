"""Command authority (no rclpy): which publishers of an arm's command topic the simulator
obeys, and when the commands of a topic may be applied.

One node, the authority (a fully qualified node name), may command the arms. A topic is
*clean* when every publisher the ROS graph shows on it is the authority's, there is at most one,
and the middleware has matched no more publishers than the graph names (a new publisher is
matched before the graph knows its node, so a surplus is an unidentified publisher). A topic
that is not clean is held; once clean again it stays held for a quiet period, so that what the
foreign publisher sent before it left is not applied: in ``restart`` mode (lock-step) every
message in that period starts it again (the period ends only when the topic has been silent
that long); otherwise it ends a fixed time after the topic became clean (real time, where the
controller never falls silent).
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Iterable

#: What the ROS graph shows for an endpoint whose node is not known yet.
UNKNOWN_NAME, UNKNOWN_NAMESPACE = "_NODE_NAME_UNKNOWN_", "_NODE_NAMESPACE_UNKNOWN_"
_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def qualified_name(namespace: str, name: str) -> str:
    """``/ns/name`` of a node in ``namespace`` (``/`` for the root)."""
    return f"{namespace.rstrip('/')}/{name}"


def resolve_authority(value: str, namespace: str) -> str:
    """The fully qualified node name of ``value``: a node name in ``namespace`` or already
    ``/ns/name``. ValueError naming ``command_authority`` otherwise."""
    name = value if value.startswith("/") else qualified_name(namespace, value)
    parts = name.split("/")[1:]
    if not all(_NAME.fullmatch(part) for part in parts):
        raise ValueError(f"command_authority: {value!r} is not a node name or a fully "
                         f"qualified /namespace/name")
    return name


@dataclass(frozen=True)
class Verdict:
    """Who publishes on a command topic besides the authority: ``foreign`` the qualified
    names of other nodes (the authority's own name if it has several publishers there, e.g.
    an impostor of the same name), ``unidentified`` how many publishers the graph cannot name
    yet."""

    foreign: tuple[str, ...] = ()
    unidentified: int = 0

    @property
    def clean(self) -> bool:
        return not self.foreign and not self.unidentified

    def describe(self) -> str:
        parts = list(self.foreign)
        if self.unidentified:
            parts.append(f"{self.unidentified} unidentified")
        return ", ".join(parts) or "none"


def judge(authority: str, publishers: Iterable[tuple[str, str]], matched: int) -> Verdict:
    """The verdict on a topic whose graph shows ``publishers`` ((namespace, node name) per
    publisher) and whose subscription has ``matched`` publishers."""
    names = [qualified_name(ns, name) for ns, name in publishers]
    known = [x for x in names if not x.endswith(UNKNOWN_NAME) and UNKNOWN_NAMESPACE not in x]
    foreign = sorted({x for x in known if x != authority})
    if known.count(authority) > 1:
        foreign = sorted([*foreign, authority])
    return Verdict(tuple(foreign), max(matched - len(known), len(names) - len(known)))


class CommandGate:
    """The verdicts of ``m`` command topics and whether their commands may be applied (see the
    module docstring). Times are integer nanoseconds of a steady clock. ``tainted`` holds the
    topics that were not open at some moment since the caller last cleared it."""

    def __init__(self, m: int, authority: str, quiet_ns: int, restart: bool):
        self.authority, self._quiet, self._restart = authority, quiet_ns, restart
        self.verdicts = [Verdict()] * m
        self._matched = [0] * m
        self._quiet_until: list[int | None] = [None] * m
        self.tainted: set[int] = set()

    def stale(self, i: int, matched: int) -> bool:
        """Whether topic ``i`` must be judged again (its match count changed, or it is not
        clean: the graph may name its publishers by now)."""
        return matched != self._matched[i] or not self.verdicts[i].clean

    def update(self, i: int, publishers: Iterable[tuple[str, str]], matched: int,
               now: int) -> Verdict | None:
        """Judge topic ``i`` again; returns the new verdict if it differs from the last."""
        verdict = judge(self.authority, publishers, matched)
        self._matched[i] = matched
        old, self.verdicts[i] = self.verdicts[i], verdict
        if not verdict.clean:
            self.tainted.add(i)
            self._quiet_until[i] = None
        elif not old.clean:
            self._quiet_until[i] = now + self._quiet
        return verdict if verdict != old else None

    def is_open(self, i: int, now: int) -> bool:
        """Commands of topic ``i`` may be applied: clean and past its quiet period."""
        until = self._quiet_until[i]
        return self.verdicts[i].clean and (until is None or now >= until)

    def message(self, i: int, now: int) -> bool:
        """A command arrived on topic ``i``: True if it may be applied (in ``restart`` mode a
        refused one in the quiet period starts it again)."""
        if self.is_open(i, now):
            self._quiet_until[i] = None
            return True
        if self._restart and self.verdicts[i].clean:
            self._quiet_until[i] = now + self._quiet
        return False

    def held(self, now: int) -> bool:
        """Some topic is not open: the whole chain is held (the arms share one object)."""
        return not all(self.is_open(i, now) for i in range(len(self.verdicts)))

    def foreign(self) -> list[str]:
        """``topic index: who`` for every topic that is not clean (for logs)."""
        return [f"arm {i + 1}: {v.describe()}" for i, v in enumerate(self.verdicts)
                if not v.clean]
