"""The control law of Section 4 as a core: the weight fit, the law's algebra, Remark 4.1,
runtime gains and bad input (the Lyapunov function (39) in closed loop:
test/loop/test_lyapunov.py)."""
import numpy as np
import pytest

from coord_nn_control.controller import ControllerInputError, Measurement, build_controller
from coord_nn_control.params import controller_params
from coord_sim.params import build_chain, sim_params
from coord_sim.closed_chain import grasp_maps

X0 = np.array([-0.30, 0.55, -0.06])


@pytest.fixture(scope="module")
def section5():
    sim = sim_params()
    chain = build_chain(sim)
    # the law is evaluated against x_od(t) at chosen instants (t = 0.25 s first): the
    # paper's stamp start, not 'auto' (which starts a first measurement at t != 0 from it)
    ctrl, info = build_controller(controller_params({"reference_start": "stamp"}), sim)
    return sim, chain, ctrl, info


def test_weight_fit_reports_errors_per_family(section5):
    _, _, ctrl, info = section5
    fit = info["fit"]
    assert set(fit) == {"D", "C", "G"}
    assert fit["G"]["val_rel_rms"] < 0.01 and fit["D"]["val_rel_rms"] < 0.05
    assert 0 < fit["C"]["val_rel_rms"] < 1.0
    assert all(f["gram_condition"] > 1e12 for f in fit.values())   # why the ridge is needed
    assert np.isfinite(ctrl.weights.norm())


def test_weight_fit_memo_is_keyed_by_values_and_hands_out_copies():
    """The fit's model evaluations are memoised by the chain's values and the sample points:
    equal chains share entries, a changed model does not, a repeat build (other node counts
    too) gives the weights of a build without the memo bit for bit, and writing into a
    returned array leaves the memo intact."""
    from coord_nn_control import estimators
    from coord_nn_control.rbf import box_samples
    chain, twin = build_chain(sim_params()), build_chain(sim_params())
    heavier = build_chain(sim_params().replace(object_mass=3.5))
    assert estimators.chain_key(chain) == estimators.chain_key(twin)
    assert estimators.chain_key(chain) != estimators.chain_key(heavier)

    z = box_samples([-0.4, 0.5, -0.1, -0.1, -0.1, -0.1], [0.4, 0.9, 0.1, 0.1, 0.1, 0.1], 20,
                    seed=3)
    estimators._MEMO.clear()
    q, dq = estimators.joint_samples(chain, 0, z)
    assert len(estimators._MEMO) == 1
    q[:] = dq[:] = np.nan
    again = estimators.joint_samples(twin, 0, z)
    assert np.isfinite(again[0]).all() and np.isfinite(again[1]).all()
    assert len(estimators._MEMO) == 1
    estimators.joint_samples(heavier, 0, z)
    assert len(estimators._MEMO) == 2

    small = {"fit_samples": 40, "nodes_D": 27, "nodes_C": 20, "nodes_G": 27}
    estimators._MEMO.clear()
    first = build_controller(controller_params(small))[0].estimator.initial
    entries = len(estimators._MEMO)
    second = build_controller(controller_params(small))[0].estimator.initial
    other = build_controller(controller_params({**small, "nodes_G": 8}))[0].estimator.initial
    assert len(estimators._MEMO) == entries
    size = estimators._MEMO_SIZE
    try:
        estimators._MEMO.clear()
        estimators._MEMO_SIZE = 0                      # nothing kept: every build evaluates
        fresh = build_controller(controller_params(small))[0].estimator.initial
        assert not estimators._MEMO
    finally:
        estimators._MEMO_SIZE = size
    for a, b, c in zip((first.D, first.C, first.G), (second.D, second.C, second.G),
                       (fresh.D, fresh.C, fresh.G)):
        assert np.array_equal(a, b) and np.array_equal(a, c)
    assert np.array_equal(other.D, first.D) and other.G.shape[-1] == 8


def test_motion_law_and_torque_distribution(section5):
    sim, chain, ctrl, _ = section5
    ctrl.reset()
    x, dx = X0 + np.array([0.01, -0.02, 0.01]), np.array([0.1, 0.2, -0.1])
    s = chain.state(x, dx)
    F_e = np.array([[3.0, -1.0, 0.2], [1.0, 2.0, -0.3]])
    out = ctrl.step(Measurement(0.25, s.q, s.dq, F_e, x, dx))
    ref = ctrl.reference(0.25)
    Lam, K_D = np.asarray(ctrl.params.Lambda), np.asarray(ctrl.params.K_D)
    e, de = ref.x - x, ref.dx - dx
    r = de + Lam * e                                            # (28)
    est = out.estimate
    u_M = est.D @ (ref.ddx + Lam * de) + est.C @ (ref.dx + Lam * e) + est.G + K_D * r   # (34)
    np.testing.assert_allclose(out.r_o, r, atol=1e-14)
    np.testing.assert_allclose(out.u_M, u_M, atol=1e-10)
    # (21): the torque's object-space force is u_M; its internal part is F_Ic (32)
    np.testing.assert_allclose(chain.object_force(s, out.tau), u_M, atol=1e-9)
    _, P = grasp_maps(s.J_o_stacked)
    F_cmd = np.linalg.solve(s.J_e.transpose(0, 2, 1), out.tau[..., None])[..., 0]
    np.testing.assert_allclose(P @ F_cmd.ravel(), out.F_Ic.ravel(), atol=1e-9)
    # first step from F_Ic(-1) = 0: the filtered law takes (I + K_I)^-1 of (33)'s command
    F_I = P @ F_e.ravel()
    np.testing.assert_allclose(out.F_I.ravel(), F_I, atol=1e-12)
    np.testing.assert_allclose(out.F_Ic.ravel(), P @ (-0.8 * F_I) / 1.8, atol=1e-12)
    second = ctrl.step(Measurement(0.25, s.q, s.dq, F_e, x, dx))
    prev = out.F_Ic.ravel()
    np.testing.assert_allclose(second.F_Ic.ravel(), P @ (prev + (-0.8 * F_I - prev) / 1.8),
                               atol=1e-12)
    ctrl.reset()
    ctrl.set_params(internal_force_law="paper")
    out = ctrl.step(Measurement(0.25, s.q, s.dq, F_e, x, dx))
    np.testing.assert_allclose(out.F_Ic.ravel(), P @ (-0.8 * F_I), atol=1e-12)   # (33)
    ctrl.set_params(internal_force_law="filtered")
    ctrl.reset()


def test_sliding_term_and_boundary_layer(section5):
    sim, chain, ctrl, _ = section5
    x, dx = X0, np.zeros(3)
    s = chain.state(x, dx)
    meas = Measurement(0.0, s.q, s.dq, np.zeros((2, 3)), x, dx)
    base = ctrl.step(meas).u_M
    ctrl.reset()
    ctrl.set_params(k_s=2.0)
    sgn = ctrl.step(meas)
    ctrl.reset()
    np.testing.assert_allclose(sgn.u_M - base, 2.0 * np.sign(sgn.r_o), atol=1e-12)
    ctrl.set_params(boundary_layer=1.0)
    sat = ctrl.step(meas)
    ctrl.reset()
    np.testing.assert_allclose(sat.u_M - base, 2.0 * np.clip(sat.r_o, -1, 1), atol=1e-12)
    ctrl.set_params(k_s=0.0, boundary_layer=0.0)


def test_object_state_from_one_arm_remark_4_1(section5):
    sim, chain, _, _ = section5
    x, dx = np.array([0.1, 0.8, 0.05]), np.array([0.2, -0.1, 0.3])
    s = chain.state(x, dx)
    for i in range(2):
        xi, dxi = chain.object_state_from_arm(i, s.q[i], s.dq[i])
        np.testing.assert_allclose(xi, x, atol=1e-12)
        np.testing.assert_allclose(dxi, dx, atol=1e-12)
    ctrl, _ = build_controller(controller_params({"object_state_source": "kinematics",
                                                  "network_input": "joints",
                                                  "reference_arm": 2}), sim)
    measured, _ = build_controller(controller_params(), sim)
    out = ctrl.step(Measurement(0.1, s.q, s.dq, np.zeros((2, 3))))
    ref = measured.step(Measurement(0.1, s.q, s.dq, np.zeros((2, 3)), x, dx))
    np.testing.assert_allclose(out.x_o, x, atol=1e-12)
    np.testing.assert_allclose(out.r_o, ref.r_o, atol=1e-12)
    # joint-input networks fitted to the same nominal model give a similar G^_M
    assert np.linalg.norm(out.estimate.G - ref.estimate.G) < 0.05 * np.linalg.norm(ref.estimate.G)


def test_runtime_gain_changes_are_validated(section5):
    from msg_config.schema import ParameterError
    _, _, ctrl, _ = section5
    before = ctrl.gains
    with pytest.raises(ParameterError, match="K_D"):
        ctrl.set_params(K_D=[-1.0, 1.0, 1.0])
    with pytest.raises(ParameterError, match="finite"):
        ctrl.set_params(gamma_G=float("nan"))
    with pytest.raises(ParameterError, match="length"):
        ctrl.set_params(Lambda=[1.0, 2.0])
    with pytest.raises(ValueError, match="K_I"):
        ctrl.set_params(K_I=[1.0, 2.0])
    with pytest.raises(ValueError, match="cannot change"):
        ctrl.set_params(nodes_D=50)
    assert ctrl.gains is before                                  # nothing changed
    ctrl.set_params(adapt=False)
    assert ctrl.gains.adapt is False
    ctrl.set_params(adapt=True)


def test_advance_builds_the_next_state_and_leaves_the_given_one(section5):
    """``advance(state, meas)`` returns the output and the next state; the state passed in
    is unchanged (frozen) and ``step`` is ``advance`` from ``ctrl.state``."""
    sim, chain, ctrl, _ = section5
    ctrl.reset()
    ctrl.clear_faults()
    s = chain.state(X0, np.zeros(3))
    meas = Measurement(0.0, s.q, s.dq, np.zeros((2, 3)), X0, np.zeros(3))
    before = ctrl.state
    out, after = ctrl.advance(before, meas)
    assert ctrl.state is before and before.t_last is None and before.tracked is False
    assert after.t_last == 0.0 and after.tracked and not out.safety.holding
    with pytest.raises(AttributeError):
        after.F_Ic_prev = np.zeros((2, 3))                    # frozen
    ctrl.reset()
    np.testing.assert_array_equal(ctrl.step(meas).tau, out.tau)


def test_bad_measurements_hold_and_never_give_nan_torque(section5):
    """Non-finite measurements are faults, not errors: the safe hold (finite torque, within
    the limits), a reported fault, weights untouched. Wrong shapes and a missing object state
    are programming errors and still raise ControllerInputError before anything changes."""
    sim, chain, ctrl, _ = section5
    ctrl.reset()
    ctrl.clear_faults()
    s = chain.state(X0, np.zeros(3))
    good = dict(t=0.0, q=s.q, dq=s.dq, F_e=np.zeros((2, 3)), x_o=X0, dx_o=np.zeros(3))
    ctrl.step(Measurement(**good))                               # a last good state
    weights = ctrl.weights
    for field, bad in [("dq", np.zeros(6)), ("x_o", None), ("q", "abc")]:
        with pytest.raises(ControllerInputError):
            ctrl.step(Measurement(**{**good, field: bad}))
    assert ctrl.weights is weights and not ctrl.fault_status.latched
    for field, bad in [("q", np.full((2, 3), np.nan)),
                       ("F_e", np.array([[np.inf, 0, 0], [0, 0, 0]])),
                       ("dx_o", [0.0, np.nan, 0.0]), ("t", np.nan)]:
        out = ctrl.step(Measurement(**{**good, field: bad}))
        assert np.isfinite(out.tau).all() and np.abs(out.tau).max() <= 300.0
        assert out.safety.holding and out.safety.faults[0].kind.value == "non_finite_input"
        assert field in out.safety.faults[0].message
    assert ctrl.weights is weights                               # no update from bad input
    assert ctrl.fault_status.counts == {"non_finite_input": 4}
    ctrl.clear_faults()
    # a stretched-out arm: singular J_e is held, not turned into huge torques
    q = s.q.copy()
    q[0, 1] = 0.0
    out = ctrl.step(Measurement(**{**good, "q": q}))
    assert out.safety.holding and out.safety.faults[0].kind.value == "singular"
    assert np.isfinite(out.tau).all() and ctrl.weights is weights
    ctrl.clear_faults()
    ctrl.reset()
