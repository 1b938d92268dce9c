"""What the controller node decides, without ROS: each class takes the time (ns) or the
controller's state as arguments and returns decisions; the node
(:mod:`coord_nn_control.node`) only moves messages to and from them."""
from __future__ import annotations

import os
import threading
from collections import Counter
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Callable, Hashable

from coord_nn_control import checkpoint
from coord_nn_control.reference_generator import ReferenceRejected, ReferenceStatus
from msg_config.node_params import state_qos_request_text
from msg_config.schema import ParameterError

#: Incomplete instants kept while waiting for their other messages.
PENDING_STAMPS = 50

Instant = tuple[int, dict]        #: a complete measurement set: (stamp ns, values by key)


class Dropped(Exception):
    """An input not to be used: ``reason`` (the counter's key) and a text."""

    def __init__(self, reason: str, text: str):
        super().__init__(text)
        self.reason, self.text = reason, text


class MeasurementPairing:
    """Pairs the messages of one instant by their stamps and drops what must not be used.

    :meth:`offer` takes one message's stamp and a function converting it (raising
    :class:`Dropped`); drops, in this order: ``future`` (more than ``max_future_ns`` ahead of
    ``now``, when ``now`` > 0), ``out_of_order`` (not after the last instant used), ``stale``
    (more than ``max_age_ns`` behind ``now``, when asked), then the converter's reasons. Every
    drop is counted in ``dropped`` (all time) and ``since`` (since the last instant used) and
    passed to ``on_drop(reason, text)``. Keeps at most :data:`PENDING_STAMPS` incomplete
    instants (the oldest dropped as ``incomplete``)."""

    def __init__(self, required: Callable[[], set], name: Callable[[Hashable], str],
                 max_future_ns: float = 0.0, max_age_ns: float = 0.0,
                 on_drop: Callable[[str, str], None] = lambda reason, text: None):
        self.required, self.name = required, name
        self.max_future_ns, self.max_age_ns, self.on_drop = max_future_ns, max_age_ns, on_drop
        self.dropped: Counter = Counter()
        self.since: Counter = Counter()
        self.last_drop = ""
        self.last_stamp = -1
        self.pending: dict[int, dict] = {}

    def drop(self, reason: str, text: str) -> None:
        self.dropped[reason] += 1
        self.since[reason] += 1
        self.last_drop = f"{reason}: {text}"
        self.on_drop(reason, text)

    def _refused(self, key: Hashable, stamp: int, now: int, check_age: bool) -> bool:
        """Drop (and True) a message of instant ``stamp`` that is ``future``,
        ``out_of_order`` or ``stale`` at clock time ``now``."""
        if self.max_future_ns > 0 and now > 0 and stamp - now > self.max_future_ns:
            self.drop("future", f"{self.name(key)} stamped {(stamp - now) / 1e9:.4g} s ahead "
                      f"of the clock (max_future_stamp {self.max_future_ns / 1e9:g} s)")
            return True
        if stamp <= self.last_stamp:
            self.drop("out_of_order", f"{self.name(key)} stamped {stamp} ns, already at "
                      f"{self.last_stamp} ns")
            return True
        if check_age and self.max_age_ns > 0 and now - stamp > self.max_age_ns:
            self.drop("stale", f"{self.name(key)} is {(now - stamp) / 1e9:.4f} s old")
            return True
        return False

    def offer_instant(self, stamp: int, entry: dict, now: int,
                      check_age: bool = False) -> Instant | None:
        """A complete instant at once (every key of ``required()`` in ``entry``, converted):
        the checks of :meth:`offer`, named after its joint states; the instant, or None if
        dropped."""
        return None if self._refused("joints", stamp, now, check_age) else (stamp, entry)

    def offer(self, key: Hashable, stamp: int, now: int, convert: Callable[[], Any],
              check_age: bool = False) -> Instant | None:
        """One message of instant ``stamp`` (ns) at clock time ``now`` (ns); the instant once
        complete (every key of ``required()``), else None."""
        if self._refused(key, stamp, now, check_age):
            return None
        try:
            value = convert()
        except Dropped as exc:
            self.drop(exc.reason, exc.text)
            return None
        entry = self.pending.setdefault(stamp, {})
        entry[key] = value
        complete = (stamp, self.pending.pop(stamp)) if self.required() <= entry.keys() \
            else None
        while len(self.pending) > PENDING_STAMPS:
            oldest = min(self.pending)
            self.pending.pop(oldest)
            self.drop("incomplete", f"instant {oldest} ns never completed")
        return complete

    def supersede(self, stamp: int) -> None:
        """Instant ``stamp`` is used: drop the incomplete ones before it."""
        for old in [s for s in self.pending if s < stamp]:
            self.pending.pop(old)
            self.drop("incomplete", f"instant {old} ns superseded")

    def accept(self, stamp: int) -> None:
        """Instant ``stamp`` was used: later stamps only from now on."""
        self.last_stamp = stamp
        self.since.clear()

    def reset(self) -> None:
        """A new source: its stamps may begin again."""
        self.last_stamp = -1
        self.pending.clear()

    def no_measurement(self, gap: str) -> str:
        """``no measurement for GAP`` if nothing arrived since the last instant used, else
        ``no complete measurement for GAP: WHY`` (what was dropped, or what the newest
        instant lacks)."""
        if self.since:
            counts = ", ".join(f"{n} {reason}" for reason, n in sorted(self.since.items()))
            return f"no complete measurement for {gap}: every input since was dropped " \
                   f"({counts}; last: {self.last_drop})"
        if self.pending:
            newest = self.pending[max(self.pending)]
            lacking = [self.name(k) for k in sorted(self.required() - newest.keys(), key=str)]
            return f"no complete measurement for {gap}: {len(self.pending)} instants " \
                   f"arrived incomplete (the newest lacks {', '.join(lacking)})"
        return f"no measurement for {gap}"


class StartGate:
    """The start handshake: instants are answered once the command publishers are matched
    (a command published before would be lost, and a lock-step simulator would wait for it
    forever). ``matched`` is asked until it holds once (again after :meth:`reset`, for a new
    source), never on every step; until then the newest complete instant waits
    (``waiting``), and one superseded while waiting is handed back as such. ``announce``
    is True once per opening, for the ``ready`` event."""

    def __init__(self) -> None:
        self.ready = False
        self.waiting: Instant | None = None
        self._announced = False

    def offer(self, instant: Instant, matched: Callable[[], bool]
              ) -> tuple[Instant | None, Instant | None]:
        """(the instant to answer now or None, the waiting instant it superseded or None)."""
        superseded, self.waiting = self.waiting, None
        if self._check(matched):
            return instant, superseded
        self.waiting = instant
        return None, superseded

    def poll(self, matched: Callable[[], bool]) -> Instant | None:
        """Ask ``matched`` (if not yet ready); the waiting instant once ready."""
        if not self._check(matched) or self.waiting is None:
            return None
        waiting, self.waiting = self.waiting, None
        return waiting

    def _check(self, matched: Callable[[], bool]) -> bool:
        self.ready = self.ready or bool(matched())
        return self.ready

    @property
    def announce(self) -> bool:
        """True the first time it is asked after the gate opened."""
        if self.ready and not self._announced:
            self._announced = True
            return True
        return False

    def reset(self) -> None:
        self.ready, self.waiting, self._announced = False, None, False


@dataclass(frozen=True)
class WatchEvent:
    """A decision of :class:`SourceWatch`: ``lost`` (latch: the source is gone, ``gap`` s
    without a measurement), ``hold`` (publish the safe hold), ``source`` (measurements from
    a new source, ``restarted`` if its time began again), ``fresh`` (tracking resumes after
    ``gap`` s)."""

    kind: str
    gap: float = 0.0
    restarted: bool = False


class SourceWatch:
    """Watches the source of the measurements (docs/safety.md): gaps in wall-clock time
    ``now`` (ns, a steady clock) against ``stale_timeout`` / ``fault_timeout`` (s), the
    liveliness of the ``joint_states`` publisher, the simulator's mode and end, the
    measured stream of stamps, and what re-arming needs.

    Public state: ``stale`` (holding for want of measurements), ``source_lost`` (latched),
    ``alive`` (live publishers, None before any QoS report), ``plant_mode``, ``plant_done``
    (the simulator reported its end: its silence is no fault), ``last_fresh`` (ns)."""

    def __init__(self, stale_timeout: float, fault_timeout: float, dt: float):
        self.stale_timeout, self.fault_timeout, self.dt = stale_timeout, fault_timeout, dt
        self.last_fresh: int | None = None
        self.stale = self.source_lost = self.plant_done = self.plant_started = False
        self.alive: int | None = None
        self.plant_mode: str | None = None
        self.first: int | None = None           # first stamp of the current source
        self.last: int | None = None            # last stamp measured (of any source)
        self._cycles_before = 0

    @property
    def lockstep(self) -> bool:
        return self.plant_mode == "lockstep"

    @property
    def period(self) -> float | None:
        """The watchdog's period (s): half the shorter timeout that is on (None: both off)."""
        on = [t for t in (self.stale_timeout, self.fault_timeout) if t > 0]
        return min(on) / 2 if on else None

    @property
    def cycles(self) -> int:
        """Control periods from the first to the last measured instant (of every source)."""
        if self.first is None:
            return self._cycles_before
        return self._cycles_before + round((self.last - self.first) / (self.dt * 1e9)) + 1

    @property
    def t_last(self) -> float:
        """The last measured instant (s; nan before any)."""
        return self.last / 1e9 if self.last is not None else float("nan")

    def gap(self, now: int) -> float:
        """Seconds since the last complete measurement."""
        return (now - self.last_fresh) / 1e9

    def watching(self) -> bool:
        """Whether gaps count: a source has measured, is not lost, has not said it is done,
        and is no lock-step simulator (which waits for the controller)."""
        return self.last_fresh is not None and not (self.lockstep or self.source_lost
                                                    or self.plant_done)

    def _lost_after(self, gap: float) -> bool:
        if 0 < self.fault_timeout <= gap:
            self.lose()
            return True
        return False

    def tick(self, now: int) -> WatchEvent | None:
        """The watchdog: ``lost`` past fault_timeout, ``hold`` past stale_timeout."""
        if not self.watching():
            return None
        gap = self.gap(now)
        if self._lost_after(gap):
            return WatchEvent("lost", gap)
        threshold = self.stale_timeout or self.fault_timeout
        if 0 < threshold <= gap:
            return WatchEvent("hold", gap)
        return None

    def fresh(self, stamp: int, now: int) -> list[WatchEvent]:
        """A complete measurement stamped ``stamp`` at ``now``: a gap past fault_timeout is a
        lost source here too (a paused process takes its queued measurements before its
        timers), then a new source or the end of a stale gap."""
        events = []
        if self.watching() and self._lost_after(self.gap(now)):
            events.append(WatchEvent("lost", self.gap(now)))
        if self.first is None:
            if self.source_lost:
                restarted = self.plant_started or self.last is not None and stamp <= self.last
                events.append(WatchEvent("source", restarted=restarted))
            self.first = stamp
        elif self.stale and not self.source_lost:
            events.append(WatchEvent("fresh", self.gap(now)))
            self.stale = False
        self.last, self.last_fresh = stamp, now
        return events

    def hold(self) -> bool:
        """A hold for want of measurements is published; True if it begins a stale gap."""
        began, self.stale = not self.stale, True
        return began

    def lose(self) -> None:
        """The source is gone (latched): the next measurements are a new source."""
        self.source_lost, self.stale, self.plant_started = True, True, False
        if self.first is not None:
            self._cycles_before = self.cycles
        self.first = None

    def deadline_missed(self) -> str:
        """A missed QoS deadline: 'ignore' (the plant is done), 'hold' or 'report'."""
        if self.plant_done:
            return "ignore"
        return "hold" if self.watching() and not self.stale else "report"

    def liveliness(self, alive_count: int, change: int) -> list[str]:
        """A liveliness report: 'regained', 'lost' (counted), then 'early' (lost before a
        first measurement: reported only) or 'lose' (latch)."""
        was, self.alive = self.alive, alive_count
        events = []
        if change > 0 and was == 0:
            events.append("regained")
        if alive_count == 0 and was:
            events.append("lost")
            if not (self.plant_done or self.source_lost):
                if self.first is None:
                    events.append("early")
                else:
                    self.lose()
                    events.append("lose")
        return events

    def plant_status(self, event: str, mode: str | None) -> str | None:
        """A simulator status event: 'mode' (a new mode reported), 'done' (its end), or None."""
        if event == "configured":
            self.plant_done, self.plant_started = False, True
            if mode != self.plant_mode:
                self.plant_mode = mode
                return "mode"
        elif event in ("done", "error") and not self.plant_done:
            self.plant_done = True
            return "done"
        return None

    def rearm_problems(self, now: int) -> list[str]:
        """What stands against re-arming (empty: re-arm)."""
        problems = []
        if self.alive == 0:
            problems.append("the joint_states publisher is not alive")
        if self.last_fresh is None:
            problems.append("no measurement yet")
        elif self.source_lost and self.first is None:
            problems.append("no measurement from a new source yet")
        elif not self.lockstep and 0 < self.stale_timeout <= self.gap(now):
            problems.append(f"the last measurement is {self.gap(now):.3f} s old")
        return problems

    def rearm(self) -> None:
        self.source_lost = self.stale = False


def qos_advice(policy: str, state_deadline: float, liveliness_lease: float) -> str:
    """What to change when a publisher's QoS ``policy`` is incompatible with the request."""
    if policy == "DEADLINE":
        return state_qos_request_text("state_deadline", state_deadline)
    if policy == "LIVELINESS":
        return state_qos_request_text("liveliness_lease", liveliness_lease)
    if policy == "RELIABILITY":
        return "the publisher is best effort: this node needs a reliable publisher"
    return f"the publisher's {policy} offer is weaker than this node's request"


def restore(path: str, estimator, bound: float, counts: Counter
            ) -> tuple[Any, tuple[str, str, str, dict]]:
    """The weights of the checkpoint at ``path`` (None: use the initial ones) and the status
    event to report (event, text, level, fields). A rejected checkpoint is moved aside (so
    that no save overwrites it); ParameterError if that fails. Counts restored / rejected."""
    if not os.path.exists(path):
        return None, ("checkpoint", f"no checkpoint at {path}: starting from the initial "
                      "weights", "info", {})
    try:
        weights, extra = checkpoint.load(path, estimator, bound)
    except (checkpoint.CheckpointError, ValueError) as exc:
        counts["rejected"] += 1
        try:
            kept = checkpoint.move_aside(path)
        except checkpoint.CheckpointError as move:
            raise ParameterError(f"weights_file: checkpoint rejected ({exc}) and {move}; not "
                                 f"starting, the saves would overwrite it") from None
        return None, ("checkpoint_rejected", f"checkpoint rejected, kept as {kept}, starting "
                      f"from the initial weights: {exc}", "error", {"kept": str(kept)})
    counts["restored"] += 1
    return weights, ("checkpoint_restored", f"weights restored from {path} (saved at t = "
                     f"{extra.get('t')} s)", "info", {})


class CheckpointWriter:
    """Writes checkpoints with ``save(*args)``: every ``period`` s of measurement time in a
    background thread (:meth:`measured`), or now (:meth:`save_now`); never two at once.
    Counts ``written`` and ``failed`` in ``counts``; a failed periodic write goes to
    ``on_error``."""

    def __init__(self, save: Callable[..., Any], period: float, counts: Counter,
                 on_error: Callable[[BaseException], None] = lambda exc: None):
        self._save, self.period, self.counts, self.on_error = save, period, counts, on_error
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="checkpoint")
        self._lock = threading.Lock()
        self._write: Future | None = None
        self._t: float | None = None

    def _locked_save(self, *args: Any) -> Any:
        with self._lock:
            return self._save(*args)

    def measured(self, t: float, args: Callable[[], tuple]) -> bool:
        """Measurement time ``t`` (s); starts a background write of ``args()`` once a period
        has passed since the last (or the first measurement, or a time that went back) and no
        write is in flight. True if one was started."""
        if self.period <= 0:
            return False
        if self._t is None or t < self._t:
            self._t = t
            return False
        if t - self._t < self.period or (self._write is not None and not self._write.done()):
            return False
        self._t = t
        self._write = self._pool.submit(self._locked_save, *args())
        self._write.add_done_callback(self._written)
        return True

    def _written(self, future: Future) -> None:
        exc = future.exception()
        self.counts["failed" if exc else "written"] += 1
        if exc:
            self.on_error(exc)

    def save_now(self, *args: Any) -> Any:
        """Write now (after any write in flight); the save's result; raises its error."""
        if self._write is not None:
            self._write.exception()
        result = self._locked_save(*args)
        self.counts["written"] += 1
        return result

    def shutdown(self) -> None:
        self._pool.shutdown(wait=True)


@dataclass(frozen=True)
class ReferenceEvent:
    """One ``controller/status`` event about the reference: ``event`` is
    reference_started, reference_done, target_reached or reference_rejected."""

    event: str
    text: str
    fields: dict


class ReferenceSwitch:
    """Reference changes requested between control steps (a message, a service call), applied
    at the next step, and the events they and the reference's progress give.

    :meth:`request` queues a change (a callable on the controller: ``set_target``,
    ``set_trajectory``, ``hold_reference``, ``use_paper``); :meth:`reject` reports a message
    that could not be converted; :meth:`apply` runs the queued change before a step (a
    :class:`ReferenceRejected` leaves the running reference as it is); :meth:`observe` turns
    the reference status after a step into reference_started / reference_done /
    target_reached events, once per source started."""

    def __init__(self) -> None:
        self._queued: tuple[str, Callable[[], object]] | None = None
        self._source: str | None = None
        self._done = self._reached = self._restarted = False
        self.events: list[ReferenceEvent] = []

    def request(self, source: str, change: Callable[[], object]) -> None:
        """Queue ``change`` (switching to ``source``); a later request replaces it."""
        self._queued = (source, change)

    def reject(self, source: str, reason: str) -> None:
        self.events.append(ReferenceEvent("reference_rejected", f"{source} rejected: {reason}",
                                          {"source": source, "reason": reason}))

    def apply(self) -> None:
        """Run the queued change, if any; the step that follows reports it started."""
        if self._queued is None:
            return
        (source, change), self._queued = self._queued, None
        try:
            change()
        except ReferenceRejected as exc:
            self.reject(source, str(exc))
            return
        self._restarted = True

    def observe(self, status: ReferenceStatus, t: float, x_od, x_o) -> None:
        """The reference status after the step answering the state stamped ``t`` (s), at
        which the reference was ``x_od`` and the object ``x_o``. A source switched in (by a
        request or a parameter) is reported ``reference_started`` with these three, so that
        a monitor can check where it began."""
        if status.source != self._source or self._restarted:
            self._source, self._done, self._reached = status.source, False, False
            self._restarted = False
            self.events.append(ReferenceEvent(
                "reference_started", f"reference source {status.source} from t = {t:.6g} s",
                {"source": status.source, "t": float(t), "x_od": tuple(float(v) for v in x_od),
                 "x_o": tuple(float(v) for v in x_o)}))
        if status.done and not self._done:
            self._done = True
            self.events.append(ReferenceEvent("reference_done", f"{status.source} done at "
                                              f"reference time {status.tau:.6g} s",
                                              {"source": status.source}))
        if status.target_reached and not self._reached:
            self._reached = True
            self.events.append(ReferenceEvent("target_reached", f"target {status.target} "
                                              "reached within target_tolerance",
                                              {"target": tuple(status.target)}))

    def take(self) -> list[ReferenceEvent]:
        """The events since the last call."""
        events, self.events = self.events, []
        return events
