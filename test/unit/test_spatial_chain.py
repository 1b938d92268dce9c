"""Physics checks of the spatial closed chain (coord_sim.spatial) without time integration
against MuJoCo: arm terms against MuJoCo's, Jacobians and rates against finite differences,
D_M symmetric positive definite, D_M' - 2 C_M skew, the reduced dynamics against the full
constrained equations, energy of the unforced chain, and the kinematics interface."""
from __future__ import annotations

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")
pytest.importorskip("pinocchio")

from coord_sim.params import build_chain, sim_params  # noqa: E402
from coord_sim.spatial import rigid_body  # noqa: E402
from coord_sim.spatial.arm_kinematics import (ArmKinematics, PinocchioArm,  # noqa: E402
                                              PlanarKinematics)
from coord_sim.spatial.cell import ur5_pair  # noqa: E402
from coord_sim.spatial.mujoco_plant import MujocoPlant  # noqa: E402
from coord_sim.spatial.pinocchio_chain import PinocchioChain  # noqa: E402

RNG = np.random.default_rng(14)


@pytest.fixture(scope="module")
def chain() -> PinocchioChain:
    return PinocchioChain(ur5_pair())


def moving_state(chain: PinocchioChain, x_o=(0.03, -0.02, 0.38, 0.1, -0.15, 0.2)):
    x_o = np.array(x_o)
    dx_o = np.array([0.2, -0.1, 0.15, 0.4, -0.3, 0.5])
    return chain.state(x_o, dx_o, chain.joint_positions(x_o))


def test_arm_terms_and_jacobians_match_mujoco(chain: PinocchioChain) -> None:
    plant = MujocoPlant(chain.cell)
    m, d, nv = plant.model, plant.data, plant.model.nv
    for _ in range(3):
        q, dq = RNG.uniform(-np.pi, np.pi, (2, 6)), RNG.normal(size=(2, 6))
        mujoco.mj_resetData(m, d)
        d.qpos[plant.arm_qpos], d.qvel[plant.arm_dofs] = q, dq
        mujoco.mj_forward(m, d)
        M, col = np.zeros((nv, nv)), np.zeros(nv)
        for j, unit in enumerate(np.eye(nv)):
            mujoco.mj_mulM(m, d, col, unit)
            M[:, j] = col
        for arm, qi, dqi, dofs, site in zip(chain.arms, q, dq, plant.arm_dofs, plant.tool_sites):
            np.testing.assert_allclose(arm.inertia(qi), M[np.ix_(dofs, dofs)], atol=1e-12)
            np.testing.assert_allclose(arm.bias(qi, dqi), d.qfrc_bias[dofs], atol=1e-11)
            jacp, jacr = np.zeros((3, nv)), np.zeros((3, nv))
            mujoco.mj_jacSite(m, d, jacp, jacr, site)
            np.testing.assert_allclose(arm.jacobian(qi), np.vstack([jacp, jacr])[:, dofs],
                                       atol=1e-12)
            np.testing.assert_allclose(arm.tip_pose(qi)[:3, 3], d.site_xpos[site], atol=1e-12)


def test_rates_match_finite_differences(chain: PinocchioChain) -> None:
    s, h = moving_state(chain), 1e-6
    arm, q, dq = chain.arms[0], s.q[0], s.dq[0]
    fd = (arm.jacobian(q + h * dq) - arm.jacobian(q - h * dq)) / (2 * h)
    np.testing.assert_allclose(arm.jacobian_dot(q, dq), fd, atol=1e-8)
    x, dx, r = s.x_o, s.dx_o, chain.points[0]
    fd = (rigid_body.grasp_jacobian(x + h * dx, r) - rigid_body.grasp_jacobian(x - h * dx, r)) \
        / (2 * h)
    np.testing.assert_allclose(rigid_body.grasp_jacobian_dot(x, dx, r), fd, atol=1e-8)
    # J_oi x_o' is the tip twist: the same as the arm's J_ei q_i' (eq 13)
    np.testing.assert_allclose(s.J_o[0] @ dx, s.J_e[0] @ s.dq[0], atol=1e-12)
    T0, T1 = (rigid_body.pose_matrix(x + k * h * dx) @ chain.cell.grasps[0] for k in (-1, 1))
    np.testing.assert_allclose((T1[:3, 3] - T0[:3, 3]) / (2 * h), (s.J_o[0] @ dx)[:3], atol=1e-8)


def test_object_space_model_invariants(chain: PinocchioChain) -> None:
    s, h = moving_state(chain), 1e-6
    M = chain.model(s)
    assert np.allclose(M.D_M, M.D_M.T, atol=1e-12)
    assert np.linalg.eigvalsh(M.D_M).min() > 0.01
    D = [chain.model(chain.state(s.x_o + k * h * s.dx_o, s.dx_o, s.q + k * h * s.dq)).D_M
         for k in (-1, 1)]
    N = (D[1] - D[0]) / (2 * h) - 2 * M.C_M
    print(f"\nmin eig D_M {np.linalg.eigvalsh(M.D_M).min():.3f}, skew residual "
          f"{np.abs(N + N.T).max() / np.abs(N).max():.1e}")
    assert np.abs(N + N.T).max() < 1e-6 * np.abs(N).max()


def test_reduced_dynamics_match_the_constrained_equations(chain: PinocchioChain) -> None:
    """Eq (17) with (15) and (5) against arms + box + 12 acceleration constraints solved as
    one system (unknowns q'', x_o'', F_e)."""
    s = moving_state(chain)
    tau = RNG.normal(scale=5.0, size=(2, 6))
    ddx, F = chain.forward_dynamics(s, tau)
    D_o, C_o, G_o = chain.box_terms(s)
    K, b = np.zeros((30, 30)), np.zeros(30)
    for i, arm in enumerate(chain.arms):
        r, c = slice(6 * i, 6 * i + 6), slice(18 + 6 * i, 24 + 6 * i)
        K[r, r], K[r, c] = arm.inertia(s.q[i]), s.J_e[i].T
        b[r] = tau[i] - arm.bias(s.q[i], s.dq[i])
        K[12:18, c] = -s.J_o[i].T
        K[c, r], K[c, 12:18] = s.J_e[i], -s.J_o[i]
        b[c] = s.dJ_o[i] @ s.dx_o - s.dJ_e[i] @ s.dq[i]
    K[12:18, 12:18] = D_o
    b[12:18] = -C_o @ s.dx_o - G_o
    sol = np.linalg.solve(K, b)
    np.testing.assert_allclose(sol[12:18], ddx, atol=1e-9)
    np.testing.assert_allclose(sol[18:].reshape(2, 6), F, atol=1e-9)


def test_energy_of_the_unforced_chain_is_conserved(chain: PinocchioChain) -> None:
    """tau = 0 with gravity, 0.2 s of RK4 at 1 ms: the chain falls and its energy stays."""
    import pinocchio as pin

    box = chain.cell.box

    def energy(y):
        s = chain.unpack(y)
        E = sum(pin.computeKineticEnergy(a.model, a.data, qi, dqi)
                + pin.computePotentialEnergy(a.model, a.data, qi)
                for a, qi, dqi in zip(chain.arms, s.q, s.dq))
        D_o = rigid_body.box_dynamics(box.mass, box.inertia, 0.0, s.x_o, s.dx_o)[0]
        return E + 0.5 * s.dx_o @ D_o @ s.dx_o + box.mass * chain.cell.gravity * s.x_o[2]

    x0 = np.array(chain.cell.x_o0)
    y = np.concatenate([x0, np.zeros(6), chain.joint_positions(x0).ravel()])
    E0, drift = energy(y), 0.0
    for _ in range(200):
        y = chain.rk4(y, np.zeros((2, 6)), 1e-3)
        drift = max(drift, abs(energy(y) - E0))
    assert abs(y[2] - x0[2]) > 0.05            # it fell
    print(f"\nenergy drift {drift:.1e} J of {abs(E0):.1f} J, fall {x0[2] - y[2]:.3f} m")
    assert drift < 1e-8                       # J


def test_kinematics_interface_has_both_arms(chain: PinocchioChain) -> None:
    planar = build_chain(sim_params())
    x_o = np.array([-0.3, 0.55, -0.06])
    s = planar.state(x_o, np.zeros(3))
    kin = [PlanarKinematics(arm, grasp) for arm, grasp in zip(planar.arms, planar.obj.grasps)]
    for k, q, J in zip(kin, s.q, s.J_e):
        assert isinstance(k, ArmKinematics) and k.dim == 3
        np.testing.assert_allclose(k.jacobian(q), J, atol=1e-15)
        np.testing.assert_allclose(k.object_pose(q), x_o, atol=1e-12)
    spatial = moving_state(chain)
    for arm, q in zip(chain.arms, spatial.q):
        assert isinstance(arm, ArmKinematics) and arm.dim == 6 and isinstance(arm, PinocchioArm)
        np.testing.assert_allclose(arm.object_pose(q), spatial.x_o, atol=1e-12)


def test_plant_wrenches_carry_the_box_at_the_static_hold(chain: PinocchioChain) -> None:
    """At the static torque (zero internal force) each tool carries half the box's weight:
    F_e = (0, 0, m g / 2, 0, 0, 0) in world axes, and the wrist sensor reads it in tool axes."""
    x0 = np.array(chain.cell.x_o0)
    q0 = chain.joint_positions(x0)
    plant = MujocoPlant(chain.cell)
    plant.reset(q0, x0)
    for _ in range(20):
        plant.step(chain.static_torque(x0, q0))
    half = chain.cell.box.mass * chain.cell.gravity / 2.0
    np.testing.assert_allclose(plant.wrenches(), [[0, 0, half, 0, 0, 0]] * 2, atol=1e-5)
    for F, W, site in zip(plant.wrenches(), plant.wrist_wrenches(), plant.tool_sites):
        R = plant.data.site_xmat[site].reshape(3, 3)
        np.testing.assert_allclose(W, np.r_[R.T @ F[:3], R.T @ F[3:]], atol=1e-12)
    # tool z points into the box along x: the weight is along a tool's x or y axis
    assert abs(plant.wrist_wrenches()[0, 2]) < 1e-5


def test_link_scale_scales_the_arm_dynamics(chain: PinocchioChain) -> None:
    """D and G are linear in the inertial parameters: scaling every link by 1.1 scales them."""
    heavy = PinocchioChain(chain.cell, link_scale=1.1)
    q, dq = RNG.normal(size=6), RNG.normal(size=6)
    for a, b in zip(chain.arms, heavy.arms):
        np.testing.assert_allclose(b.inertia(q), 1.1 * a.inertia(q), rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(b.bias(q, dq), 1.1 * a.bias(q, dq), rtol=1e-12, atol=1e-12)
