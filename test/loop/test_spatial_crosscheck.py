"""Cross-check of the spatial closed chain: MuJoCo plant against the Pinocchio model.

Two UR5s from example-robot-data's URDF hold the 3 kg box of ``cell.ur5_pair``. MuJoCo
(``coord_sim.spatial.mujoco_plant``: RK4 at 1e-4 s, site welds with solref "0.001 1" and
solimp "0.9999 0.9999 0.001 0.5 2", solver tolerance 1e-12) and the object-space model of
eqs (14)-(21) from Pinocchio (``coord_sim.spatial.pinocchio_chain``, one classical RK4 step of
1 ms per hold on ``[x_o, x_o', q]``) start at rest at the cell's initial pose (joints by
Pinocchio inverse kinematics) and get the same joint torques, each held 1 ms, for 1 s: the
static torque with zero internal force, sinusoids of 1.2 to 16 N m per joint and a joint PD
term around q(0) evaluated on the Pinocchio trajectory (fixed numbers fed to both engines; the
PD keeps the sinusoids from driving the chain out of the workspace). Compared at the end of
every hold: box position and orientation (angle of ``R_pin^T R_mujoco``) and the wrench each
tool exerts on the box (world axes at the tool origin; MuJoCo's from the weld rows of
``efc_force``, Pinocchio's from eq (5)).

Measured (MuJoCo 4.0.1, Pinocchio 4.1.0; ``pytest -s`` prints them): box position 4.1e-8 m,
orientation 1.1e-7 rad, wrenches 1.4e-4 N / N m after 20 ms (targets 1e-6 m, 1e-6 rad,
1e-3 N) while the box travels 8.5 / 20 / 7.4 cm along x / y / z and turns up to 5.5 degrees.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")
pin = pytest.importorskip("pinocchio")

from coord_sim.spatial import rigid_body  # noqa: E402
from coord_sim.spatial.cell import ur5_pair  # noqa: E402
from coord_sim.spatial.mujoco_plant import MujocoPlant  # noqa: E402
from coord_sim.spatial.pinocchio_chain import PinocchioChain  # noqa: E402

DURATION, HOLD, SETTLE = 1.0, 1e-3, 0.02
AMPLITUDE = 4.0 * np.array([[4.0, 3.0, 2.0, 0.6, 0.5, 0.3],
                            [-3.0, 2.5, -1.5, 0.5, -0.4, 0.3]])            # N m
OMEGA = np.array([[2.0, 3.1, 4.3, 5.0, 2.7, 3.3], [2.6, 3.7, 5.1, 4.1, 3.0, 2.2]])  # rad/s
KP, KD = 30.0, 3.0                                                          # N m/rad, N m s/rad
EFFORT = np.array([150.0, 150.0, 150.0, 28.0, 28.0, 28.0])                 # the URDF's limits

POSITION_TOL, ANGLE_TOL, WRENCH_TOL = 2e-7, 5e-7, 6e-4     # m, rad, N and N m (after SETTLE)


@dataclass(frozen=True)
class Comparison:
    """Differences MuJoCo minus Pinocchio at the end of every hold."""

    x_o: np.ndarray          # Pinocchio box pose coordinates (N, 6)
    position: np.ndarray     # |position error|_inf (N,)
    angle: np.ndarray        # orientation error angle (N,)
    wrench: np.ndarray       # |wrench error|_inf (N,)
    max_torque: np.ndarray   # (n,) largest |tau| per joint over both arms
    weld: float              # largest MuJoCo weld violation (m)
    closure: float           # Pinocchio's integrated joints off the grasps at the end
    plant_seconds: float     # MuJoCo's share of the wall time


def angle_between(Ra: np.ndarray, Rb: np.ndarray) -> float:
    return float(np.arccos(np.clip((np.trace(Ra.T @ Rb) - 1.0) / 2.0, -1.0, 1.0)))


def run_both() -> Comparison:
    cell = ur5_pair()
    chain = PinocchioChain(cell)
    x0 = np.array(cell.x_o0)
    q0 = chain.joint_positions(x0)
    tau0 = chain.static_torque(x0, q0)
    plant = MujocoPlant(cell, hold=HOLD)
    plant.reset(q0, x0)
    y = np.concatenate([x0, np.zeros(6), q0.ravel()])
    s = chain.unpack(y)
    xs, dp, da, dw, tmax, weld, plant_s = [], [], [], [], np.zeros(6), 0.0, 0.0
    for k in range(int(round(DURATION / HOLD))):
        tau = tau0 + AMPLITUDE * np.sin(OMEGA * k * HOLD) - KP * (s.q - q0) - KD * s.dq
        tmax = np.maximum(tmax, np.abs(tau).max(axis=0))
        y = chain.rk4(y, tau, HOLD)
        start = time.perf_counter()
        plant.step(tau)
        plant_s += time.perf_counter() - start
        s = chain.unpack(y)
        wrench = chain.forward_dynamics(s, tau)[1]
        T = rigid_body.pose_matrix(y[:6])
        xs.append(y[:6])
        dp.append(np.abs(plant.box_pose[:3, 3] - T[:3, 3]).max())
        da.append(angle_between(T[:3, :3], plant.box_pose[:3, :3]))
        dw.append(np.abs(plant.wrenches() - wrench).max())
        weld = max(weld, plant.weld_violation())
    return Comparison(np.array(xs), np.array(dp), np.array(da), np.array(dw), tmax, weld,
                      chain.closure_error(y), plant_s)


@pytest.fixture(scope="module")
def comparison() -> Comparison:
    c = run_both()
    settled = int(round(SETTLE / HOLD))
    print(f"\nMuJoCo {mujoco.__version__}, Pinocchio {pin.__version__}: box travel "
          f"{np.ptp(c.x_o, axis=0).round(3)}, max weld violation {c.weld:.1e} m, closure "
          f"{c.closure:.1e}\n  max |position error| {c.position.max():.2e} m, angle "
          f"{c.angle.max():.2e} rad, |wrench error| {c.wrench[settled:].max():.2e} after "
          f"{SETTLE} s ({c.wrench.max():.2e} overall); plant "
          f"{c.plant_seconds / len(c.angle) * 1e3:.2f} ms per 1 ms hold")
    return c


def test_run_moves_the_box_in_3d_within_the_torque_limits(comparison: Comparison) -> None:
    travel = np.ptp(comparison.x_o, axis=0)
    assert np.all(travel[:3] > 0.05) and np.all(travel[3:] > 0.01)
    assert np.all(comparison.max_torque < EFFORT)
    assert comparison.weld < 1e-8 and comparison.closure < 1e-7


def test_box_pose_matches_mujoco(comparison: Comparison) -> None:
    assert comparison.position.max() < POSITION_TOL
    assert comparison.angle.max() < ANGLE_TOL


def test_wrenches_match_mujoco(comparison: Comparison) -> None:
    assert comparison.wrench[int(round(SETTLE / HOLD)):].max() < WRENCH_TOL
