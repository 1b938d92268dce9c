"""Closed loop on the Section 5 system, at reduced cost (the full 10 s runs and the studies are
commands, not tests): the adaptive controller beats the non-adaptive one by more than 10x,
the weights stay bounded, the sampled-data internal-force law shrinks the error like
(1 + K_I)^-1 while the paper's law (33) diverges in the sampled loop at K_I = 5."""
import numpy as np
import pytest

from coord_nn_control.closed_loop import run_continuous, run_sampled
from coord_nn_control.controller import build_controller
from coord_nn_control.params import controller_params
from coord_nn_control.report import figures_of_merit
from coord_sim.params import build_chain, sim_params

SIM = sim_params()
CHAIN = build_chain(SIM)


def run(duration, loop=run_sampled, **overrides):
    ctrl, _ = build_controller(controller_params(overrides), SIM)
    log = loop(CHAIN, ctrl, SIM.initial_pose, SIM.initial_velocity, duration)
    assert log.error is None, log.error
    return log, figures_of_merit(log.arrays())


@pytest.fixture(scope="module")
def adaptive():
    return run(4.0)


@pytest.fixture(scope="module")
def non_adaptive():
    return run(4.0, adapt=False)


def test_adaptation_cuts_the_tracking_error_by_more_than_ten(adaptive, non_adaptive):
    (_, a), (_, n) = adaptive, non_adaptive
    assert n["rms_e_xy_tail"] > 0.02         # the nominal model's gravity error: ~5 cm
    assert a["rms_e_xy_tail"] * 10 < n["rms_e_xy_tail"]
    assert a["rms_de_xy_tail"] * 5 < n["rms_de_xy_tail"]


def test_weights_move_and_stay_bounded(adaptive, non_adaptive):
    (log, a), (_, n) = adaptive, non_adaptive
    w = log.arrays()["weight_norm"]
    assert n["weight_norm_final"] == n["weight_norm_initial"]    # Gamma = 0: no adaptation
    assert abs(w[-1] - w[0]) > 1e-4                               # adaptation happened
    assert np.all(np.isfinite(w)) and w.max() < 1.01 * w[0]
    assert a["max_abs_tau"] < 200.0


def test_filtered_internal_force_law_shrinks_like_one_over_one_plus_KI(adaptive):
    tails = {0.8: adaptive[1]["rms_e_I_tail"]}
    for K_I in (5.0, 20.0):
        tails[K_I] = run(4.0, K_I=[K_I])[1]["rms_e_I_tail"]
    assert tails[0.8] > tails[5.0] > tails[20.0]
    for K_I in (5.0, 20.0):
        ratio = tails[K_I] / tails[0.8]
        assert ratio == pytest.approx(1.8 / (1.0 + K_I), rel=0.2)


def test_paper_law_diverges_in_the_sampled_loop_at_KI_5_but_not_at_0_8():
    # the law itself: the torque guards off (they would saturate the divergence, below)
    log, _ = run(1.0, internal_force_law="paper", K_I=[5.0], torque_limit=[0.0],
                 torque_rate_limit=[0.0])
    assert log.diverged_at is not None and log.diverged_at < 0.1
    e_I = np.linalg.norm(log.arrays()["e_I"].reshape(len(log.t), -1), axis=1)
    growth = e_I[3:] / e_I[2:-1]
    assert np.median(growth) == pytest.approx(5.0, rel=0.05)      # e_I(k+1) = -K_I e_I(k) + w
    _, stable = run(1.0, internal_force_law="paper", K_I=[0.8])
    assert stable["max_e_I"] < 40.0
    # with the default torque guards the same unstable law saturates at the torque limit
    guarded, merit = run(1.0, internal_force_law="paper", K_I=[5.0])
    assert guarded.diverged_at is None and merit["max_abs_tau"] <= 300.0


def test_continuous_loop_gives_the_papers_bound_for_law_33():
    tails = {K_I: run(0.6, run_continuous, internal_force_law="paper", K_I=[K_I])[1]
             for K_I in (0.0, 5.0)}
    ratio = tails[5.0]["rms_e_I"] / tails[0.0]["rms_e_I"]
    assert ratio == pytest.approx(1.0 / 6.0, rel=1e-3)
    assert tails[5.0]["rms_e_xy_tail"] == pytest.approx(tails[0.0]["rms_e_xy_tail"], rel=1e-6)
