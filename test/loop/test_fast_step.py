"""The compiled control step (:func:`coord_nn_control.kernels.control_step`) against the checked
numpy path of :class:`~coord_nn_control.controller.AdaptiveController`: step by step over real
closed-loop trajectories the same outputs, safety reports and weights (to 1e-12), with faults
and guard decisions (slowdown, look-ahead, hold, limits) taken exactly as before."""
import copy
import dataclasses
import math

import numpy as np
import pytest

from coord_nn_control.controller import Measurement, build_controller
from coord_nn_control.kernels import singular_values3
from coord_nn_control.params import controller_params
from coord_nn_control.safety import FaultKind
from coord_sim.errors import CoordSimError
from coord_sim.integrate import zoh_step
from coord_sim.params import build_chain, sim_params

from cells import THREE_ARMS

SIM = sim_params()
CHAIN = build_chain(SIM)
SMALL = {"nodes_D": 27, "nodes_C": 20, "nodes_G": 27}
X0 = np.array([-0.30, 0.55, -0.06])
REL = 1e-12
STRETCH = {"trajectory_offset": [0.5, 0.75, 0.0], "trajectory_amplitude": [-0.5, 0.0, 0.0],
           "trajectory_omega": [math.pi / 4] * 3, "trajectory_phase": [0.0] * 3}


def assert_close(a, b, what, scale=0.0):
    """Equal to REL relative to the larger magnitude of the arrays (or ``scale``)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert a.shape == b.shape, what
    scale = max(np.abs(a).max(initial=0.0), np.abs(b).max(initial=0.0), scale, 1e-300)
    err = np.abs(a - b).max(initial=0.0)
    assert err <= REL * scale, f"{what}: max difference {err:.3e} at scale {scale:.3e}"


def assert_same_step(fast, slow, k, weights):
    """``weights``: the weights behind the step (the GL products (29)-(31) are sums of terms
    |theta xi| much larger than the sum: rounding is relative to the terms)."""
    for name in ("tau", "u_M", "F_Ic", "x_o", "dx_o", "e_o", "de_o", "r_o", "F_I", "e_I"):
        assert_close(getattr(fast, name), getattr(slow, name), f"step {k}: {name}")
    for name in ("x", "dx", "ddx"):
        assert_close(getattr(fast.ref, name), getattr(slow.ref, name), f"step {k}: ref.{name}")
    for name, xi in zip("DCG", slow.estimate.xi or (None,) * 3):
        terms = 0.0 if weights is None or xi is None else np.abs(getattr(weights, name)) @ xi
        assert_close(getattr(fast.estimate, name), getattr(slow.estimate, name),
                     f"step {k}: estimate {name}", np.max(terms))
    a, b = fast.safety, slow.safety
    assert [f.kind for f in a.faults] == [f.kind for f in b.faults], f"step {k}"
    for name in ("holding", "latched", "speed", "clamped", "rate_limited", "adaptation",
                 "projected"):
        assert getattr(a, name) == getattr(b, name), f"step {k}: safety.{name}"
    for name in ("condition", "reference_condition"):
        x, y = getattr(a, name), getattr(b, name)
        assert (math.isnan(x) and math.isnan(y)) or x == y or \
            abs(x - y) <= REL * abs(y), f"step {k}: safety.{name} {x} != {y}"


def twins(overrides, sim=SIM):
    ctrl = build_controller(controller_params(overrides), sim)[0]
    checked = copy.deepcopy(ctrl)
    checked.compiled = False                      # the numpy path only
    return ctrl, checked


def run_twins(overrides, duration, x0=X0, corrupt=None, sim=SIM, chain=CHAIN):
    """The sampled loop driven by the compiled controller, its checked twin stepped with the
    same measurements; compared after every step. Returns the compiled controller and the
    outputs."""
    ctrl, checked = twins(overrides, sim)
    dt = ctrl.dt
    s = chain.state(x0, np.zeros(3))
    F_e = chain.forward_dynamics(s, np.zeros((chain.m, chain.n))).F_e
    outs = []
    for k in range(int(round(duration / dt))):
        meas = Measurement(k * dt, s.q, s.dq, F_e, s.x_o, s.dx_o)
        if corrupt:
            meas = corrupt(k, meas)
        used = checked.weights
        fast, slow = ctrl.step(meas), checked.step(meas)
        assert_same_step(fast, slow, k, used)
        for name in "DCG":
            assert_close(getattr(ctrl.weights, name), getattr(checked.weights, name),
                         f"step {k}: weights {name}")
        assert_close(ctrl.state.tau_prev, checked.state.tau_prev, f"step {k}: limiter")
        assert ctrl.state.lag == checked.state.lag and ctrl.fault_status.counts == \
            checked.fault_status.counts, f"step {k}"
        outs.append(fast)
        try:
            step = zoh_step(chain, s.x_o, s.dx_o, fast.tau, dt)
        except CoordSimError:
            break
        s, F_e = step.state, step.dynamics.F_e
    return ctrl, outs


def test_section5_controller_at_200_nodes():
    ctrl, outs = run_twins({}, 0.3)
    assert ctrl.compiled_steps == len(outs)


@pytest.mark.parametrize("overrides", [
    {"internal_force_law": "paper", "K_I": [0.5]},
    {"K_I": [0.8, 0.8, 0.8, 5.0, 5.0, 5.0]},
    {"adapt": False},
    {"boundary_layer": 0.05, "gamma_C": 3.0},
    {"network_input": "joints"},
    {"initial_weights": "zero"},
    {"torque_limit": [30.0, 20.0, 5.0], "torque_rate_limit": [2000.0]},
    {"adaptation_robustness": "sigma", "sigma": 0.5},
    {"adaptation_robustness": "e_modification", "e_modification_gain": 0.5},
    {"adaptation_robustness": "projection", "weight_bound": [0.01]},
    {"adaptation_robustness": "dead_zone", "dead_zone": 0.8},
], ids=["paper-law", "per-component-K_I", "no-adaptation", "boundary-layer", "joint-inputs", "zero-weights",
        "torque-limits", "sigma", "e-modification", "projection", "dead-zone"])
def test_variants(overrides):
    ctrl, outs = run_twins({**SMALL, **overrides}, 0.15)
    assert ctrl.compiled_steps == len(outs)
    if "torque_limit" in overrides:
        assert sum(o.safety.clamped + o.safety.rate_limited for o in outs) > 0
    if overrides.get("adaptation_robustness") == "projection":
        assert any(o.safety.projected for o in outs)
    if overrides.get("adaptation_robustness") == "dead_zone":
        assert {o.safety.adaptation for o in outs} == {"on", "dead_zone"}


def test_three_arms():
    sim = sim_params(THREE_ARMS)
    ctrl, outs = run_twins({**SMALL, **THREE_ARMS, "desired_internal_force": [0.0] * 9}, 0.1,
                           sim=sim, chain=build_chain(sim))
    assert ctrl.compiled_steps == len(outs)


def test_singularity_guard_look_ahead_slowdown_and_hold():
    """Towards the stretched arm: the look-ahead (computed in the kernel), the slowdown and
    the hold (left to the checked path) as before."""
    ctrl, outs = run_twins({**SMALL, **STRETCH}, 4.5, x0=np.array([0.0, 0.75, 0.0]))
    speeds = np.array([o.safety.speed for o in outs])
    looked = [o for o in outs[:ctrl.compiled_steps] if not math.isnan(o.safety.reference_condition)]
    assert speeds.min() < 0.5 and looked                  # both paths did their part
    assert 0 < ctrl.compiled_steps < len(outs)


@pytest.mark.parametrize("field", ["q", "dq", "F_e", "x_o", "t"])
def test_a_fault_trips_the_same_guard(field):
    def corrupt(k, meas):
        if k != 40:
            return meas
        bad = np.array(getattr(meas, field), dtype=float)
        bad.flat[0] = np.nan
        return dataclasses.replace(meas, **{field: bad})

    ctrl, outs = run_twins({**SMALL, "latch_faults": False}, 0.08, corrupt=corrupt)
    assert outs[40].safety.faults[0].kind is FaultKind.NON_FINITE_INPUT
    assert ctrl.compiled_steps == len(outs) - 1               # back on the compiled path after


def test_corrupted_gain_and_weights_trip_the_same_guard():
    ctrl, checked = twins(SMALL)
    s = CHAIN.state(X0, np.zeros(3))
    meas = Measurement(0.0, s.q, s.dq, np.zeros((2, 3)), s.x_o, s.dx_o)
    assert_same_step(ctrl.step(meas), checked.step(meas), 0, checked.weights)
    for c in (ctrl, checked):
        c.gains.Lambda[1] = np.nan
    meas = dataclasses.replace(meas, t=0.001)
    fast, slow = ctrl.step(meas), checked.step(meas)
    assert_same_step(fast, slow, 1, None)
    assert fast.safety.faults[0].kind is FaultKind.NON_FINITE_PARAMETER
    ctrl, checked = twins(SMALL)
    for c in (ctrl, checked):
        c.weights = dataclasses.replace(c.weights, C=c.weights.C.copy())
        c.weights.C.flat[5] = np.inf
    fast, slow = ctrl.step(meas), checked.step(meas)
    assert_same_step(fast, slow, 0, None)
    assert fast.safety.faults[0].kind is FaultKind.NON_FINITE_WEIGHTS
    assert ctrl.compiled_steps == 0


def test_singular_values_equal_lapack():
    rng = np.random.default_rng(3)
    out = np.empty(3)
    for scale in (1.0, 1e-3, 1e-8):
        for _ in range(50):
            U, _ = np.linalg.qr(rng.normal(size=(3, 3)))
            V, _ = np.linalg.qr(rng.normal(size=(3, 3)))
            J = U @ np.diag([2.0, 1.0, scale]) @ V.T
            singular_values3(J, out)
            np.testing.assert_allclose(out, np.linalg.svd(J, compute_uv=False), rtol=1e-12,
                                       atol=0 if scale == 1.0 else 1e-15)
    singular_values3(np.zeros((3, 3)), out)
    assert (out == 0).all()
