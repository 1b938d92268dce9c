"""The law of Section 4 (coord_nn_control.law) at n = 6 object coordinates and m = 2 arms,
on the UR5 pair's kinematics: every function against its equation written in numpy, RBF
families with a 6-D input (D, G) and a 12-D input (C), and the torque (32) checked through the
closed chain: its motion part produces exactly u_M on the box, its internal-force part
nothing (eq 21, J_o^T (J_o^T)^+ = I and J_o^T P = 0)."""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pinocchio")

from coord_nn_control import law  # noqa: E402
from coord_nn_control.rbf import RBFFamily  # noqa: E402
from coord_sim.closed_chain import grasp_maps  # noqa: E402
from coord_sim.spatial.cell import ur5_pair  # noqa: E402
from coord_sim.spatial.pinocchio_chain import PinocchioChain  # noqa: E402

N_NODES = 200


def test_law_serves_six_coordinates_and_two_arms() -> None:
    rng = np.random.default_rng(6)
    chain = PinocchioChain(ur5_pair())
    x_o = np.array([0.02, -0.03, 0.37, 0.08, -0.1, 0.15])
    dx_o = rng.normal(scale=0.2, size=6)
    s = chain.state(x_o, dx_o, chain.joint_positions(x_o))
    pinv_T, P = grasp_maps(s.J_o_stacked)                 # (12, 6), (12, 12)

    ref = np.array(chain.cell.x_o0) + rng.normal(scale=0.05, size=(3, 6))
    Lambda = np.full(6, 5.0)
    sig = np.empty((5, 6))
    law.reference_signals(ref, x_o, dx_o, Lambda, sig)
    e, de = ref[0] - x_o, ref[1] - dx_o
    np.testing.assert_allclose(sig, [e, de, ref[1] + Lambda * e - dx_o, ref[1] + Lambda * e,
                                     ref[2] + Lambda * de], atol=1e-15)

    lo, hi = np.array([-0.2, -0.2, 0.2, -0.5, -0.5, -0.5]), np.array([0.2, 0.2, 0.5, 0.5, 0.5, 0.5])
    fam_D = RBFFamily.from_box(lo, hi, N_NODES, (6, 6), layout="sobol")
    fam_C = RBFFamily.from_box(np.r_[lo, -np.ones(6)], np.r_[hi, np.ones(6)], N_NODES, (6, 6),
                               layout="sobol")
    fam_G = RBFFamily.from_box(lo, hi, N_NODES, 6, layout="sobol")
    assert (fam_D.dim, fam_C.dim, fam_G.dim) == (6, 12, 6)
    est = []
    for fam, z in ((fam_D, x_o), (fam_C, np.r_[x_o, dx_o]), (fam_G, x_o)):
        W = rng.normal(size=fam.weight_shape)
        xi = np.empty(N_NODES)
        law.rbf_activations(*fam.coefficients, z, xi)
        np.testing.assert_allclose(xi, fam.activations(z), rtol=1e-12)
        out = np.empty(fam.out_shape)
        (law.gl_matrix if len(fam.out_shape) == 2 else law.matvec)(W, xi, out)
        np.testing.assert_allclose(out, fam.evaluate(W, xi), rtol=1e-12)
        est.append((W, xi, out))
    D, C, G = (o for _, _, o in est)

    K_D, k_s = np.full(6, 20.0), 0.5
    u_M = np.empty(6)
    law.motion_force(D, C, G, sig, K_D, k_s, 0.0, u_M)
    np.testing.assert_allclose(u_M, D @ sig[law.XR2] + C @ sig[law.XR1] + G
                               + K_D * sig[law.R] + k_s * np.sign(sig[law.R]), rtol=1e-12)

    F_I, F_Id, F_prev = rng.normal(size=(3, 12))
    K_I = np.full(12, 4.0)
    F_Ic, e_I = np.empty(12), np.empty(12)
    law.internal_force_command(P, F_I, F_Id, K_I, F_prev, False, F_Ic, e_I)
    want = P @ (F_prev + (P @ F_Id + K_I * (P @ F_Id - F_I) - F_prev) / (1.0 + K_I))
    np.testing.assert_allclose(F_Ic, want, atol=1e-12)

    tau, tau_motion, tau_internal = (np.empty((2, 6)) for _ in range(3))
    law.joint_torque(s.J_e, pinv_T, u_M, F_Ic.reshape(2, 6), tau)
    law.joint_torque(s.J_e, pinv_T, u_M, np.zeros((2, 6)), tau_motion)
    law.joint_torque(s.J_e, pinv_T, np.zeros(6), F_Ic.reshape(2, 6), tau_internal)
    F = (pinv_T @ u_M + F_Ic).reshape(2, 6)
    np.testing.assert_allclose(tau, np.einsum("ikj,ik->ij", s.J_e, F), atol=1e-12)
    np.testing.assert_allclose(chain.object_force(s, tau_motion), u_M, atol=1e-10)
    assert np.abs(chain.object_force(s, tau_internal)).max() < 1e-10

    dt, gamma = 1e-3, 3.0
    for (W, xi, _), v in zip(est, (sig[law.XR2], sig[law.XR1], None)):
        new = np.empty_like(W)
        ok = (law.weight_step_vector(W, dt, gamma, sig[law.R], xi, new) if v is None
              else law.weight_step_matrix(W, dt, gamma, sig[law.R], v, xi, new))
        assert ok
        np.testing.assert_allclose(new, W + dt * gamma * RBFFamily.direction(xi, sig[law.R], v),
                                   rtol=1e-12, atol=1e-15)
