"""The simulator and controller nodes as a ROS graph, launch_test style: fixtures bring the
nodes up in one in-process executor on a context (and DDS domain) of their own, wait until
their publishers and subscriptions are matched, run, and shut down; the active tests check the
topics' content and the tracking, the post-shutdown checks that nothing raised or leaked.

* lock-step parity: 300 steps through the graph equal the offline ``run_sampled``;
* topic content: joint names, diagnostics layout and values, commands, efforts;
* bad input over real topics to a controller alone (a probe publishes fake measurements);
* runtime parameters over the real parameter services; the weight services;
* throughput and latency, printed (``pytest -s``), never asserted.
"""
import copy
import math
import os
import statistics
import time
from collections import Counter
from dataclasses import dataclass

import numpy as np
import pytest
from rcl_interfaces.msg import ParameterType
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from std_srvs.srv import Trigger

from coord_nn_control import checkpoint
from coord_nn_control.closed_loop import run_sampled
from coord_nn_control.controller import Measurement, build_controller
from coord_nn_control.params import CONTROLLER_PARAMS, controller_params
from coord_nn_control.trajectory import SinusoidTrajectory
from msg_config import topics as T

from conftest import Graph, is_destroyed
from probes import (CHAIN, FLAT_NAMES, MS, NAMES, SIM, TIMEOUT, M, N, Recorder, Sensors, call,
                    controller_with_sensors, ns_stamp)

DT_NS = 1_000_000
PARITY_STEPS = 300


def measurement(msgs: dict) -> Measurement:
    """What the controller makes of a measurement set (the conversions of msg_config)."""
    q, dq, _ = T.joint_state_arrays(msgs["joints"], NAMES)
    return Measurement(T.time_nanoseconds(msgs["joints"].header.stamp) / 1e9, q, dq,
                       np.array([T.wrench_array(msgs[i]) for i in (1, 2)]),
                       T.pose_array(msgs["pose"]), T.twist_array(msgs["twist"]))


def trajectory_of(p) -> SinusoidTrajectory:
    return SinusoidTrajectory(*(np.asarray(v, dtype=float) for v in (
        p.trajectory_offset, p.trajectory_amplitude, p.trajectory_omega, p.trajectory_phase)))


# --- the lock-step graph: one run, shared by the active and post-shutdown tests ------------
@dataclass
class LockstepRun:
    graph: Graph
    sim: object
    controller: object
    recorder: Recorder
    wall_s: float
    steps_per_s: float


@pytest.fixture(scope="module")
def lockstep():
    """Simulator + controller (+ recorder) in lock step for 0.3 s at dt 1 ms, Section 5
    defaults; the run ends, the graph is shut down, the record is returned."""
    g = Graph()
    try:
        controller = g.controller()          # fits its weights (~1.3 s), nothing spins yet
        recorder = g.add(Recorder(g.context))
        # ready: the recorder hears every controller topic before anything is published
        g.spin_until(recorder.hears_controller, TIMEOUT, "recorder matched to the controller")
        sim = g.simulator(duration=PARITY_STEPS * 1e-3)
        # the simulator starts by itself once every subscriber of its topics is matched
        g.spin_until(lambda: recorder.count(T.JOINT_STATES) > 0, TIMEOUT, "state 0")
        start = recorder.received[T.JOINT_STATES][0]
        g.spin_until(lambda: sim.done, TIMEOUT, "the end of the run")
        wall = (recorder.received[T.JOINT_STATES][-1] - start) / 1e9 if \
            recorder.count(T.JOINT_STATES) > 1 else math.nan
        # the controller answers the last state too; the simulator ignores that answer
        g.spin_until(lambda: len(recorder.commands()) == PARITY_STEPS + 1
                     and recorder.count(T.CONTROLLER_DIAGNOSTICS) == PARITY_STEPS + 1
                     and sim.ignored_commands == M, TIMEOUT, "the answer to the last state")
    finally:
        g.close()
    run = LockstepRun(g, sim, controller, recorder, wall, PARITY_STEPS / wall)
    print(f"\nlock-step graph: {PARITY_STEPS} steps in {wall:.3f} s wall = "
          f"{run.steps_per_s:.0f} steps/s (real-time factor {run.steps_per_s / 1000:.2f} "
          f"at dt 1 ms)")
    return run


@pytest.fixture(scope="module")
def offline():
    """The offline sampled-data loop with the same parameters."""
    ctrl, _ = build_controller(controller_params(), SIM)
    log = run_sampled(CHAIN, ctrl, SIM.initial_pose, SIM.initial_velocity, PARITY_STEPS * 1e-3)
    assert log.error is None and log.diverged_at is None
    return log.arrays()


def test_lockstep_graph_equals_offline_run_sampled(lockstep, offline):
    rec = lockstep.recorder
    k = np.arange(PARITY_STEPS + 1)
    poses = rec.msgs[T.OBJECT_POSE]
    assert [T.time_nanoseconds(m.header.stamp) for m in poses] == list(k * DT_NS)
    x_o = np.array([T.pose_array(m) for m in poses])
    assert offline["x_o"].shape == x_o.shape == (PARITY_STEPS + 1, N)
    np.testing.assert_allclose(x_o, offline["x_o"], rtol=0, atol=1e-9)
    tau = rec.commands()
    assert tau.shape == offline["tau"].shape == (PARITY_STEPS + 1, M, N)
    np.testing.assert_allclose(tau, offline["tau"], rtol=0, atol=1e-9)
    joints = [T.joint_state_arrays(m, NAMES) for m in rec.msgs[T.JOINT_STATES]]
    effort = np.array([e for _, _, e in joints])
    assert not effort[0].any()
    np.testing.assert_allclose(effort[1:], offline["tau"][:-1], rtol=0, atol=1e-9)
    q = np.array([q for q, _, _ in joints])
    q_offline = np.array([CHAIN.state(x, dx).q for x, dx in zip(offline["x_o"],
                                                                 offline["dx_o"])])
    np.testing.assert_allclose(q, q_offline, rtol=0, atol=1e-9)
    # the tracking: the run follows x_od as the offline one does
    e_o = offline["x_d"] - x_o
    print(f"\nlock-step tracking |e_o| at 0 / {PARITY_STEPS * 1e-3:.1f} s: "
          f"{np.linalg.norm(e_o[0]):.4f} / {np.linalg.norm(e_o[-1]):.4f}; "
          f"max |x_o - offline| = {np.abs(x_o - offline['x_o']).max():.2e}, "
          f"max |tau - offline| = {np.abs(tau - offline['tau']).max():.2e}")
    assert np.linalg.norm(e_o[-1]) < np.linalg.norm(e_o[0])
    assert lockstep.controller.steps == PARITY_STEPS + 1


def test_lockstep_topic_content(lockstep, offline):
    rec = lockstep.recorder
    joints = rec.msgs[T.JOINT_STATES]
    assert len(joints) == PARITY_STEPS + 1
    for k, msg in enumerate(joints):
        assert list(msg.name) == FLAT_NAMES
        assert len(msg.position) == len(msg.velocity) == len(msg.effort) == M * N
        assert T.time_nanoseconds(msg.header.stamp) == k * DT_NS
    assert FLAT_NAMES[:4] == ["arm1_joint1", "arm1_joint2", "arm1_joint3", "arm2_joint1"]
    for i in (1, 2):
        assert all(len(msg.data) == N for msg in rec.msgs[T.command_topic(i)])
    # the simulator's efforts at k + 1 are the controller's commands for k, bit for bit
    tau = rec.commands()
    effort = np.array([T.joint_state_arrays(m, NAMES)[2] for m in joints])
    assert np.array_equal(effort[1:], tau[:-1])
    # diagnostics: layout, stamps, e_o = x_od - x_o at the stamp, the rest as offline
    layout = rec.msgs[T.CONTROLLER_DIAGNOSTICS][0].layout
    sizes = {"n": N, "mn": M * N}
    assert [(d.label, d.size) for d in layout.dim] == \
        [(label, sizes.get(size, size)) for label, size in T.DIAGNOSTICS_SEGMENTS]
    assert [d.stride for d in layout.dim] == list(np.cumsum([0] + [d.size for d in
                                                                   layout.dim])[:-1])
    trajectory = trajectory_of(controller_params())
    x_o = np.array([T.pose_array(m) for m in rec.msgs[T.OBJECT_POSE]])
    diag = rec.diagnostics()
    assert len(diag) == PARITY_STEPS + 1
    for k, d in enumerate(diag):
        t = k * DT_NS / 1e9
        assert d["t"][0] == t
        assert np.abs(d["e_o"] - (trajectory(t).x - x_o[k])).max() <= 1e-12
    arrays = {label: np.array([d[label] for d in diag]) for label in diag[0]}
    for label in ("F_I", "e_I"):
        np.testing.assert_allclose(arrays[label], offline[label].reshape(-1, M * N),
                                   rtol=0, atol=1e-9, err_msg=label)
    norms = offline["norms"]
    for label, column in (("norm_D_hat", 1), ("norm_C_hat", 3), ("norm_G_hat", 5)):
        assert np.allclose(arrays[label][:, 0], norms[:, column], rtol=1e-9, atol=0)
    # norm_weights: the weights behind the step's torque, as the offline RunLog records them
    assert np.allclose(arrays["norm_weights"][:, 0], offline["weight_norm"], rtol=1e-12, atol=0)
    assert arrays["norm_weights"][0, 0] != arrays["norm_weights"][-1, 0]    # adapting


def test_lockstep_shut_down_cleanly(lockstep):
    """Post-shutdown: nothing raised, every node destroyed, nothing dropped or rejected."""
    g = lockstep.graph
    g.assert_clean_shutdown()
    assert is_destroyed(lockstep.sim) and is_destroyed(lockstep.controller)
    assert lockstep.controller.dropped == Counter()
    assert lockstep.sim.error is None and lockstep.sim.rejected_commands == 0
    assert lockstep.sim.command_timeouts == 0
    assert lockstep.sim.ignored_commands == M      # the answer to the final state only
    assert lockstep.sim.step == PARITY_STEPS


# --- a controller alone, fed by a probe -------------------------------------------------
def corrupt(sensors: Sensors, stamp_ns: int, case: str) -> dict:
    msgs = sensors.measurement_set(stamp_ns)
    joints = msgs["joints"]
    if case == "wrong joint names":
        joints.name = [name.replace("joint", "link") for name in joints.name]
    elif case == "wrong joint count":
        joints.name = list(joints.name)[:5]
        joints.position, joints.velocity, joints.effort = (list(v)[:5] for v in (
            joints.position, joints.velocity, joints.effort))
    elif case == "non-unit quaternion":
        msgs["pose"].pose.orientation.w *= 1.1
    else:
        raise AssertionError(case)
    return msgs


def test_bad_input_is_dropped_and_counted(graph, cached_controller_build):
    node, sensors = controller_with_sensors(graph, use_sim_time=True)
    good = []                         # stamps whose sets are well formed

    def send_good(stamp_ns):
        good.append(stamp_ns)
        sensors.send(stamp_ns)
        graph.spin_until(lambda: len(sensors.commands()) == len(good)
                         and sensors.count(T.CONTROLLER_DIAGNOSTICS) == len(good),
                         TIMEOUT, f"the command for {stamp_ns} ns")

    def expect(reason, count, what):
        graph.spin_until(lambda: node.dropped[reason] == count, TIMEOUT, what)

    send_good(1 * MS)
    cases = ["wrong joint names", "wrong joint count", "non-unit quaternion"]
    for k, case in enumerate(cases, 1):
        sensors.publish(corrupt(sensors, (1 + k) * MS, case))
        expect("malformed", k, case)
    send_good(10 * MS)                # completes; the partial instants are superseded
    assert node.dropped["incomplete"] == len(cases)
    # out of order: stamp 12 then stamp 11
    send_good(12 * MS)
    sensors.send(11 * MS)
    expect("out_of_order", 5, "out-of-order set dropped (every message)")
    # stale under use_sim_time: /clock at 1 s, a set stamped 0.1 s behind (max age 0.05 s)
    assert node.settings.max_measurement_age == 0.05
    now = 1000 * MS

    def clock_is_set():
        sensors.clock.publish(T.clock_msg(ns_stamp(now)))    # best effort: repeat until heard
        return node.get_clock().now().nanoseconds == now
    graph.spin_until(clock_is_set, TIMEOUT, "the controller's clock at 1 s")
    sensors.send(now - 100 * MS)
    expect("stale", 5, "stale set dropped (every message)")
    send_good(now - 40 * MS)          # 0.04 s old: accepted
    assert node.dropped == Counter({"malformed": 3, "incomplete": 3, "out_of_order": 5,
                                    "stale": 5})
    # a command for the good sets only, in order
    graph.spin_for(0.1)
    assert [d["t"][0] for d in sensors.diagnostics()] == [s / 1e9 for s in good]
    assert len(sensors.commands()) == len(good) == node.steps
    assert all(len(m.data) == N for i in (1, 2) for m in sensors.msgs[T.command_topic(i)])


def test_an_instant_waits_until_the_commands_are_heard(graph, cached_controller_build):
    """A command published before its publisher is matched is lost (and a lock-step
    simulator would wait for it forever): the controller answers once it is matched."""
    node = graph.controller()
    sensors = graph.add(Sensors(graph.context, Recorder.CONTROLLER_TOPICS[2:]))
    graph.spin_until(sensors.matched, TIMEOUT, "sensors and controller matched")
    sensors.send(1 * MS)
    graph.spin_until(lambda: node.gate.waiting is not None, TIMEOUT, "instant 1 complete")
    sensors.send(2 * MS)
    graph.spin_until(lambda: node.dropped["unmatched"] == 1, TIMEOUT, "instant 1 superseded")
    graph.spin_for(0.1)
    assert node.steps == 0 and sensors.count(T.CONTROLLER_DIAGNOSTICS) == 0
    listener = graph.add(Recorder(graph.context, "late_listener", Recorder.CONTROLLER_TOPICS[:2]))
    graph.spin_until(lambda: len(listener.commands()) == 1, TIMEOUT, "the waiting answer")
    graph.spin_until(lambda: sensors.count(T.CONTROLLER_DIAGNOSTICS) == 1, TIMEOUT, "diag")
    assert sensors.diagnostics()[0]["t"][0] == 0.002 and node.steps == 1
    sensors.send(3 * MS)
    graph.spin_until(lambda: len(listener.commands()) == 2, TIMEOUT, "the next answer")
    assert node.dropped == Counter({"unmatched": 1})


# --- parameters over the ROS parameter services -----------------------------------------
def set_parameters(graph, client, **values):
    response = graph.wait_future(client.set_parameters(
        [Parameter(k, value=v) for k, v in values.items()]), TIMEOUT, f"set {list(values)}")
    return response.results


def test_runtime_parameters_over_services(graph, cached_controller_build):
    # the paper's stamp start (x_od(t) from the first stamp, 1 ms): a tracking error for the
    # gains to act on ('auto' would start from the measured pose at rest: no error yet)
    node, sensors = controller_with_sensors(graph, reference_start="stamp")
    client = AsyncParameterClient(sensors, "/controller")
    graph.spin_until(client.services_are_ready, TIMEOUT, "parameter services")
    sensors.send(1 * MS)
    graph.spin_until(lambda: len(sensors.commands()) == 1, TIMEOUT, "the first command")

    gains, params = node.controller.gains, node.controller.params.as_dict()
    ros_values = {name: node.get_parameter(name).value for name in ("K_D", "gamma_G", "Lambda",
                                                                    "K_I", "nodes_D")}
    rejected = [
        ({"K_D": [-1.0, 20.0, 20.0]}, "K_D: -1.0 below the minimum 0.0"),
        ({"gamma_G": math.nan}, "gamma_G out of range"),
        ({"Lambda": [10.0, 10.0]}, "Lambda: length 2 not allowed"),
        ({"K_I": [0.8, 0.8]}, "K_I: expected 1 or 6 values, got 2"),
        ({"nodes_D": 10}, "read-only"),
        ({"K_D": "fast"}, "type"),
    ]
    for values, reason in rejected:
        (result,) = set_parameters(graph, client, **values)
        assert not result.successful and reason in result.reason, (values, result.reason)
        assert node.controller.gains is gains
        assert node.controller.params.as_dict() == params
        assert {name: node.get_parameter(name).value for name in ros_values} == ros_values
    # atomically, one bad value rejects the whole set
    response = graph.wait_future(client.set_parameters_atomically(
        [Parameter("K_D", value=[30.0] * 3), Parameter("Lambda", value=[1.0])]), TIMEOUT)
    assert not response.result.successful and "Lambda" in response.result.reason
    assert node.controller.gains is gains

    # a valid change takes effect in the next control step
    before = copy.deepcopy(node.controller)
    expected = copy.deepcopy(before)
    expected.set_params(K_D=[30.0] * 3, adapt=False)
    results = set_parameters(graph, client, K_D=[30.0, 30.0, 30.0], adapt=False)
    assert all(r.successful for r in results), [r.reason for r in results]
    assert node.get_parameter("K_D").value.tolist() == [30.0] * 3
    assert node.get_parameter("adapt").value is False
    assert np.array_equal(node.controller.gains.K_D, [30.0] * 3)
    assert not node.controller.gains.adapt
    weights = node.controller.weights
    msgs = sensors.measurement_set(2 * MS)
    sensors.publish(msgs)
    graph.spin_until(lambda: len(sensors.commands()) == 2, TIMEOUT, "the second command")
    tau = sensors.commands()[1]
    assert np.array_equal(tau, expected.step(measurement(msgs)).tau)
    assert not np.allclose(tau, before.step(measurement(msgs)).tau)       # old gains differ
    assert node.controller.weights is weights                              # adaptation off

    # descriptors with description and range
    response = graph.wait_future(client.describe_parameters(["K_D", "gamma_G", "nodes_D"]),
                                 TIMEOUT)
    K_D, gamma_G, nodes_D = response.descriptors
    table = {p.name: p for p in CONTROLLER_PARAMS}
    assert K_D.name == "K_D" and K_D.description == table["K_D"].description
    assert K_D.type == ParameterType.PARAMETER_DOUBLE_ARRAY and not K_D.read_only
    assert "every element in [0.0, inf]" in K_D.additional_constraints
    assert "length 3" in K_D.additional_constraints
    assert gamma_G.description == table["gamma_G"].description
    (fp_range,) = gamma_G.floating_point_range
    assert fp_range.from_value == 0.0 and fp_range.to_value == math.inf
    assert nodes_D.read_only and nodes_D.integer_range[0].from_value == 1


# --- services ---------------------------------------------------------------------------
def test_reset_and_save_weights(graph, cached_controller_build, tmp_path):
    path = tmp_path / "weights.npz"
    # the stamp start: a tracking error, so adaptation moves the weights from the first step
    # after the reset too ('auto' restarts from the measured pose at rest, error 0)
    node, sensors = controller_with_sensors(graph, weights_file=str(path),
                                            reference_start="stamp")
    (tmp_path / "a_directory").mkdir()
    (tmp_path / "removed").mkdir()
    # writable at start (else refused: test_node_safety), then the directory goes
    saver = graph.controller("removed_directory",
                             weights_file=str(tmp_path / "removed" / "w.npz"))
    (tmp_path / "removed").rmdir()
    initial = node.controller.estimator.initial
    for k in range(1, 6):
        sensors.send(k * MS)
        graph.spin_until(lambda: node.steps == k, TIMEOUT, f"step {k}")
    adapted = node.controller.weights
    assert not np.array_equal(adapted.G, initial.G)

    save = sensors.create_client(Trigger, "/controller/save_weights")
    reset = sensors.create_client(Trigger, "/controller/reset_weights")
    response = call(graph, save, "save_weights")
    assert response.success and str(path) in response.message
    assert sorted(os.listdir(tmp_path)) == ["a_directory", "weights.npz"]   # no temporary file
    saved, extra = checkpoint.load(path, node.controller.estimator)
    assert extra == {"t": 0.005, "steps": 5}
    for name in "DCG":
        assert np.array_equal(getattr(saved, name), getattr(adapted, name))

    response = call(graph, reset, "reset_weights")
    assert response.success
    for name in "DCG":
        assert np.array_equal(getattr(node.controller.weights, name), getattr(initial, name))
    response = call(graph, save, "save_weights again")
    assert response.success and sorted(os.listdir(tmp_path)) == ["a_directory", "weights.npz"]
    assert np.array_equal(checkpoint.load(path, node.controller.estimator)[0].G, initial.G)
    # after the reset the controller steps from the initial weights again
    sensors.send(6 * MS)
    graph.spin_until(lambda: node.steps == 6, TIMEOUT, "step 6")
    assert not np.array_equal(node.controller.weights.G, initial.G)

    # a failure says why and leaves nothing behind
    client = sensors.create_client(Trigger, f"/{saver.get_name()}/save_weights")
    response = call(graph, client, "save_weights, directory removed")
    assert not response.success and "cannot write" in response.message
    assert sorted(os.listdir(tmp_path)) == ["a_directory", "weights.npz"]


# --- throughput and latency (printed, not asserted) -------------------------------------
def percentiles(values_ms) -> str:
    if not values_ms:
        return "n/a"
    return (f"median {statistics.median(values_ms):.2f} ms, p95 "
            f"{np.percentile(values_ms, 95):.2f} ms, max {max(values_ms):.2f} ms")


@pytest.mark.parametrize("rate", [500.0, 250.0])
def test_realtime_rate_and_latency(graph, cached_controller_build, rate):
    seconds = 2.0
    controller = graph.controller()
    recorder = graph.add(Recorder(graph.context))
    graph.spin_until(recorder.hears_controller, TIMEOUT, "recorder matched to the controller")
    sim = graph.simulator(mode="realtime", rate=rate, duration=100.0, publish_markers=False)
    graph.spin_until(lambda: controller.steps > 0, TIMEOUT, "the first control step")
    step0, steps0, t0 = sim.step, controller.steps, time.monotonic()
    graph.spin_for(seconds)
    elapsed = time.monotonic() - t0
    sim_rate = (sim.step - step0) / elapsed
    control_rate = (controller.steps - steps0) / elapsed
    # latency at the recorder: receive time of joint_states stamp k to the receive time of
    # the controller's answer to k (diagnostics carry the stamp; the commands, published
    # just before them in the same callback, are matched by order when none was lost)
    state_at = {T.time_nanoseconds(m.header.stamp): t for m, t in
                zip(recorder.msgs[T.JOINT_STATES], recorder.received[T.JOINT_STATES])}
    stamps = [round(d["t"][0] * 1e9) for d in recorder.diagnostics()]
    to_diag = [(t - state_at[k]) / 1e6 for k, t in
               zip(stamps, recorder.received[T.CONTROLLER_DIAGNOSTICS]) if k in state_at]
    cmd_times = [recorder.received[T.command_topic(i)] for i in (1, 2)]
    to_cmd = [(max(t1, t2) - state_at[k]) / 1e6 for k, t1, t2 in zip(stamps, *cmd_times)
              if k in state_at] if len(cmd_times[0]) == len(cmd_times[1]) == len(stamps) else []
    e_o = recorder.diagnostics()[-1]["e_o"]
    print(f"\nrealtime at {rate:.0f} Hz for {elapsed:.2f} s: simulator {sim_rate:.0f} steps/s, "
          f"controller {control_rate:.0f} steps/s "
          f"({controller.steps / max(sim.step + 1, 1):.0%} of the states answered); "
          f"state -> command {percentiles(to_cmd)}; state -> diagnostics "
          f"{percentiles(to_diag)}; command timeouts {sim.command_timeouts}, dropped "
          f"{dict(controller.dropped)}, |e_o| at the end {np.linalg.norm(e_o):.4f}")
    assert controller.steps > steps0 and to_diag
    assert sim.error is None and sim.rejected_commands == 0
    assert not controller.dropped["malformed"] and not controller.dropped["out_of_order"]
