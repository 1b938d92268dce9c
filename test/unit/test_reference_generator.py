"""The reference generator (coord_nn_control.reference_generator, docs/reference.md): every
source and every switch C2, trajectories through their waypoints, targets and holds within
the limits, the feasibility checker's refusals with the first time, pose and arm, and the
controller on top: the paper unchanged at the first step, sequence files, offline runs checked
up front (its closed-loop runs: test/loop/test_reference_controller.py)."""
import copy
import math

import numpy as np
import pytest

from coord_nn_control.closed_loop import run_sampled
from coord_nn_control.controller import Measurement, build_controller, build_reference
from coord_nn_control.params import controller_params
from coord_nn_control.reference_generator import (SOURCES, FeasibilityChecker, Limits,
                                                   ReferenceRejected,
                                                   parse_sequence, sample_times)
from coord_nn_control.trajectory import SinusoidTrajectory
from coord_sim.params import build_chain, sim_params

SIM = sim_params()
CHAIN = build_chain(SIM)
SMALL = {"nodes_D": 27, "nodes_C": 20, "nodes_G": 27}
LIMITS = Limits((1.2, 0.5), (4.0, 2.0))           # the defaults
X0 = np.asarray(SIM.initial_pose)
TOL = 1e-9


def generator(**overrides):
    return build_reference(controller_params(overrides), CHAIN)


def ratio(gen, t0, t1, k=4001):
    """Largest speed/acceleration over its limit along the reference on [t0, t1]."""
    taus = np.linspace(t0, t1, k)
    path = gen.sample(taus)
    return float(gen.limits.ratios(path[:, 1], path[:, 2]).max())


def switch(gen, kind, tau):
    if kind == "paper":
        gen.use_paper(tau)
    elif kind == "trajectory":
        gen.set_trajectory(tau, [1.5, 3.0], [[0.05, 0.7, 0.03], [-0.1, 0.65, 0.0]])
    elif kind == "target":
        gen.set_target(tau, [0.1, 0.6, -0.05])
    else:
        gen.hold(tau)


# --- the sources ----------------------------------------------------------------------------
def test_paper_source_is_the_section5_sinusoid_exactly():
    gen, tr = generator(), SinusoidTrajectory.section5()
    for tau in np.linspace(-1.0, 12.0, 301):       # (bit for bit here; libm's cos may differ
        ref, got = tr(tau), gen(tau)                # from numpy's vectorised one by an ulp)
        for name in ("x", "dx", "ddx"):
            np.testing.assert_allclose(getattr(got, name), getattr(ref, name), rtol=0,
                                       atol=1e-15)
    path = gen.sample(np.linspace(0.0, 2.0, 11))
    np.testing.assert_allclose(path[:, 0], [tr(t).x for t in np.linspace(0.0, 2.0, 11)],
                               atol=1e-15)
    assert gen.source == "paper" and not gen.done(5.0)


@pytest.mark.parametrize("second", SOURCES)
@pytest.mark.parametrize("first", SOURCES)
def test_every_switch_is_bumpless_mid_motion(first, second):
    """From the moving paper reference into ``first``, then, 40 % into its motion, into
    ``second``: x, x' and x'' continuous at both switches to 1e-9 (evaluated at the switch
    before and after it, and just after it against the derivatives)."""
    gen = generator()
    t1 = 0.3                                             # paper at 0.62 m/s
    for kind, tau in ((first, t1), (second, None)):
        if tau is None:
            st = gen.status(t1)
            end = st.end if math.isfinite(st.end) else t1 + 1.0
            tau = t1 + 0.4 * (end - t1)
            assert np.linalg.norm(gen.at(tau)[1]) > 1e-2, "not moving at the switch"
        before = gen.at(tau)
        switch(gen, kind, tau)
        after = gen.at(tau)
        assert gen.source == kind
        np.testing.assert_allclose(after, before, rtol=0, atol=TOL)
        h = 1e-6
        ahead = gen.at(tau + h)
        np.testing.assert_allclose(ahead[0], before[0] + h * before[1] + h * h / 2 * before[2],
                                   atol=1e-12)
        np.testing.assert_allclose(ahead[1], before[1] + h * before[2], atol=1e-8)
    # and the reference stays within the limits after the switches (the paper from 0.3 on is)
    assert ratio(gen, t1, t1 + 8.0) <= 1.0 + 1e-6


def test_derivatives_are_the_derivatives_of_the_pose():
    """x' and x'' of every kind of plan against central differences of x and x'."""
    gen = generator()
    gen.set_trajectory(0.2, [1.0, 2.0, 3.0], [[0.0, 0.8, 0.0], [0.15, 0.6, 0.05],
                                              [-0.1, 0.7, 0.0]])
    gen.set_target(1.7, [0.1, 0.6, -0.05])
    gen.hold(2.1)
    gen.use_paper(2.3)
    h = 1e-5
    for tau in np.linspace(0.25, 5.0, 97):
        lo, mid, hi = gen.at(tau - h), gen.at(tau), gen.at(tau + h)
        np.testing.assert_allclose((hi[0] - lo[0]) / (2 * h), mid[1], atol=1e-7)
        np.testing.assert_allclose((hi[1] - lo[1]) / (2 * h), mid[2], atol=1e-6)


def test_trajectory_passes_through_its_waypoints_and_ends_at_rest():
    times, poses = [1.5, 3.0, 4.5], [[0.0, 0.8, 0.0], [0.15, 0.6, 0.05], [-0.1, 0.7, 0.0]]
    # positions only (quintic spline), with velocities (and accelerations) at every waypoint
    vels = [[0.1, -0.2, 0.0], [0.0, 0.1, -0.02], [0.0, 0.0, 0.0]]
    accs = [[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.0, 0.0]]
    for v, a in ((None, None), (vels, None), (vels, accs)):
        gen = generator()
        tau0 = 0.5
        gen.set_trajectory(tau0, times, poses, v, a)
        for k, (t, p) in enumerate(zip(times, poses)):
            ref = gen.at(tau0 + t)
            np.testing.assert_allclose(ref[0], p, atol=1e-12)
            if v is not None:
                np.testing.assert_allclose(ref[1], v[k], atol=1e-12)
            if a is not None:
                np.testing.assert_allclose(ref[2], a[k], atol=1e-12)
        end = gen.at(tau0 + 4.5)
        np.testing.assert_allclose(end[1:], 0.0, atol=1e-12)
        assert not gen.done(tau0 + 4.4) and gen.done(tau0 + 4.5)
        np.testing.assert_allclose(gen.at(tau0 + 10.0)[0], poses[-1], atol=1e-12)
        assert ratio(gen, tau0, tau0 + 4.5) <= 1.0 + 1e-6


def test_trajectory_with_a_final_velocity_stops_within_the_limits_after_it():
    gen = generator()
    gen.set_trajectory(0.0, [1.0, 2.0], [[-0.1, 0.6, 0.0], [0.1, 0.7, 0.02]],
                       [None, [0.5, 0.0, 0.1]])
    ref = gen.at(2.0)
    np.testing.assert_allclose(ref[0], [0.1, 0.7, 0.02], atol=1e-12)
    np.testing.assert_allclose(ref[1], [0.5, 0.0, 0.1], atol=1e-12)
    end = gen.status(0.0).end
    assert end > 2.0 and not gen.done(2.0) and gen.done(end)
    np.testing.assert_allclose(gen.at(end)[1:], 0.0, atol=1e-12)
    assert ratio(gen, 0.0, end) <= 1.0 + 1e-6


def test_target_is_reached_within_the_limits_in_the_shortest_time():
    gen = generator()
    gen.set_target(0.3, [0.2, 0.65, 0.1])             # from the moving paper reference
    st = gen.status(0.3)
    assert st.source == "target" and st.target == (0.2, 0.65, 0.1) and not st.limited
    assert not gen.done(st.end - 1e-3) and gen.done(st.end)
    np.testing.assert_allclose(gen.at(st.end), [[0.2, 0.65, 0.1], [0, 0, 0], [0, 0, 0]],
                               atol=1e-12)
    peak = ratio(gen, 0.3, st.end)
    assert 0.98 < peak <= 1.0 + 1e-6                   # at a limit: no slower than needed
    # a new target while moving re-plans from the current state (pos, vel, acc)
    tau = 0.3 + 0.5 * (st.end - 0.3)
    before = gen.at(tau)
    gen.set_target(tau, [-0.1, 0.7, 0.0])
    np.testing.assert_allclose(gen.at(tau), before, atol=TOL)
    st = gen.status(tau)
    np.testing.assert_allclose(gen.at(st.end)[0], [-0.1, 0.7, 0.0], atol=1e-12)
    assert ratio(gen, tau, st.end) <= 1.0 + 1e-6
    # tighter limits, slower approach
    slow = generator(reference_velocity_limit=[0.2, 0.1], reference_acceleration_limit=[0.5, 0.5],
                     reference_source="hold")
    slow.start(0.0, X0, np.zeros(3))                  # at rest where the object is
    slow.set_target(0.0, [0.2, 0.65, 0.1])
    assert slow.status(0.0).end > st.end - tau
    assert ratio(slow, 0.0, slow.status(0.0).end) <= 1.0 + 1e-6


def test_hold_stops_within_the_limits():
    gen = generator()
    gen.hold(0.45)                                    # paper at 1.1 m/s
    st = gen.status(0.45)
    assert st.source == "hold" and st.end > 0.45 and gen.done(st.end)
    np.testing.assert_allclose(gen.at(st.end)[1:], 0.0, atol=1e-12)
    np.testing.assert_allclose(gen.at(st.end + 5.0), gen.at(st.end), atol=1e-15)
    assert ratio(gen, 0.45, st.end) <= 1.0 + 1e-6
    gen.hold(st.end + 1.0)                            # at rest: holds where it is, at once
    assert gen.done(st.end + 1.0)


def test_start_takes_over_from_a_measured_state():
    gen = generator()
    x, dx = X0 + [0.05, -0.04, 0.05], np.array([0.1, 0.0, -0.05])
    gen.start(0.0, x, dx)
    np.testing.assert_allclose(gen.at(0.0), [x, dx, np.zeros(3)], atol=1e-15)
    st = gen.status(0.0)
    assert st.blending and st.source == "paper"
    end = gen.entries[-1].blend.end
    assert not gen.status(end).blending
    for tau in (end, end + 0.37, end + 3.0):          # then the paper exactly
        np.testing.assert_array_equal(gen.at(tau), generator().at(tau))
    assert ratio(gen, 0.0, end) <= 1.0 + 1e-6
    gen.start(0.0, x, dx)                             # again at the same time: the same
    assert gen.entries[-1].blend.end == end
    # a hold that waits for start holds where the object is
    held = generator(reference_source="hold")
    assert np.isnan(held.at(0.0)).all()
    held.start(2.0, x, dx)
    st = held.status(2.0)
    assert st.source == "hold" and held.done(st.end)
    np.testing.assert_allclose(held.at(2.0), [x, dx, np.zeros(3)], atol=1e-15)


# --- feasibility ----------------------------------------------------------------------------
def rejected(call, *match):
    with pytest.raises(ReferenceRejected) as info:
        call()
    for text in match:
        assert text in str(info.value), str(info.value)
    return info.value


def test_rejections_name_the_first_time_pose_and_arm_and_change_nothing():
    gen = generator()
    gen.set_target(0.0, [0.0, 0.7, 0.0])
    entries, ref = list(gen.entries), gen.at(0.5)
    # out of reach (the singularity check off, else it fails first, before the reach)
    far = generator(singular_slowdown=1e9, singular_hold=0.0)
    exc = rejected(lambda: far.set_target(0.0, [1.3, 0.75, 0.0]), "out of reach", "arm 1",
                   "margin is 0.05 m")
    assert exc.arm == 1 and exc.t > 0.0 and exc.pose is not None
    # near a singular arm: reachable, but J_e's condition number reaches singular_slowdown
    exc = rejected(lambda: gen.set_target(0.5, [0.9, 0.75, 0.0]),
                   "near a singular configuration", "arm 1", "t = ")
    assert 0.5 < exc.t and 0.7 < exc.pose[0] < 0.9
    # non-finite, empty, unordered, too fast
    rejected(lambda: gen.set_target(0.5, [np.nan, 0.7, 0.0]), "finite")
    rejected(lambda: gen.set_trajectory(0.5, [1.0, 2.0], [[0, 0.7, 0], [np.nan, 0.7, 0]]),
             "non-finite pose at waypoint 2")
    rejected(lambda: gen.set_trajectory(0.5, [], []), "empty")
    rejected(lambda: gen.set_trajectory(0.5, [1.0, 0.8], [[0, 0.7, 0], [0, 0.7, 0]]),
             "not strictly increasing")
    rejected(lambda: gen.set_trajectory(0.5, [0.0, 1.0], [[0, 0.7, 0], [0, 0.7, 0]]),
             "after the switch")
    rejected(lambda: gen.set_trajectory(0.5, [1.0, np.nan], [[0, 0.7, 0], [0, 0.7, 0]]),
             "non-finite waypoint time")
    exc = rejected(lambda: gen.set_trajectory(0.5, [0.1], [[0.3, 0.7, 0.0]]), "too fast",
                   "exceeds the limit 4 m/s^2")
    assert exc.t >= 0.5
    rejected(lambda: gen.set_trajectory(0.5, [1.0], [[0.0, 0.7, 0.0, 1.0]]), "shape")
    rejected(lambda: gen.set_trajectory(0.5, [1.0, 2.0, 3.0], [[0, 0.7, 0], [0, 0.6, 0],
                                                               [0, 0.65, 0]],
                                        [[0, 0, 0], None, None]), "at some waypoints")
    # the current reference untouched
    assert list(gen.entries) == entries and gen.source == "target"
    np.testing.assert_array_equal(gen.at(0.5), ref)


def test_checker_reports_non_finite_paths_and_warns_outside_the_networks_boxes():
    checker = FeasibilityChecker.of_chain(CHAIN, 0.05, 10.0, LIMITS,
                                          ([-0.4, 0.4, -0.2], [0.4, 1.1, 0.2]), [1.0, 1.0, 0.5])
    taus = sample_times(0.0, 1.0)
    path = generator().sample(taus)
    report = checker.check(taus, path)
    assert report.warnings == () and report.max_condition < 6.0
    assert 0.4 < report.min_reach_margin < 0.5                     # Section 5: 0.475 m
    bad = path.copy()
    bad[100, 1, 2] = np.nan
    rejected(lambda: checker.check(taus, bad), "non-finite", f"t = {taus[100]:.4g} s")
    rejected(lambda: checker.check(taus[:0], path[:0]), "empty")
    # outside the input box (below it) and the velocity box: warnings, not refusals
    gen = generator()
    gen.set_target(0.0, [0.0, 0.32, 0.0])
    assert any("outside the networks' input box" in w for w in gen.last_report.warnings)
    gen = generator()
    gen.start(0.0, [-0.35, 0.7, 0.0], np.zeros(3))
    gen.hold(0.0)
    gen.set_target(0.0, [0.35, 0.7, 0.0])               # 1.2 m/s along x
    assert any("velocity box" in w for w in gen.last_report.warnings)


def test_paper_trajectories_are_checked_before_they_replace_the_current_one():
    gen = generator()
    gen.hold(0.2)
    stretch = SinusoidTrajectory(np.array([0.5, 0.75, 0.0]), np.array([-0.5, 0.0, 0.0]),
                                 np.full(3, math.pi / 4), np.zeros(3))
    gen.use_paper(1.0, stretch)            # another source is active: only stored
    assert gen.source == "hold" and gen.paper is stretch
    rejected(lambda: gen.use_paper(1.0), "paper trajectory rejected", "arm 1")
    assert gen.source == "hold"


# --- the controller -------------------------------------------------------------------------
def controller(**overrides):
    return build_controller(controller_params({**SMALL, **overrides}), SIM)[0]


def test_auto_start_is_the_papers_stamp_start_for_section5():
    """Section 5 starts 0.071 m and 0.06 rad from x_od(0) at t = 0: 'auto' takes the paper's
    stamp start (the Section 5 numbers stay those of the code before the generator); another
    first stamp, or a pose further away, starts from the measured state."""
    ctrl = controller()
    out = ctrl.step(Measurement(0.0, *initial_state(X0)))
    np.testing.assert_allclose(out.ref.x, SinusoidTrajectory.section5()(0.0).x, atol=1e-15)
    assert ctrl.state.lag == 0.0 and not ctrl.reference.status(0.0).blending
    for t, x in ((0.5, X0), (0.0, X0 + [0.2, 0.0, 0.0])):
        ctrl = controller()
        out = ctrl.step(Measurement(t, *initial_state(x)))
        np.testing.assert_allclose(out.ref.x, x, atol=1e-15)
        assert ctrl.clock == 0.0 and ctrl.reference_status().blending
    ctrl = controller(reference_start="stamp")
    out = ctrl.step(Measurement(0.5, *initial_state(X0 + [0.2, 0.0, 0.0])))
    np.testing.assert_allclose(out.ref.x, SinusoidTrajectory.section5()(0.5).x, atol=1e-15)


def initial_state(x, dx=np.zeros(3)):
    s = CHAIN.state(x, dx)
    return s.q, s.dq, CHAIN.forward_dynamics(s, np.zeros((2, 3))).F_e, s.x_o, s.dx_o


def test_sequence_files_are_validated():
    items, duration = parse_sequence({"duration": 3, "items": [
        {"at": 1.0, "target": [0, 0.7, 0]}, {"at": 0.5, "hold": True},
        {"at": 2.0, "trajectory": {"times": [1], "poses": [[0, 0.7, 0]]}},
        {"at": 2.5, "paper": True}]})
    assert duration == 3 and [i.kind for i in items] == ["hold", "target", "trajectory",
                                                          "paper"]
    for bad, match in (([], "non-empty"), ([{"target": [0, 0, 0]}], "'at'"),
                       ([{"at": 1, "target": [0, 0, 0], "hold": True}], "exactly one"),
                       ([{"at": 1, "trajectory": {"times": [1]}}], "poses"),
                       ([{"at": -1, "hold": True}], ">= 0"),
                       ({"items": [{"at": 1, "hold": True}], "speed": 2}, "unknown keys")):
        with pytest.raises(ValueError, match=match):
            parse_sequence(bad)


def test_every_offline_run_is_checked_up_front():
    stretch = {"trajectory_offset": [0.5, 0.75, 0.0], "trajectory_amplitude": [-0.5, 0.0, 0.0],
               "trajectory_omega": [math.pi / 4] * 3, "trajectory_phase": [0.0] * 3}
    ctrl = controller(**stretch)
    with pytest.raises(ReferenceRejected, match="arm 1") as info:
        run_sampled(CHAIN, ctrl, np.array([0.0, 0.75, 0.0]), np.zeros(3), 6.0)
    assert 2.0 < info.value.t < 4.0
    assert ctrl.clock == 0.0 and ctrl.state.t_last is None     # nothing ran
    copy.deepcopy(ctrl)                                   # (the controller stays usable)
