"""Per-component K_I: the filtered law (numpy and compiled) and the continuous loop's exact
internal-force solve satisfy (33) and ``e_I = (I + K_I)_P^-1 w`` component by component, with
``(I + K_I)_P^-1`` the inverse of I + K_I on the internal forces and ``w = -F_I0`` the error
that the motion torque's internal force F_I0 leaves under the feed-forward F_Ic = F_Id."""
import numpy as np
import pytest

from coord_nn_control.closed_loop import continuous_law
from coord_nn_control.controller import build_controller
from coord_nn_control.law import internal_force_solve
from coord_nn_control.params import controller_params
from coord_sim.params import build_chain, sim_params
from coord_sim.closed_chain import grasp_maps

SIM = sim_params()
CHAIN = build_chain(SIM)
SMALL = {"nodes_D": 27, "nodes_C": 20, "nodes_G": 27}
K_I = [0.8, 0.8, 0.8, 5.0, 5.0, 5.0]
F_ID = [4.0, 1.0, 0.5, -4.0, -1.0, -0.2]


def inverse_on_internal(P, K):
    """(P (I + K) P)^+ by the pseudo-inverse (independent of internal_force_solve)."""
    return np.linalg.pinv(P @ np.diag(1.0 + K) @ P, rcond=1e-10)


@pytest.fixture(scope="module")
def state():
    s = CHAIN.state(np.array([-0.2, 0.7, 0.05]), np.array([0.1, -0.2, 0.3]))
    return s, grasp_maps(s.J_o_stacked)[1]


def test_continuous_loop_solves_33_per_component(state):
    s, P = state
    ctrl, _ = build_controller(controller_params({**SMALL, "K_I": K_I,
                                                  "desired_internal_force": F_ID}), SIM)
    out, _ = continuous_law(CHAIN, ctrl, 0.3, np.concatenate([s.x_o, s.dx_o]), ctrl.weights)
    K = np.asarray(K_I)
    F_Id = P @ np.asarray(F_ID)
    F_Ic, e_I = out.F_Ic.ravel(), out.e_I.ravel()
    # the internal force the plant really develops under the torque
    F_I = CHAIN.forward_dynamics(s, out.tau).F_I.ravel()
    np.testing.assert_allclose(out.F_I.ravel(), F_I, atol=1e-9)
    np.testing.assert_allclose(e_I, F_Id - F_I, atol=1e-9)
    assert np.linalg.norm(F_Ic) > 1.0
    residual = F_Ic - P @ (F_Id + K * e_I)                         # (33)
    assert np.abs(residual).max() < 1e-9 * np.abs(F_Ic).max()
    F_I0 = F_I - F_Ic
    w = -F_I0
    np.testing.assert_allclose(e_I, inverse_on_internal(P, K) @ w, atol=1e-9)
    # the component-wise K_I / (1 + K_I) of the old solve violates (33) by newtons
    old = P @ (F_Id - K / (1.0 + K) * F_I0)
    old_e = F_Id - (F_I0 + old)
    assert np.abs(old - P @ (F_Id + K * old_e)).max() > 0.1


def test_filtered_law_reaches_the_fixed_point_in_one_step(state):
    s, P = state
    ctrl, _ = build_controller(controller_params({**SMALL, "K_I": K_I,
                                                  "desired_internal_force": F_ID}), SIM)
    K, F_Id = np.asarray(K_I), P @ np.asarray(F_ID)
    w0 = P @ np.array([3.0, -2.0, 0.4, 1.0, 2.5, -0.7])   # the motion torque's internal force
    prev = P @ np.array([1.0, 0.5, 0.0, -1.0, 0.2, 0.1])
    F_Ic, e_I = ctrl.internal_force_command(P, (prev + w0).reshape(2, 3), prev.reshape(2, 3))
    # the sampled loop: the next measured internal force is F_Ic + w0
    F_Ic = F_Ic.ravel()
    e_next = F_Id - (F_Ic + w0)
    assert np.abs(F_Ic - P @ (F_Id + K * e_next)).max() < 1e-9 * np.abs(F_Ic).max()   # (33)
    np.testing.assert_allclose(e_next, inverse_on_internal(P, K) @ -w0, atol=1e-9)
    again, _ = ctrl.internal_force_command(P, (F_Ic + w0).reshape(2, 3), F_Ic.reshape(2, 3))
    np.testing.assert_allclose(again.ravel(), F_Ic, atol=1e-9)      # a fixed point


def test_solve_equals_the_scalar_formula_for_one_common_gain(state):
    _, P = state
    b = np.array([3.0, -2.0, 0.4, 1.0, 2.5, -0.7])
    np.testing.assert_allclose(internal_force_solve(P, np.full(6, 0.8), b), P @ b / 1.8,
                               atol=1e-12)
    with pytest.raises(AssertionError):
        np.testing.assert_allclose(internal_force_solve(P, np.asarray(K_I), b),
                                   P @ (b / (1.0 + np.asarray(K_I))), atol=1e-3)
