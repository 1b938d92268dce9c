"""Soak of the controller's default watchdog: a nominal real-time run of the simulator and the
controller as processes (as the launcher starts them, one parameter file, ``use_sim_time``)
for a fixed wall-clock time at each rate, with a busy loop pinned to the machine's last core,
counting what the watchdog did with no fault injected.

    python -m benchmarks.realtime_soak [--seconds 60] [--rates 100 250] [--no-busy] [--out F]
        [--set NAME=VALUE ...]       # controller parameters instead of the defaults (YAML)

The simulator runs ``mode: realtime`` at R steps per second with the default ``time_step``
(so its run lasts ``seconds`` of wall clock: ``duration = seconds * R * time_step``); the
controller runs with every default of its node parameters (``stale_timeout``,
``fault_timeout``, ``state_deadline``, ``liveliness_lease``, ``max_future_stamp``) and tracks
the Section 5 sinusoid at a tenth of its amplitude, shifted to start where the object starts
(no start-up transient). A probe node in this process hears both status topics. Per rate it
prints:

* ``latches``: the controller's ``fault`` events (each would need ``~/rearm``);
* ``stale``: its ``stale`` events (a hold begun for want of measurements), and ``holds``, the
  hold commands it published (its ``holds.stale`` counter);
* ``deadline``: its missed QoS deadlines (0 unless ``state_deadline`` is set);
* ``cmd_timeouts``: the simulator's ``command_timeouts`` (an arm held by the plant);
* ``after_done``: controller events of those kinds after the simulator's ``done``;
* the steps served of the cycles (``served``), the drops, and how the run ended.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

#: The controller tracks the Section 5 sinusoid at this fraction of its amplitude.
AMPLITUDE_SCALE = 0.1
START_TIMEOUT = 180.0
WATCHED = ("fault", "stale", "deadline_missed")


def parameter_file(out: Path, rate: float, seconds: float, controller: dict) -> Path:
    """The launcher's adaptive case in real time at ``rate`` Hz for ``seconds`` of wall clock,
    the node parameters at their defaults but for ``controller``."""
    from coord_nn_control.experiment import load_parameters
    from coord_nn_control.launcher import case_parameter_file
    from coord_nn_control.params import controller_params
    from coord_nn_control.parameter_file import DEFAULT_PARAMETER_FILE
    sim, _ = load_parameters(DEFAULT_PARAMETER_FILE)
    duration = seconds * rate * sim.time_step
    path = case_parameter_file(DEFAULT_PARAMETER_FILE, "adaptive", sim, out, duration,
                               "realtime")
    data = yaml.safe_load(path.read_text())
    data["simulator"]["ros__parameters"]["rate"] = float(rate)
    p = controller_params()
    amplitude = AMPLITUDE_SCALE * np.asarray(p.trajectory_amplitude)
    offset = np.asarray(sim.initial_pose) - amplitude * np.cos(p.trajectory_phase)
    data["controller"]["ros__parameters"].update(trajectory_amplitude=amplitude.tolist(),
                                                 trajectory_offset=offset.tolist(),
                                                 **controller)
    path.write_text(yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=100))
    return path


def busy_loop() -> subprocess.Popen:
    """A process spinning on the machine's last core."""
    core = max(os.sched_getaffinity(0))
    return subprocess.Popen([sys.executable, "-c", f"import os\nos.sched_setaffinity(0, "
                             f"{{{core}}})\nwhile True:\n    pass"])


def soak(rate: float, seconds: float, out: Path, controller: dict) -> dict:
    """One run at ``rate``; the counts of the module docstring."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from coord_nn_control.launcher import start_node, stop_processes
    from msg_config import topics as T

    params = parameter_file(out, rate, seconds, controller)
    context = Context()
    rclpy.init(context=context, domain_id=int(os.environ["ROS_DOMAIN_ID"]))
    probe = Node("soak_probe", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(probe)
    events: list[tuple[str, dict]] = []
    for topic in (T.SIMULATOR_STATUS, T.CONTROLLER_STATUS):
        probe.create_subscription(T.STATUS_TYPE, topic, lambda msg, topic=topic: events.append(
            (topic, T.status_fields(msg))), T.STATUS_QOS)
    procs, logs = {}, []

    def named(topic: str, event: str) -> list[dict]:
        return [e for t, e in events if t == topic and e["event"] == event]

    def spin_until(condition, timeout: float, what: str) -> None:
        end = time.monotonic() + timeout
        while not condition():
            if time.monotonic() > end:
                raise TimeoutError(f"timed out waiting for {what} (logs in {out})")
            executor.spin_once(timeout_sec=0.05)

    def launch(name: str) -> None:
        procs[name], log = start_node(name, params, out)
        logs.append(log)

    try:
        launch("controller")
        spin_until(lambda: all(probe.count_publishers(T.command_topic(i)) for i in (1, 2)),
                   START_TIMEOUT, "the controller")
        launch("simulator")
        spin_until(lambda: named(T.SIMULATOR_STATUS, "started"), START_TIMEOUT, "the start")
        spin_until(lambda: named(T.SIMULATOR_STATUS, "done") or named(T.SIMULATOR_STATUS,
                                                                      "error"),
                   seconds * 3 + 30, "the end of the run")
        ended = len(events)
        settled = time.monotonic() + 2.5            # two status periods after the end
        spin_until(lambda: time.monotonic() > settled, 5.0, "the settling")
    finally:
        codes = stop_processes(procs, logs)
        executor.shutdown()
        probe.destroy_node()
        rclpy.try_shutdown(context=context)
    final = (named(T.SIMULATOR_STATUS, "done") or named(T.SIMULATOR_STATUS, "error"))[0]
    status = named(T.CONTROLLER_STATUS, "status")[-1]
    after = [e["event"] for t, e in events[ended:]
             if t == T.CONTROLLER_STATUS and e["event"] in WATCHED]
    return {"rate_hz": rate, "seconds": seconds, "end": final["event"],
            "latches": len(named(T.CONTROLLER_STATUS, "fault")),
            "stale": len(named(T.CONTROLLER_STATUS, "stale")),
            "holds": status["holds"].get("stale", 0),
            "deadline": status["qos_events"].get("deadline_missed", 0),
            "cmd_timeouts": final.get("command_timeouts"), "after_done": len(after),
            "served": status["served"], "steps": status["steps"], "cycles": status["cycles"],
            "dropped": status["dropped"],
            "faults": [e["message"] for e in named(T.CONTROLLER_STATUS, "fault")],
            "exit_codes": codes}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--rates", type=float, nargs="+", default=[100.0, 250.0])
    parser.add_argument("--no-busy", action="store_true", help="no busy loop")
    parser.add_argument("--out", type=Path, help="write the results as JSON here")
    parser.add_argument("--set", nargs="*", default=[], metavar="NAME=VALUE",
                        help="controller parameters (YAML values), e.g. stale_timeout=0.02")
    args = parser.parse_args(argv)
    controller = {k: yaml.safe_load(v) for k, v in (a.split("=", 1) for a in args.set)}
    from benchmarks import domain_id
    os.environ.setdefault("ROS_DOMAIN_ID", str(domain_id()))
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    results = []
    busy = None if args.no_busy else busy_loop()
    try:
        for rate in args.rates:
            with tempfile.TemporaryDirectory(prefix="soak_") as tmp:
                results.append(soak(rate, args.seconds, Path(tmp), controller))
    finally:
        if busy is not None:
            busy.kill()
            busy.wait()
    load = os.getloadavg()
    print(f"realtime soak, {args.seconds:g} s per rate, busy loop: {not args.no_busy}, "
          f"controller {controller or 'defaults'}, load average {load[0]:.2f} (1 min), "
          f"ROS_DOMAIN_ID {os.environ['ROS_DOMAIN_ID']}")
    print("| rate | end | latches | stale | holds | deadline | cmd_timeouts | after_done "
          "| served | dropped |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in results:
        print(f"| {r['rate_hz']:g} Hz | {r['end']} | {r['latches']} | {r['stale']} | "
              f"{r['holds']} | {r['deadline']} | {r['cmd_timeouts']} | {r['after_done']} | "
              f"{r['served']:.4f} | {r['dropped'] or '{}'} |")
        for message in r["faults"]:
            print(f"  fault at {r['rate_hz']:g} Hz: {message}")
    if args.out:
        args.out.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
