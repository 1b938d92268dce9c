"""The real-time start as a user does it by hand: the simulator and the controller started as
processes in either order, at once or 5 s apart.

Before any command the simulator holds the object (``holding`` on ``simulator/status``); the
controller takes control from the measured state: its reference begins at the measured pose
and moves into the Section 5 sinusoid within the reference's limits, its clock starting
then. Each run checks: no physics error, the object within 1 cm of its start pose until
control starts, a continuous reference (no step at the start: it begins at the measured
pose; consecutive references within the velocity limit), and tracking afterwards as good as
the offline sampled loop from the same start state with the same reference.
"""
import time

import numpy as np
import pytest

from coord_nn_control.closed_loop import run_sampled
from coord_nn_control.controller import build_controller
from coord_nn_control.experiment import load_parameters
from coord_nn_control.params import controller_params
from coord_sim.params import build_chain
from msg_config import topics as T

from probes import Recorder, StatusLog
from test_process_faults import CONTROLLER, START, Processes, parameter_file

RATE = 200.0
SIMULATOR = dict(mode="realtime", rate=RATE, duration=600.0, state_deadline=0.1,
                 command_timeout=0.2, publish_markers=False)
#: Reference time (s) tracked after control starts, and the part compared with offline.
TRACKED, SETTLED = 1.0, 0.5


@pytest.fixture
def processes(graph, tmp_path, monkeypatch):
    monkeypatch.setenv("ROS_DOMAIN_ID", str(graph.domain_id))
    procs = Processes(parameter_file(tmp_path, SIMULATOR, CONTROLLER), tmp_path)
    yield procs
    procs.close()


def by_stamp(msgs, convert) -> dict[int, np.ndarray]:
    return {T.time_nanoseconds(m.header.stamp): convert(m) for m in msgs}


@pytest.mark.parametrize("first, delay", [("simulator", 0.0), ("simulator", 5.0),
                                          ("controller", 0.0), ("controller", 5.0)])
def test_a_hand_started_real_time_graph_takes_control_smoothly(graph, processes, first, delay):
    status = graph.add(StatusLog(graph.context, (T.SIMULATOR_STATUS, T.CONTROLLER_STATUS)))
    topics = graph.add(Recorder(graph.context, "monitor", [
        (T.DIAGNOSTICS_TYPE, T.CONTROLLER_DIAGNOSTICS), (T.POSE_TYPE, T.OBJECT_POSE),
        (T.TWIST_TYPE, T.OBJECT_TWIST)]))
    second = "controller" if first == "simulator" else "simulator"
    procs = {first: processes.start(first)}
    graph.spin_for(delay)
    procs[second] = processes.start(second)

    def tracked() -> bool:
        diags = topics.diagnostics()
        return len(diags) > 1 and diags[-1]["t"][0] - diags[0]["t"][0] >= TRACKED
    graph.spin_until(tracked, START + 60, f"{TRACKED} s of control")
    graph.spin_for(0.2)
    assert all(p.poll() is None for p in procs.values()), "a node ended"
    assert not [e for e in status.events if e["event"] == "error"]

    # where the controller says its reference began: the stamp, x_od and the measured x_o
    # (the monitor may join the processes' discovery late and miss the first messages)
    assert status.named("reference_started"), "no reference_started on controller/status"
    started = status.named("reference_started")[0]
    t_start, ns_start = started["t"], T.to_nanoseconds(started["t"])
    x_start, x_o_start = np.array(started["x_od"]), np.array(started["x_o"])
    poses = by_stamp(topics.msgs[T.OBJECT_POSE], T.pose_array)
    twists = by_stamp(topics.msgs[T.OBJECT_TWIST], T.twist_array)
    before = np.array([x_o_start] + [poses[s] for s in sorted(poses) if s <= ns_start])
    moved = np.abs(before[:, :2] - x_o_start[:2]).max()
    if first == "simulator":
        assert [e for e in status.events if e["event"] == "holding"]

    # the reference: x_od = x_o + e_o at each tracking answer heard with its pose (a stale
    # hold repeats the last answered stamp with `holding` set: not a reference step)
    diags = topics.diagnostics()
    t = np.array([d["t"][0] for d in diags])
    answered = [T.to_nanoseconds(float(s)) for s in t]
    keep = [k for k, s in enumerate(answered) if s in poses and not diags[k]["holding"][0]]
    assert len(set(answered[k] for k in keep)) == len(keep), "a stamp answered twice"
    t, x = t[keep], np.array([poses[answered[k]] for k in keep])
    x_od = x + np.array([diags[k]["e_o"] for k in keep])
    p = controller_params()
    v_lim = p.reference_velocity_limit[0]                 # translation, m/s
    after = t > t_start
    holding = sum(bool(d["holding"][0]) for d in diags)
    assert after.sum() >= 10, (
        f"{after.sum()} tracking answers after the start heard with their pose ({len(diags)} "
        f"diagnostics, {holding} holding, {len(poses)} poses heard)")
    path_t, path_x = np.r_[t_start, t[after]], np.vstack([x_start, x_od[after]])
    steps = np.linalg.norm(np.diff(path_x[:, :2], axis=0), axis=1) / np.diff(path_t)
    start_gap = np.abs(x_start - x_o_start)
    heard_start = ns_start in poses
    print(f"\n{first} first, {delay} s apart: object moved {moved * 1e3:.2f} mm before "
          f"control (heard {len(before) - 1} held states); reference starts at t = "
          f"{t_start:.3f} s, {start_gap[:2].max() * 1e3:.3f} mm / {start_gap[2]:.2e} rad from "
          f"the object (its pose heard: {heard_start}), moves at most {steps.max():.3f} m/s")
    assert moved < 0.01
    assert start_gap.max() < 1e-6                          # begins at the measured pose
    if heard_start:                                        # which is the simulator's
        assert np.abs(poses[ns_start] - x_o_start).max() < 1e-9
    assert steps.max() <= 1.01 * v_lim                     # no step anywhere after

    # offline: the sampled loop from the same state with the same (measured) start
    sim, ctrl_overrides = load_parameters(processes.params)
    chain = build_chain(sim)
    ctrl, _ = build_controller(controller_params({**ctrl_overrides, "reference_start":
                                                  "measured"}), sim)
    twist_start = twists.get(ns_start, np.zeros(3))        # held: at rest
    offline = run_sampled(chain, ctrl, x_o_start, twist_start, t[-1] - t_start).arrays()
    tau = t - t_start
    real_err = np.linalg.norm(x_od[:, :2] - x[:, :2], axis=1)
    off_err = np.linalg.norm(offline["x_d"][:, :2] - offline["x_o"][:, :2], axis=1)
    off_tau = offline["t"] - offline["t"][0]
    late, off_late = tau >= SETTLED, off_tau >= SETTLED
    assert late.any(), f"no tracking answer heard after {SETTLED} s of control"
    real_max, off_max = real_err[late].max(), off_err[off_late].max()
    print(f"tracking from {SETTLED} s to {tau[-1]:.2f} s: max |e_xy| {real_max * 1e3:.2f} mm in "
          f"real time, {off_max * 1e3:.2f} mm offline; {len(t)} of "
          f"{round(tau[-1] * 1e3) + 1} steps answered and heard with their pose "
          f"({len(diags)} diagnostics)")
    assert real_max < 2.0 * off_max + 2e-3


def test_targets_and_a_trajectory_sent_to_a_real_time_graph(graph, processes):
    """``ros2 topic pub --once /object/target ...`` against the real-time graph: one outside
    the workspace is rejected with the reason and the reference keeps its course; a target is
    reached within the tolerance and ``target_reached`` reported; a new target sent
    mid-approach re-plans bumplessly (x_od and its rate continuous); a three-waypoint
    trajectory is tracked."""
    status = graph.add(StatusLog(graph.context, (T.CONTROLLER_STATUS,)))
    topics = graph.add(Recorder(graph.context, "monitor", [
        (T.DIAGNOSTICS_TYPE, T.CONTROLLER_DIAGNOSTICS), (T.POSE_TYPE, T.OBJECT_POSE)]))
    target_pub = topics.create_publisher(T.TARGET_TYPE, T.OBJECT_TARGET, T.STATE_QOS)
    trajectory_pub = topics.create_publisher(T.TRAJECTORY_TYPE, T.OBJECT_TRAJECTORY,
                                             T.STATE_QOS)
    processes.start("controller")
    processes.start("simulator")
    graph.spin_until(lambda: len(topics.diagnostics()) > 50 and
                     target_pub.get_subscription_count() > 0, START + 60, "control")
    stamp = T.time_msg(0.0)
    target_pub.publish(T.pose_msg([3.0, 0.8, 0.0], stamp))             # out of reach
    graph.spin_until(lambda: status.named("reference_rejected"), 30, "the rejection")
    rejected = status.named("reference_rejected")[0]
    assert any(word in rejected["reason"] for word in ("reach", "singular")), rejected
    target = np.array([0.05, 0.70, 0.02])
    target_pub.publish(T.pose_msg(target, stamp))
    graph.spin_until(lambda: status.named("target_reached"), START, "the target reached")
    reached_at = len(topics.msgs[T.OBJECT_POSE])
    graph.spin_for(0.5)
    p = controller_params()
    errors = np.array([np.abs(T.pose_array(m) - target)
                       for m in topics.msgs[T.OBJECT_POSE][reached_at - 5:]])
    xy, theta = np.hypot(errors[:, 0], errors[:, 1]), errors[:, 2]
    print(f"\nreal-time target reached: error {xy[:5].min() * 1e3:.2f} mm when reported, at "
          f"most {xy.max() * 1e3:.2f} mm / {theta.max() * 1e3:.2f} mrad over the next "
          f"{len(xy) - 5} poses; rejected first: {rejected['reason']}")
    assert xy[:5].min() <= p.target_tolerance[0] and theta[:5].min() <= p.target_tolerance[1]
    assert xy.max() <= 0.01              # it stays there (the settling of the tracking error)

    # a new target mid-approach, then back: x_od and its rate stay continuous
    mark = len(topics.diagnostics())
    target_pub.publish(T.pose_msg([-0.1, 0.8, 0.0], stamp))
    graph.spin_until(lambda: len(topics.diagnostics()) > mark + 40, 30, "the approach")
    target_pub.publish(T.pose_msg([0.0, 0.65, 0.0], stamp))
    graph.spin_until(lambda: len(status.named("target_reached")) >= 2, START, "the new target")
    diags = topics.diagnostics()[mark:]
    t_d = np.array([d["t"][0] for d in diags])
    x_od = np.array([d["x_od"] for d in diags])
    v = np.diff(x_od[:, :2], axis=0) / np.diff(t_d)[:, None]
    a = np.linalg.norm(np.diff(v, axis=0), axis=1) / np.diff(t_d)[1:]
    v_lim, a_lim = p.reference_velocity_limit[0], p.reference_acceleration_limit[0]
    print(f"re-planned mid-approach: speed at most {np.linalg.norm(v, axis=1).max():.3f} m/s, "
          f"acceleration at most {a.max():.2f} m/s^2 (limits {v_lim}, {a_lim})")
    assert np.linalg.norm(v, axis=1).max() <= 1.01 * v_lim and a.max() <= 1.05 * a_lim

    # three waypoints
    mark = len(topics.diagnostics())
    done = len(status.named("reference_done"))
    trajectory_pub.publish(T.trajectory_msg([1.0, 2.0, 3.0], [[0.1, 0.75, 0.05],
                                                              [-0.1, 0.7, -0.05],
                                                              [0.0, 0.65, 0.0]]))
    graph.spin_until(lambda: len(status.named("reference_done")) > done
                     and status.named("reference_done")[-1].get("source") == "trajectory",
                     START, "the trajectory done")
    graph.spin_for(0.2)
    diags = topics.diagnostics()[mark:]
    error = max(np.hypot(*d["e_o"][:2]) for d in diags)
    print(f"three waypoints in real time: max |e_xy| {error * 1e3:.2f} mm over "
          f"{len(diags)} answered steps")
    assert error < 0.015
