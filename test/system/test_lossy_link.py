"""Lost and late messages: the simulator (namespace /plant) and the controller
(/control) as processes in real time, joined only by the fault relay
(:mod:`coord_nn_control.tools.fault_relay`), which drops 5 % of the state and command
messages at random and delays another 5 % by up to 5 ms (so some arrive out of order). The object stays held, the
tracking error stays bounded, and the controller reports the fraction of cycles it served.

A measurement set is complete only if its five messages arrive (joint states, both wrenches,
object pose and twist: 0.95^5 = 0.774), in order; the controller answers each complete set
once. The figures are
printed (``pytest -s``) for the closing note.
"""
import numpy as np
import yaml

from coord_nn_control.launcher import start_node, stop_processes
from msg_config import topics as T

from probes import Recorder, StatusLog
from test_process_faults import START, parameter_file, pose_series, speeds

RATE = 100.0
SIM_SECONDS = 0.8
PLANT, CONTROL = "/plant", "/control"
DROP, DELAY, MAX_DELAY = 0.05, 0.05, 0.005


def lossy_parameter_file(tmp_path):
    """The real-time test file with the node sections under their namespaces, wall-clock
    time (the relay does not carry /clock) and the relay as the simulator's command
    authority."""
    path = parameter_file(tmp_path)
    data = yaml.safe_load(path.read_text())
    data["/**"]["ros__parameters"]["use_sim_time"] = False
    data[f"{PLANT}/simulator"] = data.pop("simulator")
    # the relay, not the controller, publishes the simulator's commands
    data[f"{PLANT}/simulator"]["ros__parameters"]["command_authority"] = "/fault_relay"
    data[f"{CONTROL}/controller"] = data.pop("controller")
    path.write_text(yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=100))
    return path


def test_five_percent_loss_and_delays_keep_the_object_held_and_tracked(
        graph, tmp_path, monkeypatch):
    monkeypatch.setenv("ROS_DOMAIN_ID", str(graph.domain_id))
    params = lossy_parameter_file(tmp_path)
    status = graph.add(StatusLog(graph.context, (f"{CONTROL}/{T.CONTROLLER_STATUS}",)))
    monitor = graph.add(Recorder(graph.context, "monitor", [
        (T.DIAGNOSTICS_TYPE, f"{CONTROL}/{T.CONTROLLER_DIAGNOSTICS}"),
        (T.POSE_TYPE, f"{PLANT}/{T.OBJECT_POSE}")]))
    poses, diags = monitor.msgs[f"{PLANT}/{T.OBJECT_POSE}"], \
        monitor.msgs[f"{CONTROL}/{T.CONTROLLER_DIAGNOSTICS}"]
    procs, logs = {}, []

    def start(name, namespace=None, args=()):
        proc, log = start_node(name, params, tmp_path, namespace, args)
        procs[name] = proc
        logs.append(log)
        return proc

    try:
        start("controller", CONTROL)
        graph.spin_until(lambda: monitor.count_publishers(
            f"{CONTROL}/{T.command_topic(2)}") > 0, START, "the controller")
        start("fault_relay", args=["--plant", PLANT, "--controller", CONTROL, "--drop",
                                   str(DROP), "--delay", str(DELAY), "--max-delay",
                                   str(MAX_DELAY), "--seed", "7"])
        start("simulator", PLANT)
        graph.spin_until(lambda: len(poses) >= SIM_SECONDS * 1000, START, "the run")
        graph.spin_until(lambda: any(e["event"] == "status" and e["steps"] > 0
                                     for e in status.events[-3:]), 10, "a status report")
    finally:
        stop_processes(procs, logs)

    report = [e for e in status.events if e["event"] == "status"][-1]
    t, x = pose_series(poses)
    d = [T.diagnostics_arrays(m) for m in diags]
    settled = [v for v in d if v["t"][0] >= 0.2]
    worst = max(np.abs(v["e_o"][:2]).max() for v in settled)
    holds = sum(v["holding"][0] for v in d)
    print(f"\nlossy link ({DROP:.0%} dropped, {DELAY:.0%} delayed up to {MAX_DELAY * 1e3:.0f} ms)"
          f": {report['steps']} of {report['cycles']} cycles served ({report['served']:.3f}), "
          f"dropped {report['dropped']}, holds {holds:.0f} of {len(d)} answers, worst |e_o| "
          f"after 0.2 s {worst * 1e3:.2f} mm, object speed <= {speeds(t, x).max():.3f} m/s")
    # the controller's own count: served fraction near 0.95^5, less for the reordered sets
    assert 0.65 < report["served"] < 0.85
    assert report["dropped"].get("incomplete", 0) > 0           # the losses were seen
    # held and tracked: a bounded error, no fall (free fall would be metres per second)
    assert worst < 0.02 and speeds(t, x).max() < 0.5
    assert not report["latched"]
