"""The controller node's input guards over real topics, in process:
a probe plays the simulator and stops, resumes, restarts its time or loses its liveliness.

What each test trips (remove the guard and it fails; the decisions are in
``coord_nn_control.node_logic``, unit-tested on a fake clock in test/unit/test_node_logic.py):

* stale state: ``SourceWatch.tick`` -> no hold published during a gap;
* long gap: ``SourceWatch.lose`` -> no latch, no refusal of ``~/rearm`` while stale;
* long gap the watchdog missed: the check in ``SourceWatch.fresh`` -> tracking resumes
  unlatched;
* QoS deadline: ``SourceWatch.deadline_missed`` -> no hold before the (slow) watchdog;
* liveliness: ``SourceWatch.liveliness`` -> no latched fault when the publisher goes; a latch
  when it goes before its first measurement;
* lock-step: the plant-mode check -> holds published to a lock-step simulator;
* checkpoints: ``CheckpointWriter.measured`` / ``restore`` -> no file, or initial weights;
* non-finite values: the conversions' ``finite=False`` -> the set dropped, no hold.
"""
import math

import numpy as np
import pytest
from std_srvs.srv import Trigger

from coord_nn_control import checkpoint
from msg_config import topics as T
from msg_config.schema import ParameterError

from probes import MS, TIMEOUT, Recorder, Sensors, StatusLog, call

#: A watchdog fast enough to see in a test, with the QoS deadline off (tested on its own).
WATCHDOG = dict(stale_timeout=0.02, fault_timeout=0.15, state_deadline=0.0)
#: Liveliness is opt-in (the default requests an infinite lease, and then DDS reports no loss);
#: the probe offers the simulator's 0.5 s lease; a slow watchdog.
LIVELINESS = dict(stale_timeout=1.0, fault_timeout=2.0, liveliness_lease=0.5)


def setup(graph, mode: str = "realtime", **values):
    """A controller, a probe playing a ``mode`` simulator, a status log; all matched."""
    node = graph.controller(**values)
    sensors = graph.add(Sensors(graph.context, mode=mode))
    log = graph.add(StatusLog(graph.context))
    graph.spin_until(lambda: sensors.matched() and node.plant_mode == mode
                     and log.subs[0].get_publisher_count() > 0, TIMEOUT, "probe matched")
    return node, sensors, log


def feed(graph, node, sensors, stamps_ms) -> None:
    """Send one measurement set per stamp (ms), each answered (its diagnostics received)
    before the next."""
    for k in stamps_ms:
        steps, seen = node.steps, len(sensors.msgs[T.CONTROLLER_DIAGNOSTICS])

        def answered() -> bool:
            return node.steps == steps + 1 and any(
                T.diagnostics_arrays(msg)["t"][0] == k / 1000
                for msg in sensors.msgs[T.CONTROLLER_DIAGNOSTICS][seen:])
        sensors.send(k * MS)
        graph.spin_until(answered, TIMEOUT, f"the answer to {k} ms")


def answer(sensors, k: int, since: int = 0) -> dict:
    """The diagnostics of the answer to the measurement set stamped ``k`` ms: the first with
    that time from diagnostics number ``since`` on (holds published after it repeat it)."""
    return next(d for d in sensors.diagnostics()[since:] if d["t"][0] == k / 1000)


def last_diagnostics(sensors) -> dict:
    """The diagnostics of the latest measured instant (holds after it repeat its time)."""
    return sensors.diagnostics()[-1]


def test_stale_state_holds_with_adaptation_frozen_then_tracks(graph, cached_controller_build):
    # the latch (fault_timeout) far enough off that a loaded machine does not reach it while
    # the test feeds the measurements and waits for the holds (the latch: the tests below)
    node, sensors, log = setup(graph, **{**WATCHDOG, "fault_timeout": 5.0})
    feed(graph, node, sensors, range(1, 11))
    weights, commands = node.controller.weights, sensors.count(T.command_topic(1))
    assert answer(sensors, 10)["holding"][0] == 0
    graph.spin_until(lambda: node.holds["stale"] >= 3 and sensors.count(T.command_topic(1))
                     >= commands + 3 and last_diagnostics(sensors)["holding"][0] == 1,
                     TIMEOUT, "stale holds received")            # the hold is published
    hold = sensors.commands()[-1]
    assert np.isfinite(hold).all() and np.abs(hold).max() > 1.0   # gravity held, not zero
    diag = last_diagnostics(sensors)
    assert diag["holding"][0] == 1 and diag["latched"][0] == 0 and diag["speed"][0] == 0
    assert node.controller.weights is weights                   # adaptation frozen
    assert not node.controller.fault_status.latched
    graph.spin_until(lambda: log.named("stale"), TIMEOUT, "the stale event")
    feed(graph, node, sensors, [11])                            # fresh again: tracking
    assert answer(sensors, 11)["holding"][0] == 0
    assert node.controller.weights is not weights
    graph.spin_until(lambda: log.named("fresh"), TIMEOUT, "the fresh event")


def test_long_gap_latches_until_rearm_and_a_restarted_source_is_held(
        graph, cached_controller_build):
    # the latch must come after the twenty measurements, not between two of them: the
    # fault_timeout above a loaded machine's pause between two answers
    node, sensors, log = setup(graph, **{**WATCHDOG, "fault_timeout": 2.0})
    rearm = sensors.create_client(Trigger, "/controller/rearm")
    feed(graph, node, sensors, range(1, 21))
    graph.spin_until(lambda: node.controller.fault_status.latched, TIMEOUT, "the latch")
    graph.spin_until(lambda: log.named("fault"), TIMEOUT, "the fault event")
    assert log.named("fault")[0]["kind"] == "stale"
    response = call(graph, rearm, "rearm while stale")
    assert not response.success and "no measurement from a new source" in response.message
    # a restarted plant: its time begins again; held at its own pose, not dropped
    weights, seen = node.controller.weights, len(sensors.diagnostics())
    feed(graph, node, sensors, range(1, 4))
    assert "out_of_order" not in node.dropped
    assert answer(sensors, 3, seen)["holding"][0] == 1 and node.controller.weights is weights
    assert log.named("source") and "restarted" in log.named("source")[0]["message"]
    response = call(graph, rearm, "rearm")
    assert response.success and "no measurement" in response.message
    feed(graph, node, sensors, [4])
    diag = answer(sensors, 4, seen)
    assert diag["holding"][0] == 0 and diag["latched"][0] == 0
    assert node.controller.weights is not weights
    assert node.cycles == 20 + 4 and node.steps == 24


def test_a_long_gap_is_seen_on_arrival_when_the_watchdog_did_not_run(
        graph, cached_controller_build):
    # a paused controller process takes its queued measurements before its timers: on SIGCONT
    # the watchdog has not seen the gap; here it is cancelled to make that order certain
    node, sensors, log = setup(graph, **WATCHDOG)
    feed(graph, node, sensors, range(1, 6))
    node.watchdog_timer.cancel()
    graph.spin_for(2 * WATCHDOG["fault_timeout"])
    assert not node.controller.fault_status.latched
    seen = len(sensors.diagnostics())
    feed(graph, node, sensors, [6])
    assert node.controller.fault_status.latched
    graph.spin_until(lambda: log.named("fault"), TIMEOUT, "the fault event")
    assert log.named("fault")[0]["kind"] == "stale"
    diag = answer(sensors, 6, seen)
    assert diag["holding"][0] == 1 and diag["latched"][0] == 1


def test_missed_qos_deadline_triggers_the_hold(graph, cached_controller_build):
    # the watchdog alone would wait a second; the deadline (20 ms, offered by the probe as by
    # the simulator) is missed first
    node, sensors, _ = setup(graph, stale_timeout=1.0, fault_timeout=2.0, state_deadline=0.02)
    feed(graph, node, sensors, range(1, 6))
    graph.spin_until(lambda: last_diagnostics(sensors)["holding"][0] == 1, 0.9,
                     "a hold from the deadline")
    assert node.qos_events["deadline_missed"] >= 1 and node.holds["stale"] >= 1


def test_lost_liveliness_latches_and_blocks_rearm(graph, cached_controller_build):
    node, sensors, log = setup(graph, **LIVELINESS)
    rearm = sensors.create_client(Trigger, "/controller/rearm")
    feed(graph, node, sensors, range(1, 6))
    sensors.destroy_publisher(sensors.pubs["joints"])          # the plant is gone
    graph.spin_until(lambda: node.qos_events["liveliness_lost"] == 1, TIMEOUT, "liveliness lost")
    status = node.controller.fault_status
    assert status.latched and status.first.kind.value == "liveliness_lost"
    graph.spin_until(lambda: log.named("fault"), TIMEOUT, "the fault event")
    assert log.named("fault")[-1]["kind"] == "liveliness_lost"
    response = call(graph, rearm, "rearm without a plant")
    assert not response.success and "not alive" in response.message
    sensors.pubs["joints"] = sensors.create_publisher(T.JOINT_STATE_TYPE, T.JOINT_STATES,
                                                      sensors.pubs[1].qos_profile)
    feed(graph, node, sensors, [6])                 # a writer is alive once it writes
    graph.spin_until(lambda: node.qos_events["liveliness_regained"] == 1, TIMEOUT, "alive")
    assert last_diagnostics(sensors)["holding"][0] == 1
    assert call(graph, rearm, "rearm").success


def test_liveliness_lost_before_the_first_measurement_does_not_latch(
        graph, cached_controller_build):
    # a lock-step simulator waiting for its subscribers (or starved while it compiles) may
    # lose its liveliness before its first state: nothing to hold, so no fault
    node, sensors, log = setup(graph, **LIVELINESS)
    sensors.publish({"joints": sensors.measurement_set(1 * MS)["joints"]})   # alive, no set
    graph.spin_until(lambda: node.watch.alive, TIMEOUT, "alive")
    qos = sensors.pubs["joints"].qos_profile
    sensors.destroy_publisher(sensors.pubs["joints"])
    graph.spin_until(lambda: node.qos_events["liveliness_lost"] == 1, TIMEOUT, "liveliness lost")
    graph.spin_until(lambda: log.named("liveliness_lost"), TIMEOUT, "the report")
    assert not node.controller.fault_status.latched and not log.named("fault")
    sensors.pubs["joints"] = sensors.create_publisher(T.JOINT_STATE_TYPE, T.JOINT_STATES, qos)
    graph.spin_until(lambda: sensors.matched(), TIMEOUT, "matched again")
    feed(graph, node, sensors, [2, 3])
    assert last_diagnostics(sensors)["holding"][0] == 0


def test_no_hold_is_published_to_a_lockstep_simulator(graph, cached_controller_build):
    node, sensors, _ = setup(graph, mode="lockstep", **WATCHDOG)
    feed(graph, node, sensors, range(1, 4))
    graph.spin_for(0.3)                                        # two fault timeouts
    assert node.holds == {} and sensors.count(T.command_topic(1)) == 3
    assert not node.controller.fault_status.latched


def test_a_publisher_without_deadline_is_reported(graph, cached_controller_build):
    node = graph.controller(state_deadline=0.02)
    plain = graph.add(Recorder(graph.context, "plain_publisher", []))
    plain.create_publisher(T.JOINT_STATE_TYPE, T.JOINT_STATES, T.STATE_QOS)
    graph.spin_until(lambda: node.qos_events["incompatible_qos"] >= 1, TIMEOUT,
                     "the incompatible QoS event")


def corrupted(sensors, stamp_ns: int, field: str, value: float) -> dict:
    msgs = sensors.measurement_set(stamp_ns)
    if field in ("position", "velocity"):
        values = list(getattr(msgs["joints"], field))
        values[4] = value
        setattr(msgs["joints"], field, values)
    elif field == "wrench":
        msgs[2].wrench.force.y = value
    elif field == "pose position":
        msgs["pose"].pose.position.x = value
    elif field == "orientation":
        msgs["pose"].pose.orientation.w = value
    else:
        msgs["twist"].twist.angular.z = value
    return msgs


def test_non_finite_values_get_the_hold_in_the_same_cycle(graph, cached_controller_build):
    """NaN or infinity in any value of a measurement set: that set is answered with the safe
    hold (finite torque), the fault is reported and latched; ~/rearm clears it."""
    node, sensors, log = setup(graph, mode="lockstep")
    rearm = sensors.create_client(Trigger, "/controller/rearm")
    feed(graph, node, sensors, [1])
    k = 1
    for field in ("position", "velocity", "wrench", "pose position", "orientation", "twist"):
        for value in (math.nan, math.inf, -math.inf):
            k += 1
            steps = node.steps
            sensors.publish(corrupted(sensors, k * MS, field, value))
            graph.spin_until(lambda: node.steps == steps + 1 and
                             last_diagnostics(sensors)["t"][0] == k / 1000, TIMEOUT,
                             f"the answer to {field} = {value}")
            diag = last_diagnostics(sensors)
            assert diag["holding"][0] == 1 and diag["latched"][0] == 1, (field, value)
            assert np.isfinite(sensors.commands()[-1]).all()
            assert node.controller.fault_status.first.kind.value == "non_finite_input"
            assert call(graph, rearm, "rearm").success
            k += 1
            feed(graph, node, sensors, [k])
            assert last_diagnostics(sensors)["holding"][0] == 0, (field, value)
    assert node.dropped == {}
    graph.spin_until(lambda: log.named("fault"), TIMEOUT, "the fault event")
    assert log.named("fault")[0]["kind"] == "non_finite_input"


def test_bytes_that_are_no_message_are_dropped_as_malformed(graph, cached_controller_build):
    """A state topic's bytes that do not decode (a truncated CDR message) are counted as a
    malformed input naming the topic; the next measurement set is answered."""
    node, sensors, _ = setup(graph, mode="lockstep")
    feed(graph, node, sensors, [1])
    sensors.pubs["joints"].publish(b"\x00\x01\x00\x00\x07")
    graph.spin_until(lambda: node.dropped["malformed"] == 1, TIMEOUT, "the bytes dropped")
    assert node.pairing.last_drop.startswith("malformed: joint_states: ")
    feed(graph, node, sensors, [2])
    assert node.dropped == {"malformed": 1} and node.steps == 2


def test_checkpoints_periodic_restored_and_rejected(graph, cached_controller_build, tmp_path):
    path = tmp_path / "weights.npz"
    node, sensors, _ = setup(graph, mode="lockstep", weights_file=str(path),
                             checkpoint_period=0.004)
    assert node.checkpoints == {} and not path.exists()        # nothing to restore yet
    feed(graph, node, sensors, range(1, 11))
    graph.spin_until(lambda: node.checkpoints["written"] >= 1, TIMEOUT, "a periodic checkpoint")
    _, extra = checkpoint.load(path, node.controller.estimator)
    assert 0.005 <= extra["t"] <= 0.010 and extra["steps"] == round(extra["t"] * 1000)
    written = node.checkpoints["written"]
    feed(graph, node, sensors, range(11, 21))       # a write in flight is never doubled
    graph.spin_until(lambda: node.checkpoints["written"] > written, TIMEOUT, "the next one")
    assert 0.009 <= checkpoint.load(path, node.controller.estimator)[1]["t"] <= 0.020
    graph.executor.remove_node(node)
    node.destroy_node()                                        # writes the final checkpoint
    final = node.controller.weights
    saved, extra = checkpoint.load(path, node.controller.estimator)
    assert extra == {"t": 0.020, "steps": 20}
    assert all(np.array_equal(getattr(saved, k), getattr(final, k)) for k in "DCG")

    restored = graph.controller("restored", weights_file=str(path))
    assert restored.checkpoints == {"restored": 1}
    assert all(np.array_equal(getattr(restored.controller.weights, k), getattr(final, k))
               for k in "DCG")
    fresh = graph.controller("fresh", weights_file=str(path), restore_weights=False)
    initial = fresh.controller.estimator.initial
    assert fresh.controller.weights is initial

    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF                               # one damaged byte
    path.write_bytes(bytes(data))
    rejecting = graph.controller("rejecting", weights_file=str(path))
    assert rejecting.checkpoints == {"rejected": 1}
    assert rejecting.controller.weights is rejecting.controller.estimator.initial
    (kept,) = tmp_path.glob("weights.npz.rejected-*")          # moved aside, untouched
    assert kept.read_bytes() == bytes(data) and not path.exists()


def test_a_rejected_checkpoint_survives_the_saves(graph, cached_controller_build, tmp_path):
    """A valid checkpoint of another network layout is moved aside at start, so neither the
    periodic nor the shutdown save destroys the trained weights in it."""
    from coord_nn_control.controller import build_controller
    from coord_nn_control.params import controller_params
    from coord_sim.params import sim_params
    other, _ = build_controller(controller_params({"nodes_D": 8, "nodes_C": 8, "nodes_G": 8}),
                                sim_params())
    path = tmp_path / "weights.npz"
    checkpoint.save(path, other.estimator, other.estimator.initial)
    original = path.read_bytes()
    node, sensors, log = setup(graph, mode="lockstep", weights_file=str(path),
                               checkpoint_period=0.004)
    assert node.checkpoints == {"rejected": 1}
    (kept,) = tmp_path.glob("weights.npz.rejected-*")
    feed(graph, node, sensors, range(1, 11))
    graph.spin_until(lambda: node.checkpoints["written"] >= 1, TIMEOUT, "a periodic checkpoint")
    graph.executor.remove_node(node)
    node.destroy_node()                                        # the shutdown save
    assert kept.read_bytes() == original
    assert checkpoint.load(kept, other.estimator)[0].G.shape == other.estimator.initial.G.shape
    assert checkpoint.load(path, node.controller.estimator)[1]["steps"] == 10


def test_an_unwritable_weights_file_is_refused_at_start(graph, cached_controller_build,
                                                        tmp_path):
    (tmp_path / "a_directory").mkdir()
    with pytest.raises(ParameterError, match="weights_file: cannot save checkpoints to .*"
                                             "does not exist"):
        graph.controller("missing_directory", weights_file=str(tmp_path / "no" / "w.npz"))
    with pytest.raises(ParameterError, match="weights_file: .* is a directory"):
        graph.controller("a_directory", weights_file=str(tmp_path / "a_directory"))


def test_implausible_checkpoint_weights_are_rejected(graph, cached_controller_build, tmp_path):
    import json
    path = tmp_path / "weights.npz"
    node = graph.controller("source", weights_file=str(path))
    est = node.controller.estimator
    w = est.initial
    huge = checkpoint.Weights(w.D * 1e12, w.C * 1e12, w.G * 1e12)
    checkpoint.save(path, est, huge)                    # a valid file, checksum and all
    with np.load(path) as z:
        assert json.loads(str(z["meta"][()]))["sha256"] == checkpoint.weights_sha256(
            [huge.D, huge.C, huge.G])
    rejecting = graph.controller("rejecting", weights_file=str(path))
    assert rejecting.checkpoints == {"rejected": 1}
    assert rejecting.controller.weights is rejecting.controller.estimator.initial
    loose = graph.controller("loose", weights_file=str(next(tmp_path.glob("*.rejected-*"))),
                             checkpoint_weight_bound=0.0)
    assert loose.checkpoints == {"restored": 1}


def test_inconsistent_watchdog_parameters_are_refused(graph, cached_controller_build):
    with pytest.raises(ParameterError, match="fault_timeout"):
        graph.controller(stale_timeout=0.2, fault_timeout=0.1)
