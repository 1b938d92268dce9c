"""Process faults: the simulator and the controller run as processes in
real time (100 Hz, so a loaded 2-core machine keeps up); the test pauses (SIGSTOP), kills and
restarts them and watches the topics.

* the controller paused, then killed: the simulator's watchdog holds the object (it stays put
  and comes to rest) and reports ``command_timeout``; after SIGCONT the controller has seen a
  gap past ``fault_timeout``, holds latched and tracks again only after ``~/rearm``;
* the simulator killed: the controller reports a fault and keeps publishing the hold; a new
  simulator (its time begins again) is held at its own pose until ``~/rearm``, then tracked.
"""
import os
import signal
import time

import numpy as np
import pytest
import yaml
from std_srvs.srv import Trigger

from coord_nn_control.experiment import load_parameters
from coord_nn_control.params import controller_params
from coord_nn_control.launcher import case_parameter_file, start_node, stop_processes
from msg_config import topics as T
from coord_nn_control.parameter_file import DEFAULT_PARAMETER_FILE

from probes import Recorder, StatusLog, call

RATE = 100.0
#: Watchdog and QoS settings for a Python graph on a loaded 2-core machine (the defaults
#: assume 1 kHz and a graph that keeps it).
CONTROLLER = dict(stale_timeout=0.1, fault_timeout=0.5, state_deadline=0.1)
SIMULATOR = dict(mode="realtime", rate=RATE, duration=600.0, state_deadline=0.1,
                 command_timeout=0.2, hold_damping=30.0, publish_markers=False)
#: The tests track the Section 5 sinusoid at a tenth of its amplitude (peak speed 0.11 m/s).
AMPLITUDE_SCALE = 0.1
#: How far the controller's hold may let the object sag: the error of G^_M over hold_K_p
#: (4.7 mm with the initial weights, offline).
HOLD_SAG = 0.01
START = 120.0          # generous: the first start compiles and fits


def parameter_file(tmp_path, simulator: dict = SIMULATOR, controller: dict | None = None):
    """The adaptive case's real-time file with the ``simulator`` and ``controller`` settings
    (default: CONTROLLER and the gentle trajectory)."""
    sim, _ = load_parameters(DEFAULT_PARAMETER_FILE)
    path = case_parameter_file(DEFAULT_PARAMETER_FILE, "adaptive", sim, tmp_path, None,
                               "realtime")
    data = yaml.safe_load(path.read_text())
    data["simulator"]["ros__parameters"].update(simulator)
    data["controller"]["ros__parameters"].update(
        controller if controller is not None else {**CONTROLLER, **gentle_trajectory(sim)})
    path.write_text(yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=100))
    return path


def gentle_trajectory(sim) -> dict:
    """The Section 5 sinusoid at AMPLITUDE_SCALE of its amplitude, shifted to start where the
    object starts (no violent initial transient, which would also spoil G^_M for a while)."""
    p = controller_params()
    amplitude = AMPLITUDE_SCALE * np.asarray(p.trajectory_amplitude)
    offset = np.asarray(sim.initial_pose) - amplitude * np.cos(p.trajectory_phase)
    return {"trajectory_amplitude": amplitude.tolist(), "trajectory_offset": offset.tolist()}


class Processes:
    """The node processes of one test, stopped at the end whatever happened."""

    def __init__(self, params, out):
        self.params, self.out, self.procs, self.logs = params, out, {}, []

    def start(self, name: str):
        proc, log = start_node(name, self.params, self.out)
        self.procs[name] = proc
        self.logs.append(log)
        return proc

    def close(self) -> None:
        for proc in self.procs.values():
            if proc.poll() is None:
                os.kill(proc.pid, signal.SIGCONT)       # a paused one cannot take SIGINT
        stop_processes(self.procs, self.logs)


@pytest.fixture
def processes(graph, tmp_path, monkeypatch):
    monkeypatch.setenv("ROS_DOMAIN_ID", str(graph.domain_id))
    procs = Processes(parameter_file(tmp_path), tmp_path)
    yield procs
    procs.close()


class Monitor:
    """Both status topics, the controller's diagnostics and the object pose."""

    def __init__(self, graph):
        self.graph = graph
        self.status = graph.add(StatusLog(graph.context, (T.SIMULATOR_STATUS,
                                                          T.CONTROLLER_STATUS)))
        self.topics = graph.add(Recorder(graph.context, "monitor", [
            (T.DIAGNOSTICS_TYPE, T.CONTROLLER_DIAGNOSTICS), (T.POSE_TYPE, T.OBJECT_POSE)]))
        self.rearm_client = self.topics.create_client(Trigger, "/controller/rearm")

    def events(self, topic: str, event: str) -> list[dict]:
        return [e for e in self.status.named(event) if e["topic"] == topic]

    def wait(self, condition, what: str, timeout: float = 30.0) -> None:
        self.graph.spin_until(condition, timeout, what)

    def diagnostics(self) -> list[dict]:
        return self.topics.diagnostics()

    def poses(self, since: int = 0) -> tuple[np.ndarray, np.ndarray]:
        return pose_series(self.topics.msgs[T.OBJECT_POSE][since:])

    def tracking_for(self, seconds: float) -> None:
        """Wait until the controller tracks (no hold) in every diagnostics of ``seconds``."""
        def tracking() -> bool:
            diags = self.topics.msgs[T.CONTROLLER_DIAGNOSTICS]
            received = self.topics.received[T.CONTROLLER_DIAGNOSTICS]
            if not diags:
                return False
            recent = [T.diagnostics_arrays(d) for d, r in zip(diags, received)
                      if r > time.monotonic_ns() - seconds * 1e9]
            return len(recent) > 10 and all(d["holding"][0] == 0 for d in recent) and \
                received[0] < time.monotonic_ns() - seconds * 1e9 and \
                len(self.topics.msgs[T.OBJECT_POSE]) > 60     # the poses are heard too
        self.wait(tracking, f"{seconds} s of tracking", START)

    def start(self, processes):
        """Start the controller, and once its command publishers are seen the simulator (so
        the simulator does not run ahead while the controller builds)."""
        controller = processes.start("controller")
        self.wait(lambda: all(self.topics.count_publishers(T.command_topic(i)) for i in (1, 2)),
                  "the controller", START)
        return controller, processes.start("simulator")

    def rearm(self):
        return call(self.graph, self.rearm_client, "rearm")


def pose_series(msgs) -> tuple[np.ndarray, np.ndarray]:
    """The stamps (s) and the ``(x, y, theta)`` of PoseStamped messages."""
    return (np.array([T.time_seconds(m.header.stamp) for m in msgs]),
            np.array([T.pose_array(m) for m in msgs]))


def speeds(t: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """Planar speeds between consecutive poses, m/s, over their stamps (a pose the monitor
    missed under load is a longer interval, not a jump)."""
    return np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=1) / np.diff(t)


def assert_held(label: str, t: np.ndarray, poses: np.ndarray, stop: int) -> None:
    """From pose ``stop`` on, the simulator's hold brakes the object (x_o'' = -d x_o' once the
    command timeout, ``command_timeout * RATE`` steps, has passed: it moves at most
    v (timeout + 1 / d)) and keeps it at rest, not falling (over the last 50 steps)."""
    start = max(stop - 50, 0)
    before = speeds(t[start:stop + 1], poses[start:stop + 1]).max()
    distance = np.abs(poses[stop:, :2] - poses[stop, :2]).max()
    rest = speeds(t[-50:], poses[-50:]).max()
    bound = before * (SIMULATOR["command_timeout"] * RATE * 1e-3 + 1 / SIMULATOR["hold_damping"])
    print(f"\n{label}: object at up to {before * 1e3:.1f} mm/s moved {distance * 1e3:.2f} mm "
          f"(bound {bound * 1e3:.2f} mm), then {rest * 1e3:.3f} mm/s")
    assert distance < 2 * bound + 2e-3 and rest < 1e-3


def wait_poses(monitor, since: int, steps: int, what: str) -> None:
    monitor.wait(lambda: len(monitor.topics.msgs[T.OBJECT_POSE]) >= since + steps, what, START)


def test_simulator_holds_while_the_controller_is_paused_and_after_it_is_killed(
        graph, processes):
    monitor = Monitor(graph)
    controller, _ = monitor.start(processes)
    monitor.tracking_for(1.0)

    os.kill(controller.pid, signal.SIGSTOP)
    stopped = len(monitor.topics.msgs[T.OBJECT_POSE])
    monitor.wait(lambda: monitor.events(T.SIMULATOR_STATUS, "command_timeout"), "the hold")
    wait_poses(monitor, stopped, 300, "0.3 s of the hold")
    assert_held("controller paused", *monitor.poses(), stopped)

    os.kill(controller.pid, signal.SIGCONT)
    monitor.wait(lambda: monitor.events(T.CONTROLLER_STATUS, "fault"), "the controller's fault")
    assert monitor.events(T.CONTROLLER_STATUS, "fault")[0]["kind"] == "stale"
    graph.spin_for(0.5)
    assert monitor.diagnostics()[-1]["latched"][0] == 1
    assert monitor.rearm().success
    monitor.tracking_for(1.0)

    controller.kill()
    controller.wait(10)
    killed = len(monitor.topics.msgs[T.OBJECT_POSE])
    timeouts = len(monitor.events(T.SIMULATOR_STATUS, "command_timeout"))
    monitor.wait(lambda: len(monitor.events(T.SIMULATOR_STATUS, "command_timeout")) > timeouts,
                 "the hold after the kill")
    wait_poses(monitor, killed, 300, "0.3 s of the hold")
    assert_held("controller killed", *monitor.poses(), killed)


def test_controller_holds_when_the_simulator_dies_and_rearms_after_a_restart(
        graph, processes):
    monitor = Monitor(graph)
    _, simulator = monitor.start(processes)
    monitor.tracking_for(1.0)

    simulator.kill()
    simulator.wait(10)
    monitor.wait(lambda: monitor.events(T.CONTROLLER_STATUS, "fault"), "the controller's fault")
    fault = monitor.events(T.CONTROLLER_STATUS, "fault")[0]
    assert fault["kind"] in ("stale", "liveliness_lost") and fault["latched"]
    graph.spin_for(0.3)
    silent = len(monitor.diagnostics())
    graph.spin_for(0.5)
    assert len(monitor.diagnostics()) == silent          # no open-loop commands

    restarted = len(monitor.topics.msgs[T.OBJECT_POSE])
    processes.start("simulator")
    monitor.wait(lambda: monitor.events(T.CONTROLLER_STATUS, "source"), "the new source", START)
    answered = len(monitor.diagnostics())
    wait_poses(monitor, len(monitor.topics.msgs[T.OBJECT_POSE]), 600, "0.6 s of the hold")
    assert len(monitor.diagnostics()) > answered + 100
    assert all(d["holding"][0] == 1 and d["latched"][0] == 1
               for d in monitor.diagnostics()[answered:])
    t, poses = monitor.poses(restarted)
    distance, rest = np.abs(poses[:, :2] - poses[0, :2]).max(), speeds(t[-50:], poses[-50:]).max()
    print(f"\nnew simulator held by the latched controller: moved {distance * 1e3:.1f} mm, "
          f"then {rest * 1e3:.3f} mm/s")
    assert distance < HOLD_SAG and rest < 2e-3
    assert monitor.rearm().success
    monitor.tracking_for(1.0)
    error = max(np.abs(d["e_o"][:2]).max() for d in monitor.diagnostics()[-20:])
    print(f"tracking after the rearm: |e_o| <= {error * 1e3:.2f} mm")
    assert error < 0.05
