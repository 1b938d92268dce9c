"""The simulator node's other ROS-free decisions (coord_sim.run): the lock-step start and its
``waiting`` reports, the step after a foreign publisher, the real-time tick, the physics step,
the counters and the marker geometry, with a fake graph and a fake clock (integer ns)."""
import numpy as np
import pytest

from coord_sim.authority import CommandGate, Verdict
from coord_sim.commands import LockstepAnswers
from coord_sim.integrate import zoh_step
from coord_sim.params import build_chain, sim_params
from coord_sim.run import (WAITING_PERIOD_NS, Counters, Event, LockstepStart, RealtimeTick,
                           StartGraph, ignored, lockstep_offer, lockstep_torque, marker_points,
                           physics_step, rejected, setup_run, state_events, verdict_event)
from msg_config.node_params import SIMULATOR_NODE_PARAMS
from msg_config.schema import ParameterError, ParamSet

AUTH = "/controller"
CTRL, ROGUE = ("/", "controller"), ("/", "rogue")
MS = 1_000_000
HOLD = np.full((2, 3), -1.0)
COMMANDS = ["/arm1/effort_controller/commands", "/arm2/effort_controller/commands"]
SENSORS = ["/object/pose", "/object/twist", "/arm1/wrench", "/arm2/wrench", "/joint_states"]
AUTHORITY_TOPICS = ["/joint_states", "/arm1/wrench", "/arm2/wrench"]


class FakeGraph:
    """Graph data of a lock-step start: publisher counts per command topic, joint_states
    subscribers, (matched, shown) per output, and who subscribes to what; records the
    subscription queries."""

    def __init__(self):
        self.publishers = [1, 1]
        self.joint_subscribers = 1
        self.outputs = {t: (1, 1) for t in [*SENSORS, "/simulator/status"]}
        self.subscribed = {t: [AUTH] for t in AUTHORITY_TOPICS}
        self.queries: list[str] = []

    def subscribers(self, topic: str) -> list[str]:
        self.queries.append(topic)
        return self.subscribed[topic]

    def __call__(self) -> StartGraph:
        return StartGraph(list(zip(COMMANDS, self.publishers)), self.joint_subscribers,
                          [(t, *c) for t, c in self.outputs.items()], AUTHORITY_TOPICS,
                          self.subscribers)


def clean_gate(restart: bool = True) -> CommandGate:
    gate = CommandGate(2, AUTH, 200 * MS, restart)
    for i in (0, 1):
        gate.update(i, [CTRL], 1, 0)
    return gate


def test_lockstep_start_names_every_missing_condition_in_turn():
    graph, gate, start = FakeGraph(), clean_gate(), LockstepStart(AUTH, 2, 0.2)
    graph.publishers = [0, 1]
    graph.outputs["/object/pose"] = (0, 1)
    assert start.blockers(graph(), gate, 0) == [
        f"a publisher on {COMMANDS[0]}", "2 subscribers on joint_states",
        "the subscribers of /object/pose to match"]
    assert graph.queries == []            # the authority's subscriptions are asked last
    graph.publishers, graph.joint_subscribers = [1, 1], 2
    graph.outputs["/object/pose"] = (1, 1)
    graph.subscribed["/arm2/wrench"] = ["/recorder"]
    assert start.blockers(graph(), gate, 0) == [f"{AUTH} to subscribe to /arm2/wrench"]
    assert graph.queries == AUTHORITY_TOPICS
    graph.subscribed["/arm2/wrench"] = ["/recorder", AUTH]
    assert start.poll(graph(), gate, 0) == (True, None)


def test_lockstep_start_waits_for_a_foreign_publisher_then_the_quiet_time():
    graph, gate, start = FakeGraph(), clean_gate(), LockstepStart(AUTH, 1, 0.2)
    gate.update(0, [CTRL, ROGUE], 2, 0)
    graph.publishers = [2, 1]
    go, event = start.poll(graph(), gate, 10 * MS)
    assert not go and event.name == "waiting" and event.level == "warning"
    assert event.fields["waiting_for"] == ("the foreign publishers to leave (arm 1: /rogue)",)
    assert "/rogue" in event.text
    gate.update(0, [CTRL], 1, 100 * MS)          # gone: quiet until 300 ms
    graph.publishers = [1, 1]
    assert start.blockers(graph(), gate, 299 * MS) == ["0.2 s of silence on the command topics"]
    assert start.poll(graph(), gate, 300 * MS) == (True, None)


def test_waiting_is_reported_every_period_and_says_what_is_missing():
    graph, gate, start = FakeGraph(), clean_gate(), LockstepStart(AUTH, 2, 0.2)
    t0 = 5 * MS
    go, first = start.poll(graph(), gate, t0)
    assert not go and first.level == "info" and not first.throttle
    assert first.fields == {"waiting_for": ("2 subscribers on joint_states",)}
    assert first.text == "lock-step start waits for 2 subscribers on joint_states"
    assert start.poll(graph(), gate, t0 + WAITING_PERIOD_NS - 1) == (False, None)
    go, second = start.poll(graph(), gate, t0 + WAITING_PERIOD_NS)
    assert not go and second == first
    assert start.poll(graph(), gate, t0 + WAITING_PERIOD_NS + 1) == (False, None)


def test_a_lockstep_command_answers_the_state_or_is_ignored():
    answers, a = LockstepAnswers(2), np.full(3, 1.0)
    assert lockstep_offer(answers, 0, a, -1, False) == ignored(0)     # before state 0
    assert lockstep_offer(answers, 0, a, 0, False) is None
    assert lockstep_offer(answers, 0, a, 0, False) == ignored(0)      # a second answer
    assert lockstep_offer(answers, 1, a, 0, True) == ignored(1)       # after the end
    assert lockstep_offer(answers, 1, a, 0, False) is None


def test_lockstep_step_waits_for_the_gate_and_reports_how_it_resumes():
    gate, answers = clean_gate(), LockstepAnswers(2)
    answers.offer(0, np.full(3, 1.0))
    answers.offer(1, np.full(3, 2.0))
    tau, events = lockstep_torque(answers, gate, 1 * MS, 7, lambda: HOLD)
    assert np.array_equal(tau, [[1.0] * 3, [2.0] * 3]) and events == []   # no rogue: silent
    gate.update(0, [CTRL, ROGUE], 2, 2 * MS)
    answers.offer(1, np.full(3, 2.0))
    assert lockstep_torque(answers, gate, 3 * MS, 8, lambda: HOLD) == (None, [])   # held
    gate.update(0, [CTRL], 1, 10 * MS)
    assert lockstep_torque(answers, gate, 209 * MS, 8, lambda: HOLD) == (None, [])  # quiet
    tau, (event,) = lockstep_torque(answers, gate, 210 * MS, 8, lambda: HOLD)
    assert tau is HOLD and event.name == "resumed" and event.fields == {"hold": True}
    assert event.text == ("lock-step resumes: the step from state 8 with the safe hold "
                          "(answers of arms [1] may have been dropped)")
    answers.offer(0, np.full(3, 3.0))            # the tainted arm answered after all
    answers.offer(1, np.full(3, 4.0))
    tau, (event,) = lockstep_torque(answers, gate, 211 * MS, 9, lambda: HOLD)
    assert event.fields == {"hold": False} and "the answers of every arm" in event.text
    gate.tainted.clear()                         # (the node clears it with the next state)
    answers.offer(0, np.full(3, 3.0))
    answers.offer(1, np.full(3, 4.0))
    assert lockstep_torque(answers, gate, 212 * MS, 10, lambda: HOLD)[1] == []


def torques(tick: RealtimeTick, gate: CommandGate, now: int) -> tuple[np.ndarray, list[str]]:
    tau, events = tick.tick(gate, now, lambda: HOLD)
    return tau, [e.name for e in events]


def test_realtime_holds_until_commanded_then_times_out_per_arm():
    gate, tick = clean_gate(restart=False), RealtimeTick(2, AUTH, 0.1)
    assert tick.holding() == Event("holding", f"holding the object until every arm is "
                                   f"commanded by {AUTH}", fields={"reason": "no_command_yet"})
    a, b = np.full(3, 1.0), np.full(3, 2.0)
    assert np.array_equal(torques(tick, gate, 0)[0], HOLD)
    tick.latest.receive(0, a, 1 * MS)
    assert torques(tick, gate, 2 * MS) == (pytest.approx(HOLD), [])       # arm 2: none yet
    tick.latest.receive(1, b, 3 * MS)
    tau, names = torques(tick, gate, 4 * MS)
    assert names == ["commanded"] and np.array_equal(tau, [a, b])
    tick.latest.receive(1, b, 50 * MS)
    tau, events = tick.tick(gate, 102 * MS, lambda: HOLD)
    assert [(e.name, e.fields, e.level, e.throttle) for e in events] == [
        ("command_timeout", {"arm": 1}, "warning", True)]
    assert events[0].text == "arm 1: no command for 0.1 s, holding"
    assert np.array_equal(tau, [HOLD[0], b])
    assert [e.fields["arm"] for e in tick.tick(gate, 151 * MS, lambda: HOLD)[1]] == [2]


def test_realtime_rogue_mid_run_holds_forgets_and_resumes_after_the_quiet_time():
    gate, tick = clean_gate(restart=False), RealtimeTick(2, AUTH, 1.0)   # nothing goes stale
    c = np.ones((2, 3))
    for i in (0, 1):
        tick.latest.receive(i, c[i], 0)
    assert torques(tick, gate, 1 * MS)[1] == ["commanded"]
    gate.update(0, [CTRL, ROGUE], 2, 2 * MS)
    tau, names = torques(tick, gate, 3 * MS)
    assert np.array_equal(tau, HOLD) and names == []      # held: no timeouts counted
    tick.latest.receive(1, c[1], 4 * MS)                  # a clean arm's command: not applied
    assert np.array_equal(torques(tick, gate, 5 * MS)[0], HOLD)
    gate.update(0, [CTRL], 1, 10 * MS)
    assert torques(tick, gate, 209 * MS) == (pytest.approx(HOLD), [])
    tau, names = torques(tick, gate, 210 * MS)
    assert names == ["resumed"] and np.array_equal(tau, [HOLD[0], c[1]])   # arm 1 forgotten
    tick.latest.receive(0, c[0], 211 * MS)
    assert torques(tick, gate, 212 * MS) == (pytest.approx(c), [])


def test_realtime_rogue_before_the_start_delays_commanded_until_it_left():
    gate, tick = clean_gate(restart=False), RealtimeTick(2, AUTH, 0.1)
    gate.update(0, [CTRL, ROGUE], 2, 0)
    assert torques(tick, gate, 1 * MS) == (pytest.approx(HOLD), [])
    for now in (2 * MS, 3 * MS):
        for i in (0, 1):
            tick.latest.receive(i, np.ones(3), now)
        assert torques(tick, gate, now)[1] == []
    gate.update(0, [CTRL], 1, 5 * MS)
    for i in (0, 1):
        tick.latest.receive(i, np.ones(3), 205 * MS)
    assert torques(tick, gate, 205 * MS)[1] == ["resumed", "commanded"]


def test_counters_count_their_events_and_go_with_every_event():
    counters = Counters()
    for event in (rejected(0, "length 2, expected 3"), ignored(1), ignored(0),
                  Event("command_timeout", "t", fields={"arm": 2}), Event("waiting", "w")):
        counters.count(event)
    counters.foreign_commands += 3
    assert counters.fields(4, 1e-3, 5) == dict(
        step=4, t=4e-3, rejected_commands=1, ignored_commands=2, command_timeouts=1,
        foreign_commands=3, limited_torques=5)
    assert rejected(0, "bad").text == "arm 1: rejected command: bad"
    assert ignored(1) == Event("command_ignored", "arm 2: command ignored (no state awaits it)",
                               "warning", True, {"arm": 2})


def test_verdict_events_name_the_topic_and_the_publishers():
    topic = COMMANDS[0]
    foreign = verdict_event(topic, AUTH, Verdict(("/rogue",), 1))
    assert foreign.name == "foreign_publisher" and foreign.level == "error"
    assert foreign.fields == {"topic": topic, "nodes": ("/rogue",), "unidentified": 1}
    assert "/rogue, 1 unidentified" in foreign.text
    gone = verdict_event(topic, AUTH, Verdict())
    assert gone == Event("foreign_publisher_gone", f"only {AUTH} publishes on {topic} again",
                         fields={"topic": topic})


def test_marker_points_run_through_base_joints_and_grasp():
    p = sim_params()
    chain = build_chain(p)
    s = chain.state(p.initial_pose, np.zeros(3))
    arms, grasps = marker_points(chain, s)
    assert np.allclose(grasps, chain.obj.grasp_poses(s.x_o)[:, :2], rtol=0, atol=0)
    for arm, q, points, grasp in zip(chain.arms, s.q, arms, grasps):
        assert points.shape == (arm.n + 1, 2) and np.array_equal(points[0], arm.base)
        assert np.allclose(np.linalg.norm(np.diff(points, axis=0), axis=1), arm.lengths,
                           rtol=0, atol=1e-12)
        assert np.allclose(points[-1], arm.forward_kinematics(q)[:2], rtol=0, atol=1e-12)
        assert np.allclose(points[-1], grasp, rtol=0, atol=1e-12)


def settings(**overrides):
    return ParamSet(SIMULATOR_NODE_PARAMS, overrides)


def test_setup_run_gives_state_0_and_names_a_bad_parameter():
    p = sim_params({"duration": 0.0125})
    run = setup_run(p, settings(), "/pair")
    s0 = run.chain.state(p.initial_pose, p.initial_velocity)
    assert run.authority == "/pair/controller" and run.steps == 12
    assert np.array_equal(run.state.q, s0.q)
    assert np.array_equal(run.wrenches, run.chain.forward_dynamics(s0, np.zeros((2, 3))).F_e)
    assert np.array_equal(run.limits.torque_limit, np.full((2, 3), 600.0))
    with pytest.raises(ParameterError, match="no valid initial state.*out of reach"):
        setup_run(sim_params({"initial_pose": [3.0, 3.0, 0.0]}), settings(), "/")
    with pytest.raises(ParameterError, match="command_authority"):
        setup_run(p, settings(command_authority="a b"), "/")
    with pytest.raises(ParameterError, match="actuator_rate_limit: 2 values"):
        setup_run(p, settings(actuator_rate_limit=[1.0, 2.0]), "/")


def test_physics_step_limits_the_torque_and_ends_the_run_when_the_physics_fails():
    p = sim_params()
    run = setup_run(p, settings(actuator_torque_limit=[100.0]), "/")
    tau = np.full((2, 3), 50.0)
    out, applied, events = physics_step(run, run.state, tau, 0, 1e-3)
    assert applied is not tau and np.array_equal(applied, tau) and events == []
    assert np.array_equal(out.state.x_o, zoh_step(run.chain, run.state.x_o, run.state.dx_o,
                                                  tau, 1e-3).state.x_o)
    out, applied, (event,) = physics_step(run, out.state, np.full((2, 3), 105.0), 1, 1e-3)
    assert event.name == "torque_limited" and event.throttle and not event.ends
    assert event.text == "6 torque elements limited to the actuator limits in the step from state 1"
    assert np.array_equal(applied, np.full((2, 3), 100.0))
    applied = physics_step(run, out.state, np.full((2, 3), -100.0), 2, 1e-3)[1]
    assert np.array_equal(applied, np.full((2, 3), 40.0))        # 60000 N m/s over 1 ms
    state, k = out.state, 3
    unlimited = setup_run(p, settings(actuator_torque_limit=[0.0], actuator_rate_limit=[0.0]), "/")
    while (result := physics_step(unlimited, state, np.full((2, 3), 2e3), k, 1e-3))[0]:
        state, k = result[0].state, k + 1
    out, _, (event,) = result
    assert out is None and event.ends and event.name == "error" and event.level == "error"
    assert event.text.startswith(f"physics failed in the step from t = {k * 1e-3:.6g} s: ")


def test_state_events_start_and_end_the_run():
    run = setup_run(sim_params({"duration": 0.003}), settings(), "/")
    assert [e.name for e in state_events(0, run, "lockstep", 1e-3)] == ["started"]
    assert state_events(0, run, "lockstep", 1e-3)[0].text == \
        "lockstep run of 3 steps of 0.001 s with 2 arms"
    assert state_events(2, run, "lockstep", 1e-3) == []
    (done,) = state_events(3, run, "lockstep", 1e-3)
    assert done.ends and done.text == "run complete at t = 0.003 s"
    empty = setup_run(sim_params({"duration": 0.0}), settings(), "/")
    assert [e.name for e in state_events(0, empty, "realtime", 1e-3)] == ["started", "done"]
