"""The reference topics through an in-process graph with the real simulator in lock step:
``object/target`` and ``object/trajectory`` switch the controller's reference, ``~/hold`` and
the ``reference_source`` parameter switch explicitly, and ``controller/status`` reports
reference_started / reference_done / target_reached / reference_rejected."""
import math

import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from std_srvs.srv import Trigger

from msg_config import topics as T

from conftest import Graph
from probes import TIMEOUT, Recorder, StatusLog, call

DT = 1e-3
START = np.array([-0.30, 0.55, -0.06])          # the simulator's initial_pose


def pose_msg(pose) -> object:
    msg = T.TARGET_TYPE()
    msg.header.frame_id = T.WORLD_FRAME
    msg.pose.position.x, msg.pose.position.y = float(pose[0]), float(pose[1])
    msg.pose.orientation.z, msg.pose.orientation.w = math.sin(pose[2] / 2), math.cos(pose[2] / 2)
    return msg


class Run:
    """Controller + simulator (lock step, ``duration`` s) + recorder + status log, with a
    publisher on each reference topic; nothing runs until :meth:`start`."""

    def __init__(self, duration: float, **controller_values):
        self.g = g = Graph()
        self.controller = g.controller(**controller_values)
        self.recorder = g.add(Recorder(g.context))
        self.status = g.add(StatusLog(g.context))
        self.probe = probe = g.add(type(self.recorder).__bases__[0]("reference_probe",
                                                                     context=g.context))
        self.target_pub = probe.create_publisher(T.TARGET_TYPE, T.OBJECT_TARGET, T.STATE_QOS)
        self.trajectory_pub = probe.create_publisher(T.TRAJECTORY_TYPE, T.OBJECT_TRAJECTORY,
                                                     T.STATE_QOS)
        g.spin_until(lambda: self.recorder.hears_controller()
                     and self.target_pub.get_subscription_count() == 1
                     and self.trajectory_pub.get_subscription_count() == 1, TIMEOUT,
                     "probes matched to the controller")
        self.duration = duration

    def start(self) -> None:
        self.sim = self.g.simulator(duration=self.duration)
        self.g.spin_until(lambda: self.recorder.count(T.JOINT_STATES) > 0, TIMEOUT, "state 0")

    def until(self, t: float) -> None:
        """Spin until the controller's diagnostics reach measurement time ``t``."""
        diags = self.recorder.msgs[T.CONTROLLER_DIAGNOSTICS]
        self.g.spin_until(lambda: diags and T.diagnostics_arrays(diags[-1])["t"][0] >= t,
                          TIMEOUT,
            f"t = {t} (controller: {self.controller.counters()}, simulator steps "
            f"{getattr(self, 'sim', None) and self.sim.steps})")

    def finish(self) -> None:
        self.g.spin_until(lambda: self.sim.done, TIMEOUT, "the end of the run")
        self.g.spin_for(0.1)
        self.g.close()
        self.g.assert_clean_shutdown()

    def diagnostics(self) -> list[dict]:
        return self.recorder.diagnostics()

    def series(self, key: str) -> tuple[np.ndarray, np.ndarray]:
        d = self.diagnostics()
        return np.array([x["t"][0] for x in d]), np.array([x[key] for x in d])

    def poses(self) -> np.ndarray:
        return np.array([T.pose_array(m) for m in self.recorder.msgs[T.OBJECT_POSE]])

    def events(self, name: str) -> list[dict]:
        return self.status.named(name)


@pytest.fixture
def run(cached_controller_build):
    runs = []

    def make(duration: float, **values) -> Run:
        runs.append(Run(duration, **values))
        return runs[-1]
    yield make
    for r in runs:
        if not r.g.closed:
            r.g.close()


def test_target_reached(run):
    target = START + [0.05, 0.04, 0.05]
    r = run(1.5)
    r.target_pub.publish(pose_msg(target))      # before state 0: applied at the first step
    r.g.spin_for(0.05)
    r.start()
    r.finish()
    assert len(r.events("ready")) == 1          # the start handshake, once
    reached = r.events("target_reached")
    assert len(reached) == 1 and np.allclose(reached[0]["target"], target)
    assert [e["source"] for e in r.events("reference_started")][0] == "target"
    x = r.poses()[-1]
    print(f"\ntarget: final error {np.abs(x - target)}")
    assert math.hypot(*(x - target)[:2]) <= 0.002 and abs(x[2] - target[2]) <= 0.01
    _, x_od = r.series("x_od")
    assert np.allclose(x_od[-1], target, atol=1e-9)


def test_three_waypoint_trajectory_tracked(run):
    times = [0.6, 1.2, 1.8]
    poses = START + np.array([[0.03, 0.02, 0.03], [0.05, 0.05, 0.06], [0.02, 0.06, 0.06]])
    r = run(2.0)
    r.trajectory_pub.publish(T.trajectory_msg(times, poses))
    r.g.spin_for(0.05)
    r.start()
    r.finish()
    assert r.events("reference_started")[0]["source"] == "trajectory"
    assert len(r.events("reference_done")) == 1
    t, x_od = r.series("x_od")
    x = r.poses()[:len(t)]
    for tk, pk in zip(times, poses):              # the reference passes the waypoints
        k = int(np.argmin(np.abs(t - tk)))
        assert np.allclose(x_od[k], pk, atol=2e-3)
    err = np.abs(x - x_od)
    print(f"\ntrajectory: max tracking error {err.max(axis=0)} (x, y, theta)")
    assert err[:, :2].max() < 0.01 and err[:, 2].max() < 0.02


def test_unreachable_target_rejected(run):
    r = run(0.6)
    r.start()
    r.until(0.2)
    r.target_pub.publish(pose_msg([2.0, 0.75, 0.0]))
    r.finish()
    rejected = r.events("reference_rejected")
    assert len(rejected) == 1 and rejected[0]["source"] == "target"
    assert rejected[0]["reason"], rejected[0]
    assert not [e for e in r.events("reference_started") if e["source"] == "target"]
    # the paper reference runs on: x_od follows the sinusoid to the end
    p = r.controller.controller.params
    t, x_od = r.series("x_od")
    paper = np.asarray(p.trajectory_offset) + np.asarray(p.trajectory_amplitude) * np.cos(
        np.outer(t, p.trajectory_omega) + np.asarray(p.trajectory_phase))
    late = t > 0.4                               # past the measured-start blend
    assert np.abs(x_od[late] - paper[late]).max() < 1e-9


def test_new_target_mid_approach_is_bumpless(run):
    r = run(1.2)
    r.target_pub.publish(pose_msg(START + [0.06, 0.0, 0.0]))
    r.g.spin_for(0.05)
    r.start()
    r.until(0.15)
    r.target_pub.publish(pose_msg(START + [0.0, 0.06, 0.05]))
    r.finish()
    assert len([e for e in r.events("reference_started") if e["source"] == "target"]) == 2
    t, x_od = r.series("x_od")
    v = np.diff(x_od, axis=0) / DT
    a = np.diff(v, axis=0) / DT
    print(f"\nbumpless: max |dx_od| per step {np.abs(np.diff(x_od, axis=0)).max(axis=0)}, "
          f"max |finite-difference acceleration| {np.abs(a).max(axis=0)}")
    assert np.abs(np.diff(x_od, axis=0)).max() < 1.2 * DT * 1.01     # within the speed limit
    assert np.abs(a[:, :2]).max() < 4.0 * 1.05 and np.abs(a[:, 2]).max() < 2.0 * 1.05


def test_hold_service_and_reference_source_parameter(run):
    r = run(1.2)
    hold = r.probe.create_client(Trigger, "/controller/hold")
    params = AsyncParameterClient(r.probe, "controller")
    r.g.spin_until(hold.service_is_ready, TIMEOUT, "the hold service")
    r.g.spin_until(params.services_are_ready, TIMEOUT, "the parameter services")
    r.start()
    r.until(0.2)
    assert call(r.g, hold, "hold").success
    r.g.spin_until(lambda: [e for e in r.events("reference_done") if e["source"] == "hold"],
                   TIMEOUT, "the hold done")
    t_done = r.series("t")[0][-1]
    r.until(t_done + 0.1)
    t, x_od = r.series("x_od")
    held = x_od[t > t_done]
    print(f"\nhold: done by t = {t_done:.3f} s (requested at 0.2 s)")
    assert len(held) >= 100 and np.ptp(held, axis=0).max() < 1e-12   # standing still
    result = r.g.wait_future(params.set_parameters(
        [Parameter("reference_source", value="paper")]), TIMEOUT, "set reference_source")
    assert result.results[0].successful
    r.finish()
    sources = [e["source"] for e in r.events("reference_started")]
    assert sources[-2:] == ["hold", "paper"]
    t, x_od = r.series("x_od")
    assert np.ptp(x_od[t > 1.1], axis=0).max() > 1e-3   # moving again
