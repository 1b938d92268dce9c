"""Safety guards of the controller core (coord_nn_control.safety and AdaptiveController.step):
torque and torque-rate limits, the safe hold, bad numbers anywhere, faults and their latch,
the singularity guard.

How each guard was checked (the guard disabled in the code, the test run, then restored):

* torque limit: ``TorqueLimiter.apply`` without the clamp ->
  ``test_torque_limit_clamps_every_command`` fails (|tau| 46 N m > 15 N m);
* rate limit: ``apply`` without the rate clip -> ``test_torque_rate_limit_...`` fails
  (a 7 N m change in one 1 ms step against 2 N m allowed);
* safe hold: ``_hold`` returning zero torque -> ``test_hold_is_gravity_compensation_...``
  fails (u_M and tau differ from the formula, the object falls 0.9 m in the loop);
  ``_hold`` ignoring the last usable state -> ``test_unusable_measurement_holds_at_the_last_
  good_state`` fails (no state to hold at: zero torque instead of gravity compensation);
* non-finite checks: each of the measurement / parameter / weight checks removed from
  ``_step`` -> the matching cases of ``test_injected_non_finite_measurement_gives_the_hold``,
  ``test_injected_non_finite_gain_gives_the_hold`` and ``test_corrupted_weight_array_gives_
  the_hold`` fail (the NaN is caught later, as a non-finite reference or output, so the
  torque stays finite, but the fault is not named right);
* latch: ``holding`` ignoring ``faults.latched`` -> ``test_faults_latch_until_cleared`` fails;
* singularity guard: ``singular_hold`` 0 (guard off) -> the plant runs into the singular
  configuration (the test's own contrast run shows it), and with the hold check removed from
  ``_step`` the test fails (the plant reaches sigma_min < 1e-3); slowdown off (``time_scale``
  returning 1 below ``singular_hold``) -> condition number 48 > 35 in the test's 6 s, failing
  ``test_singularity_guard_slows_then_holds`` (test/loop/test_singularity_guard.py); the
  joint damping removed from ``_hold`` -> the hold drifts into the singular configuration in
  the same test.
"""
import copy
import dataclasses
import math

import numpy as np
import pytest

from coord_nn_control.controller import Measurement, build_controller
from coord_nn_control.estimators import Weights
from coord_nn_control.params import controller_params
from coord_nn_control.safety import FaultKind, TorqueLimiter, condition_numbers, time_scale
from coord_sim.arm import tip_jacobians
from coord_sim.integrate import zoh_step
from coord_sim.params import build_chain, sim_params
from msg_config.schema import ParameterError
from coord_sim.closed_chain import grasp_maps

SIM = sim_params()
CHAIN = build_chain(SIM)
SMALL = {"nodes_D": 27, "nodes_C": 20, "nodes_G": 27}
X0 = np.array([-0.30, 0.55, -0.06])
LIMIT = 300.0                                   # the default torque_limit


def controller(**overrides):
    return build_controller(controller_params({**SMALL, **overrides}), SIM)[0]


@pytest.fixture(scope="module")
def base():
    return controller()


def initial_measurement(t=0.0, x=X0, dx=np.zeros(3)):
    s = CHAIN.state(x, dx)
    return Measurement(t, s.q, s.dq, CHAIN.forward_dynamics(s, np.zeros((2, 3))).F_e, s.x_o,
                       s.dx_o)


def closed_loop(ctrl, duration, x0=X0, dx0=np.zeros(3), corrupt=None):
    """Sampled loop; ``corrupt(k, meas) -> meas`` alters the measurement the controller sees.
    Returns the outputs and the plant states."""
    dt = ctrl.dt
    s = CHAIN.state(x0, dx0)
    F_e = CHAIN.forward_dynamics(s, np.zeros((2, 3))).F_e
    outs, states = [], []
    for k in range(int(round(duration / dt))):
        meas = Measurement(k * dt, s.q, s.dq, F_e, s.x_o, s.dx_o)
        out = ctrl.step(corrupt(k, meas) if corrupt else meas)
        outs.append(out)
        states.append(s)
        step = zoh_step(CHAIN, s.x_o, s.dx_o, out.tau, dt)
        s, F_e = step.state, step.dynamics.F_e
    return outs, states


# --- defaults -------------------------------------------------------------------------------
def test_defaults_do_not_act_in_the_nominal_run():
    """The Section 5 controller (200 nodes) for 1 s: no guard acts, so the paper's numbers
    stand (the 10 s runs were compared bit for bit with the code before the guards)."""
    ctrl = build_controller(controller_params(), SIM)[0]
    outs, _ = closed_loop(ctrl, 1.0)
    for out in outs:
        r = out.safety
        assert not r.holding and not r.faults and r.speed == 1.0
        assert r.clamped == r.rate_limited == 0 and r.adaptation == "on"
        assert r.condition < 0.6 * ctrl.safety.singular_slowdown     # measured max 5.2
    assert not ctrl.fault_status.latched and ctrl.state.lag == 0.0


def test_guard_parameters_are_validated():
    with pytest.raises(ValueError, match="torque_limit: expected 1, 3 or 6"):
        controller(torque_limit=[1.0, 2.0])
    with pytest.raises(ValueError, match="singular_slowdown"):
        controller(singular_slowdown=40.0)
    with pytest.raises(ParameterError, match="torque_rate_limit"):
        controller(torque_rate_limit=[-1.0])
    with pytest.raises(ParameterError, match="adaptation_robustness"):
        controller(adaptation_robustness="magic")


# --- torque limits --------------------------------------------------------------------------
@pytest.mark.parametrize("limit", [[15.0], [30.0, 20.0, 5.0], [30.0, 20.0, 5.0, 25.0, 15.0, 8.0]])
def test_torque_limit_clamps_every_command(limit):
    ctrl = controller(torque_limit=limit)
    bound = np.full((2, 3), limit[0]) if len(limit) == 1 else (
        np.tile(limit, (2, 1)) if len(limit) == 3 else np.reshape(limit, (2, 3)))
    outs, _ = closed_loop(ctrl, 0.2)
    taus = np.array([o.tau for o in outs])
    assert np.all(np.abs(taus) <= bound + 1e-12)
    assert sum(o.safety.clamped for o in outs) > 0
    assert ctrl.limiter.total_clamped == sum(o.safety.clamped for o in outs)
    # and the hold too
    bad = dataclasses.replace(initial_measurement(0.3), F_e=np.full((2, 3), np.nan))
    out = ctrl.step(bad)
    assert out.safety.holding and np.all(np.abs(out.tau) <= bound + 1e-12)


def test_torque_rate_limit_bounds_the_change_between_commands():
    ctrl = controller(torque_rate_limit=[2000.0])          # 2 N m per 1 ms step
    outs, _ = closed_loop(ctrl, 0.2)
    taus = np.array([o.tau for o in outs])
    assert np.abs(taus[0]).max() > 20.0                    # the first command: no predecessor
    assert np.abs(np.diff(taus, axis=0)).max() <= 2.0 + 1e-9
    assert sum(o.safety.rate_limited for o in outs) > 0
    # entering the hold does not jump either
    prev = taus[-1]
    out = ctrl.step(dataclasses.replace(initial_measurement(0.2), t=math.nan))
    assert out.safety.holding and np.abs(out.tau - prev).max() <= 2.0 + 1e-9
    ctrl.reset()                                            # a fresh start: no predecessor
    assert ctrl.state.tau_prev is None


def test_limiter_counts_and_off_values():
    lim = TorqueLimiter(np.full((1, 3), np.inf), np.full((1, 3), 100.0), 0.01)
    tau, rate, clamp = lim.apply(np.array([[500.0, -3.0, 0.0]]))
    assert (rate, clamp) == (0, 0) and tau[0, 0] == 500.0          # limit off: inf
    tau, rate, clamp = lim.apply(np.array([[0.0, -3.5, 4.0]]))
    np.testing.assert_array_equal(tau, [[499.0, -3.5, 1.0]])
    assert (rate, clamp) == (2, 0)


# --- the safe hold --------------------------------------------------------------------------
def expected_hold(ctrl, x_hold, G_hold, x, dx, q, dq):
    g = ctrl.gains
    err = x_hold - x
    u_M = G_hold + g.hold_K_p * err - g.hold_K_d * dx
    obj = ctrl.kin.obj
    pinv_T, P = grasp_maps(obj.grasp_jacobians(x).reshape(-1, 3))
    F_Ic = (P @ g.F_Id.ravel()).reshape(2, 3)
    F = (pinv_T @ u_M).reshape(2, 3) + F_Ic
    J_e = tip_jacobians(ctrl.kin.lengths, q)
    tau = (J_e.transpose(0, 2, 1) @ F[..., None])[..., 0] - g.hold_K_q * dq
    return u_M, F_Ic, tau


def hold_gravity_at(ctrl, x, weights) -> np.ndarray:
    """G^_M at pose ``x`` (at rest) from ``weights`` (the networks take x_o)."""
    zero = np.zeros(3)
    return ctrl.estimator.estimate(x, zero, x, zero, weights).G


@pytest.mark.parametrize("hold_gravity", ["initial", "adapted"])
def test_hold_is_gravity_compensation_with_damping_towards_the_last_good_pose(hold_gravity):
    ctrl = controller(desired_internal_force=[2.0, 1.0, 0.0, -2.0, -1.0, 0.0],
                      torque_rate_limit=[0.0],    # the formula itself (the limit: tested above)
                      hold_gravity=hold_gravity)
    outs, states = closed_loop(ctrl, 0.3)
    last = outs[-1]                                        # the last good step
    weights = ctrl.weights
    step = zoh_step(CHAIN, states[-1].x_o, states[-1].dx_o, last.tau, ctrl.dt)
    s = step.state
    bad = Measurement(0.3, s.q, s.dq, np.full((2, 3), np.nan), s.x_o, s.dx_o)
    out = ctrl.step(bad)
    assert out.safety.holding and out.safety.faults[0].kind is FaultKind.NON_FINITE_INPUT
    assert out.safety.adaptation == "frozen" and ctrl.weights is weights
    # G^_M at the hold pose: from the initial weights, or as the last tracking step had it
    G_hold = hold_gravity_at(ctrl, last.x_o, ctrl.estimator.initial) \
        if hold_gravity == "initial" else last.estimate.G
    u_M, F_Ic, tau = expected_hold(ctrl, last.x_o, G_hold, s.x_o, s.dx_o, s.q, s.dq)
    np.testing.assert_allclose(out.u_M, u_M, atol=1e-10)
    np.testing.assert_allclose(out.F_Ic, F_Ic, atol=1e-12)
    np.testing.assert_allclose(out.tau, tau, atol=1e-9)
    assert np.abs(out.tau).max() > 10.0                   # not zero torque
    # the adapted G^_M is the current weights' estimate at the hold pose
    G_adapted = hold_gravity_at(ctrl, last.x_o, weights)
    assert np.linalg.norm(G_adapted - last.estimate.G) < 1e-2 * np.linalg.norm(G_adapted)
    # held in the loop (entered at 1 m/s): the object stops near the hold pose and stays.
    # At rest u_M = G_M, so it settles (x_hold - x) = (G_M - G^_M) / K_hold_p away: the
    # networks adapted to absorb the transient of the first 0.3 s, so the adapted G^_M
    # (28.9, 41.5, 1.7) is further from G_M (0.7, 51.6, 0.1) than the fit's (0.6, 42.0, 0.1):
    # 15.0 mm against 4.8 mm
    held, held_states = closed_loop(ctrl, 1.5, s.x_o, s.dx_o)
    assert all(o.safety.holding for o in held) and ctrl.weights is weights
    drift = max(np.linalg.norm(st.x_o[:2] - last.x_o[:2]) for st in held_states)
    G_M = CHAIN.sampled(np.concatenate([last.x_o, np.zeros(3)]), np.zeros((2, 3)))[2].G_M
    sag = np.linalg.norm(((G_M - G_hold) / ctrl.gains.hold_K_p)[:2])
    end = np.linalg.norm(held_states[-1].x_o[:2] - last.x_o[:2])
    print(f"\nhold_gravity {hold_gravity}: G^_M {np.round(G_hold, 1)}, G_M {np.round(G_M, 1)}; "
          f"at most {drift * 1e3:.1f} mm from the hold pose, {end * 1e3:.1f} mm at the end "
          f"(sag {sag * 1e3:.1f} mm)")
    assert drift < 0.05 and np.linalg.norm(held_states[-1].dx_o) < 0.03
    assert end == pytest.approx(sag, rel=0.1)
    assert sag < (0.006 if hold_gravity == "initial" else 0.02)
    # zero torque instead would drop it: 0.7 m in 0.5 s
    y = s
    for _ in range(500):
        y = zoh_step(CHAIN, y.x_o, y.dx_o, np.zeros((2, 3)), ctrl.dt).state
    assert np.linalg.norm(y.x_o[:2] - last.x_o[:2]) > 0.5


def test_unusable_measurement_holds_at_the_last_good_state():
    """q non-finite: the hold is computed from the last good (q, x) at rest, i.e. gravity
    compensation at the last good pose through its J_e."""
    ctrl = controller(torque_rate_limit=[0.0])
    outs, states = closed_loop(ctrl, 0.1)
    last, s_last = outs[-1], states[-1]
    good = initial_measurement(0.1)
    out = ctrl.step(dataclasses.replace(good, q=np.full((2, 3), np.nan)))
    assert out.safety.holding and "q" in out.safety.faults[0].message
    G_hold = hold_gravity_at(ctrl, last.x_o, ctrl.estimator.initial)
    u_M, F_Ic, tau = expected_hold(ctrl, last.x_o, G_hold, s_last.x_o, np.zeros(3),
                                   s_last.q, np.zeros((2, 3)))
    np.testing.assert_allclose(out.u_M, G_hold, atol=1e-12)              # x = x_hold, x' = 0
    np.testing.assert_allclose(out.tau, tau, atol=1e-9)
    np.testing.assert_array_equal(out.x_o, s_last.x_o)


def test_no_usable_state_ever_gives_zero_torque():
    ctrl = controller()
    out = ctrl.step(dataclasses.replace(initial_measurement(), x_o=np.full(3, np.inf)))
    kinds = [f.kind for f in out.safety.faults]
    assert kinds == [FaultKind.NON_FINITE_INPUT, FaultKind.NO_HOLD_POSE]
    np.testing.assert_array_equal(out.tau, np.zeros((2, 3)))


def test_safe_hold_without_a_measurement_for_stale_input():
    ctrl = controller()
    closed_loop(ctrl, 0.05)
    out = ctrl.safe_hold(0.06)
    assert out.safety.holding and out.safety.faults[0].kind is FaultKind.STALE
    assert np.isfinite(out.tau).all() and np.abs(out.tau).max() > 10.0
    assert ctrl.fault_status.as_dict()["first"]["kind"] == "stale"


# --- bad numbers anywhere -------------------------------------------------------------------
MEASUREMENT_FIELDS = ["t", "q", "dq", "F_e", "x_o", "dx_o"]
GAINS = ["K_D", "Lambda", "K_I", "F_Id", "hold_K_p", "hold_K_d", "k_s", "boundary_layer",
         "gammas", "hold_K_q", "trajectory.offset", "trajectory.amplitude", "trajectory.omega",
         "trajectory.phase", "robustness"]
GAIN_PARAMETERS = {"K_D": "K_D", "Lambda": "Lambda", "K_I": "K_I", "F_Id":
                   "desired_internal_force", "hold_K_p": "hold_K_p", "hold_K_d": "hold_K_d",
                   "k_s": "k_s", "boundary_layer": "boundary_layer", "gammas": "gamma_G",
                   "hold_K_q": "hold_joint_damping", "trajectory.offset": "trajectory_offset",
                   "trajectory.amplitude": "trajectory_amplitude",
                   "trajectory.omega": "trajectory_omega", "trajectory.phase": "trajectory_phase",
                   "robustness": "sigma"}


@pytest.fixture
def running(base):
    """A copy of the small controller after a few good steps (so its weights are its own
    arrays, not the estimator's initial ones) and the next good measurement."""
    ctrl = copy.deepcopy(base)
    ctrl.reset()
    ctrl.clear_faults()
    closed_loop(ctrl, 0.01)
    return ctrl, initial_measurement(0.01)


def corrupt_value(value, bad):
    arr = np.array(value, dtype=float)
    arr.flat[arr.size // 2] = bad
    return arr


def assert_safe(ctrl, out, kind):
    assert np.isfinite(out.tau).all() and np.all(np.abs(out.tau) <= LIMIT)
    assert out.safety.holding and out.safety.faults and out.safety.latched
    assert out.safety.faults[0].kind is kind, out.safety.faults
    assert ctrl.fault_status.latched and ctrl.fault_status.first.kind is kind
    assert out.safety.adaptation == "frozen"


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("field", MEASUREMENT_FIELDS)
def test_injected_non_finite_measurement_gives_the_hold(running, field, bad):
    ctrl, good = running
    weights = ctrl.weights
    out = ctrl.step(dataclasses.replace(good, **{field: corrupt_value(getattr(good, field),
                                                                       bad)}))
    assert_safe(ctrl, out, FaultKind.NON_FINITE_INPUT)
    assert field in out.safety.faults[0].message
    assert ctrl.weights is weights                         # weights untouched by bad input
    out = ctrl.step(good)                                  # latched: still holding
    assert out.safety.holding and ctrl.weights is weights


@pytest.mark.parametrize("field", ["q", "dq", "F_e", "t"])
def test_injected_non_finite_measurement_kinematics_source(field):
    ctrl = controller(object_state_source="kinematics")
    closed_loop(ctrl, 0.01)
    good = dataclasses.replace(initial_measurement(0.01), x_o=None, dx_o=None)
    weights = ctrl.weights
    out = ctrl.step(dataclasses.replace(good, **{field: corrupt_value(getattr(good, field),
                                                                       np.nan)}))
    assert_safe(ctrl, out, FaultKind.NON_FINITE_INPUT)
    assert ctrl.weights is weights


@pytest.mark.parametrize("bad", [np.nan, np.inf])
@pytest.mark.parametrize("gain", GAINS)
def test_injected_non_finite_gain_gives_the_hold(running, gain, bad):
    """set_params rejects a non-finite value (nothing changes); a gain corrupted in memory
    anyway gives the hold and a non_finite_parameter fault."""
    ctrl, good = running
    name = GAIN_PARAMETERS[gain]
    current = ctrl.params[name]
    before = ctrl.gains
    with pytest.raises(ParameterError, match="not finite"):
        ctrl.set_params(**{name: corrupt_value(current, bad).tolist()
                           if isinstance(current, list) else bad})
    assert ctrl.gains is before
    g = ctrl.gains
    if gain.startswith("trajectory."):                # the reference generator's sinusoid
        getattr(ctrl.reference.paper, gain.split(".")[1])[1] = bad
    elif gain == "gammas":
        ctrl.gains = dataclasses.replace(g, gammas=(g.gammas[0], bad, g.gammas[2]))
    elif gain == "robustness":
        ctrl.gains = dataclasses.replace(g, robustness=dataclasses.replace(g.robustness,
                                                                           sigma=bad))
    elif isinstance(getattr(g, gain), np.ndarray):
        getattr(g, gain).flat[1] = bad
    else:
        ctrl.gains = dataclasses.replace(g, **{gain: bad})
    weights = ctrl.weights
    out = ctrl.step(good)
    assert_safe(ctrl, out, FaultKind.NON_FINITE_PARAMETER)
    assert ctrl.weights is weights


@pytest.mark.parametrize("bad", [np.nan, np.inf])
@pytest.mark.parametrize("family", ["D", "C", "G"])
def test_corrupted_weight_array_gives_the_hold(running, family, bad):
    ctrl, good = running
    getattr(ctrl.weights, family).flat[7] = bad           # corrupted in memory
    out = ctrl.step(good)
    assert_safe(ctrl, out, FaultKind.NON_FINITE_WEIGHTS)
    assert not np.isnan(out.estimate.G).any()
    ctrl.reset()                                           # initial weights back
    ctrl.clear_faults()
    assert not ctrl.step(initial_measurement(0.0)).safety.holding


def test_non_finite_reference_and_output_give_the_hold(running):
    ctrl, good = running
    out = ctrl.step(dataclasses.replace(good, t=1e308))    # cos(omega t) is nan
    assert_safe(ctrl, out, FaultKind.NON_FINITE_REFERENCE)
    ctrl.clear_faults()
    ctrl.reset()                                           # the clock jumped: a fresh start
    w = ctrl.weights
    ctrl.weights = Weights(w.D, w.C, np.full_like(w.G, 1e308))  # finite, but G^ overflows
    out = ctrl.step(dataclasses.replace(good, t=0.02))
    assert_safe(ctrl, out, FaultKind.NON_FINITE_OUTPUT)


# --- faults ---------------------------------------------------------------------------------
def test_faults_latch_until_cleared_and_the_reference_clock_stops_while_holding():
    ctrl = controller()
    dt = ctrl.dt
    outs, _ = closed_loop(ctrl, 0.002)                     # t = 0, 0.001: tracking
    good = initial_measurement()

    def at(t, **change):
        return ctrl.step(dataclasses.replace(good, t=t, **change))

    assert at(0.002, F_e=np.full((2, 3), np.nan)).safety.holding
    for k in range(3, 50):                                 # good input, still latched
        assert at(k * dt).safety.holding
    status = ctrl.fault_status
    assert status.latched and status.counts == {"non_finite_input": 1}
    ctrl.clear_faults()
    out = at(0.050)
    assert not out.safety.holding and not ctrl.fault_status.latched
    # the clock ran 0 -> 0.001, stood still from 0.001 to 0.049, then ran 0.001; the
    # reference re-entered from the measured state (at rest here) at 0.001
    assert ctrl.clock == pytest.approx(0.002, abs=1e-12)
    ref = ctrl.reference(0.002)
    np.testing.assert_allclose(out.ref.x, ref.x, atol=1e-12)
    np.testing.assert_allclose(out.ref.x, good.x_o, atol=1e-6)
    assert ctrl.reference.status(0.002).blending
    # without latching, tracking resumes with the first clean step (the fault stays reported)
    ctrl = controller(latch_faults=False)
    closed_loop(ctrl, 0.002)
    assert ctrl.step(dataclasses.replace(good, t=0.002, dq=np.full((2, 3), np.nan))).safety.holding
    out = ctrl.step(dataclasses.replace(good, t=0.003))
    assert not out.safety.holding and out.safety.latched


# --- singularities --------------------------------------------------------------------------
def test_time_scale_and_condition_numbers():
    assert time_scale(5.0, 10.0, 30.0) == 1.0 and time_scale(20.0, 10.0, 30.0) == 0.5
    assert time_scale(30.0, 10.0, 30.0) == 0.0 and time_scale(1e9, 10.0, 0.0) == 1.0
    s = CHAIN.state(X0, np.zeros(3))
    kappa, smallest = condition_numbers(s.J_e)
    sigma = np.linalg.svd(s.J_e, compute_uv=False)
    np.testing.assert_allclose(kappa, sigma[:, 0] / sigma[:, -1])
    q = s.q.copy()
    q[0, 1] = 0.0                                           # stretched: exactly singular
    assert condition_numbers(tip_jacobians(CHAIN.lengths, q))[0][0] > 1e12
