"""ROS graph in real time: the simulator (``mode: realtime``, ``rate`` R, ``time_step`` 1/R) and
the controller (the ``adaptive`` case) started like the launcher starts them (one parameter
file, ``use_sim_time``) for 30 s (3 s with ``--quick``): composed in one process at R = 1000 Hz
without a recorder, with a recorder of every topic in this process and with the composed
process's own recorder node (``composed --record``), and as two processes at R = 1000 and
500 Hz (:data:`VARIANTS`), observed by a probe node in this process that adds nothing to the
nodes.

The real-time simulator runs from its start, and DDS discovery can take a second or more
before the controller's first answer; against the Section 5 sinusoid, whose reference is then
far from the object, that start-up makes the run blow up (an arm out of reach). So here the
controller holds the object where it starts (``trajectory_offset`` = ``initial_pose``,
``trajectory_amplitude`` = 0): the same law, estimate and adaptation arithmetic per step.
A run whose physics still fails is repeated (up to 3 attempts, kept in ``failed_attempts``).

The probe subscribes to ``joint_states`` and ``controller/diagnostics`` (whose ``t`` segment
is the stamp of the state the controller answered; it publishes it right after the arm
commands of that answer) and to ``simulator/status``. It keeps the middleware's receive
timestamp (``received_timestamp`` of the message info, system clock) and the publisher's
source timestamp of every message. Figures per run:

* achieved simulator step rate: joint_states per second from their source timestamps (and
  the real-time factor rate * time_step), the 99th percentile of the step period;
* achieved control rate: answered instants of the window per second of it (the window: from
  the first state both the controller answered and the probe received to the last state);
* state-to-command latency: receive time of the diagnostics answering stamp k minus the
  receive time of joint_states k (median, p99, max over answered states); the same from the
  source timestamps (the controller's reaction time without the probe's delivery) in the JSON;
* deadline misses: states (from the first answered one on) whose answer came later than one
  period after them, or never; ``command_timeouts`` of the simulator's ``done`` event;
* CPU time per state: user and system time of the graph's processes (every thread; the
  recorder of ``composed_recorded`` is in this process and not counted) from the first state
  the probe received to the simulator's end, over the states received in between; less
  moved by the other processes of a shared machine than the rates and latencies.

Each figure is the median over the repeated runs (3; 1 with ``--quick``).
"""
from __future__ import annotations

import math
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from benchmarks import Figure, domain_id, figure, ros_environment

NAME = "graph_realtime"
DESCRIPTION = "simulator in real time at 1 kHz and 500 Hz with the controller: rates, " \
              "latency, deadline misses"
RATES = (1000.0, 500.0)
START_TIMEOUT = 120.0


def parameter_file(out: Path, rate: float, duration: float) -> Path:
    """The launcher's parameter file of the adaptive case in real time, at ``rate`` Hz with
    ``time_step`` 1/rate."""
    from coord_nn_control.experiment import load_parameters
    from coord_nn_control.launcher import case_parameter_file
    from coord_nn_control.parameter_file import DEFAULT_PARAMETER_FILE
    sim, _ = load_parameters(DEFAULT_PARAMETER_FILE)
    path = case_parameter_file(DEFAULT_PARAMETER_FILE, "adaptive", sim, out, duration,
                               "realtime")
    data = yaml.safe_load(path.read_text())
    data["/**"]["ros__parameters"]["time_step"] = 1.0 / rate
    data["simulator"]["ros__parameters"]["rate"] = float(rate)
    # hold the object where it starts: x_od = x_o(0), whenever the controller's first answer
    # comes (the same arithmetic per step as tracking the Section 5 sinusoid)
    data["controller"]["ros__parameters"].update(
        trajectory_offset=[float(v) for v in sim.initial_pose],
        trajectory_amplitude=[0.0, 0.0, 0.0])
    path.write_text(yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=100))
    return path


def rss_mb(pid: int) -> float:
    """The resident memory of process ``pid`` (MB; nan once it is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return math.nan


def cpu_seconds(pid: int) -> float:
    """User and system CPU time of process ``pid``, every thread (s; nan once it is gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return math.nan


def run_once(rate: float, duration: float, out: Path, compose: bool = False,
             record: bool = False, record_inside: bool = False) -> dict:
    """One real-time run (``compose``: both nodes in one process; ``record``: a
    :class:`~coord_nn_control.tools.recording.TopicRecorder` of every topic in this process
    besides the probe; ``record_inside``: the composed process's own recorder node,
    ``composed --record``); returns the raw timestamps and the per-run figures."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from coord_nn_control.launcher import graph_topics, start_node, stop_processes
    from coord_nn_control.tools.recording import TopicRecorder
    from msg_config import topics as T

    out.mkdir(parents=True, exist_ok=True)
    params = parameter_file(out, rate, duration)
    context = Context()
    rclpy.init(context=context, domain_id=domain_id())
    probe = Node("bench_probe", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(probe)
    states: dict[int, tuple[int, int]] = {}        # stamp ns -> (received, source) ns
    answers: dict[int, tuple[int, int]] = {}
    events: list[dict] = []
    diag_t = [None]                                 # offset of the 't' segment
    health = {"norm_weights_first": math.nan, "norm_weights_max": 0.0,
              "norm_weights_final": math.nan, "latched": 0.0}

    def on_state(msg, info):
        states[T.time_nanoseconds(msg.header.stamp)] = (info["received_timestamp"],
                                                        info["source_timestamp"])

    def on_diag(msg, info):
        if diag_t[0] is None:
            diag_t[0] = next(d.stride for d in msg.layout.dim if d.label == "t")
        answers.setdefault(T.to_nanoseconds(msg.data[diag_t[0]]),
                           (info["received_timestamp"], info["source_timestamp"]))
        if len(answers) % 100 == 1:
            d = T.diagnostics_arrays(msg)
            health["norm_weights_final"] = float(d["norm_weights"][0])
            if math.isnan(health["norm_weights_first"]):
                health["norm_weights_first"] = health["norm_weights_final"]
            health["norm_weights_max"] = max(health["norm_weights_max"],
                                             health["norm_weights_final"])
            health["latched"] = max(health["latched"], float(d["latched"][0]))

    probe.create_subscription(T.JOINT_STATE_TYPE, T.JOINT_STATES, on_state, T.STATE_QOS)
    probe.create_subscription(T.DIAGNOSTICS_TYPE, T.CONTROLLER_DIAGNOSTICS, on_diag,
                              T.STATE_QOS)
    probe.create_subscription(T.STATUS_TYPE, T.SIMULATOR_STATUS,
                              lambda msg: events.append(T.status_fields(msg)), T.STATUS_QOS)
    recorder = TopicRecorder(probe, out / "run.mcap", graph_topics(2), T.RECORDER_QOS,
                             qos_overrides={T.CLOCK: T.CLOCK_QOS, T.SIMULATOR_STATUS:
                                            T.STATUS_QOS, T.CONTROLLER_STATUS: T.STATUS_QOS}) \
        if record else None
    procs, logs, codes, rss, cpu = {}, {}, {}, {}, {}
    start = time.perf_counter()

    def spin_until(cond, what):
        while not cond():
            executor.spin_once(timeout_sec=0.01)
            for name, proc in procs.items():
                if proc.poll() is not None and name == "controller":
                    raise RuntimeError(f"the controller exited: {out / 'controller.log'}")
            if "start" not in rss and states and procs:
                rss["start"] = rss_mb(next(iter(procs.values())).pid)
                cpu["start"] = (len(states), sum(cpu_seconds(p.pid) for p in procs.values()))
            if time.perf_counter() - start > START_TIMEOUT + duration * 3:
                raise TimeoutError(f"timed out waiting for {what}")

    def launch(name):
        args = ["--record", str(out / "inside.mcap")] if record_inside else []
        procs[name], logs[name] = start_node(name, params, out, args=args)

    plant = "composed" if compose else "simulator"
    try:
        if compose:
            launch("composed")
        else:
            # controller first (its weight fit takes seconds): the simulator's clock starts
            # at once
            launch("controller")
            m = 2
            spin_until(lambda: all(probe.count_publishers(T.command_topic(i)) for i in
                                   range(1, m + 1))
                       and probe.count_subscribers(T.JOINT_STATES) > 1, "the controller")
            launch("simulator")
        spin_until(lambda: any(e.get("event") in ("done", "error") for e in events)
                   or procs[plant].poll() is not None, "the end of the run")
        rss["end"] = rss_mb(procs[plant].pid)
        cpu["end"] = (len(states), sum(cpu_seconds(p.pid) for p in procs.values()))
        settle = time.perf_counter()                      # the last answers in flight, and
        while time.perf_counter() - settle < 0.5 or (    # the simulator's own exit
                procs[plant].poll() is None and time.perf_counter() - settle < 10.0):
            executor.spin_once(timeout_sec=0.01)
    finally:
        codes = stop_processes(procs, logs.values())
        if recorder is not None:
            recorder.close()
        executor.shutdown()
        probe.destroy_node()
        rclpy.try_shutdown(context=context)
    final = next((e for e in events if e.get("event") in ("done", "error")), {})
    (n0, c0), (n1, c1) = cpu.get("start", (0, math.nan)), cpu.get("end", (0, math.nan))
    return {**analyse(rate, states, answers, final, codes), **health,
            "cpu_per_step_us": 1e6 * (c1 - c0) / (n1 - n0) if n1 > n0 else math.nan,
            "rss_start_mb": rss.get("start", math.nan), "rss_end_mb": rss.get("end", math.nan)}


def analyse(rate: float, states: dict, answers: dict, final: dict, codes: dict) -> dict:
    period_ns = 1e9 / rate
    stamps = np.array(sorted(states))
    if not answers or not states:
        return {"rate_hz": rate, "states": len(states), "answered": len(answers),
                "sim_event": final.get("event") or "no data",
                "sim_message": final.get("message"), "exit_codes": codes,
                **{key: math.nan for key, _, _ in FIGURES}}
    first = max(min(answers), min(states))       # both the controller and the probe on
    window = stamps[stamps >= first]
    recv = np.array([states[s][0] for s in window], dtype=float)
    src = np.array([states[s][1] for s in window], dtype=float)
    answered = np.array([s in answers for s in window], dtype=bool)
    lat = np.array([answers[s][0] - states[s][0] for s in window if s in answers], dtype=float)
    lat_src = np.array([answers[s][1] - states[s][1] for s in window if s in answers],
                       dtype=float)
    late = int(np.sum(lat > period_ns))
    unanswered = int(np.sum(~answered))
    span = (src[-1] - src[0]) / 1e9
    periods = np.diff(src)
    return {
        "rate_hz": rate, "states": int(window.size), "answered": int(answered.sum()),
        "sim_rate": (window.size - 1) / span,
        "real_time_factor": (window.size - 1) / span / rate,
        "sim_period_p99_ms": float(np.percentile(periods, 99) / 1e6),
        "sim_period_max_ms": float(periods.max() / 1e6),
        "control_rate": int(answered.sum()) / span,
        "latency_median_ms": float(np.median(lat) / 1e6),
        "latency_p99_ms": float(np.percentile(lat, 99) / 1e6),
        "latency_max_ms": float(lat.max() / 1e6),
        "source_latency_median_ms": float(np.median(lat_src) / 1e6),
        "source_latency_p99_ms": float(np.percentile(lat_src, 99) / 1e6),
        "late": late, "unanswered": unanswered,
        "miss_percent": 100.0 * (late + unanswered) / window.size,
        "command_timeouts": final.get("command_timeouts"),
        "sim_event": final.get("event"), "sim_message": final.get("message"),
        "exit_codes": codes,
        "first_answered_s": first / 1e9, "receive_span_s": (recv[-1] - recv[0]) / 1e9}


def attempt(rate: float, duration: float, tries: int = 3, **variant) -> dict:
    """One run (``variant``: the options of :func:`run_once`); repeated (up to ``tries``
    times) when the physics failed or nothing was received. Failed attempts are kept in
    ``failed_attempts``."""
    failed = []
    for _ in range(tries):
        with tempfile.TemporaryDirectory(prefix="bench_realtime_") as tmp:
            r = run_once(rate, duration, Path(tmp), **variant)
        if r["sim_event"] == "done":
            break
        failed.append(r)
    else:
        failed.pop()                      # every attempt failed: report the last one
    return {**r, "failed_attempts": failed}


FIGURES = (("sim_rate", "simulator steps per second", "1/s"),
           ("real_time_factor", "  real-time factor (steps/s x time_step)", "x"),
           ("sim_period_p99_ms", "  simulator step period p99", "ms"),
           ("control_rate", "  control rate (answered instants per second)", "1/s"),
           ("latency_median_ms", "  state-to-command latency median", "ms"),
           ("latency_p99_ms", "  state-to-command latency p99", "ms"),
           ("latency_max_ms", "  state-to-command latency max", "ms"),
           ("miss_percent", "  deadline misses (later than 1 period, or unanswered)", "%"),
           ("cpu_per_step_us", "  CPU time of the graph's processes per state", "us"))


#: (figure prefix, rate, run_once options, what runs): the composed graph at 1 kHz without a
#: recorder, with one in the benchmark's process and with one as a node of the composed
#: process; the two processes at 1 kHz and 500 Hz.
VARIANTS = (("composed.r1000", 1000.0, {"compose": True}, "composed process"),
            ("composed_recorded.r1000", 1000.0, {"compose": True, "record": True},
             "composed process, recorder in the benchmark's process"),
            ("composed_recorder_inside.r1000", 1000.0, {"compose": True, "record_inside": True},
             "composed process with its own recorder node"),
            ("r1000", 1000.0, {}, "separate processes for simulator and controller"),
            ("r500", 500.0, {}, "separate processes for simulator and controller"))


def run(quick: bool) -> list[Figure]:
    env = ros_environment()
    duration, repeats = (3.0, 1) if quick else (30.0, 3)
    out = []
    for prefix, rate, options, what_runs in VARIANTS:
        runs = [attempt(rate, duration, **options) for _ in range(repeats)]
        for key, what, unit in FIGURES:
            first = key == "sim_rate"
            out.append(figure(f"{NAME}.{prefix}.{key}",
                              f"real time at {rate:g} Hz, {what_runs}, {duration:g} s: "
                              f"{what.strip()}" if first else what, unit,
                              [r[key] for r in runs],
                              **({"duration_s": duration, "probe": "in-process node, "
                                  + what_runs, **env, "runs": runs} if first else {})))
    return out
