"""The ur5-pair graph started by hand in real time: the simulator process first (it holds the
box), the controller process DELAY wall seconds after it holds, as a user does with
``python -m coord_sim.node ... -p simulator:mode:=realtime`` and then
``python -m coord_nn_control.node ...`` (docs/ros_graph.md, "The UR5 pair through ROS").

The controller takes control from the measured box pose ('auto' start in real time is
'measured'): the box trajectory begins there, at rest, at the first tracking step, not at the
phase of the first stamp. Checked: no physics error, the reference starts at the measured pose
after t = 0, no command is a hold and no fault is reported, the condition numbers of both
J_e (from the recorded joints) stay below the slowdown threshold and the clock never slows,
and the box's rms position error over the last TAIL s of the run is below TRACKING_BOUND.

The simulator runs at RATE steps of 1 ms per wall second (real-time factor 0.1): a 2-core
machine shared with other work does not hold 1 kHz for the spatial pair (the controller step
about 1 ms, the MuJoCo hold about 0.8 ms, both in Python), and an answer that misses the next
tick makes the simulator apply the previous command again; the law's period stays 1 ms.
The start is checked in every run; the tracking only when the steps that held the previous
command, their share and their longest run, are within what the offline study shows the
controller to stand (TOLERATED; else the test is skipped, naming the figures).
"""
import numpy as np
import pytest
import yaml

from coord_nn_control.launcher import start_node, stop_processes
from coord_nn_control.parameter_file import SCENARIO_FILES
from coord_nn_control.spatial_loop import SINGULAR_SLOWDOWN
from coord_nn_control.spatial_node import CASE_PARAMETERS
from coord_sim.spatial.cell import ur5_pair
from coord_sim.spatial.pinocchio_chain import PinocchioChain
from msg_config import topics as T

from probes import Recorder, StatusLog

RATE = 100.0
#: Wall-clock watchdogs for a loaded machine (the defaults assume a graph that keeps 1 kHz).
SIMULATOR = dict(mode="realtime", rate=RATE, duration=600.0, command_timeout=1.0,
                 publish_markers=False)
CONTROLLER = dict(stale_timeout=1.0, fault_timeout=2.0)
#: The case run: the adaptive controller with networks fitted to the nominal model, whose
#: gains stand every command applied up to two ticks late offline (docs/spatial.md, "Real
#: time").
CASE = "adaptive"
#: Wall seconds between the simulator's start and the controller's; the simulated time (s)
#: tracked after the reference starts, and the tail the tracking error is taken over.
DELAY, TRACKED, TAIL = 1.5, 1.0, 0.5
#: (largest fraction of steps that held the previous command, most such steps in a row)
#: pairs for which the tracking is judged: what the offline delay study shows the adaptive
#: case to stand (python -m coord_nn_control.spatial_delay, docs/spatial.md, "Real time":
#: half of the answers one tick late; stalls of 50 ticks at 1 % of the ticks, 37 % of them
#: held). A run beyond them measures the machine's load.
TOLERATED = ((0.5, 2), (0.37, 50))
#: rms position error of the box over the tail (m): 2.2e-4 offline with every answer up to
#: two ticks late, 1.1e-4 in a run with 3.8 % of the steps late; the bound has margin.
TRACKING_BOUND = 5e-3
START = 120.0


@pytest.fixture
def params_file(tmp_path):
    data = yaml.safe_load(SCENARIO_FILES["ur5-pair"].read_text())
    data["simulator"]["ros__parameters"].update(SIMULATOR)
    case = dict(CASE_PARAMETERS[CASE])
    scales = {k: case.pop(k) for k in ("nominal_box_scale", "nominal_link_scale") if k in case}
    data["/**"]["ros__parameters"].update(scales)           # the scenario table's
    data["controller"] = {"ros__parameters": {**CONTROLLER, **case}}
    path = tmp_path / "ur5_realtime.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False, default_flow_style=None))
    return path


def condition_numbers(chain: PinocchioChain, q: np.ndarray) -> np.ndarray:
    """Largest condition number of the arms' J_e per joint state (k, m, n)."""
    return np.array([max(np.linalg.cond(arm.jacobian(qi)) for arm, qi in zip(chain.arms, qk))
                     for qk in q])


def test_a_late_controller_tracks_the_box_from_where_it_is(graph, params_file, tmp_path,
                                                           monkeypatch):
    monkeypatch.setenv("ROS_DOMAIN_ID", str(graph.domain_id))
    status = graph.add(StatusLog(graph.context, (T.SIMULATOR_STATUS, T.CONTROLLER_STATUS)))
    topics = graph.add(Recorder(graph.context, "monitor", [
        (T.DIAGNOSTICS_TYPE, T.CONTROLLER_DIAGNOSTICS), (T.JOINT_STATE_TYPE, T.JOINT_STATES),
        (T.POSE_TYPE, T.OBJECT_POSE)]))
    procs, logs = {}, []
    try:
        for name in ("simulator", "controller"):
            procs[name], log = start_node(name, params_file, tmp_path)
            logs.append(log)
            if name == "simulator":
                graph.spin_until(lambda: status.named("holding"), START, "the simulator")
                graph.spin_for(DELAY)

        def tracked() -> bool:
            diags = topics.diagnostics()
            return len(diags) > 1 and diags[-1]["t"][0] - diags[0]["t"][0] >= TRACKED
        graph.spin_until(tracked, START + 60 * TRACKED, f"{TRACKED} s of control")
        graph.spin_for(0.2)
        assert all(p.poll() is None for p in procs.values()), "a node ended"
    finally:
        stop_processes(procs, logs)
    assert not [e for e in status.events if e["event"] == "error"]

    # the reference began at the measured pose, after t = 0 (a stamp start would have begun
    # the trajectory at its phase then)
    assert status.named("reference_started"), "no reference_started on controller/status"
    started = status.named("reference_started")[0]
    t_start = started["t"]
    start_gap = np.abs(np.array(started["x_od"]) - np.array(started["x_o"])).max()
    assert t_start > 0.0 and start_gap < 1e-9

    diags = [d for d in topics.diagnostics() if d["t"][0] >= t_start]
    t = np.array([d["t"][0] for d in diags])
    holding = np.array([d["holding"][0] for d in diags], dtype=bool)
    speed = np.array([d["speed"][0] for d in diags])
    e = np.array([d["e_o"] for d in diags])
    tail = t >= t[-1] - TAIL
    rms = float(np.sqrt(np.mean(np.sum(e[tail, :3] ** 2, axis=1))))
    rms_rpy = float(np.sqrt(np.mean(np.sum(e[tail, 3:] ** 2, axis=1))))

    joints = [m for m in topics.msgs[T.JOINT_STATES]
              if T.time_nanoseconds(m.header.stamp) >= T.to_nanoseconds(t_start)]
    q = np.array([m.position for m in joints]).reshape(len(joints), 2, 6)
    kappa = condition_numbers(PinocchioChain(ur5_pair()), q[::10])
    effort = np.array([m.effort for m in joints])
    again = np.all(np.diff(effort, axis=0) == 0.0, axis=1)
    repeated = int(again.sum())
    runs = np.diff(np.flatnonzero(np.diff(np.r_[0, again.astype(int), 0])))[::2]
    longest = int(runs.max()) if runs.size else 0
    print(f"\nreference from t = {t_start:.3f} s at the measured pose ({start_gap:.1e}); "
          f"{len(t)} answers over {t[-1] - t_start:.2f} s, {holding.sum()} holds, "
          f"{(speed < 1.0).sum()} slowed; rms position error over the last {TAIL} s "
          f"{rms:.2e} m, rpy {rms_rpy:.2e} rad; condition numbers {kappa.min():.1f} to "
          f"{kappa.max():.1f}; {repeated} of {len(joints) - 1} steps held the previous "
          f"command (late answers), {longest} in a row")
    if not any(repeated <= share * (len(joints) - 1) and longest <= row
               for share, row in TOLERATED):
        pytest.skip(f"the machine did not hold {RATE:g} steps per second: {repeated} of "
                    f"{len(joints) - 1} steps held the previous command (a late answer), "
                    f"{longest} in a row (judged within {TOLERATED}); the tracking is not "
                    "judged")
    assert not holding.any() and not status.named("fault")
    assert (speed == 1.0).all() and kappa.max() < SINGULAR_SLOWDOWN
    assert rms < TRACKING_BOUND
