"""Closed-chain invariants along the Section 5 trajectory, the reduced model against the full
constrained system, energy conservation, sampled-data stepping and bad input."""
import numpy as np
import pytest

from coord_nn_control.trajectory import SinusoidTrajectory
from coord_sim.closed_chain import internal_force
from coord_sim.errors import InvalidInputError, SingularConfigurationError, UnreachablePoseError
from coord_sim.integrate import rk4_step, simulate_ivp, simulate_rk4, zoh_step
from coord_sim.params import build_chain, sim_params

TRAJ = SinusoidTrajectory.section5()
TIMES = np.linspace(0.0, 2.0, 41)


@pytest.fixture(scope="module", params=["paper", "physical"])
def chain(request):
    return build_chain(sim_params({"arm_model": request.param}))


def states(chain):
    for t in TIMES:
        ref = TRAJ(t)
        yield t, ref, chain.state(ref.x, ref.dx)


def test_section5_geometry_stays_far_from_singular():
    chain = build_chain(sim_params())
    sigma = np.array([chain.min_singular_values(TRAJ(t).x) for t in np.linspace(0, 2, 401)])
    assert sigma.min() > 0.45
    s0 = chain.state(sim_params().initial_pose, np.zeros(3))
    assert s0.q[0, 1] < 0 < s0.q[1, 1]           # both elbows up
    for arm, q, pose in zip(chain.arms, s0.q, chain.obj.grasp_poses(s0.x_o)):
        np.testing.assert_allclose(arm.forward_kinematics(q), pose, atol=1e-12)


def test_inertia_matrices_symmetric_positive_definite(chain):
    for _, _, s in states(chain):
        D_M = chain.model(s).D_M
        for arm, q in zip(chain.arms, s.q):
            D = arm.inertia_matrix(q)
            np.testing.assert_allclose(D, D.T, atol=1e-14)
            assert np.linalg.eigvalsh(D).min() > 1e-3
        np.testing.assert_allclose(D_M, D_M.T, atol=1e-12)
        assert np.linalg.eigvalsh(D_M).min() > 0.5


def test_DM_dot_minus_2CM_is_skew_symmetric_along_the_trajectory(chain):
    h = 1e-6
    worst = 0.0
    for t, ref, s in states(chain):
        # D_M' along the path, by central differences in time
        dD = (chain.model(chain.state(TRAJ(t + h).x, TRAJ(t + h).dx)).D_M
              - chain.model(chain.state(TRAJ(t - h).x, TRAJ(t - h).dx)).D_M) / (2 * h)
        N = dD - 2 * chain.model(s).C_M
        scale = np.abs(N).max()
        worst = max(worst, np.abs(N + N.T).max() / scale)
    assert worst < 1e-6


def test_joint_velocities_satisfy_the_velocity_constraint(chain):
    for _, ref, s in states(chain):
        for arm, q, dq, Jo in zip(chain.arms, s.q, s.dq, s.J_o):
            np.testing.assert_allclose(arm.jacobian(q) @ dq, Jo @ ref.dx, atol=1e-12)   # eq 13


def test_grasp_jacobians_are_the_derivatives_of_the_grasp_poses(chain):
    """J_oi (eq 12) by central differences of the tip poses, J_oi' of J_oi along x_o'; the
    compiled chain's J_o and J_o' are the object's to the last bit (one formula)."""
    obj, h = chain.obj, 1e-6
    for _, ref, s in states(chain):
        fd = np.stack([(obj.grasp_poses(ref.x + h * e) - obj.grasp_poses(ref.x - h * e))
                       / (2 * h) for e in np.eye(3)], axis=-1)
        np.testing.assert_allclose(obj.grasp_jacobians(ref.x), fd, rtol=0, atol=1e-9)
        dfd = (obj.grasp_jacobians(ref.x + h * ref.dx) - obj.grasp_jacobians(
            ref.x - h * ref.dx)) / (2 * h)
        np.testing.assert_allclose(obj.grasp_jacobians_dot(ref.x, ref.dx), dfd, rtol=0,
                                   atol=1e-9)
        compiled = chain.sampled(np.concatenate([ref.x, ref.dx]), np.zeros((2, 3)))[0]
        assert np.array_equal(compiled.J_o, s.J_o) and np.array_equal(compiled.dJ_o, s.dJ_o)


def full_system(chain, s, tau):
    """The 6 arm equations (5), the 3 object equations (7)-(8) and the 6 acceleration
    constraints J_e q'' + J_e' q' = J_o x'' + J_o' x' solved together for (q'', x'', F_e)."""
    m, n = chain.m, chain.n
    N = m * n
    K = np.zeros((2 * N + n, 2 * N + n))
    b = np.zeros(2 * N + n)
    for i, arm in enumerate(chain.arms):
        rows = slice(i * n, (i + 1) * n)
        K[rows, rows] = arm.inertia_matrix(s.q[i])
        K[rows, N + n + i * n:N + n + (i + 1) * n] = arm.jacobian(s.q[i]).T
        b[rows] = tau[i] - arm.coriolis_matrix(s.q[i], s.dq[i]) @ s.dq[i] - arm.gravity_vector(s.q[i])
        crow = slice(N + n + i * n, N + n + (i + 1) * n)
        K[crow, rows] = arm.jacobian(s.q[i])
        K[crow, N:N + n] = -s.J_o[i]
        b[crow] = s.dJ_o[i] @ s.dx_o - arm.jacobian_dot(s.q[i], s.dq[i]) @ s.dq[i]
    K[N:N + n, N:N + n] = chain.obj.inertia_matrix()
    K[N:N + n, N + n:] = -s.J_o_stacked.T
    b[N:N + n] = -chain.obj.gravity_vector()
    sol = np.linalg.solve(K, b)
    return sol[:N].reshape(m, n), sol[N:N + n], sol[N + n:].reshape(m, n)


def test_reduced_dynamics_equal_the_full_constrained_system(chain):
    rng = np.random.default_rng(3)
    for _, ref, s in states(chain):
        tau = rng.normal(scale=20.0, size=(chain.m, chain.n))
        dyn = chain.forward_dynamics(s, tau)
        ddq, ddx, F_e = full_system(chain, s, tau)
        np.testing.assert_allclose(dyn.ddx_o, ddx, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(dyn.ddq, ddq, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(dyn.F_e, F_e, rtol=1e-9, atol=1e-8)
        # eq 17 holds with u_M of eq 21
        M = chain.model(s)
        np.testing.assert_allclose(M.D_M @ dyn.ddx_o + M.C_M @ s.dx_o + M.G_M,
                                   chain.object_force(s, tau), atol=1e-9)


def test_internal_force_is_in_the_null_space_of_JoT(chain):
    rng = np.random.default_rng(4)
    for _, _, s in states(chain):
        dyn = chain.forward_dynamics(s, rng.normal(scale=20.0, size=(chain.m, chain.n)))
        np.testing.assert_allclose(s.J_o_stacked.T @ dyn.F_I.ravel(), 0.0, atol=1e-10)
        # F_e - F_I is the motion part (J_o^T)^+ F_o of eq 9
        F_o = s.J_o_stacked.T @ dyn.F_e.ravel()
        np.testing.assert_allclose(dyn.F_e.ravel() - dyn.F_I.ravel(),
                                   np.linalg.pinv(s.J_o_stacked.T) @ F_o, atol=1e-10)
    assert np.abs(dyn.F_I).max() > 1.0      # random torques squeeze the object


def energy(chain, s):
    return chain.kinetic_energy(s) + chain.potential_energy(s)


@pytest.mark.parametrize("model", ["paper", "physical"])
def test_energy_is_conserved_without_gravity(model):
    chain = build_chain(sim_params({"arm_model": model, "gravity": 0.0}))
    s = chain.state(sim_params().initial_pose, [0.1, 0.05, 0.2])
    e0, tau, dt = energy(chain, s), np.zeros((2, 3)), 1e-3
    y = np.concatenate([s.x_o, s.dx_o])
    for _ in range(5000):
        y = rk4_step(chain, y, tau, dt)
    s = chain.state(y[:3], y[3:])
    assert np.linalg.norm(y[:3] - sim_params().initial_pose) > 0.3    # it really moved
    assert abs(energy(chain, s) - e0) / e0 < 1e-6


def test_energy_is_conserved_with_gravity():
    chain = build_chain(sim_params())
    s = chain.state(sim_params().initial_pose, np.zeros(3))
    e0, tau = energy(chain, s), np.zeros((2, 3))
    kinetic = []
    for _ in range(600):                          # it falls; after ~0.9 s an arm is stretched out
        s = zoh_step(chain, s.x_o, s.dx_o, tau, 1e-3).state
        kinetic.append(chain.kinetic_energy(s))
    assert max(kinetic) > 10.0
    assert abs(energy(chain, s) - e0) / max(kinetic) < 1e-6


def test_printed_coriolis_does_not_conserve_energy():
    chain = build_chain(sim_params({"coriolis": "printed", "gravity": 0.0}))
    s = chain.state(sim_params().initial_pose, [0.3, 0.2, 0.6])
    e0 = energy(chain, s)
    y = np.concatenate([s.x_o, s.dx_o])
    for _ in range(500):
        y = rk4_step(chain, y, np.zeros((2, 3)), 1e-3)
    assert abs(energy(chain, chain.state(y[:3], y[3:])) - e0) / e0 > 1e-3


def test_zoh_step_returns_wrenches_under_the_held_torque():
    chain = build_chain(sim_params())
    s = chain.state(sim_params().initial_pose, np.zeros(3))
    tau = np.array([[30.0, 10.0, 1.0], [-20.0, 5.0, -1.0]])
    step = zoh_step(chain, s.x_o, s.dx_o, tau, 1e-3)
    y = rk4_step(chain, np.concatenate([s.x_o, s.dx_o]), tau, 1e-3)
    np.testing.assert_array_equal(step.state.x_o, y[:3])
    expected = chain.forward_dynamics(chain.state(y[:3], y[3:]), tau)
    np.testing.assert_allclose(step.dynamics.F_e, expected.F_e, atol=1e-12)
    np.testing.assert_allclose(internal_force(step.state.J_o_stacked, step.dynamics.F_e),
                               step.dynamics.F_I, atol=1e-12)


def test_rk4_agrees_with_solve_ivp():
    chain = build_chain(sim_params())
    x0 = np.array(sim_params().initial_pose)

    def torque(t, s):      # smooth torques of a few N m around static gravity holding
        return np.array([[40 + 5 * np.sin(3 * t), 15, 0.5], [-25, 8 * np.cos(2 * t), -0.5]])

    t_end, dt = 0.3, 1e-3
    ref = simulate_ivp(chain, x0, np.zeros(3), torque, t_end, t_eval=[t_end])
    y = np.concatenate([x0, np.zeros(3)])
    # a continuous torque: RK4 with the torque evaluated at the stage times
    from coord_sim.integrate import derivative
    for k in range(int(round(t_end / dt))):
        t = k * dt
        k1 = derivative(chain, y, torque(t, None))
        k2 = derivative(chain, y + dt / 2 * k1, torque(t + dt / 2, None))
        k3 = derivative(chain, y + dt / 2 * k2, torque(t + dt / 2, None))
        k4 = derivative(chain, y + dt * k3, torque(t + dt, None))
        y = y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(y, ref.y[:, -1], atol=1e-9)
    traj = simulate_rk4(chain, x0, np.zeros(3), torque, 0.05, 1e-3)
    assert traj.x_o.shape == (51, 3) and traj.F_e.shape == (51, 2, 3)


def test_three_arms_hold_one_object():
    p = sim_params({"arm_bases": [-1.3, 0.0, 1.3, 0.0, 0.0, 2.2],
                    "elbows": [-1.0, 1.0, 1.0],
                    "grasp_points": [-0.2, 0.0, 0.2, 0.0, 0.0, 0.15],
                    "grasp_angles": [0.0, np.pi, np.pi / 2]})
    chain = build_chain(p)
    assert chain.m == 3
    s = chain.state(p.initial_pose, [0.05, -0.02, 0.1])
    rng = np.random.default_rng(5)
    tau = rng.normal(scale=10.0, size=(3, 3))
    dyn = chain.forward_dynamics(s, tau)
    ddq, ddx, F_e = full_system(chain, s, tau)
    np.testing.assert_allclose(dyn.ddx_o, ddx, atol=1e-9)
    np.testing.assert_allclose(dyn.F_e, F_e, atol=1e-8)
    np.testing.assert_allclose(s.J_o_stacked.T @ dyn.F_I.ravel(), 0.0, atol=1e-10)


def test_bad_input_raises_clear_errors():
    chain = build_chain(sim_params())
    x0 = sim_params().initial_pose
    with pytest.raises(InvalidInputError, match="x_o"):
        chain.state([0.0, 0.5], np.zeros(3))
    with pytest.raises(InvalidInputError, match="non-finite"):
        chain.state([np.nan, 0.5, 0.0], np.zeros(3))
    s = chain.state(x0, np.zeros(3))
    with pytest.raises(InvalidInputError, match="tau"):
        chain.forward_dynamics(s, np.zeros(6))
    with pytest.raises(InvalidInputError, match="non-finite"):
        zoh_step(chain, x0, np.zeros(3), np.full((2, 3), np.inf), 1e-3)
    with pytest.raises(InvalidInputError, match="dt"):
        zoh_step(chain, x0, np.zeros(3), np.zeros((2, 3)), 0.0)
    with pytest.raises(UnreachablePoseError):
        chain.state([0.0, 3.0, 0.0], np.zeros(3))
    # arm 1's wrist at distance l1 + l2 from its base: stretched out, singular
    wrist = np.array([-1.3 + 2.0 * np.cos(0.4), 2.0 * np.sin(0.4)])
    with pytest.raises(SingularConfigurationError, match="arm"):
        chain.state([*(wrist + 0.4 * np.array([1.0, 0.0])), 0.0], np.zeros(3))


def test_parameters_are_validated():
    from msg_config.schema import ParameterError
    with pytest.raises(ParameterError, match="object_mass"):
        sim_params({"object_mass": -1.0})
    with pytest.raises(ParameterError, match="not finite"):
        sim_params({"gravity": float("nan")})
    with pytest.raises(ParameterError, match="unknown"):
        sim_params({"object_mas": 1.0})
    with pytest.raises(ParameterError, match="length"):
        sim_params({"initial_pose": [0.0, 0.5]})
    with pytest.raises(InvalidInputError, match="link_lengths"):
        build_chain(sim_params({"link_lengths": [1.0, 1.0]}))
    with pytest.raises(InvalidInputError, match="elbows"):
        build_chain(sim_params({"elbows": [0.5, 1.0]}))
