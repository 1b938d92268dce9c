"""The simulator's ROS-free decisions: command authority (coord_sim.authority), the torque of a
step (coord_sim.commands) and actuator limits (coord_sim.limits), with fake graph data and a
fake clock (the safe hold, coord_sim.hold, on the plant: test/loop/test_simulator_hold.py)."""
import numpy as np
import pytest

from coord_sim.authority import (UNKNOWN_NAME, UNKNOWN_NAMESPACE, CommandGate, Verdict, judge,
                                 resolve_authority)
from coord_sim.commands import LatestCommands, LockstepAnswers
from coord_sim.limits import ActuatorLimits, per_joint

AUTH = "/pair/controller"
CTRL = ("/pair", "controller")
ROGUE = ("/", "_ros2cli_1234")
UNKNOWN = (UNKNOWN_NAMESPACE, UNKNOWN_NAME)
MS = 1_000_000


@pytest.mark.parametrize("value, namespace, expected", [
    ("controller", "/", "/controller"),
    ("controller", "/pair", "/pair/controller"),
    ("/other/ctl", "/pair", "/other/ctl"),
    ("/ctl", "/pair", "/ctl"),
])
def test_authority_resolves_in_the_simulators_namespace(value, namespace, expected):
    assert resolve_authority(value, namespace) == expected


@pytest.mark.parametrize("value", ["", "/", "con troller", "1controller", "/pair/", "a//b"])
def test_invalid_authority_is_rejected_by_name(value):
    with pytest.raises(ValueError, match="command_authority"):
        resolve_authority(value, "/")


@pytest.mark.parametrize("publishers, matched, verdict", [
    ([], 0, Verdict()),                                  # no publisher yet: nothing foreign
    ([CTRL], 1, Verdict()),
    ([CTRL], 0, Verdict()),                              # in the graph, not matched yet
    ([CTRL, ROGUE], 2, Verdict(("/_ros2cli_1234",))),
    ([ROGUE], 1, Verdict(("/_ros2cli_1234",))),
    ([CTRL], 2, Verdict(unidentified=1)),                # matched before the graph names it
    ([], 1, Verdict(unidentified=1)),
    ([CTRL, UNKNOWN], 2, Verdict(unidentified=1)),       # in the graph without its node
    ([CTRL, UNKNOWN], 1, Verdict(unidentified=1)),
    ([CTRL, CTRL], 2, Verdict((AUTH,))),                 # a second node of the same name
    ([("/", "controller")], 1, Verdict(("/controller",))),   # same name, other namespace
    ([CTRL, ROGUE, ("/x", "y"), ROGUE], 4, Verdict(("/_ros2cli_1234", "/x/y"))),
])
def test_verdict_from_graph_and_match_count(publishers, matched, verdict):
    got = judge(AUTH, publishers, matched)
    assert got == verdict and got.clean == (verdict == Verdict())


def test_verdict_describes_who_publishes():
    assert Verdict(("/a", "/b"), 2).describe() == "/a, /b, 2 unidentified"
    assert Verdict().describe() == "none"


def test_gate_holds_every_topic_while_one_is_foreign_then_waits_a_quiet_time_realtime():
    gate = CommandGate(2, AUTH, 200 * MS, restart=False)
    assert not gate.stale(0, 0) and not gate.held(0)
    assert gate.stale(0, 1)                              # the count changed: judge again
    assert gate.update(0, [CTRL], 1, 0) is None          # clean, as before
    assert gate.message(0, 1 * MS) and not gate.tainted
    assert gate.update(0, [CTRL, ROGUE], 2, 10 * MS) == Verdict(("/_ros2cli_1234",))
    assert gate.stale(0, 2)                              # not clean: judged on every check
    assert gate.held(11 * MS) and gate.tainted == {0}
    assert not gate.message(0, 11 * MS) and gate.message(1, 11 * MS)
    assert gate.update(0, [CTRL, ROGUE], 2, 20 * MS) is None     # no change, no report
    assert gate.update(0, [CTRL], 1, 100 * MS) == Verdict()      # gone
    assert gate.held(299 * MS) and not gate.message(0, 299 * MS)
    assert not gate.held(300 * MS) and gate.message(0, 300 * MS)
    assert gate.foreign() == []


def test_gate_quiet_period_restarts_on_every_message_in_lockstep():
    gate = CommandGate(2, AUTH, 200 * MS, restart=True)
    gate.update(1, [], 1, 0)                             # an unidentified publisher
    assert gate.foreign() == ["arm 2: 1 unidentified"] and gate.held(0)
    assert not gate.message(1, 50 * MS)
    gate.update(1, [], 0, 100 * MS)                      # gone: quiet until 300 ms
    assert not gate.message(1, 250 * MS)                 # a straggler: quiet until 450 ms
    assert gate.held(400 * MS) and not gate.held(450 * MS)
    gate.tainted.clear()
    assert gate.message(1, 450 * MS) and not gate.tainted


def test_per_joint_limits_broadcast_and_zero_means_none():
    assert np.array_equal(per_joint([5.0], 2, 3, "x"), np.full((2, 3), 5.0))
    assert np.array_equal(per_joint([1.0, 2.0, 0.0], 2, 3, "x")[1], [1.0, 2.0, np.inf])
    assert np.array_equal(per_joint(list(range(1, 7)), 2, 3, "x")[1], [4.0, 5.0, 6.0])
    with pytest.raises(ValueError, match="lim: 2 values, expected 1, 3 or 6"):
        per_joint([1.0, 2.0], 2, 3, "lim")
    with pytest.raises(ValueError, match="lim: negative"):
        per_joint([-1.0], 2, 3, "lim")


def test_actuator_limits_clamp_torque_and_rate_and_count():
    limits = ActuatorLimits(np.full((1, 2), 100.0), np.full((1, 2), 1000.0), 1e-3)
    tau, changed = limits.apply(np.array([[1e6, -50.0]]))       # first: no rate limit
    assert np.array_equal(tau, [[100.0, -50.0]]) and changed == 1
    tau, changed = limits.apply(np.array([[0.0, -50.5]]))       # step 1 N m per 1 ms
    assert np.array_equal(tau, [[99.0, -50.5]]) and changed == 1
    inside = np.array([[98.5, -50.0]])
    tau, changed = limits.apply(inside)
    assert tau is not inside and np.array_equal(tau, inside) and changed == 0
    assert limits.limited == 2


def test_unlimited_actuators_pass_torques_bit_for_bit():
    limits = ActuatorLimits(per_joint([0.0], 2, 3, "a"), per_joint([0.0], 2, 3, "b"), 1e-3)
    rng = np.random.default_rng(1)
    for _ in range(3):
        tau = rng.normal(0.0, 1e3, (2, 3))
        assert np.array_equal(limits.apply(tau)[0], tau)
    assert limits.limited == 0


HOLD = np.full((2, 3), -1.0)


def test_lockstep_answers_pair_with_the_state_and_ignore_repeats():
    answers = LockstepAnswers(2)
    assert answers.offer(0, np.full(3, 1.0)) and not answers.offer(0, np.full(3, 9.0))
    assert answers.step_torque(set(), lambda: HOLD) == (None, False)
    assert answers.offer(1, np.full(3, 2.0))
    tau, held = answers.step_torque(set(), lambda: HOLD)
    assert not held and np.array_equal(tau, [[1.0] * 3, [2.0] * 3])
    assert answers.offer(0, np.full(3, 3.0))          # the next state's answers begin


def test_lockstep_step_after_a_foreign_publisher_is_the_hold_once_the_clean_arms_answered():
    answers = LockstepAnswers(2)
    assert answers.step_torque({0}, lambda: HOLD) == (None, False)   # arm 2 not answered
    answers.offer(1, np.full(3, 2.0))
    tau, held = answers.step_torque({0}, lambda: HOLD)
    assert held and tau is HOLD
    answers.offer(0, np.full(3, 1.0))                 # a tainted arm's answer that did come
    answers.offer(1, np.full(3, 2.0))
    tau, held = answers.step_torque({0}, lambda: HOLD)
    assert not held and np.array_equal(tau[0], [1.0] * 3)


def test_latest_commands_hold_until_every_arm_is_commanded_then_time_out():
    cmd = LatestCommands(2, 100 * MS)
    a, b = np.full(3, 1.0), np.full(3, 2.0)
    assert np.array_equal(cmd.step_torque(0, False, lambda: HOLD)[0], HOLD)
    cmd.receive(0, a, 1 * MS)
    tau, lapsed, first = cmd.step_torque(2 * MS, False, lambda: HOLD)
    assert np.array_equal(tau, HOLD) and not first and not cmd.commanded   # arm 2: none yet
    cmd.receive(1, b, 3 * MS)
    tau, lapsed, first = cmd.step_torque(4 * MS, False, lambda: HOLD)
    assert first and np.array_equal(tau, [a, b]) and lapsed == []
    tau, lapsed, first = cmd.step_torque(102 * MS, False, lambda: HOLD)
    assert not first and lapsed == [0] and np.array_equal(tau, [HOLD[0], b])
    tau, lapsed, _ = cmd.step_torque(200 * MS, True, lambda: HOLD)    # held: not counted
    assert lapsed == [] and np.array_equal(tau, HOLD)


def test_latest_commands_held_by_the_gate_and_forgotten():
    cmd = LatestCommands(2, 100 * MS)
    cmd.receive(0, np.ones(3), 0)
    cmd.receive(1, np.ones(3), 0)
    assert cmd.step_torque(1 * MS, False, lambda: HOLD)[2]
    assert np.array_equal(cmd.step_torque(2 * MS, True, lambda: HOLD)[0], HOLD)
    cmd.forget()
    tau, lapsed, first = cmd.step_torque(3 * MS, False, lambda: HOLD)
    assert np.array_equal(tau, HOLD) and lapsed == [] and not first and cmd.commanded
