"""``experiment --scenario ur5-pair`` (coord_nn_control.spatial_experiment): one short case
writes the planar experiment's summary keys and asks report.plot_run for the planar figures
with the six pose and wrench components (the drawing itself is report.py's, slow on a loaded
machine, and stubbed here), a box trajectory out of the arms' reach is refused up front with
one line and exit status 2, and flags of the planar scenario only are refused likewise."""
from __future__ import annotations

import json

import pytest

pytest.importorskip("mujoco")
pytest.importorskip("pinocchio")

import numpy as np  # noqa: E402

from coord_nn_control import experiment  # noqa: E402
from coord_nn_control.spatial_feasibility import (TrajectoryInfeasible,  # noqa: E402
                                                  check_trajectory)

PLANAR_KEYS = {"case", "note", "loop", "status", "holds", "hold_time_s", "torque_clamps",
               "rate_limit_hits", "slowdown_time_s", "first_fault", "duration_s",
               "rms_e_xy", "max_e_xy", "rms_e_xy_tail", "rms_e_theta_tail", "rms_e_I",
               "max_abs_tau", "weight_norm_final", "wall_time_s", "diverged_at", "error",
               "reference_warnings", "metric_definitions", "simulator_parameters",
               "controller_parameters", "figures"}


def test_one_case_writes_the_planar_summary_and_figures(tmp_path, capsys, monkeypatch):
    from coord_nn_control import report

    drawn = {}

    def plot_run(a, out, title, axes, vel_axes, force_axes):
        drawn.update(shapes={k: a[k].shape for k in ("x_o", "tau", "F_I", "e_I", "norms")},
                     labels=(axes, force_axes))
        return ["position.png", "velocity.png", "torque_arm1.png", "torque_arm2.png",
                "internal_force_arm1.png", "internal_force_arm2.png", "model_norms.png"]

    monkeypatch.setattr(report, "plot_run", plot_run)
    out = tmp_path / "out"
    assert experiment.main(["--scenario", "ur5-pair", "--case", "exact-model",
                            "--duration", "0.4", "--out", str(out)]) == 0
    s = json.loads((out / "exact-model" / "summary.json").read_text())
    print({k: s[k] for k in ("rms_e_xy_tail", "rms_e_theta_tail", "max_abs_tau")})
    assert PLANAR_KEYS <= set(s)
    assert s["status"] == "ok" and s["first_fault"] is None and s["torque_clamps"] == 0
    assert s["rms_e_xy_tail"] < 3e-6 and s["rms_e_theta_tail"] < 2e-6
    assert 25.0 < s["max_abs_tau"] < 35.0
    assert s["feasibility"]["sigma_min"] > 0.14
    assert len(s["figures"]) == 7
    assert drawn["shapes"] == {"x_o": (400, 6), "tau": (400, 2, 6), "F_I": (400, 2, 6),
                               "e_I": (400, 2, 6), "norms": (400, 6)}
    assert drawn["labels"][0][2] == "z (m)" and drawn["labels"][1][5] == "n_z"
    assert "exact-model" in json.loads((out / "summary.json").read_text())
    assert "| exact-model | ok |" in (out / "comparison.md").read_text()


@pytest.mark.parametrize("extra, message", [
    (["--amplitude", "0", "0", "1.0", "0", "0", "0"], "near a singularity"),
    (["--amplitude", "0", "0", "0", "0", "0", "nan"], "--amplitude: [0.0"),
    (["--loop", "continuous"], "--loop continuous is not available"),
])
def test_bad_input_is_refused_up_front(tmp_path, capsys, extra, message):
    out = tmp_path / "out"
    assert experiment.main(["--scenario", "ur5-pair", "--case", "adaptive", "--out", str(out),
                            *extra]) == 2
    err = capsys.readouterr().err
    assert err.startswith("experiment: error: ") and message in err and err.count("\n") == 1
    assert not out.exists()


def test_the_amplitude_needs_the_spatial_scenario(tmp_path, capsys):
    assert experiment.main(["--case", "adaptive", "--out", str(tmp_path / "o"),
                            "--amplitude", "0", "0", "0", "0", "0", "0"]) == 2
    assert "--amplitude needs --scenario ur5-pair" in capsys.readouterr().err


@pytest.mark.parametrize("pose, message", [
    ((0.0, 0.0, 2.0, 0.0, 0.0, 0.0), "out of reach of the arms"),
    ((0.0, 0.0, 0.35, 0.0, 1.3, 0.0), "|pitch| 1.300 rad exceeds 1.2 rad"),
])
def test_the_check_names_what_fails(pose, message):
    from coord_sim.spatial.cell import ur5_pair
    from coord_sim.spatial.pinocchio_chain import PinocchioChain

    with pytest.raises(TrajectoryInfeasible, match=message.replace("|", r"\|")):
        check_trajectory(PinocchioChain(ur5_pair()), lambda t: np.array([pose]), 0.1)
