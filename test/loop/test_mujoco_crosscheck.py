"""Cross-check of the closed-chain dynamics against MuJoCo as an independent engine.

The Section 5 chain with the physical arm model (``build_chain(sim_params({"arm_model":
"physical"}))``) is rebuilt in MJCF (test/loop/mujoco_model.py): hinge chains with explicit
inertials, the object on planar joints, each tip site welded to its grasp site. MuJoCo runs
RK4 at 1e-4 s with stiff welds (solref "0.001 1", solimp "0.9999 0.9999 0.001 0.5 2").

Both engines start at x_o(0) = (-0.30, 0.55, -0.06) at rest and get the same joint-torque
sequence for 2 s, held over 1 ms (zero-order hold; MuJoCo 10 substeps, coord_sim one RK4 step
of 1 ms): the static torque that holds the chain with zero internal force, sinusoids of 0.4 to
3 N m per joint, and a joint PD term around q(0) evaluated on coord_sim's trajectory. The PD is
needed because the static hold is unstable (linearised eigenvalue +3.4 1/s) and open-loop
sinusoids drive the chain into a singular pose within 2 s; the torques are then fixed numbers
fed identically to MuJoCo. The object travels about 7 cm in x and y.

Measured with MuJoCo 4.0.1 (``pytest -s`` prints them):

* object position: max |error| 4.5e-8 m over 2 s (issue target 1e-6 m);
* object angle: max |error| 3.6e-8 rad; joint angles 1.4e-7 rad;
* tip forces F_e after 20 ms: max |error| 1.1e-5 N / N m (target 1e-3 N); 1.9e-4 N at the
  first 1 ms sample, while the welds take up the load.

The remaining error is MuJoCo's weld compliance: it scales with (1 - d) * tc^2 (tc = 2 ms:
1.8e-7 m, 0.5 ms: 1.1e-8 m; d = 0.999: 10x larger) and not with the MuJoCo step (5e-5 s gives
the same figures), nor with the hold period (a 1e-4 s hold in both engines: 4.5e-8 m, and
2.4e-6 N because smaller torque steps excite the welds less, but ~40 s instead of ~4 s). The
bounds below sit ~4x above the measurements and still fail for a 0.1 % error in the object's
inertia (9e-6 m) or a 10 % error in link 3's inertia (1.5e-6 m).

A last test compares each arm's D(q) and C(q, q') q' + G(q) with MuJoCo's inertia matrix and
bias force at random states (agreement 2e-15 and 2e-14).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from coord_sim.closed_chain import ClosedChain, distribute  # noqa: E402
from coord_sim.integrate import zoh_step  # noqa: E402
from coord_sim.params import build_chain, sim_params  # noqa: E402
from mujoco_model import MujocoChain  # noqa: E402

X0 = np.array([-0.30, 0.55, -0.06])
DURATION, HOLD, MJ_STEP = 2.0, 1e-3, 1e-4
SETTLE = 0.02
AMPLITUDE = np.array([[3.0, 2.0, 0.5], [-2.5, 1.5, -0.4]])   # N m
OMEGA = np.array([[2.0, 3.1, 4.3], [2.6, 3.7, 5.1]])          # rad/s
KP, KD = 60.0, 6.0                                            # N m/rad, N m s/rad

POSITION_TOL = 2e-7   # m
ANGLE_TOL = 2e-7      # rad, object angle
JOINT_TOL = 5e-7      # rad, joint angles
FORCE_TOL = 5e-5      # N and N m, after SETTLE


@dataclass(frozen=True)
class Comparison:
    """Sampled differences MuJoCo minus coord_sim at the end of every hold period."""

    t: np.ndarray              # (N,)
    x_o: np.ndarray            # coord_sim object poses (N, 3)
    dx_o: np.ndarray           # object pose errors (N, 3)
    dq: np.ndarray             # joint angle errors (N, m, 3)
    dF_e: np.ndarray           # tip force errors (N, m, 3)
    min_sigma: float           # smallest singular value of J_e along the run
    max_weld_violation: float  # m
    seconds: float


def static_torque(chain: ClosedChain, x_o: np.ndarray) -> np.ndarray:
    """Joint torques (m, 3) that hold the chain still at ``x_o`` with zero internal force:
    ``F_e = (J_o^T)^+ G_o`` and ``tau_i = G_i + J_ei^T F_ei``."""
    s = chain.state(x_o, np.zeros(3))
    F_e = distribute(s.J_o_stacked, chain.obj.gravity_vector()).reshape(chain.m, 3)
    G = np.array([arm.gravity_vector(q) for arm, q in zip(chain.arms, s.q)])
    return G + np.einsum("ikj,ik->ij", s.J_e, F_e)


def run_both() -> Comparison:
    """Run coord_sim and MuJoCo side by side on the same held torques."""
    start = time.perf_counter()
    chain = build_chain(sim_params({"arm_model": "physical"}))
    sim = MujocoChain(chain, timestep=MJ_STEP)
    sim.reset(X0)
    s = s0 = chain.state(X0, np.zeros(3))
    tau0 = static_torque(chain, X0)
    substeps = int(round(HOLD / MJ_STEP))
    steps = int(round(DURATION / HOLD))
    xs, dx, dq, dF, sigma, weld = [], [], [], [], [], 0.0
    for k in range(steps):
        tau = tau0 + AMPLITUDE * np.sin(OMEGA * k * HOLD) - KP * (s.q - s0.q) - KD * s.dq
        ours = zoh_step(chain, s.x_o, s.dx_o, tau, HOLD)
        s = ours.state
        sim.step(tau, substeps)
        xs.append(s.x_o)
        dx.append(sim.x_o - s.x_o)
        dq.append(sim.q - s.q)
        dF.append(sim.tip_forces() - ours.dynamics.F_e)
        weld = max(weld, sim.weld_violation())
        if k % 50 == 0:
            sigma.append(float(np.linalg.svd(s.J_e, compute_uv=False).min()))
    return Comparison(HOLD * np.arange(1, steps + 1), np.array(xs), np.array(dx),
                      np.array(dq), np.array(dF), min(sigma), weld,
                      time.perf_counter() - start)


@pytest.fixture(scope="module")
def comparison() -> Comparison:
    c = run_both()
    settled = c.t >= SETTLE
    print(f"\nMuJoCo {mujoco.__version__}: {len(c.t)} holds of {HOLD} s in {c.seconds:.1f} s; "
          f"object travel {np.ptp(c.x_o, axis=0)}, min sigma(J_e) {c.min_sigma:.3f}, "
          f"max weld violation {c.max_weld_violation:.2e} m\n"
          f"  max |x, y error| {np.abs(c.dx_o[:, :2]).max():.2e} m, "
          f"|theta error| {np.abs(c.dx_o[:, 2]).max():.2e} rad, "
          f"|q error| {np.abs(c.dq).max():.2e} rad\n"
          f"  max |F_e error| {np.abs(c.dF_e[settled]).max():.2e} after {SETTLE} s, "
          f"{np.abs(c.dF_e).max():.2e} overall")
    return c


def test_run_moves_the_chain_far_from_singular(comparison: Comparison) -> None:
    assert np.all(np.ptp(comparison.x_o[:, :2], axis=0) > 0.05)
    assert np.ptp(comparison.x_o[:, 2]) > 0.01
    assert comparison.min_sigma > 0.3
    assert comparison.max_weld_violation < 1e-8


def test_object_trajectory_matches_mujoco(comparison: Comparison) -> None:
    assert np.abs(comparison.dx_o[:, :2]).max() < POSITION_TOL
    assert np.abs(comparison.dx_o[:, 2]).max() < ANGLE_TOL
    assert np.abs(comparison.dq).max() < JOINT_TOL


def test_tip_forces_match_mujoco(comparison: Comparison) -> None:
    settled = comparison.t >= SETTLE
    assert np.abs(comparison.dF_e[settled]).max() < FORCE_TOL
    assert np.abs(comparison.dF_e).max() < 1e-3


def test_joint_space_terms_match_mujoco() -> None:
    """D(q) and C(q, q') q' + G(q) of each PhysicalArm against MuJoCo's qM and qfrc_bias."""
    chain = build_chain(sim_params({"arm_model": "physical"}))
    sim = MujocoChain(chain)
    rng = np.random.default_rng(3)
    for _ in range(5):
        q, dq = rng.uniform(-np.pi, np.pi, (chain.m, 3)), rng.normal(size=(chain.m, 3))
        D, bias = sim.joint_space_terms(q, dq)
        for arm, qi, dqi, Di, bi in zip(chain.arms, q, dq, D, bias):
            np.testing.assert_allclose(arm.inertia_matrix(qi), Di, rtol=0, atol=1e-12)
            ours = arm.coriolis_matrix(qi, dqi) @ dqi + arm.gravity_vector(qi)
            np.testing.assert_allclose(ours, bi, rtol=0, atol=1e-11)
