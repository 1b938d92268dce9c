"""Adaptation that cannot run away (``adaptation_robustness``): the remedies' formulas, and a
long closed loop with measurement noise and a bounded disturbance torque in which the paper's
laws drift and every remedy keeps the weights bounded.

The loop is this test's own, on top of ``coord_sim.integrate.zoh_step``: 60 simulated seconds
at reduced cost (nodes 27/20/27, dt 2 ms, the settings of ``studies drift``), Gaussian noise
0.01 on the measured x_o', 3 N m sinusoidal disturbance on every joint. Measured (60 s): the
deviation of the D and C weights from their initial values grows by 0.60 between the windows
[20, 30] s and [50, 60] s without a remedy, and by 0.004 (sigma), 0.005 (e-modification),
0.085 (projection), 0.038 (dead zone) with the remedies.

How the guards were checked: with ``NetworkEstimator.robust_rates`` returning the paper's
rates unchanged and ``advance`` skipping the projection, every remedy's run equals the paper's
and ``test_every_remedy_keeps_the_weights_bounded`` fails for each of them (growth 0.60 >
0.2); the formula tests fail the same way."""
import concurrent.futures as cf
import os

import numpy as np
import pytest

from coord_nn_control.controller import Measurement, build_controller
from coord_nn_control.estimators import Robustness, Weights
from coord_nn_control.params import controller_params
from coord_nn_control.studies import DRIFT_FREQUENCIES, DRIFT_OPTIONS, DRIFT_SETUP
from coord_sim.integrate import zoh_step
from coord_sim.params import build_chain, sim_params

NOISE, DISTURBANCE, DURATION = 0.01, 3.0, 60.0
GROWTH_BOUND = 0.2          # remedies: growth of |theta_DC - theta0_DC| from [20,30] to [50,60] s


def drift_loop(option: str):
    """Times and weight deviations (D, C, G) every 0.5 s, and the largest |tau|."""
    sim = sim_params({"time_step": DRIFT_SETUP["time_step"]})
    chain = build_chain(sim)
    ctrl, _ = build_controller(controller_params(
        {**DRIFT_SETUP, "adaptation_robustness": option, **DRIFT_OPTIONS[option]}), sim)
    rng = np.random.default_rng(1)
    w0, dt = ctrl.weights, ctrl.dt
    omega = 2 * np.pi * DRIFT_FREQUENCIES
    s = chain.state(sim.initial_pose, sim.initial_velocity)
    F_e = chain.forward_dynamics(s, np.zeros((2, 3))).F_e
    t_log, dev, max_tau = [], [], 0.0
    for k in range(int(round(DURATION / dt)) + 1):
        t = k * dt
        out = ctrl.step(Measurement(t, s.q, s.dq, F_e, s.x_o,
                                    s.dx_o + NOISE * rng.standard_normal(3)))
        assert not out.safety.holding
        max_tau = max(max_tau, float(np.abs(out.tau).max()))
        if k % 250 == 0:
            w = ctrl.weights
            t_log.append(t)
            dev.append([np.linalg.norm(a - b) for a, b in zip((w.D, w.C, w.G),
                                                               (w0.D, w0.C, w0.G))])
        step = zoh_step(chain, s.x_o, s.dx_o, out.tau + DISTURBANCE * np.sin(omega * t + 1.0),
                        dt)
        s, F_e = step.state, step.dynamics.F_e
    return option, np.array(t_log), np.array(dev), max_tau


@pytest.fixture(scope="module")
def runs():
    workers = max(1, min(len(DRIFT_OPTIONS), os.cpu_count() or 1))
    with cf.ProcessPoolExecutor(workers) as pool:
        return {opt: r for opt, *r in pool.map(drift_loop, DRIFT_OPTIONS)}


def growth(t, dev):
    dc = np.hypot(dev[:, 0], dev[:, 1])
    return dc[(t >= 50) & (t <= 60)].mean() - dc[(t >= 20) & (t <= 30)].mean()


def test_paper_laws_drift_under_noise_and_disturbance(runs):
    t, dev, max_tau = runs["none"]
    assert growth(t, dev) > 0.45                     # measured 0.60, still growing
    assert np.all(np.diff(np.hypot(dev[t >= 20, 0], dev[t >= 20, 1])) > -0.05)
    assert max_tau < 100.0                           # drift, not instability (yet)


@pytest.mark.parametrize("option", [o for o in DRIFT_OPTIONS if o != "none"])
def test_every_remedy_keeps_the_weights_bounded(runs, option):
    t, dev, _ = runs[option]
    g, g_none = growth(t, dev), growth(*runs["none"][:2])
    assert g < GROWTH_BOUND < g_none, f"{option}: growth {g:.3f} (none {g_none:.3f})"
    dc = np.hypot(dev[:, 0], dev[:, 1])
    assert dc[-1] < 0.75 * np.hypot(*runs["none"][1][-1, :2])
    assert np.linalg.norm(dev, axis=1).max() < 10.0
    if option == "projection":
        bound = DRIFT_OPTIONS["projection"]["weight_bound"]
        assert np.all(dev <= np.asarray(bound) * (1 + 1e-9))


def small_controller(option="none", **extra):
    p = controller_params({"nodes_D": 27, "nodes_C": 20, "nodes_G": 27,
                           "adaptation_robustness": option, **extra})
    return build_controller(p, sim_params())[0]


def test_remedy_formulas():
    """sigma: Gamma xi r - sigma (theta - theta0); e-modification: ... - nu |r| (theta -
    theta0); dead zone: no update inside; projection: each family's deviation scaled back onto
    its radius; 'none' is the paper's law exactly."""
    ctrl = small_controller()
    est, w0 = ctrl.estimator, ctrl.estimator.initial
    rng = np.random.default_rng(3)
    w = Weights(*(a + rng.normal(size=a.shape) for a in (w0.D, w0.C, w0.G)))
    x, dx, q = np.array([-0.3, 0.55, -0.06]), np.array([0.1, -0.2, 0.3]), np.zeros((2, 3))
    _, _, _, r, _, e, paper = ctrl.motion(0.4, x, dx, q, q, w)
    for option, expected in [("sigma", 0.1), ("e_modification", 1.0 * np.linalg.norm(r))]:
        ctrl.set_params(adaptation_robustness=option)
        got = ctrl.motion(0.4, x, dx, q, q, w)[-1]
        for name in "DCG":
            np.testing.assert_allclose(getattr(got, name), getattr(paper, name) - expected * (
                getattr(w, name) - getattr(w0, name)), rtol=1e-12, atol=1e-12)
    ctrl.set_params(adaptation_robustness="dead_zone", dead_zone=1.01 * np.linalg.norm(r))
    assert ctrl.motion(0.4, x, dx, q, q, w)[-1] is None
    ctrl.set_params(dead_zone=0.99 * np.linalg.norm(r))
    outside = ctrl.motion(0.4, x, dx, q, q, w)[-1]
    assert all(np.array_equal(getattr(outside, k), getattr(paper, k)) for k in "DCG")
    rob = Robustness("projection", bound=(0.5, 2.0, 1e9))
    new, acted = est.advance(w, 1e-3, paper, rob)
    assert acted
    plain = w.axpy(1e-3, paper)
    np.testing.assert_allclose(np.linalg.norm(new.D - w0.D), 0.5, rtol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(new.C - w0.C), 2.0, rtol=1e-12)
    np.testing.assert_array_equal(new.G, plain.G)                 # inside its radius: as is
    np.testing.assert_allclose((new.D - w0.D) / 0.5, (plain.D - w0.D) / np.linalg.norm(
        plain.D - w0.D), rtol=1e-9, atol=1e-12)                  # same direction
    same, acted = est.advance(w, 1e-3, paper, Robustness("none"))
    assert not acted and all(np.array_equal(getattr(same, k), getattr(plain, k)) for k in "DCG")


def test_dead_zone_stops_the_update_in_step():
    ctrl = small_controller("dead_zone", dead_zone=1e3)
    chain = build_chain(sim_params())
    s = chain.state(np.array([-0.3, 0.55, -0.06]), np.zeros(3))
    out = ctrl.step(Measurement(0.0, s.q, s.dq, np.zeros((2, 3)), s.x_o, s.dx_o))
    assert out.safety.adaptation == "dead_zone" and ctrl.weights is ctrl.estimator.initial
    ctrl.set_params(dead_zone=0.0)
    out = ctrl.step(Measurement(0.001, s.q, s.dq, np.zeros((2, 3)), s.x_o, s.dx_o))
    assert out.safety.adaptation == "on" and ctrl.weights is not ctrl.estimator.initial
