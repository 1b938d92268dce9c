"""The vectorised controller core against its per-element twin
(:class:`benchmarks.reference_controller.ReferenceController`): the same torques, internal-force
commands, monitored signals and weights, step by step in the Section 5 closed loop, for both
internal-force laws and with adaptation on and off. Any optimisation of the core must keep
these passing."""
import numpy as np
import pytest

from coord_nn_control.controller import ControllerInputError, Measurement, build_controller
from coord_nn_control.params import controller_params
from benchmarks.reference_controller import ReferenceController
from coord_sim.integrate import zoh_step
from coord_sim.params import build_chain, sim_params

SIM = sim_params()
CHAIN = build_chain(SIM)
SMALL = {"nodes_D": 27, "nodes_C": 20, "nodes_G": 27}
REL = 1e-9


def assert_close(a, b, what):
    """Equal to REL relative to the larger magnitude of the array."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert a.shape == b.shape, what
    scale = max(np.abs(a).max(initial=0.0), np.abs(b).max(initial=0.0), 1e-300)
    err = np.abs(a - b).max(initial=0.0)
    assert err <= REL * scale, f"{what}: max difference {err:.3e} at scale {scale:.3e}"


def assert_same_output(fast, slow, k):
    for name in ("tau", "u_M", "F_Ic", "x_o", "dx_o", "e_o", "de_o", "r_o", "F_I", "e_I"):
        assert_close(getattr(fast, name), getattr(slow, name), f"step {k}: {name}")
    for name in ("x", "dx", "ddx"):
        assert_close(getattr(fast.ref, name), getattr(slow.ref, name), f"step {k}: ref.{name}")
    for name in ("D", "C", "G"):
        assert_close(getattr(fast.estimate, name), getattr(slow.estimate, name),
                     f"step {k}: estimate {name}")
    for a, b, name in zip(fast.estimate.xi, slow.estimate.xi, "DCG"):
        assert_close(a, b, f"step {k}: xi_{name}")


def assert_same_weights(fast, slow, k):
    for name in ("D", "C", "G"):
        assert_close(getattr(fast.weights, name), getattr(slow.weights, name),
                     f"step {k}: weights {name}")


def closed_loop(overrides, steps=20, sim=SIM, chain=CHAIN):
    """Run ``steps`` of the sampled Section 5 loop driven by the vectorised controller and
    step the reference with the same measurements; compare after every step."""
    ctrl, _ = build_controller(controller_params(overrides), sim)
    ref = ReferenceController(ctrl)
    assert_same_weights(ctrl, ref, -1)
    s = chain.state(sim.initial_pose, sim.initial_velocity)
    F_e = chain.forward_dynamics(s, np.zeros((chain.m, chain.n))).F_e
    initial = ctrl.weights.flat().copy()
    dt = ctrl.dt
    for k in range(steps):
        meas = Measurement(k * dt, s.q, s.dq, F_e, s.x_o, s.dx_o)
        fast, slow = ctrl.step(meas), ref.step(meas)
        assert_same_output(fast, slow, k)
        assert_same_weights(ctrl, ref, k)
        step = zoh_step(chain, s.x_o, s.dx_o, fast.tau, dt)
        s, F_e = step.state, step.dynamics.F_e
    return ctrl, initial


@pytest.mark.parametrize("law", ["filtered", "paper"])
@pytest.mark.parametrize("adapt", [True, False])
def test_reference_equals_controller_in_closed_loop(law, adapt):
    ctrl, initial = closed_loop({**SMALL, "internal_force_law": law, "adapt": adapt,
                                 "desired_internal_force": [3.0, -1.0, 0.2, -2.0, 1.5, 0.1]})
    moved = np.abs(ctrl.weights.flat() - initial).max()
    assert (moved > 0) == adapt           # the comparison covered weight updates (or none)


def test_reference_equals_controller_with_boundary_layer_and_remark_4_1():
    """Sliding term sat(r / width), object state and network inputs from arm 2's joints."""
    closed_loop({**SMALL, "k_s": 2.0, "boundary_layer": 0.05, "K_I": [0.5] * 6,
                 "object_state_source": "kinematics", "network_input": "joints",
                 "reference_arm": 2}, steps=10)


def test_reference_equals_controller_with_sign_switching():
    closed_loop({**SMALL, "k_s": 1.0, "initial_weights": "zero"}, steps=10)


def test_reference_equals_controller_with_three_arms():
    sim = sim_params({"arm_bases": [-1.3, 0.0, 1.3, 0.0, 0.0, 2.2],
                      "elbows": [-1.0, 1.0, 1.0],
                      "grasp_points": [-0.2, 0.0, 0.2, 0.0, 0.0, 0.15],
                      "grasp_angles": [0.0, np.pi, np.pi / 2]})
    shared = {k: sim[k] for k in ("arm_bases", "elbows", "grasp_points", "grasp_angles")}
    closed_loop({**SMALL, **shared, "desired_internal_force": [1.0] * 9}, steps=10,
                sim=sim, chain=build_chain(sim))


@pytest.mark.parametrize("law", ["filtered", "paper"])
def test_reference_equals_controller_at_the_default_200_nodes(law):
    closed_loop({"internal_force_law": law}, steps=1)


def test_reference_rejects_what_the_controller_rejects():
    ctrl, _ = build_controller(controller_params(SMALL), SIM)
    ref = ReferenceController(ctrl)
    s = CHAIN.state(SIM.initial_pose, SIM.initial_velocity)
    bad = Measurement(0.0, np.full((2, 3), np.nan), s.dq, np.zeros((2, 3)), s.x_o, s.dx_o)
    before = ref.weights.flat().copy()
    with pytest.raises(ControllerInputError):
        ref.step(bad)
    out = ctrl.step(bad)          # the core holds instead of raising (coord_nn_control.safety)
    assert out.safety.holding and np.isfinite(out.tau).all()
    np.testing.assert_array_equal(ref.weights.flat(), before)
    np.testing.assert_array_equal(ctrl.weights.flat(), before)
    with pytest.raises(TypeError, match="NetworkEstimator"):
        ReferenceController(build_controller(controller_params({"estimator": "model"}), SIM)[0])
