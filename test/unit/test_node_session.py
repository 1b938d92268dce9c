"""The controller node's session, status reports and services without ROS
(coord_nn_control.node_session, node_status, node_services), on a fake clock: what the node
and process tests see through a graph, one call at a time."""
from collections import Counter
from types import SimpleNamespace

import numpy as np
import pytest

from coord_nn_control import checkpoint
from coord_nn_control.controller import build_controller
from coord_nn_control.estimators import Weights
from coord_nn_control.node_logic import CheckpointWriter, MeasurementPairing, SourceWatch
from coord_nn_control.node_services import (rearm, save_weights, set_parameters,
                                            start_checkpoints, trigger)
from coord_nn_control.node_session import NodeSession, required_keys, topic_of
from coord_nn_control.node_status import (NodeCounts, QosEvents, Report, configured_report,
                                          diagnostics, effective_start, plant_report,
                                          status_report, watch_report)
from coord_nn_control.node_logic import WatchEvent
from coord_nn_control.params import controller_params
from coord_nn_control.safety import FaultStatus
from msg_config.node_params import CONTROLLER_NODE_PARAMS
from msg_config.schema import ParameterError, ParamSet

MS = 1_000_000
X0 = np.array([-0.30, 0.55, -0.06])


@pytest.fixture(scope="module")
def controller():
    return build_controller(controller_params({"estimator": "gravity"}))[0]


class Graph:
    """What the node would publish: outputs, reports and the gate's timer calls."""

    def __init__(self):
        self.outputs, self.reports, self.timer = [], [], []

    def publish(self, out, t, weights):
        self.outputs.append((out, t))

    def send(self, *reports):
        self.reports.extend(r for r in reports if r is not None)

    def events(self):
        return [r.event for r in self.reports]


def session(controller, **settings):
    controller.reset()
    controller.clear_faults()
    s = ParamSet(CONTROLLER_NODE_PARAMS, settings)
    g = Graph()
    pairing = MeasurementPairing(lambda: required_keys(2, True), str)
    counts = NodeCounts(pairing.dropped)
    writer = CheckpointWriter(lambda *a: None, 0.0, counts.checkpoints)
    ses = NodeSession(controller, s, pairing, writer, counts, g.publish, g.send,
                      lambda: g.timer.append("cancel"), lambda: g.timer.append("reset"))
    return ses, g


def instant(controller, x=X0):
    st = controller.kin.state(x, np.zeros(3))
    return {"joints": (st.q, st.dq), 0: np.zeros(3), 1: np.zeros(3), "pose": x,
            "twist": np.zeros(3)}


def offer(ses, controller, stamp, now, matched=lambda: True):
    for key, value in instant(controller).items():
        ses.offer(key, stamp, 0, lambda v=value: v, False, now, matched)


def test_required_keys_and_topics():
    assert required_keys(2, False) == {"joints", 0, 1}
    assert required_keys(2, True) == {"joints", 0, 1, "pose", "twist"}
    names = SimpleNamespace(joint_states="js", object_pose="p", object_twist="t",
                            wrenches=["w1", "w2"])
    assert [topic_of(names, k) for k in ("joints", "pose", "twist", 1)] == ["js", "p", "t", "w2"]


def test_an_instant_waits_for_the_gate_then_is_answered(controller):
    ses, g = session(controller)
    offer(ses, controller, 5 * MS, 0, matched=lambda: False)
    assert g.outputs == [] and ses.gate.waiting is not None
    ses.poll(1 * MS, lambda: True)
    assert g.timer == ["cancel"] and g.events() == ["ready", "reference_started"]
    assert g.reports[1].fields["source"] == "paper" and g.reports[1].fields["t"] == 0.005
    assert [t for _, t in g.outputs] == [0.005] and ses.counts.steps == 1
    assert ses.last_output is g.outputs[0][0] and not ses.last_output.safety.holding
    assert ses.counters()["steps"] == 1 and ses.counters()["cycles"] == 1


def test_a_gap_holds_then_past_fault_timeout_the_source_is_lost(controller):
    ses, g = session(controller, stale_timeout=0.1, fault_timeout=0.5)
    offer(ses, controller, 1 * MS, 0)
    ses.watchdog(50 * MS)
    assert len(g.outputs) == 1                                   # nothing yet
    ses.watchdog(150 * MS)
    assert g.events()[-1] == "stale" and g.reports[-1].text == \
        "no measurement for 150.0 ms: holding, adaptation frozen"
    assert g.outputs[-1][0].safety.holding and ses.counts.holds == Counter(stale=1)
    ses.watchdog(600 * MS)
    assert g.events()[-1] == "fault" and g.reports[-1].fields == {"kind": "stale"}
    assert g.reports[-1].text == "no measurement for 0.600 s (fault_timeout 0.5 s): no " \
        "commands until measurements return, then the hold until ~/rearm"
    assert g.timer[-1] == "reset" and not ses.gate.ready and ses.watch.source_lost
    assert controller.fault_status.latched
    ok, message = ses.rearm(700 * MS)
    assert not ok and message == "not re-armed: no measurement from a new source yet"
    offer(ses, controller, 1 * MS, 800 * MS)                     # the new source's time
    assert g.events()[-1] == "source" and g.reports[-1].level == "warning"
    assert ses.rearm(810 * MS) == (True, "re-armed (the fault was: no measurement for 0.600 s "
                                         "(fault_timeout 0.5 s))")
    assert g.events()[-1] == "rearmed" and not controller.fault_status.latched


def test_a_missed_deadline_holds_once_and_liveliness_lost_latches(controller):
    ses, g = session(controller, state_deadline=0.02)
    offer(ses, controller, 1 * MS, 0)
    ses.deadline("joint_states", 1, 1)
    assert g.events()[-2:] == ["deadline_missed", "stale"] and len(g.outputs) == 2
    assert g.reports[-1].text == "joint_states: QoS deadline 0.02 s missed: holding, " \
        "adaptation frozen"
    ses.deadline("joint_states", 2, 1)                           # stale: reported only
    assert g.events()[-1] == "deadline_missed" and len(g.outputs) == 2
    assert ses.counts.qos_events == Counter(deadline_missed=2)
    ses.liveliness(1, 1)
    ses.liveliness(0, -1)
    assert g.events()[-1] == "fault" and g.reports[-1].fields == {"kind": "liveliness_lost"}
    assert ses.counts.qos_events["liveliness_lost"] == 1 and ses.watch.source_lost


def test_plant_status_sets_the_effective_reference_start(controller):
    ses, g = session(controller)
    ses.plant_status("configured", "realtime", "auto")
    assert g.events() == ["plant_mode"] and controller.params.reference_start == "measured"
    assert ses.effective_start("auto") == "measured" and effective_start("auto", "lockstep") \
        == "auto"
    ses.plant_status("done", None, "auto")
    assert g.reports[-1].text == "the simulator ended its run (done): its silence is no fault"
    controller.set_params(reference_start="auto")


def test_status_texts():
    assert watch_report(WatchEvent("source", restarted=True), 2_500_000_000) == Report(
        "source", "measurements again at t = 2.5 s (time restarted); holding until ~/rearm",
        "warning")
    assert watch_report(WatchEvent("fresh", 0.1234), 0).text == \
        "fresh measurements after 123.4 ms: tracking"
    assert plant_report(None, None, "step") is None
    assert plant_report("mode", "lockstep", "configured").text == \
        "the simulator runs in lockstep mode"
    watch, counts = SourceWatch(0.1, 0.5, 1e-3), NodeCounts(Counter(dropped=2), steps=3)
    watch.fresh(0, 0)
    watch.fresh(4 * MS, 1)
    fields = counts.fields(watch, FaultStatus(False, None, None, {}), False)
    assert fields["cycles"] == 5 and fields["served"] == 0.6 and fields["dropped"] == {
        "dropped": 2} and fields["holding"] is False and fields["fault"] is None


def test_incompatible_qos_names_the_parameter_and_counts():
    counts = Counter()
    qos = QosEvents(SourceWatch(0.1, 0.5, 1e-3), counts, 0.02, 0.0)
    r = qos.incompatible("joint_states", "DEADLINE", 2, ["/b offers reliable"])
    assert counts == Counter(incompatible_qos=2) and r.level == "error"
    assert r.text == "joint_states: a publisher's QoS is incompatible (policy DEADLINE), its " \
        "messages are not received: a requested state_deadline of 0.02 s does not match " \
        "the publisher's offer: set state_deadline to 0 (none) or at least the offer. " \
        "/b offers reliable"
    assert r.fields == {"topic": "joint_states", "policy": "DEADLINE"}


def test_parameters_at_run_time(controller):
    assert set_parameters(controller, [("K_D", [1.0] * 3), ("estimator", "model")],
                          str) == (False, "['estimator'] cannot change while running")
    ok, reason = set_parameters(controller, [("K_I", [0.1, 0.2, 0.3])], str)
    assert not ok and reason == "K_I: expected 1 or 6 values, got 3"
    assert set_parameters(controller, [("k_s", 2.5), ("use_sim_time", True)], str) == (True, "")
    assert controller.gains.k_s == 2.5
    assert set_parameters(controller, [("reference_start", "auto")],
                          lambda s: "measured") == (True, "")
    assert controller.params.reference_start == "measured"
    controller.set_params(k_s=controller_params().k_s, reference_start="auto")


def test_save_and_rearm_refusals(controller):
    counts = Counter()
    writer = CheckpointWriter(lambda *a: None, 0.0, counts)
    assert save_weights(controller, "", writer, tuple, counts) == \
        (False, "this estimator has no weights")
    watch = SourceWatch(0.1, 0.5, 1e-3)
    assert rearm(controller, watch, 0) == (False, "not re-armed: no measurement yet")
    watch.fresh(0, 0)
    assert rearm(controller, watch, 200 * MS) == \
        (False, "not re-armed: the last measurement is 0.200 s old")
    assert rearm(controller, watch, 50 * MS) == (True, "re-armed")
    writer.shutdown()


def test_reference_messages_are_queued_for_the_next_step_or_rejected(controller):
    ses, g = session(controller)
    offer(ses, controller, 1 * MS, 0)

    def malformed():
        raise ValueError("trajectory: no points")
    ses.reference_message("trajectory", malformed)
    assert g.events()[-1] == "reference_rejected" and g.reports[-1].level == "error"
    assert g.reports[-1].fields == {"source": "trajectory", "reason": "trajectory: no points"}
    target = X0 + np.array([0.01, 0.005, 0.0])
    ses.reference_message("target", lambda: (target,))
    assert g.events()[-1] == "reference_rejected"                # nothing until the next step
    offer(ses, controller, 2 * MS, 1 * MS)
    assert g.events()[-1] == "reference_started" and g.reports[-1].fields["source"] == "target"
    assert controller.reference_status().source == "target"
    assert ses.hold() == (True, "the reference holds from the next step")
    controller.use_paper()


def test_a_fixed_reference_refuses_messages_and_the_hold(controller):
    ses, g = session(controller)
    ses.fixed_reference = "the box follows its fixed trajectory"
    ses.reference_message("target", lambda: pytest.fail("a fixed reference parses nothing"))
    assert g.reports[-1].fields == {"source": "target",
                                    "reason": "the box follows its fixed trajectory"}
    assert ses.hold() == (False, "the box follows its fixed trajectory; no reference hold "
                                 "(the safe hold on stale inputs still acts)")


def test_the_session_of_an_interface_names_its_topics_and_limits(controller):
    controller.reset()
    names = SimpleNamespace(joint_states="js", object_pose="p", object_twist="t",
                            wrenches=["w1", "w2"])
    drops, g = [], Graph()
    s = ParamSet(CONTROLLER_NODE_PARAMS, {"max_future_stamp": 0.2, "checkpoint_period": 2.5})
    ses = NodeSession.for_interface(controller, s, names, g.publish, g.send, lambda: None,
                                    lambda: None, lambda *drop: drops.append(drop),
                                    lambda exc: None, "fixed")
    assert ses.fixed_reference == "fixed" and ses.writer.period == 2.5
    assert ses.counts.dropped is ses.pairing.dropped and ses.pairing.name(1) == "w2"
    ses.offer("pose", 400 * MS, 100 * MS, lambda: X0, False, 0, lambda: True)
    assert drops == [("future", "p stamped 0.3 s ahead of the clock (max_future_stamp 0.2 s)")]
    assert ses.counts.dropped == Counter(future=1)
    ses.writer.shutdown()


def test_trigger_fills_the_response_and_configured_names_the_case():
    response = trigger(lambda: (False, "refused"))(None, SimpleNamespace())
    assert (response.success, response.message) == (False, "refused")
    r = configured_report("ur5-pair", {"case": "adaptive", "fit_errors": np.array([0.5, 2])})
    assert r == Report("configured", "scenario ur5-pair, case adaptive",
                       fields={"case": "adaptive", "fit_errors": (0.5, 2.0)})


@pytest.fixture(scope="module")
def network():
    return build_controller(controller_params())[0]


def test_checkpoints_at_the_end_then_restored_at_the_start(network, tmp_path):
    """The final checkpoint of a session that answered a step holds its weights, its time
    and steps; at the next start they are restored (or, unreadable, moved aside)."""
    path = tmp_path / "weights.npz"
    s = ParamSet(CONTROLLER_NODE_PARAMS, {"weights_file": str(path)})
    network.reset()
    assert start_checkpoints(s, network, Counter()) == Report(
        "checkpoint", f"no checkpoint at {path}: starting from the initial weights")
    g = Graph()
    pairing = MeasurementPairing(lambda: required_keys(2, True), str)
    counts = NodeCounts(pairing.dropped)
    ses = NodeSession(network, s, pairing, CheckpointWriter(checkpoint.save, 0.0,
                                                            counts.checkpoints),
                      counts, g.publish, g.send, lambda: None, lambda: None)
    w0 = network.estimator.initial
    network.set_weights(Weights(1.5 * w0.D, 1.5 * w0.C, 1.5 * w0.G))
    offer(ses, network, 5 * MS, 0)
    learned = network.weights
    assert ses.counts.steps == 1 and learned.norm() == pytest.approx(1.5 * w0.norm(), 1e-6)
    file, estimator, weights, extra = ses.checkpoint_args()
    assert (file, extra) == (str(path), {"t": 0.005, "steps": 1})
    assert weights.norm() == learned.norm() and weights.D is not learned.D
    assert ses.final_checkpoint() is None and path.is_file()
    network.reset()
    restored = Counter()
    r = start_checkpoints(s, network, restored)
    assert (r.event, r.text) == ("checkpoint_restored", f"weights restored from {path} "
                                 "(saved at t = 0.005 s)")
    assert restored == Counter(restored=1) and network.weights.norm() == learned.norm()
    path.write_bytes(b"not a checkpoint")
    r = start_checkpoints(s, network, restored)
    assert r.event == "checkpoint_rejected" and r.level == "error"
    assert restored["rejected"] == 1 and not path.exists()
    network.reset()
    with pytest.raises(ParameterError, match="weights_file: "):
        start_checkpoints(ParamSet(CONTROLLER_NODE_PARAMS, {
            "weights_file": str(tmp_path / "no_dir" / "w.npz")}), network, Counter())


def test_diagnostics_and_the_periodic_status(controller):
    ses, g = session(controller)
    offer(ses, controller, 1 * MS, 0)
    out = ses.last_output
    d = diagnostics(out, 0.001, None)
    assert d["t"] == 0.001 and d["norm_weights"] == 0.0 and d["holding"] is False
    assert d["norm_G_hat"] == np.linalg.norm(out.estimate.G) and d["x_od"] is out.ref.x
    assert status_report(ses.counts, ses.watch) == Report(
        "status", "1 steps served of 1 cycles", "debug")
