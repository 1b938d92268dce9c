"""What the controller node reports on ``controller/status``, without ROS: the counters every
event carries (:class:`NodeCounts`), and the events with their texts (:class:`Report`) for
the decisions of the source watch (:class:`~coord_nn_control.node_logic.SourceWatch`), the
simulator's status and the QoS events of the state subscriptions (:class:`QosEvents`). The
node (:mod:`coord_nn_control.node`) publishes what these return (docs/safety.md)."""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from coord_nn_control.controller import ControlOutput
from coord_nn_control.estimators import Weights
from coord_nn_control.node_logic import SourceWatch, WatchEvent, qos_advice
from coord_nn_control.safety import FaultStatus


@dataclass(frozen=True)
class Report:
    """One status event: its name, text, log level, whether repeats are throttled and its
    own fields (beside the counters)."""

    event: str
    text: str
    level: str = "info"
    throttle: bool = False
    fields: dict[str, Any] = field(default_factory=dict)


@dataclass
class NodeCounts:
    """What the controller node counts: control steps answered, dropped inputs by reason,
    holds, QoS events and checkpoints (Counters by kind)."""

    dropped: Counter
    steps: int = 0
    holds: Counter = field(default_factory=Counter)
    qos_events: Counter = field(default_factory=Counter)
    checkpoints: Counter = field(default_factory=Counter)

    def fields(self, watch: SourceWatch, fault: FaultStatus, holding: bool) -> dict:
        """The fields of every status event; ``holding``: the last output held."""
        cycles = watch.cycles
        return {"steps": self.steps, "cycles": cycles,
                "served": self.steps / cycles if cycles else None,
                "dropped": dict(self.dropped), "holds": dict(self.holds),
                "qos_events": dict(self.qos_events), "checkpoints": dict(self.checkpoints),
                "holding": bool(watch.stale or holding), "latched": fault.latched,
                "fault": fault.as_dict()["first"], "plant_mode": watch.plant_mode}


def diagnostics(out: ControlOutput, t: float, weights: Weights | None) -> dict[str, Any]:
    """The fields of the diagnostics message of ``out``, the output for measurement time
    ``t`` (s) computed with ``weights``."""
    est, safety = out.estimate, out.safety
    return {"t": t, "e_o": out.e_o, "de_o": out.de_o, "r_o": out.r_o, "u_M": out.u_M,
            "F_I": out.F_I, "e_I": out.e_I, "F_Ic": out.F_Ic,
            "norm_D_hat": np.linalg.norm(est.D), "norm_C_hat": np.linalg.norm(est.C),
            "norm_G_hat": np.linalg.norm(est.G),
            "norm_weights": weights.norm() if weights is not None else 0.0,
            "holding": safety.holding, "latched": safety.latched, "speed": safety.speed,
            "clamped": safety.clamped, "rate_limited": safety.rate_limited, "x_od": out.ref.x}


def configured_report(scenario: str, info: dict) -> Report:
    """The ``configured`` event of a spatial controller: its ``scenario``, the case and the
    fit errors of its build ``info``."""
    return Report("configured", f"scenario {scenario}, case {info['case']}",
                  fields={"case": info["case"],
                          "fit_errors": tuple(float(v) for v in info["fit_errors"])})


def status_report(counts: NodeCounts, watch: SourceWatch) -> Report:
    """The periodic ``status`` event."""
    return Report("status", f"{counts.steps} steps served of {watch.cycles} cycles", "debug")


def watch_report(event: WatchEvent, stamp: int) -> Report:
    """The event of a ``source`` or ``fresh`` decision at the measurement stamped ``stamp``
    (ns)."""
    if event.kind == "source":
        return Report("source", f"measurements again at t = {stamp / 1e9:.6g} s"
                      f"{' (time restarted)' if event.restarted else ''}; holding until "
                      f"~/rearm", "warning")
    return Report("fresh", f"fresh measurements after {event.gap * 1e3:.1f} ms: tracking")


def stale_report(reason: str) -> Report:
    """A stale gap begins: the hold is published for ``reason``."""
    return Report("stale", f"{reason}: holding, adaptation frozen", "warning")


def lost_report(kind: str, reason: str) -> Report:
    """The source is lost (a latched fault of ``kind``)."""
    return Report("fault", f"{reason}: no commands until measurements return, then the hold "
                  f"until ~/rearm", "error", fields={"kind": kind})


def plant_report(verdict: str | None, mode: str | None, event: str) -> Report | None:
    """The event of a simulator status ``event`` judged ``verdict`` by
    :meth:`SourceWatch.plant_status`."""
    if verdict == "mode":
        return Report("plant_mode", f"the simulator runs in {mode} mode")
    if verdict == "done":
        return Report("plant_done", f"the simulator ended its run ({event}): its silence is "
                      "no fault")
    return None


def effective_start(configured: str, plant_mode: str | None) -> str:
    """The ``reference_start`` in force: a real-time plant runs its clock from its own
    start, not from the first step, so its reference starts from the measured state
    ('auto' means 'measured' then); a lock-step plant gets the configured start."""
    return "measured" if configured == "auto" and plant_mode == "realtime" else configured


class QosEvents:
    """The QoS events of the state subscriptions: counted in ``counts`` and turned into
    reports and the watch's decisions (a hold, a lost source), by ``state_deadline`` and
    ``liveliness_lease`` (s) of the request."""

    def __init__(self, watch: SourceWatch, counts: Counter, state_deadline: float,
                 liveliness_lease: float):
        self.watch, self.counts = watch, counts
        self.state_deadline, self.liveliness_lease = state_deadline, liveliness_lease

    def deadline(self, topic: str, total: int, change: int) -> tuple[list[Report], str | None]:
        """A missed deadline on ``topic`` (``total`` in all, ``change`` new): the reports and
        the reason of the hold to publish (None: none)."""
        verdict = self.watch.deadline_missed()
        if verdict == "ignore":                 # the plant ended its run: silence is its end
            return [], None
        self.counts["deadline_missed"] += change
        report = Report("deadline_missed", f"{topic}: QoS deadline missed ({total} in all)",
                        "warning", True, {"topic": topic})
        hold = f"{topic}: QoS deadline {self.state_deadline} s missed" \
            if verdict == "hold" else None     # one hold per gap; the watchdog repeats it
        return [report], hold

    def liveliness(self, alive: int, change: int) -> tuple[list[Report], str | None]:
        """A liveliness report of the joint_states publishers: the reports and the reason
        of the lost source to latch (None: none)."""
        reports, lose = [], None
        for event in self.watch.liveliness(alive, change):
            if event == "regained":
                self.counts["liveliness_regained"] += 1
                reports.append(Report("liveliness_regained",
                                      "the joint_states publisher is alive again"))
            elif event == "lost":
                self.counts["liveliness_lost"] += 1
            elif event == "early":     # nothing measured yet, nothing to hold
                reports.append(Report("liveliness_lost", "the joint_states publisher lost its "
                                      "liveliness before its first measurement", "warning"))
            else:
                lose = "the joint_states publisher lost its liveliness"
        return reports, lose

    def incompatible(self, topic: str, policy: str, change: int, offers: list[str]) -> Report:
        """A publisher on ``topic`` whose QoS ``policy`` (e.g. DEADLINE) is incompatible;
        ``offers``: what each publisher on the topic offers."""
        self.counts["incompatible_qos"] += change
        advice = qos_advice(policy, self.state_deadline, self.liveliness_lease)
        offered = "; ".join(offers)
        return Report("incompatible_qos", f"{topic}: a publisher's QoS is incompatible (policy "
                      f"{policy}), its messages are not received: {advice}"
                      f"{'. ' + offered if offered else ''}", "error",
                      fields={"topic": topic, "policy": policy})
