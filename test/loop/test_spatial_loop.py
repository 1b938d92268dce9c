"""The law of Section 4 in closed loop on the MuJoCo UR5 pair (coord_nn_control.spatial_loop):
a short run of three cases: adaptation from zero weights brings the 3-D box's position error
down to a fraction of its start, with the internal force near the squeeze (within the sampled
law's w / (1 + K_I)) and the torques inside the URDF's effort limits; the law with the exact
Pinocchio model tracks best. (In 0.6 s the gains that stand late commands have not learnt
enough from zero weights to beat PD with the nominal gravity; the 6 s experiment compares the
cases.)"""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("pinocchio")

from coord_nn_control.spatial_loop import BoxTrajectory, run, summary  # noqa: E402

DURATION = 0.6


@pytest.fixture(scope="module")
def results() -> dict[str, dict[str, float]]:
    out = {case: summary(run(case, DURATION), tail=0.2)
           for case in ("adaptive-zero", "pd-gravity", "exact-model")}
    print("\n", out)
    return out


def test_trajectory_starts_at_rest() -> None:
    traj = BoxTrajectory((0.0, 0.0, 0.35, 0.0, 0.0, 0.0))
    np.testing.assert_allclose(traj(0.0)[:2], [[0, 0, 0.35, 0, 0, 0], np.zeros(6)], atol=1e-15)
    h = 1e-6
    np.testing.assert_allclose((traj(1 + h)[0] - traj(1 - h)[0]) / (2 * h), traj(1.0)[1],
                               atol=1e-8)


def test_adaptation_from_zero_weights_learns(results) -> None:
    adaptive = results["adaptive-zero"]
    assert adaptive["tail_position_error_m"] < 0.2 * adaptive["max_position_error_m"]
    assert adaptive["tail_position_error_m"] < 3e-3
    assert adaptive["max_torque_Nm"] < 150.0


def test_the_exact_model_tracks_best(results) -> None:
    exact = results["exact-model"]
    assert exact["tail_position_error_m"] < results["adaptive-zero"]["tail_position_error_m"]


def test_internal_force_follows_the_squeeze(results) -> None:
    assert results["adaptive-zero"]["tail_internal_force_error_N"] < 6.0
