"""The controller node's decisions without ROS (coord_nn_control.node_logic), on a fake
clock: every transition the node and process tests go through, one call at a time."""
import threading
import time
from collections import Counter

import pytest

from coord_nn_control.node_logic import (PENDING_STAMPS, CheckpointWriter, Dropped,
                                         MeasurementPairing, ReferenceSwitch, SourceWatch,
                                         StartGate)
from coord_nn_control.reference_generator import ReferenceRejected, ReferenceStatus

MS = 1_000_000
S = 1_000_000_000


def pairing(required=("joints", 0, 1), **kw) -> MeasurementPairing:
    return MeasurementPairing(lambda: set(required), str, **kw)


def send(p, stamp, now=0, keys=("joints", 0, 1), convert=lambda: 1.0, **kw):
    return [p.offer(k, stamp, now, convert, **kw) for k in keys][-1]


# --- pairing and ordering -----------------------------------------------------------------
def test_an_instant_is_complete_with_every_required_key_in_any_order():
    p = pairing()
    assert p.offer(1, 5 * MS, 0, lambda: "w1") is None
    assert p.offer("joints", 5 * MS, 0, lambda: "q") is None
    assert p.offer(0, 5 * MS, 0, lambda: "w0") == (5 * MS, {1: "w1", "joints": "q", 0: "w0"})
    assert p.pending == {} and p.dropped == Counter()


def test_future_stale_out_of_order_and_converter_drops_are_counted():
    seen = []
    p = MeasurementPairing(lambda: {"joints"}, str, max_future_ns=0.5 * S, max_age_ns=0.05 * S,
                           on_drop=lambda r, t: seen.append(r))
    assert p.offer("joints", 2 * S, 1 * S, lambda: 1) is None            # 1 s ahead
    assert p.offer("joints", 2 * S, 0, lambda: 1) is not None            # clock 0: no check
    p.accept(2 * S)
    assert p.offer("joints", 2 * S, 0, lambda: 1) is None                # not after 2 s
    assert p.offer("joints", 3 * S, 4 * S, lambda: 1, check_age=True) is None   # 1 s old
    assert p.offer("joints", 3 * S, 4 * S, lambda: 1) is not None        # age not asked

    def bad():
        raise Dropped("frame", "in sensor")
    assert p.offer("joints", 4 * S, 0, bad) is None
    assert seen == ["future", "out_of_order", "stale", "frame"]
    assert p.dropped == Counter(future=1, out_of_order=1, stale=1, frame=1)
    assert p.last_drop == "frame: in sensor"
    # the future drop came before the instant at 2 s was used
    assert p.no_measurement("1 s") == "no complete measurement for 1 s: every input since " \
        "was dropped (1 frame, 1 out_of_order, 1 stale; last: frame: in sensor)"
    p.accept(5 * S)
    assert p.since == Counter() and p.no_measurement("1 s") == "no measurement for 1 s"


def test_incomplete_instants_superseded_or_too_many_are_dropped():
    p = pairing()
    for k in range(1, PENDING_STAMPS + 3):
        send(p, k * MS, keys=("joints",))
    assert p.dropped["incomplete"] == 2 and len(p.pending) == PENDING_STAMPS
    assert "(2 incomplete; last: incomplete: instant 2000000 ns never completed)" in \
        p.no_measurement("x")
    q = pairing()
    send(q, 1 * MS, keys=("joints", 1))
    assert q.no_measurement("x") == "no complete measurement for x: 1 instants arrived " \
        "incomplete (the newest lacks 0)"
    instant = send(p, 100 * MS)
    p.supersede(instant[0])
    assert p.dropped["incomplete"] == 2 + PENDING_STAMPS and p.pending == {}
    p.accept(100 * MS)
    p.reset()                          # a new source: its time may begin again
    assert send(p, 1 * MS) is not None


# --- the start handshake ------------------------------------------------------------------
def test_the_gate_asks_until_matched_once_and_hands_back_the_superseded():
    gate, asked, matched = StartGate(), [], [False]

    def query():
        asked.append(1)
        return matched[0]
    assert gate.offer((1, {}), query) == (None, None) and gate.waiting == (1, {})
    assert gate.offer((2, {}), query) == (None, (1, {}))
    assert gate.poll(query) is None and not gate.announce
    matched[0] = True
    assert gate.poll(query) == (2, {}) and gate.ready
    assert gate.announce and not gate.announce           # one ready event
    n = len(asked)
    for k in range(3, 10):
        assert gate.offer((k, {}), query) == ((k, {}), None)
    assert len(asked) == n                                # never asked again
    gate.reset()                                          # a lost source
    matched[0] = False
    assert gate.offer((10, {}), query) == (None, None) and len(asked) == n + 1


# --- the source watch ---------------------------------------------------------------------
def watch(stale=0.02, fault=0.15) -> SourceWatch:
    return SourceWatch(stale, fault, 1e-3)


def test_stale_hold_then_fresh_measurements_track_again():
    w = watch()
    assert w.tick(0) is None                              # nothing measured yet
    assert w.fresh(1 * MS, 0) == [] and w.cycles == 1
    assert w.tick(10 * MS) is None
    event = w.tick(30 * MS)
    assert event.kind == "hold" and event.gap == pytest.approx(0.03)
    assert w.hold() and not w.hold() and w.stale          # the stale event once per gap
    assert w.deadline_missed() == "report"                 # already holding
    [fresh] = w.fresh(2 * MS, 40 * MS)
    assert fresh.kind == "fresh" and fresh.gap == pytest.approx(0.04) and not w.stale
    assert w.deadline_missed() == "hold" and w.cycles == 2


def test_a_long_gap_latches_and_a_new_source_is_announced():
    w = watch()
    for k in range(1, 21):
        w.fresh(k * MS, k * MS)
    assert w.tick(200 * MS).kind == "lost" and w.source_lost and w.cycles == 20
    assert w.tick(300 * MS) is None                       # lost: not watching
    assert w.rearm_problems(300 * MS) == ["no measurement from a new source yet"]
    [source] = w.fresh(1 * MS, 400 * MS)                  # its time began again
    assert source.kind == "source" and source.restarted
    assert w.rearm_problems(401 * MS) == []
    w.rearm()
    assert not w.source_lost and not w.stale
    w.fresh(4 * MS, 402 * MS)
    assert w.cycles == 20 + 4


def test_a_gap_the_watchdog_missed_is_seen_on_arrival():
    w = watch()
    w.fresh(5 * MS, 5 * MS)
    lost, source = w.fresh(6 * MS, 500 * MS)
    assert (lost.kind, source.kind, source.restarted) == ("lost", "source", False)
    assert lost.gap == pytest.approx(0.495)


def test_a_plant_that_said_configured_restarts_the_time():
    w = watch()
    w.fresh(50 * MS, 0)
    w.tick(S)
    assert w.plant_status("configured", "realtime") == "mode"
    assert w.plant_status("configured", "realtime") is None
    assert w.fresh(60 * MS, 2 * S)[0].restarted           # later stamps, but a new run


def test_lockstep_and_a_done_plant_are_not_watched():
    w = watch()
    w.plant_status("configured", "lockstep")
    w.fresh(1 * MS, 0)
    assert w.tick(10 * S) is None and w.rearm_problems(10 * S) == []
    w.plant_status("configured", "realtime")
    assert w.tick(10 * S).kind == "lost"
    w = watch()
    w.fresh(1 * MS, 0)
    assert w.plant_status("done", None) == "done" and w.plant_status("error", None) is None
    assert w.tick(10 * S) is None and w.deadline_missed() == "ignore"
    assert w.liveliness(1, 1) == [] and w.liveliness(0, -1) == ["lost"]   # its end
    w.plant_status("configured", "realtime")
    assert not w.plant_done and w.deadline_missed() == "hold"     # watched again


def test_liveliness_lost_latches_after_a_measurement_and_blocks_rearm():
    w = watch(1.0, 2.0)
    assert w.liveliness(1, 1) == []                        # None before: no 'regained'
    assert w.liveliness(0, -1) == ["lost", "early"] and not w.source_lost
    assert w.liveliness(1, 1) == ["regained"]
    w.fresh(1 * MS, 0)
    assert w.liveliness(0, -1) == ["lost", "lose"] and w.source_lost
    assert w.rearm_problems(1 * MS) == ["the joint_states publisher is not alive",
                                        "no measurement from a new source yet"]
    assert w.liveliness(0, 0) == []                        # still gone: nothing new
    assert w.liveliness(1, 1) == ["regained"]
    w.fresh(2 * MS, 2 * MS)
    assert w.rearm_problems(3 * MS) == []


def test_rearm_waits_for_a_measurement_and_refuses_a_stale_one():
    w = watch(0.1, 0.5)
    assert w.rearm_problems(0) == ["no measurement yet"]
    w.fresh(1 * MS, 0)
    assert w.rearm_problems(0.2 * S) == ["the last measurement is 0.200 s old"]


# --- checkpoints --------------------------------------------------------------------------
def test_periodic_checkpoints_in_a_thread_never_two_at_once():
    running, most, release = [0], [0], threading.Event()
    lock = threading.Lock()

    def save(tag):
        with lock:
            running[0] += 1
            most[0] = max(most[0], running[0])
        release.wait(5)
        with lock:
            running[0] -= 1
        return tag
    counts = Counter()
    w = CheckpointWriter(save, 1.0, counts)
    assert not w.measured(0.0, lambda: ("a",))            # the first measurement
    assert not w.measured(0.5, lambda: ("a",))
    assert w.measured(1.0, lambda: ("a",))                 # a period: written in the thread
    assert not w.measured(2.5, lambda: ("b",))             # still writing: skipped
    done = []
    t = threading.Thread(target=lambda: done.append(w.save_now("now")))
    t.start()
    time.sleep(0.05)
    assert not done                                        # waits for the write in flight
    release.set()
    t.join(5)
    assert done == ["now"] and most[0] == 1 and counts == Counter(written=2)
    assert not w.measured(0.2, lambda: ("c",))             # time went back: a new source
    assert w.measured(1.2, lambda: ("c",))
    w.shutdown()
    assert counts == Counter(written=3)


def test_a_failed_periodic_checkpoint_is_counted_and_reported():
    errors, counts = [], Counter()

    def save():
        raise OSError("disk full")
    w = CheckpointWriter(save, 0.5, counts, errors.append)
    w.measured(0.0, tuple)
    w.measured(0.5, tuple)
    w.shutdown()
    assert counts == Counter(failed=1) and str(errors[0]) == "disk full"
    assert not CheckpointWriter(save, 0.0, counts).measured(9.0, tuple)   # period 0: off


# --- reference switches -------------------------------------------------------------------
#: The step observed: its stamp (s), the reference and the object pose.
STEP = (0.25, (0.1, 0.7, 0.0), (0.1, 0.7005, 0.0))


def status(source, done=False, reached=False, target=None):
    return ReferenceStatus(source, 0.0, done, False, 1.0, target, target_reached=reached)


def test_reference_events_started_done_reached_and_rejected():
    r, applied = ReferenceSwitch(), []
    r.observe(status("paper"), *STEP)
    [started] = r.take()
    assert started.event == "reference_started"
    assert started.fields == {"source": "paper", "t": 0.25, "x_od": (0.1, 0.7, 0.0),
                              "x_o": (0.1, 0.7005, 0.0)}
    r.request("target", lambda: applied.append("t1"))
    r.request("target", lambda: applied.append("t2"))      # the later request wins
    assert applied == []                                   # not before the next step
    r.apply()
    assert applied == ["t2"]
    r.observe(status("target", target=(0.1, 0.2, 0.0)), *STEP)
    r.observe(status("target", done=True, target=(0.1, 0.2, 0.0)), *STEP)
    r.observe(status("target", done=True, reached=True, target=(0.1, 0.2, 0.0)), *STEP)
    r.observe(status("target", done=True, reached=True, target=(0.1, 0.2, 0.0)), *STEP)
    events = r.take()
    assert [e.event for e in events] == ["reference_started", "reference_done",
                                         "target_reached"]
    assert events[2].fields == {"target": (0.1, 0.2, 0.0)}

    def refuse():
        raise ReferenceRejected("outside the workspace", 0.3, (2.0, 0.75, 0.0), 1)
    r.request("target", refuse)
    r.apply()
    [rejected] = r.take()
    assert rejected.event == "reference_rejected" and rejected.fields["source"] == "target"
    assert "outside the workspace" in rejected.fields["reason"]
    r.reject("trajectory", "trajectory has joints []")
    assert r.take()[0].fields == {"source": "trajectory", "reason": "trajectory has joints []"}
    r.observe(status("hold"), *STEP)                               # a parameter switched it
    assert [e.event for e in r.take()] == ["reference_started"]
