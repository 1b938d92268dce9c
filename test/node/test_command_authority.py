"""Command authority in a real graph: a rogue node publishing plausible torques
([80, 30, 5] N m, what ``ros2 topic pub -r 100`` sent in the field) or absurd ones (1e6 N m)
on arm 1's command topic, before the start and joining mid-run, with the controller running,
in lock-step and in real time (100 Hz, so a loaded 2-core machine keeps up).

The simulator names the rogue on ``simulator/status``, never applies its torques, holds the
chain (the object does not move more than the hold lets it: zero from rest, see
test_authority.py) and returns control to the controller once the rogue left."""
import numpy as np
import pytest
from rclpy.node import Node

from coord_nn_control.closed_loop import run_sampled
from coord_nn_control.controller import build_controller
from coord_nn_control.params import controller_params
from coord_sim.hold import hold_torque
from msg_config import topics as T

from probes import CHAIN, NAMES, SIM, TIMEOUT, Recorder, StatusLog

M = 2
#: The controller holds the object where it starts (a still reference), with watchdog and QoS
#: settings for a Python graph on a loaded machine (as test_process_faults.py).
STILL = dict(trajectory_amplitude=[0.0] * 3, trajectory_offset=list(SIM.initial_pose))
CONTROLLER = dict(stale_timeout=0.1, fault_timeout=0.5, state_deadline=0.1, **STILL)
REALTIME = dict(mode="realtime", rate=100.0, duration=600.0, state_deadline=0.1,
                command_timeout=0.2, publish_markers=False)
PLAUSIBLE, ABSURD = [80.0, 30.0, 5.0], [1e6] * 3
#: How far the controller lets the object wander from its start while it holds it still (its
#: G^_M error over its gains: millimetres; the rogue moved it 5.5 cm in the field).
CONTROLLER_SAG = 0.01
ROGUE_TOPIC = "/" + T.command_topic(1)


class Rogue(Node):
    """Publishes ``torque`` on arm 1's command topic at 100 Hz."""

    def __init__(self, context, torque):
        super().__init__("rogue", context=context)
        pub = self.create_publisher(T.COMMAND_TYPE, T.command_topic(1), T.COMMAND_QOS)
        self.create_timer(0.01, lambda: pub.publish(T.command_msg(torque)))


def leave(graph, node) -> None:
    """``node`` leaves the graph (destroyed now, not at the end of the test)."""
    graph.executor.remove_node(node)
    graph.nodes.remove(node)
    node.destroy_node()


class Watch:
    """The simulator's status events and states."""

    def __init__(self, graph):
        self.graph = graph
        self.status = graph.add(StatusLog(graph.context, (T.SIMULATOR_STATUS,)))
        self.rec = graph.add(Recorder(graph.context, "watch", [
            (T.POSE_TYPE, T.OBJECT_POSE), (T.JOINT_STATE_TYPE, T.JOINT_STATES)]))

    def events(self, event: str) -> list[dict]:
        return self.status.named(event)

    def wait(self, event: str, count: int = 1) -> dict:
        self.graph.spin_until(lambda: len(self.events(event)) >= count, TIMEOUT, event)
        return self.events(event)[count - 1]

    def poses(self, since: int = 0) -> np.ndarray:
        return np.array([T.pose_array(m) for m in self.rec.msgs[T.OBJECT_POSE][since:]])

    def count(self) -> int:
        return self.rec.count(T.OBJECT_POSE)

    def efforts(self) -> np.ndarray:
        """(k, m, n) applied torques of every state received."""
        return np.array([T.joint_state_arrays(m, NAMES)[2]
                         for m in self.rec.msgs[T.JOINT_STATES]])


def assert_names_rogue(event: dict) -> None:
    assert event["topic"] == ROGUE_TOPIC and event["nodes"] == ["/rogue"]


def assert_never_applied(watch: Watch, torque) -> None:
    applied = watch.efforts()[:, 0]
    rogue = np.clip(torque, -600.0, 600.0)              # what the actuator limits leave of it
    assert not np.any(np.all(np.isclose(applied, rogue, rtol=0, atol=1e-6), axis=1))


def offline_poses(duration: float) -> np.ndarray:
    ctrl, _ = build_controller(controller_params(STILL), SIM)
    return run_sampled(CHAIN, ctrl, SIM.initial_pose, SIM.initial_velocity,
                       duration).arrays()["x_o"]


def test_lockstep_start_waits_for_a_rogue_to_leave_then_runs_as_offline(
        graph, cached_controller_build):
    watch = Watch(graph)
    rogue = graph.add(Rogue(graph.context, PLAUSIBLE))
    graph.controller(**CONTROLLER)
    sim = graph.simulator(duration=0.1, resume_quiet=0.1)
    assert_names_rogue(watch.wait("foreign_publisher"))
    first = watch.wait("waiting")
    second = watch.wait("waiting", 2)       # every 2 s, saying what it waits for
    assert "/rogue" in first["message"] and second["waiting_for"] == first["waiting_for"]
    assert any("foreign publishers" in w and "/rogue" in w for w in first["waiting_for"])
    assert sim.step == -1 and sim.foreign_commands > 10    # heard, never applied
    leave(graph, rogue)
    assert watch.wait("foreign_publisher_gone")["topic"] == ROGUE_TOPIC
    graph.spin_until(lambda: sim.done, TIMEOUT, "the run")
    graph.spin_until(lambda: watch.count() == sim.steps + 1, TIMEOUT, "every state")
    assert sim.error is None and sim.limited_torques == 0
    graph.spin_until(lambda: sim.ignored_commands == M, TIMEOUT, "the answer to the last state")
    # the run is the run without a rogue: the offline loop, state for state
    offline = offline_poses(sim.steps * sim.dt)
    np.testing.assert_allclose(watch.poses(), offline, rtol=0, atol=1e-9)


@pytest.mark.parametrize("torque", [PLAUSIBLE, ABSURD], ids=["plausible", "absurd"])
def test_lockstep_stands_still_while_a_rogue_publishes_mid_run(
        graph, cached_controller_build, torque):
    watch = Watch(graph)
    graph.controller(**CONTROLLER)
    sim = graph.simulator(duration=0.3, resume_quiet=0.1)
    graph.spin_until(lambda: sim.step >= 100, TIMEOUT, "100 steps")
    rogue = graph.add(Rogue(graph.context, torque))
    assert_names_rogue(watch.wait("foreign_publisher"))
    k, state = sim.step, sim.state
    graph.spin_for(0.5)
    graph.spin_until(lambda: sim.foreign_commands > 10, TIMEOUT, "the rogue's commands")
    assert sim.step == k and sim.state is state and sim.foreign_commands > 10   # time stands
    leave(graph, rogue)
    watch.wait("foreign_publisher_gone")
    resumed = watch.wait("resumed")
    graph.spin_until(lambda: sim.done, TIMEOUT, "the run")
    assert sim.error is None
    # the controller's later answers pair with their states: none was left over (only the
    # answer to the last state, which the simulator ignores)
    graph.spin_until(lambda: sim.ignored_commands >= M, TIMEOUT, "the answer to the last state")
    graph.spin_for(0.2)
    assert sim.ignored_commands == M and sim.rejected_commands == 0
    graph.spin_until(lambda: watch.count() == sim.steps + 1, TIMEOUT, "every state")
    poses, efforts = watch.poses(), watch.efforts()
    assert np.abs(poses[:, :2] - SIM.initial_pose[:2]).max() < CONTROLLER_SAG
    assert_never_applied(watch, torque)
    assert resumed["step"] == k
    if resumed["hold"]:             # an answer may have been dropped: the step is the hold
        assert np.array_equal(efforts[k + 1], hold_torque(CHAIN, state, sim.settings.hold_damping))


def start_realtime(graph, watch, rogue_torque=None, **values):
    """A real-time simulator (``REALTIME`` with ``values``; and a rogue first, if given);
    checks the hold until a controller commands: 1 s at rest to rounding, every arm held."""
    rogue = graph.add(Rogue(graph.context, rogue_torque)) if rogue_torque else None
    sim = graph.simulator(**{**REALTIME, **values})
    holding = watch.wait("holding")
    assert holding["reason"] == "no_command_yet" and holding["step"] == -1
    graph.spin_until(lambda: watch.count() >= 100, TIMEOUT, "1 s of the hold")
    assert np.abs(watch.poses() - SIM.initial_pose).max() < 1e-9
    # the hold of the state before (the object is at rest: the same to rounding)
    np.testing.assert_allclose(sim.tau, hold_torque(sim.chain, sim.state,
                                                    sim.settings.hold_damping), atol=1e-9)
    return sim, rogue


def test_realtime_holds_until_the_controller_commands(graph, cached_controller_build):
    watch = Watch(graph)
    # no command timeout while the controller commands: a timeout above a loaded machine's
    # pause between two answers (the timeout's own hold: test_simulator_node.py)
    sim, _ = start_realtime(graph, watch, command_timeout=2.0)
    assert not watch.events("commanded") and not watch.events("foreign_publisher")
    controller = graph.controller(**CONTROLLER)
    commanded = watch.wait("commanded")
    graph.spin_until(lambda: watch.count() > commanded["step"] + 50, TIMEOUT, "0.5 s of control")
    # the controller's commands are applied, not the hold
    k = commanded["step"] + 10
    efforts = watch.efforts()
    assert not np.allclose(efforts[k], efforts[commanded["step"] - 1], atol=1e-3)
    assert controller.steps > 50 and sim.error is None and sim.command_timeouts == 0
    assert np.abs(watch.poses()[:, :2] - SIM.initial_pose[:2]).max() < CONTROLLER_SAG


@pytest.mark.parametrize("torque", [PLAUSIBLE, ABSURD], ids=["plausible", "absurd"])
def test_realtime_holds_the_chain_while_a_rogue_joins_mid_run(
        graph, cached_controller_build, torque):
    watch = Watch(graph)
    sim, _ = start_realtime(graph, watch)
    graph.controller(**CONTROLLER)
    watch.wait("commanded")
    graph.spin_for(0.5)
    rogue = graph.add(Rogue(graph.context, torque))
    assert_names_rogue(watch.wait("foreign_publisher"))
    arrived = watch.count()
    graph.spin_until(lambda: watch.count() > arrived + 100, TIMEOUT, "1 s of the rogue")
    before = watch.poses(arrived - 50)
    speed = np.abs(np.diff(before[:50, :2], axis=0)).max() / sim.dt
    moved = np.abs(watch.poses(arrived)[:, :2] - before[50, :2]).max()
    # the hold brakes x_o'' = -d x_o': at most v / d beyond the pose at the rogue's arrival
    print(f"\nrogue {torque[0]:g} N m mid-run: object at {speed * 1e3:.2f} mm/s moved "
          f"{moved * 1e3:.3f} mm while held")
    assert moved < speed / sim.settings.hold_damping + 1e-4
    leave(graph, rogue)
    watch.wait("foreign_publisher_gone")
    resumed = watch.wait("resumed")
    graph.spin_until(lambda: watch.count() > resumed["step"] + 50, TIMEOUT, "0.5 s of control")
    assert sim.error is None and sim.foreign_commands > 10
    assert_never_applied(watch, torque)
    efforts = watch.efforts()
    k = resumed["step"]
    assert not np.allclose(efforts[k + 10], efforts[k - 1], atol=1e-3)   # control is back


def test_realtime_rogue_before_the_start_keeps_the_hold_until_it_leaves(
        graph, cached_controller_build):
    watch = Watch(graph)
    sim, rogue = start_realtime(graph, watch, ABSURD)
    assert_names_rogue(watch.events("foreign_publisher")[0])
    controller = graph.controller(**CONTROLLER)
    graph.spin_until(lambda: controller.steps > 50, TIMEOUT, "the controller answering")
    assert not watch.events("commanded")
    assert np.abs(watch.poses() - SIM.initial_pose).max() < 1e-9
    leave(graph, rogue)
    watch.wait("foreign_publisher_gone")
    watch.wait("resumed")
    commanded = watch.wait("commanded")
    graph.spin_until(lambda: watch.count() > commanded["step"] + 50, TIMEOUT, "0.5 s of control")
    assert sim.error is None and sim.limited_torques == 0
    assert_never_applied(watch, ABSURD)
    assert np.abs(watch.poses()[:, :2] - SIM.initial_pose[:2]).max() < CONTROLLER_SAG
