"""The reference generator on top of the controller in closed loop (docs/reference.md): the
measured start and the re-entry after a re-arm or a restarted source without a reference
step, switches through the controller's API, three waypoints tracked like Section 5, offline
sequences through the experiment CLI."""
import math

import numpy as np
import pytest

from coord_nn_control import experiment
from coord_nn_control.closed_loop import run_sampled
from coord_nn_control.controller import Measurement, build_controller
from coord_nn_control.params import controller_params
from coord_nn_control.reference_generator import Limits, ReferenceItem
from coord_nn_control.trajectory import SinusoidTrajectory
from coord_sim.integrate import zoh_step
from coord_sim.params import build_chain, sim_params

SIM = sim_params()
CHAIN = build_chain(SIM)
SMALL = {"nodes_D": 27, "nodes_C": 20, "nodes_G": 27}
LIMITS = Limits((1.2, 0.5), (4.0, 2.0))           # the defaults
X0 = np.asarray(SIM.initial_pose)


def controller(**overrides):
    return build_controller(controller_params({**SMALL, **overrides}), SIM)[0]


def loop(ctrl, duration, x0=X0, dx0=np.zeros(3), t0=0.0, s=None, F_e=None, every=None):
    """Sampled loop from ``t0``; ``every(k, t, ctrl)`` runs before each step. Returns the
    outputs and the final plant state and wrenches."""
    dt = ctrl.dt
    if s is None:
        s = CHAIN.state(x0, dx0)
        F_e = CHAIN.forward_dynamics(s, np.zeros((2, 3))).F_e
    outs = []
    for k in range(int(round(duration / dt))):
        t = t0 + k * dt
        if every is not None:
            every(k, t, ctrl)
        out = ctrl.step(Measurement(t, s.q, s.dq, F_e, s.x_o, s.dx_o))
        outs.append(out)
        step = zoh_step(CHAIN, s.x_o, s.dx_o, out.tau, dt)
        s, F_e = step.state, step.dynamics.F_e
    return outs, s, F_e


def max_reference_step(outs, dt):
    """Largest change of the reference pose between consecutive steps, over what the speed
    limit allows in one step."""
    x = np.array([o.ref.x for o in outs])
    d = np.diff(x, axis=0)
    return max(np.hypot(d[:, 0], d[:, 1]).max() / (LIMITS.velocity[0] * dt),
               np.abs(d[:, 2]).max() / (LIMITS.velocity[1] * dt))


def test_measured_start_from_a_displaced_pose_tracks_the_paper_without_a_reference_step():
    x0 = X0 + np.array([0.06, -0.05, 0.08])
    ctrl = controller(reference_start="measured")
    outs, _, _ = loop(ctrl, 4.0, x0=x0, t0=7.3)           # any stamp: the clock starts at 0
    np.testing.assert_allclose(outs[0].ref.x, x0, atol=1e-15)
    np.testing.assert_allclose(outs[0].ref.dx, 0.0, atol=1e-15)
    assert max_reference_step(outs, ctrl.dt) <= 1.0 + 1e-6          # bounded speed, no step
    st = ctrl.reference_status()
    assert st.started and st.source == "paper" and not st.blending
    paper = SinusoidTrajectory.section5()
    np.testing.assert_allclose(outs[-1].ref.x, paper(ctrl.clock).x, atol=1e-12)
    e = np.array([np.linalg.norm(o.e_o) for o in outs])
    assert e[:50].max() < 0.01                          # no initial error to speak of
    assert np.sqrt(np.mean(e[-1000:] ** 2)) < 0.02      # and the paper tracked afterwards


def test_rearm_re_enters_from_the_measured_state():
    ctrl = controller()
    outs, s, F_e = loop(ctrl, 0.3)
    bad = Measurement(0.3, s.q, s.dq, np.full((2, 3), np.nan), s.x_o, s.dx_o)
    assert ctrl.step(bad).safety.holding
    held, s, F_e = loop(ctrl, 0.2, t0=0.301, s=s, F_e=F_e)  # latched: holds, the object sags
    assert all(o.safety.holding for o in held)
    ctrl.clear_faults()
    after, _, _ = loop(ctrl, 1.0, t0=0.501, s=s, F_e=F_e)
    first = after[0]
    assert not first.safety.holding
    # the reference starts at the measured pose (advanced by one period of its velocity)
    np.testing.assert_allclose(first.ref.x, first.x_o + ctrl.dt * first.dx_o, atol=1e-6)
    assert max_reference_step(after, ctrl.dt) <= 1.0 + 1e-6
    # the clock resumed where it stopped (at the last tracking step, 0.299 s, not 0.5 s)
    assert ctrl.clock == pytest.approx(0.299 + 1.0, abs=1e-9)


def test_controller_api_switches_checks_and_reports():
    ctrl = controller()
    outs, s, F_e = loop(ctrl, 0.5)
    with pytest.raises(ValueError, match="near a singular configuration"):
        ctrl.set_target([0.9, 0.75, 0.0])
    assert ctrl.reference_status().source == "paper"
    ctrl.set_target([0.0, 0.7, 0.0])
    target_end = ctrl.reference_status().end
    outs, s, F_e = loop(ctrl, target_end - ctrl.clock + 3.0, t0=0.5, s=s, F_e=F_e)
    st = ctrl.reference_status()
    assert st.source == "target" and st.done and st.target_reached, st
    assert max_reference_step(outs, ctrl.dt) <= 1.0 + 1e-6
    ctrl.set_trajectory([1.0, 2.0], [[0.1, 0.65, 0.0], [-0.1, 0.75, 0.05]])
    assert ctrl.reference_status().source == "trajectory"
    ctrl.hold_reference()
    assert ctrl.reference_status().source == "hold"
    ctrl.use_paper()
    assert ctrl.reference_status().source == "paper" and ctrl.reference_status().blending
    # reference_source as a runtime parameter, bumpless trajectory_* changes
    t0 = 0.5 + len(outs) * ctrl.dt
    ctrl.set_params(reference_source="hold")
    assert ctrl.reference_status().source == "hold"
    ctrl.set_params(reference_source="paper", trajectory_amplitude=[-0.2, -0.2, 0.05])
    outs, s, F_e = loop(ctrl, 3.0, t0=t0, s=s, F_e=F_e)
    assert max_reference_step(outs, ctrl.dt) <= 1.0 + 1e-6
    new = SinusoidTrajectory(np.array([0.0, 0.75, 0.0]), np.array([-0.2, -0.2, 0.05]),
                             np.full(3, math.pi), np.array([0.0, 0.0, -math.pi / 2]))
    np.testing.assert_allclose(outs[-1].ref.x, new(ctrl.clock).x, atol=1e-12)
    # an infeasible paper change is refused by set_params and changes nothing
    before = ctrl.reference
    with pytest.raises(ValueError, match="paper trajectory rejected"):
        ctrl.set_params(trajectory_offset=[0.8, 0.75, 0.0])
    assert ctrl.reference is before and ctrl.params.trajectory_offset == [0.0, 0.75, 0.0]


def test_restarted_source_re_enters_from_the_measured_state():
    ctrl = controller()
    loop(ctrl, 0.2)
    ctrl.new_source(restarted=True)
    x1 = X0 + np.array([0.03, 0.02, 0.0])
    outs, _, _ = loop(ctrl, 0.5, x0=x1, t0=12.0)         # a new plant, stamps from 12 s
    np.testing.assert_allclose(outs[0].ref.x, x1, atol=1e-15)
    assert max_reference_step(outs, ctrl.dt) <= 1.0 + 1e-6


# --- closed loop, offline -----------------------------------------------------------------
WAYPOINTS = ReferenceItem(0.0, "trajectory", ([1.2, 2.4, 3.6], [[0.2, 0.85, 0.05],
                                                                [-0.2, 0.6, -0.05],
                                                                [0.1, 0.55, 0.0]]))


@pytest.fixture(scope="module")
def waypoint_run():
    ctrl, _ = build_controller(controller_params(), SIM)
    log = run_sampled(CHAIN, ctrl, SIM.initial_pose, SIM.initial_velocity, 5.0,
                      schedule=[WAYPOINTS])
    return ctrl, log


def test_three_waypoints_tracked_in_closed_loop_like_section5(waypoint_run):
    """The Section 5 controller (200 nodes) through three waypoints from where the object is
    (a trajectory source starts from the measured state), peak speed 0.92 m/s against the
    paper's 1.11 m/s. Measured over 5 s: rms error 0.83 mm, at most 3.3 mm, 0.46 mm rms after
    the first second; the Section 5 run over the same 5 s: 1.54 mm rms after the first second
    (12 mm and 94 mm over all of it, which starts 7 cm off). Bounds: 3 mm rms, 1 cm."""
    ctrl, log = waypoint_run
    assert log.error is None and log.warnings == ()
    a = log.arrays()
    t, x_d = a["t"], a["x_d"]
    for at, pose in zip((1.2, 2.4, 3.6), WAYPOINTS.args[1]):
        np.testing.assert_allclose(x_d[int(round(at / ctrl.dt))], pose, atol=1e-12)
    speed = np.hypot(a["dx_d"][:, 0], a["dx_d"][:, 1]).max()
    assert 0.6 < speed <= 1.2
    e = np.linalg.norm(a["x_d"] - a["x_o"], axis=1)
    assert np.sqrt(np.mean(e**2)) < 0.003 and e.max() < 0.01
    assert np.sqrt(np.mean(e[t >= 1.0] ** 2)) < 0.003           # Section 5: 1.54 mm
    assert ctrl.reference_status().done


def test_offline_sequences_run_and_infeasible_ones_are_refused(tmp_path, capsys):
    ok = tmp_path / "ok.yaml"
    ok.write_text("duration: 1.0\nitems:\n  - {at: 0.2, target: [0.0, 0.65, 0.0]}\n"
                  "  - {at: 0.8, hold: true}\n")
    out = tmp_path / "out"
    assert experiment.main(["--case", "pd-gravity", "--out", str(out), "--reference", str(ok),
                            "--path-figure", str(tmp_path / "path.png")]) == 0
    assert (out / "pd-gravity" / "path.png").exists() and (tmp_path / "path.png").exists()
    bad = tmp_path / "bad.yaml"
    bad.write_text("- {at: 0.5, trajectory: {times: [2.0, 4.0], poses: [[0.0, 0.7, 0.0], "
                   "[0.95, 0.75, 0.0]]}}\n")
    capsys.readouterr()
    assert experiment.main(["--case", "pd-gravity", "--out", str(out), "--reference",
                            str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and err[0].startswith("pd-gravity: running")
    assert "cannot be followed" in err[1] and "arm 1" in err[1] and "t = " in err[1]
