"""The simulator node's run without ROS (coord_sim.session): a planar run of three steps in
lock-step and in real time, on a fake clock (integer ns) and a fake graph, what the node
would publish recorded: the events in order, the states published and the torque held into
each."""
import numpy as np
import pytest

from coord_sim.backend import open_backend
from coord_sim.integrate import zoh_step
from coord_sim.params import sim_params
from coord_sim.run import Event, StartGraph
from coord_sim.scenario import scenario_params
from coord_sim.session import SimulatorSession
from msg_config.node_params import SIMULATOR_NODE_PARAMS
from msg_config.schema import ParamSet

MS = 1_000_000
AUTH = ("/", "controller")
COMMANDS = ["/arm1/effort_controller/commands", "/arm2/effort_controller/commands"]
TAU = np.array([[1.0, 2.0, 3.0], [-1.0, -2.0, -3.0]])


class Node:
    """What the node would publish: the events, and per state its step and the torque."""

    def __init__(self):
        self.events, self.states, self.stops = [], [], 0

    def names(self) -> list[str]:
        return [e.name for e in self.events]


def run(mode: str, **settings):
    s = ParamSet(SIMULATOR_NODE_PARAMS, {"mode": mode, **settings})
    p = sim_params({"duration": 0.003})
    node = Node()
    ses = SimulatorSession(open_backend(p, scenario_params(), s, "/"), s, p.time_step,
                           node.events.append, lambda: node.states.append(
                               (ses.step, ses.tau.copy())), lambda: setattr(
                               node, "stops", node.stops + 1))
    for i in (0, 1):
        ses.gate.update(i, [AUTH], 1, 0)
    return ses, node, p


def graph(publishers=(1, 1)) -> StartGraph:
    return StartGraph(list(zip(COMMANDS, publishers)), 1, [], [], lambda topic: [])


def step_both(ses, now):
    for i in (0, 1):
        assert ses.admit(i, now)
        ses.command(i, TAU[i], now)


def test_a_lockstep_run_starts_on_its_graph_steps_on_answers_and_ends():
    ses, node, p = run("lockstep")
    ses.begin()
    assert node.names() == ["configured"] and node.states == [] and ses.step == -1
    assert node.events[0].fields["mode"] == "lockstep" and node.events[0].fields["steps"] == 3
    ses.watch(lambda: graph((1, 0)), 1 * MS)
    assert node.names()[-1] == "waiting" and node.states == []
    assert node.events[-1].fields["waiting_for"] == (f"a publisher on {COMMANDS[1]}",)
    ses.watch(graph, 2 * MS)
    assert node.names()[-1] == "started" and [k for k, _ in node.states] == [0]
    state0 = ses.backend.state
    ses.command(0, TAU[0], 3 * MS)
    ses.command(0, TAU[0], 3 * MS)                      # a second answer to state 0
    assert node.names()[-1] == "command_ignored" and ses.counters.ignored_commands == 1
    ses.command(1, TAU[1], 4 * MS)
    assert [k for k, _ in node.states] == [0, 1] and np.array_equal(node.states[1][1], TAU)
    out = zoh_step(ses.backend.chain, state0.x_o, state0.dx_o, TAU, p.time_step)
    assert np.array_equal(ses.backend.state.x_o, out.state.x_o)
    step_both(ses, 5 * MS)
    step_both(ses, 6 * MS)
    assert ses.step == 3 and ses.done and ses.error is None and node.stops == 1
    assert node.names()[-1] == "done" and node.events[-1].text == "run complete at t = 0.003 s"
    ses.command(0, TAU[0], 7 * MS)                      # after the end: ignored
    assert ses.step == 3 and ses.counters.ignored_commands == 2


def test_a_foreign_publisher_is_not_admitted_and_the_lockstep_step_waits_for_quiet():
    ses, node, _ = run("lockstep", resume_quiet=0.1)
    ses.begin()
    ses.watch(graph, 0)
    hold = ses.backend.hold(ses.settings.hold_damping)          # at state 0
    assert ses.gate.update(1, [AUTH, ("/", "rogue")], 2, 1 * MS) is not None
    assert not ses.admit(1, 2 * MS) and ses.counters.foreign_commands == 1
    ses.command(0, TAU[0], 3 * MS)
    assert ses.gate.update(1, [AUTH], 1, 4 * MS) is not None       # the rogue left
    ses.watch(graph, 50 * MS)                                      # still quiet time
    assert ses.step == 0
    ses.watch(graph, 110 * MS)
    assert ses.step == 1 and node.names()[-1] == "resumed"
    assert node.events[-1].fields == {"hold": True}                # arm 2's answer lost
    assert node.events[-1].text == "lock-step resumes: the step from state 0 with the safe " \
        "hold (answers of arms [2] may have been dropped)"
    assert np.array_equal(node.states[-1][1], hold) and np.abs(hold).max() > 20.0


def test_a_realtime_run_holds_until_commanded_then_applies_the_latest_commands():
    ses, node, _ = run("realtime", command_timeout=0.01)
    ses.begin()
    assert node.names() == ["configured", "holding", "started"] and ses.step == 0
    hold = ses.backend.hold(ses.settings.hold_damping)
    ses.tick(1 * MS)
    assert ses.step == 1 and np.array_equal(node.states[-1][1], hold)
    step_both(ses, 2 * MS)
    ses.tick(2 * MS)
    assert node.names() == ["configured", "holding", "started", "commanded"]
    assert np.array_equal(node.states[-1][1], TAU)
    ses.tick(20 * MS)                                   # no command for 18 ms: held per arm
    assert [e.fields for e in node.events if e.name == "command_timeout"] == [
        {"arm": 1}, {"arm": 2}] and ses.counters.command_timeouts == 2
    assert ses.done and node.names()[-1] == "done" and node.stops == 1


class FailingBackend:
    """A backend whose physics fails in the first step."""

    m, n, steps, authority = 2, 3, 10, "/controller"
    chain = type("Chain", (), {"m": 2})()

    def hold(self, damping):
        return np.zeros((2, 3))

    def advance(self, tau, step):
        return None, [Event("error", "physics failed", "error")]


def test_a_physics_error_ends_the_run_with_its_text():
    s = ParamSet(SIMULATOR_NODE_PARAMS, {"mode": "realtime"})
    node = Node()
    ses = SimulatorSession(FailingBackend(), s, 1e-3, node.events.append,
                           lambda: node.states.append(ses.step),
                           lambda: setattr(node, "stops", node.stops + 1))
    ses.begin()
    ses.tick(1 * MS)
    assert ses.done and ses.error == "physics failed" and node.stops == 1
    assert node.states == [0] and node.names()[-1] == "error"
