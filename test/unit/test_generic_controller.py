"""One controller for any dimension: :class:`~coord_nn_control.controller.AdaptiveController`
on :class:`~coord_sim.spatial.arm_kinematics.ChainKinematics` built from the arms' generic
kinematics (per-arm ``ArmKinematics.jacobian``, grasp maps of the stacked J_o) gives the planar
controller's steps at n = 3 to 1e-12, and at n = 6 (the UR5 pair) its guards fire: a non-finite
measurement holds with a fault naming the field, a singular arm holds, torques stay within the
limits."""
from __future__ import annotations

import math

import numpy as np
import pytest

from coord_nn_control.controller import AdaptiveController, Measurement, build_controller
from coord_nn_control.params import controller_params
from coord_nn_control.reference_params import build_reference
from coord_nn_control.safety import FaultKind
from coord_sim.integrate import zoh_step
from coord_sim.params import build_chain, sim_params
from coord_sim.spatial.arm_kinematics import ChainKinematics, PlanarKinematics

SIM = sim_params()
CHAIN = build_chain(SIM)
SMALL = {"nodes_D": 27, "nodes_C": 20, "nodes_G": 27}
X0 = np.array([-0.30, 0.55, -0.06])
REL = 1e-12


def generic_kinematics(chain) -> ChainKinematics:
    """The planar chain through the generic path only: no vectorised or compiled overrides."""
    arms = [PlanarKinematics(arm, grasp) for arm, grasp in zip(chain.arms, chain.obj.grasps)]
    return ChainKinematics(arms, chain.obj.grasp_jacobians, chain.min_singular_value, (2,),
                           chain.joint_positions)


def assert_close(a, b, what):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    scale = max(np.abs(a).max(initial=0.0), np.abs(b).max(initial=0.0), 1e-300)
    assert np.abs(a - b).max(initial=0.0) <= REL * scale, what


@pytest.mark.parametrize("source", ["measured", "kinematics"])
def test_generic_controller_equals_the_planar_one_at_n3(source):
    p = controller_params({**SMALL, "object_state_source": source,
                           "desired_internal_force": [5.0, 0.0, 0.0, -5.0, 0.0, 0.0]})
    planar = build_controller(p, SIM)[0]
    generic = AdaptiveController(p, planar.estimator, generic_kinematics(planar.kin), p.time_step,
                                 reference=build_reference(p, planar.kin))
    assert generic.kernel_law() is None                  # the checked path, every step
    s = CHAIN.state(X0, np.zeros(3))
    F_e = CHAIN.forward_dynamics(s, np.zeros((2, 3))).F_e
    for k in range(40):
        meas = Measurement(k * planar.dt, s.q, s.dq, F_e, s.x_o, s.dx_o)
        a, b = planar.step(meas), generic.step(meas)
        for name in ("tau", "u_M", "F_Ic", "x_o", "dx_o", "e_o", "r_o", "F_I", "e_I"):
            assert_close(getattr(a, name), getattr(b, name), f"step {k}: {name}")
        assert_close(a.estimate.G, b.estimate.G, f"step {k}: G^")
        assert a.safety.holding == b.safety.holding is False
        assert a.safety.condition == pytest.approx(b.safety.condition, rel=REL)
        for name in "DCG":
            assert_close(getattr(planar.weights, name), getattr(generic.weights, name),
                         f"step {k}: weights {name}")
        step = zoh_step(CHAIN, s.x_o, s.dx_o, a.tau, planar.dt)
        s, F_e = step.state, step.dynamics.F_e
    assert planar.compiled_steps > 0 if source == "measured" else planar.compiled_steps == 0


# --- n = 6: the UR5 pair ------------------------------------------------------------------
@pytest.fixture(scope="module")
def spatial():
    pytest.importorskip("pinocchio")
    from coord_nn_control.spatial_loop import build_spatial_controller

    ctrl, info = build_spatial_controller("adaptive-zero")
    x0 = np.array(info["chain"].cell.x_o0)
    return ctrl, info["chain"], info["chain"].joint_positions(x0)


def test_spatial_controller_has_the_sizes_of_n6(spatial):
    ctrl, chain, q0 = spatial
    assert (ctrl.kinematics.m, ctrl.kinematics.n) == (2, 6)
    assert ctrl.gains.K_D.shape == (6,) and ctrl.gains.F_Id.shape == (2, 6)
    assert [f.dim for f in ctrl.estimator.families] == [6, 12, 6]
    assert ctrl.kernel_law() is None


def test_spatial_step_tracks_from_the_reference_arm(spatial):
    ctrl, chain, q0 = spatial
    ctrl.reset()
    out = ctrl.step(Measurement(0.0, q0, np.zeros((2, 6)), np.zeros((2, 6))))
    assert not out.safety.holding and out.safety.faults == ()
    np.testing.assert_allclose(out.x_o, chain.cell.x_o0, atol=1e-9)
    assert out.tau.shape == (2, 6) and np.isfinite(out.tau).all()
    assert 1.0 < out.safety.condition < ctrl.safety.singular_slowdown


def test_spatial_target_tolerance_splits_position_and_angles(spatial, monkeypatch):
    from coord_nn_control.reference_generator import ReferenceStatus

    ctrl, chain, q0 = spatial
    tol_t, tol_r = ctrl.params.target_tolerance
    x = np.array(chain.cell.x_o0)
    # position: the norm of the three translations; angles: each wrapped roll, pitch, yaw
    assert ctrl.within_tolerance(x + [0.6 * tol_t, 0.0, -0.6 * tol_t, 0.9 * tol_r,
                                      -0.9 * tol_r, 2 * math.pi + 0.9 * tol_r], x)
    assert not ctrl.within_tolerance(x + [0.8 * tol_t, 0.0, 0.8 * tol_t, 0.0, 0.0, 0.0], x)
    for k in (3, 4, 5):
        assert not ctrl.within_tolerance(x + 1.1 * tol_r * np.eye(6)[k], x), k
    ctrl.reset()
    ctrl.clear_faults()
    out = ctrl.step(Measurement(0.0, q0, np.zeros((2, 6)), np.zeros((2, 6))))
    assert not out.safety.holding

    def status(target):
        return lambda clock: ReferenceStatus("target", clock, True, False, 0.0, tuple(target))
    monkeypatch.setattr(ctrl.reference, "status", status(out.x_o + 0.5 * tol_r * np.eye(6)[4]))
    assert ctrl.reference_status().target_reached
    monkeypatch.setattr(ctrl.reference, "status", status(out.x_o + 1.5 * tol_r * np.eye(6)[4]))
    assert not ctrl.reference_status().target_reached


def test_spatial_non_finite_measurement_holds_with_a_fault(spatial):
    ctrl, chain, q0 = spatial
    ctrl.reset()
    ctrl.clear_faults()
    zeros = np.zeros((2, 6))
    ctrl.step(Measurement(0.0, q0, zeros, zeros))
    dq = zeros.copy()
    dq[1, 4] = math.nan
    out = ctrl.step(Measurement(1e-3, q0, dq, zeros))
    assert out.safety.holding
    assert [f.kind for f in out.safety.faults] == [FaultKind.NON_FINITE_INPUT]
    assert "dq" in out.safety.faults[0].message
    assert np.isfinite(out.tau).all()
    assert np.all(np.abs(out.tau) <= ctrl.safety.torque_limit)
    assert ctrl.fault_status.latched
    # latched: a clean measurement still holds until the fault is acknowledged
    assert ctrl.step(Measurement(2e-3, q0, zeros, zeros)).safety.holding
    ctrl.clear_faults()
    assert not ctrl.step(Measurement(3e-3, q0, zeros, zeros)).safety.holding


def test_spatial_singular_arm_holds(spatial):
    ctrl, chain, q0 = spatial
    ctrl.reset()
    ctrl.clear_faults()
    q = q0.copy()
    q[0] = [0.0, -1.0, 0.0, -0.5, 1.57, 0.0]              # elbow straight: J_e1 singular
    out = ctrl.step(Measurement(0.0, q, np.zeros((2, 6)), np.zeros((2, 6))))
    assert out.safety.holding
    assert FaultKind.SINGULAR in [f.kind for f in out.safety.faults]
    ctrl.clear_faults()


def test_spatial_torque_limits_apply():
    pytest.importorskip("pinocchio")
    from coord_nn_control.spatial_loop import build_spatial_controller

    ctrl, info = build_spatial_controller("pd-gravity", torque_limit=(5.0,) * 6)
    chain = info["chain"]
    q0 = chain.joint_positions(np.array(chain.cell.x_o0))
    out = ctrl.step(Measurement(0.0, q0, np.zeros((2, 6)), np.zeros((2, 6))))
    assert not out.safety.holding
    assert out.safety.clamped > 0                        # gravity alone needs more
    assert np.abs(out.tau).max() == pytest.approx(5.0)


def test_spatial_reference_starts_at_the_measured_pose_unless_at_its_start(spatial):
    """'auto': a first stamp other than 0, or the box beyond reference_start_tolerance
    (0.1 m, 0.1 rad) of x_0, begins the box trajectory at rest at the measured pose at that
    step; at t = 0 within the tolerance it runs by the stamps from x_0; 'stamp' runs by the
    stamps wherever the box is."""
    from coord_nn_control.spatial_loop import BoxTrajectory

    ctrl, chain, q0 = spatial
    zeros = np.zeros((2, 6))
    x_0 = np.array(chain.cell.x_o0)
    x_m = x_0 + [0.02, -0.01, 0.015, 0.05, -0.03, 0.02]       # within the tolerance
    x_far = x_0 + [0.0, 0.0, 0.0, 0.0, 0.12, 0.0]            # pitch beyond it
    stamped = BoxTrajectory(tuple(x_0), ctrl.reference.traj.amplitude, ctrl.reference.traj.omega)
    for t0, x, start in ((1.3, x_m, "measured"), (0.0, x_far, "measured"),
                         (1.3, x_0, "measured"), (0.0, x_m, "stamp"), (0.0, x_0, "stamp")):
        ctrl.reset()
        ctrl.clear_faults()
        q = chain.joint_positions(x)
        traj = BoxTrajectory(tuple(x), stamped.amplitude, stamped.omega) \
            if start == "measured" else stamped
        origin = t0 if start == "measured" else 0.0
        for k in range(3):
            t = t0 + k * 1e-3
            out = ctrl.step(Measurement(t, q, zeros, zeros))
            assert not out.safety.holding, (t0, x, start)
            np.testing.assert_allclose(np.stack([out.ref.x, out.ref.dx, out.ref.ddx]),
                                       traj(t - origin), rtol=0, atol=1e-12, err_msg=start)
        np.testing.assert_allclose(out.x_o, x, atol=1e-9)
    # 'stamp': the trajectory's phase at the first stamp, 1.3 s in, wherever the box is
    ctrl.set_params(reference_start="stamp")
    ctrl.reset()
    out = ctrl.step(Measurement(1.3, chain.joint_positions(x_m), zeros, zeros))
    np.testing.assert_allclose(out.ref.x, stamped(1.3)[0], atol=1e-12)
    assert np.abs(out.ref.x - x_m).max() > 0.03
    ctrl.set_params(reference_start="auto")
    ctrl.reset()


def test_spatial_set_params_takes_the_reference_start_only(spatial):
    ctrl, _, _ = spatial
    ctrl.set_params(reference_start="measured")
    assert ctrl.params.reference_start == "measured"
    ctrl.set_params(reference_start="auto")
    with pytest.raises(ValueError, match="explicitly"):
        ctrl.set_params(K_D=[1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="explicitly"):
        ctrl.set_params(reference_start="stamp", k_s=2.0)
    assert ctrl.params.reference_start == "auto"


def test_trajectory_reference_moves_only_at_its_first_start():
    """The measured start moves the trajectory (x_0 and time origin) before it was read; a
    start after it was read (tracking resumes after a hold) keeps it; reset restores it."""
    from coord_nn_control.spatial_loop import BoxTrajectory, TrajectoryReference

    traj = BoxTrajectory((0.0, 0.0, 0.35, 0.0, 0.0, 0.0))
    ref = TrajectoryReference(traj)
    x = np.array([0.1, 0.0, 0.3, 0.0, 0.1, 0.0])
    ref.start(0.5, x, np.ones(6))
    np.testing.assert_array_equal(ref.at(0.5), np.stack([x, np.zeros(6),
                                                         traj(0.0)[2]]))
    np.testing.assert_array_equal(ref.at(1.5), BoxTrajectory(tuple(x))(1.0))
    ref.start(2.0, x + 0.05, np.zeros(6))
    np.testing.assert_array_equal(ref.at(1.5), BoxTrajectory(tuple(x))(1.0))
    ref.reset()
    np.testing.assert_array_equal(ref.at(1.5), traj(1.5))
