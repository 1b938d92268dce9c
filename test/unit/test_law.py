"""The law's functions (:mod:`coord_nn_control.law`) against the equations written with numpy."""
from __future__ import annotations

import numpy as np

from coord_nn_control import law
from coord_sim.kernels import grasp_maps
from coord_sim.params import build_chain, sim_params
from coord_sim.closed_chain import grasp_maps as numpy_grasp_maps

RNG = np.random.default_rng(7)


def projector(theta: float = 0.3):
    chain = build_chain(sim_params())
    pinv_T, P = np.empty((6, 3)), np.empty((6, 6))
    assert grasp_maps(chain.obj.points, theta, pinv_T, P)
    return chain, pinv_T, P


def test_worked_example_of_the_module_docstring():
    signals, u_M = np.empty((5, 1)), np.empty(1)
    law.reference_signals(np.array([[1.0], [0.0], [0.0]]), np.array([0.9]), np.array([0.0]),
                          np.array([2.0]), signals)
    np.testing.assert_allclose(signals[:, 0], [0.1, 0.0, 0.2, 0.2, 0.0], atol=1e-15)
    law.motion_force(np.zeros((1, 1)), np.zeros((1, 1)), np.zeros(1), signals, np.array([10.0]),
                     0.0, 0.0, u_M)
    np.testing.assert_allclose(u_M, [2.0], atol=1e-14)


def test_motion_force_is_eq_34_with_sgn_and_sat():
    D, C, G = RNG.normal(size=(3, 3)), RNG.normal(size=(3, 3)), RNG.normal(size=3)
    ref, x, dx, Lam, K_D = RNG.normal(size=(3, 3)), RNG.normal(size=3), RNG.normal(size=3), \
        np.array([3.0, 4.0, 5.0]), np.array([10.0, 20.0, 30.0])
    s = np.empty((5, 3))
    law.reference_signals(ref, x, dx, Lam, s)
    e, de = ref[0] - x, ref[1] - dx
    r = ref[1] + Lam * e - dx
    np.testing.assert_allclose(s, [e, de, r, ref[1] + Lam * e, ref[2] + Lam * de], atol=1e-14)
    for layer, slide in ((0.0, np.sign(r)), (0.5, np.clip(r / 0.5, -1, 1))):
        u = np.empty(3)
        law.motion_force(D, C, G, s, K_D, 2.0, layer, u)
        np.testing.assert_allclose(u, D @ s[4] + C @ s[3] + G + K_D * r + 2.0 * slide,
                                   atol=1e-12)


def test_compiled_grasp_maps_equal_numpys():
    chain, pinv_T, P = projector(0.3)
    J = chain.obj.grasp_jacobians(np.array([0.0, 0.0, 0.3])).reshape(-1, 3)
    ref_pinv, ref_P = numpy_grasp_maps(J)
    np.testing.assert_allclose(pinv_T, ref_pinv, atol=1e-13)
    np.testing.assert_allclose(P, ref_P, atol=1e-13)


def test_filtered_law_example_reaches_the_fixed_point():
    _, _, P = projector()
    w = P @ RNG.normal(size=6)
    K_I, zero = np.full(6, 0.8), np.zeros(6)
    F_Ic, e_I = np.empty(6), np.empty(6)
    law.internal_force_command(P, w, zero, K_I, zero, False, F_Ic, e_I)
    np.testing.assert_allclose(F_Ic, -0.8 * w / 1.8, atol=1e-12)
    np.testing.assert_allclose(e_I, -w, atol=1e-15)
    again = np.empty(6)
    law.internal_force_command(P, F_Ic + w, zero, K_I, F_Ic, False, again, e_I)
    np.testing.assert_allclose(again, F_Ic, atol=1e-12)
    paper = np.empty(6)
    law.internal_force_command(P, w, zero, K_I, zero, True, paper, e_I)
    np.testing.assert_allclose(paper, P @ (-0.8 * w), atol=1e-12)


def test_per_component_solve_and_continuous_force():
    _, _, P = projector()
    K_I, b = np.array([0.5, 1.0, 2.0, 3.0, 0.0, 4.0]), RNG.normal(size=6)
    y = law.internal_force_solve(P, K_I, b)
    np.testing.assert_allclose(P @ y, y, atol=1e-12)                     # internal
    np.testing.assert_allclose(P @ ((1.0 + K_I) * y), P @ b, atol=1e-12)  # P (I + K_I) y = P b
    F_Id, F_I0, F_Ic = RNG.normal(size=6), P @ RNG.normal(size=6), np.empty(6)
    law.continuous_internal_force(P, F_Id, K_I, F_I0, F_Ic)
    F_I = F_I0 + F_Ic                                          # (33) holds with this F_I
    np.testing.assert_allclose(F_Ic, P @ (P @ F_Id + K_I * (P @ F_Id - F_I)), atol=1e-11)


def test_joint_torque_is_eq_32():
    J_e, pinv_T = RNG.normal(size=(2, 3, 3)), RNG.normal(size=(6, 3))
    u_M, F_Ic, tau = RNG.normal(size=3), RNG.normal(size=(2, 3)), np.empty((2, 3))
    law.joint_torque(J_e, pinv_T, u_M, F_Ic, tau)
    F = (pinv_T @ u_M).reshape(2, 3) + F_Ic
    np.testing.assert_allclose(tau, np.einsum("ikj,ik->ij", J_e, F), atol=1e-12)


def test_weight_steps_are_eqs_35_to_37_and_flag_overflow():
    W, xi, r, v = RNG.normal(size=(3, 3, 4)), RNG.random(4), RNG.normal(size=3), \
        RNG.normal(size=3)
    out = np.empty_like(W)
    assert law.weight_step_matrix(W, 0.01, 2.0, r, v, xi, out)
    np.testing.assert_allclose(out, W + 0.01 * 2.0 * np.einsum("k,j,i->kji", r, v, xi),
                               atol=1e-14)
    G, outG = RNG.normal(size=(3, 4)), np.empty((3, 4))
    assert law.weight_step_vector(G, 0.01, 2.0, r, xi, outG)
    np.testing.assert_allclose(outG, G + 0.02 * np.outer(r, xi), atol=1e-14)
    assert not law.weight_step_vector(np.full((3, 4), 1.7e308), 1.0, 1e308, np.ones(3),
                                      np.ones(4), outG)
