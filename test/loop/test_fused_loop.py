"""The fused offline loop (:func:`coord_nn_control.fused_loop.run_fused`) against the reference
sampled loop (:func:`coord_nn_control.closed_loop.run_sampled`): the same run, every logged
quantity and the controller's state afterwards to 1e-12, in the Section 5 cases and where
steps leave the compiled blocks for the checked path (slowdown and hold near a singularity),
with torque limits acting, with a reference sequence and at a divergence."""
import copy
import math

import numpy as np
import pytest

from coord_nn_control.closed_loop import run_sampled
from coord_nn_control.controller import build_controller
from coord_nn_control.experiment import CASES
from coord_nn_control.fused_loop import run_fused
from coord_nn_control.params import controller_params
from coord_nn_control.reference_generator import ReferenceItem
from coord_sim.params import build_chain, sim_params

SIM = sim_params()
CHAIN = build_chain(SIM)
TOL = 1e-12
SMALL = {"nodes_D": 27, "nodes_C": 20, "nodes_G": 27}
STRETCH = {"trajectory_offset": [0.5, 0.75, 0.0], "trajectory_amplitude": [-0.5, 0.0, 0.0],
           "trajectory_omega": [math.pi / 4] * 3, "trajectory_phase": [0.0] * 3}
SERIES = ("t", "x_o", "dx_o", "x_d", "dx_d", "tau", "F_I", "e_I", "weight_norm", "holding",
          "speed", "clamped", "rate_limited", "norms")
MODELS = ("D_M", "D_hat", "C_M", "C_hat", "G_M", "G_hat")


def counted(ctrl):
    """Count the steps that go through ``ctrl.step`` (outside the compiled blocks)."""
    ctrl.python_steps, inner = 0, ctrl.step

    def step(meas):
        ctrl.python_steps += 1
        return inner(meas)

    ctrl.step = step
    return ctrl


def build(overrides):
    true = CHAIN if overrides.get("estimator") == "model" else None
    return build_controller(controller_params(overrides), SIM, true_chain=true)[0]


@pytest.fixture(scope="module")
def section5():
    """The Section 5 controller (its weight fit takes seconds: built once)."""
    return build({})


def compare(prototype, duration, x0=SIM.initial_pose, schedule=(), check=True, chain=CHAIN):
    """Both loops from the same start with copies of the controller ``prototype``; asserts
    equality and returns (fused log, reference log, fused controller)."""
    ctrls = [counted(copy.deepcopy(prototype)) for _ in range(2)]
    ref = run_sampled(chain, ctrls[0], x0, SIM.initial_velocity, duration, schedule=schedule,
                      check=check)
    fused = run_fused(chain, ctrls[1], x0, SIM.initial_velocity, duration, schedule=schedule,
                      check=check)
    a, b = ref.arrays(), fused.arrays()
    assert ref.error == fused.error and ref.diverged_at == fused.diverged_at
    assert ref.first_fault() == fused.first_fault()
    for name in SERIES:
        np.testing.assert_allclose(b[name], a[name], rtol=TOL, atol=TOL, err_msg=name)
    for c, name in enumerate(MODELS):
        np.testing.assert_allclose(b[name], np.asarray([row[c] for row in ref.models]),
                                   rtol=TOL, atol=TOL, err_msg=name)
    for name in ("condition", "reference_condition"):
        np.testing.assert_allclose(b[name], [getattr(s, name) for s in ref.safety],
                                   rtol=TOL, atol=TOL, err_msg=name)
    assert [s.adaptation for s in ref.safety] == [("off", "on", "frozen", "dead_zone")[int(i)]
                                                  for i in b["adaptation"]]
    r, f = ctrls
    if r.weights is not None:
        for name in "DCG":
            np.testing.assert_allclose(getattr(f.weights, name), getattr(r.weights, name),
                                       rtol=TOL, atol=TOL)
    np.testing.assert_allclose(f.state.F_Ic_prev, r.state.F_Ic_prev, rtol=TOL, atol=TOL)
    np.testing.assert_allclose(f.state.tau_prev, r.state.tau_prev, rtol=TOL, atol=TOL)
    assert (f.limiter.total_clamped, f.limiter.total_rate_limited, f.state.t_last,
            f.state.lag) == (r.limiter.total_clamped, r.limiter.total_rate_limited,
                             r.state.t_last, r.state.lag)
    assert f.fault_status.counts == r.fault_status.counts
    return fused, ref, f


@pytest.mark.parametrize("case", ["adaptive", "non-adaptive"])
def test_section5_cases_equal_the_reference_loop(section5, case):
    ctrl = copy.deepcopy(section5)
    ctrl.set_params(**CASES[case])
    fused, _, ctrl = compare(ctrl, 1.0)
    assert fused.rows == 1001 and ctrl.python_steps == 1       # the start, then one block
    adapted = np.ptp(fused.arrays()["weight_norm"]) > 0
    assert adapted == (case == "adaptive")


def test_exact_model_runs_every_step_through_the_controller():
    _, _, ctrl = compare(build(CASES["exact-model"]), 0.2)
    assert ctrl.python_steps == 201                 # no compiled step for the model estimator


def test_slowdown_and_hold_leave_the_blocks_and_resume():
    """Towards the stretched arm: the clock slows (checked path), speeds up again (blocks),
    then the singular hold latches."""
    fused, ref, ctrl = compare(build({**SMALL, **STRETCH}), 4.5, x0=np.array([0.0, 0.75, 0.0]),
                               check=False)
    a = fused.arrays()
    assert a["speed"].min() == 0.0 and a["holding"].sum() > 100
    assert fused.first_fault()["kind"] == "singular"
    assert 100 < ctrl.python_steps < 0.5 * fused.rows


def test_torque_limits_acting_inside_the_blocks():
    fused, _, ctrl = compare(build({**SMALL, "torque_limit": [30.0, 20.0, 5.0],
                                    "torque_rate_limit": [2000.0]}), 0.5)
    a = fused.arrays()
    assert a["clamped"].sum() > 100 and a["rate_limited"].sum() > 100
    assert ctrl.python_steps == 1


def test_reference_sequence_target_then_paper():
    schedule = (ReferenceItem(0.2, "target", ((-0.25, 0.6, 0.0),)),
                ReferenceItem(0.4, "paper"))
    fused, _, _ = compare(build(SMALL), 0.6, schedule=schedule)
    assert np.abs(np.diff(fused.arrays()["x_d"][:, 0])).max() > 0


def test_divergence_stops_the_block_at_the_same_step():
    """The paper's law (33) at K_I = 5 without torque guards diverges within 0.1 s."""
    fused, ref, ctrl = compare(build({**SMALL, "internal_force_law": "paper", "K_I": [5.0],
                                      "torque_limit": [0.0], "torque_rate_limit": [0.0]}),
                               0.2)
    assert fused.diverged_at is not None and fused.diverged_at < 0.1
    assert fused.rows == len(ref.t) == round(fused.diverged_at / 1e-3) + 1
    assert ctrl.python_steps == 1                      # found inside the block
