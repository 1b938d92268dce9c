"""Strict inputs: every bad input gets its one-line message
and exit status 2 from every tool, before any work; summaries say what the guards did and
split the tracking error into position (m) and angle (rad)."""
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from coord_nn_control import experiment, launcher, studies
from coord_nn_control.closed_loop import run_sampled
from coord_nn_control.controller import build_controller
from coord_nn_control.inputs import MAX_FIT_SAMPLES, MAX_RUN_STEPS, check_run, output_directory
from coord_nn_control.params import controller_params
from coord_nn_control.reference_generator import ReferenceRejected
from coord_nn_control.report import figures_of_merit, run_status, safety_summary
from coord_sim.errors import InvalidInputError
from coord_sim.params import build_chain, sim_params
from coord_nn_control.parameter_file import (DEFAULT_PARAMETER_FILE, load_node_parameters,
                                       read_parameter_file)
from msg_config.schema import ParameterError

ROOT = Path(__file__).resolve().parents[2]
INTEGER = "an integer where a float is expected; write it with a decimal point"

#: (file content, the message it must give)
FILES = {
    "typo-in-controller": ("controller:\n  ros__parameters:\n    trajectory_amplitud: "
                           "[0.1, 0.1, 0.1]\n",
                           "unknown parameter 'trajectory_amplitud' (did you mean "
                           "'trajectory_amplitude'?)"),
    "typo-in-simulator": ("simulator:\n  ros__parameters:\n    object_mas: 5.0\n",
                          "unknown parameter 'object_mas' (did you mean 'object_mass'?)"),
    "typo-in-section": ("controler:\n  ros__parameters:\n    k_s: 1.0\n",
                        "unknown node section 'controler' (did you mean 'controller'?)"),
    "typo-ros-parameters": ("simulator:\n  ros_parameters:\n    duration: 1.0\n",
                            "unknown key 'ros_parameters' (did you mean 'ros__parameters'?)"),
    "empty": ("", "is empty"),
    "comment-only": ("# nothing\n", "is empty"),
    "plain-text": ("hello world\n", "holds a YAML str, not a mapping of node sections"),
    "list": ("- simulator\n- controller\n", "holds a YAML list, not a mapping"),
    "bad-yaml": ("simulator: [\n", "is not valid YAML at line 2"),
    "integer-float": ("controller:\n  ros__parameters:\n    gamma_D: 1\n", "gamma_D: " + INTEGER),
    "integer-list": ("controller:\n  ros__parameters:\n    K_D: [20, 20, 20]\n",
                     "K_D: " + INTEGER),
    "exponent-string": ("controller:\n  ros__parameters:\n    fit_samples: 1e9\n",
                        "'1e9' is a string in YAML"),
    "out-of-range": ("simulator:\n  ros__parameters:\n    duration: -1.0\n",
                     "duration: -1.0 below the minimum 0.0"),
    "shared-typo": ("/**:\n  ros__parameters:\n    time_stp: 0.002\n",
                    "unknown parameter 'time_stp' (did you mean 'time_step'?) (not a parameter "
                    "of any node)"),
    "controller-key-in-simulator": ("simulator:\n  ros__parameters:\n    K_D: [1.0, 1.0, 1.0]\n",
                                    "unknown parameter 'K_D'"),
}


def write(tmp_path, content, name="p.yaml") -> Path:
    path = tmp_path / name
    path.write_bytes(content) if isinstance(content, bytes) else path.write_text(content)
    return path


@pytest.mark.parametrize("name", FILES)
def test_the_loader_names_each_mistake(tmp_path, name):
    content, message = FILES[name]
    with pytest.raises(ParameterError) as info:
        read_parameter_file(write(tmp_path, content))
    assert message in str(info.value) and "\n" not in str(info.value)


def test_binary_files_and_directories_get_one_message_each(tmp_path):
    with pytest.raises(ParameterError, match=r"is not UTF-8 text \(byte 0xff at offset 0\)"):
        read_parameter_file(write(tmp_path, b"\xff\xfe\x00\x01"))
    with pytest.raises(ParameterError, match="is a directory"):
        read_parameter_file(tmp_path)
    with pytest.raises(ParameterError, match="not found"):
        read_parameter_file(tmp_path / "missing.yaml")


def test_valid_files_load_and_namespaces_select_their_sections(tmp_path):
    assert read_parameter_file(DEFAULT_PARAMETER_FILE)["simulator"]["duration"] == 10.0
    path = write(tmp_path, "/**:\n  ros__parameters:\n    time_step: 0.002\n"
                           "/pair1/**:\n  ros__parameters:\n    gravity: 1.0\n"
                           "/pair1/simulator:\n  ros__parameters:\n    mode: realtime\n"
                           "    duration: 2.0\n"
                           "simulator:\n  ros__parameters:\n    duration: 3.0\n")
    assert load_node_parameters(path, "simulator") == {"time_step": 0.002, "duration": 3.0}
    assert load_node_parameters(path, "simulator", "/pair1") == {
        "time_step": 0.002, "gravity": 1.0, "mode": "realtime", "duration": 2.0}
    assert load_node_parameters(path, "controller", "pair1") == {"time_step": 0.002,
                                                                 "gravity": 1.0}


def test_the_controller_node_refuses_integers_with_the_same_message(graph):
    with pytest.raises(ParameterError, match="gamma_D: " + INTEGER):
        graph.controller("integer_gamma", gamma_D=1)


@pytest.mark.parametrize("P, message", [
    ([-4.81, 1.29, 0.05, 0.05, 1.3, 0.12, 3.62, 1.29, 0.05], "p1 = -4.81: the inertia terms"),
    ([4.81, 1.29, 0.05, 0.05, 1.3, -0.12, 3.62, 1.29, 0.05], "p6 = -0.12"),
    ([4.81, 4.0, 0.05, 0.05, 1.3, 0.12, 3.62, 1.29, 0.05],
     r"D_i is not positive definite \(smallest eigenvalue -4.52 at q2 = -3.14"),
])
def test_impossible_arms_are_refused(P, message):
    with pytest.raises(InvalidInputError, match=message):
        build_chain(sim_params({"paper_p": P}))


def test_other_physical_checks():
    with pytest.raises(InvalidInputError, match="link_inertias: .* must be positive"):
        build_chain(sim_params({"arm_model": "physical", "link_inertias": [0.1, 0.0, 0.01]}))
    with pytest.raises(InvalidInputError, match="arm 1 grasps the object at its centre"):
        build_chain(sim_params({"grasp_points": [0.0, 0.0, 0.2, 0.0]}))
    build_chain(sim_params({"arm_model": "physical"}))


def test_run_budgets_give_the_estimate_beside_the_limit():
    sim = sim_params()
    with pytest.raises(ParameterError, match=r"duration: 1e\+09 s is 1e\+12 steps of 0.001 s; "
                                             r"a run log needs about .* GiB and .* h; the tools "
                                             rf"accept at most {MAX_RUN_STEPS} steps"):
        check_run(sim.replace(duration=1e9), {}, {"adaptive": {}})
    with pytest.raises(ParameterError, match=rf"fit_samples 1000000000 needs about .* GiB .* "
                                             rf"at most {MAX_FIT_SAMPLES} are accepted"):
        check_run(sim, {"fit_samples": 10**9}, {"adaptive": {}})
    for bad, message in ((-1.0, "-1.0 below the minimum"), (math.nan, "nan is not finite"),
                         ("x", "expected a number, got .x.")):
        with pytest.raises(ParameterError, match="--duration: " + message):
            check_run(sim, {}, {"adaptive": {}}, bad)
    with pytest.raises(ParameterError, match=r"controller \(adaptive\): nominal_p .* p1 = -4.7"):
        check_run(sim, {"nominal_p": [-4.7, 1.4, 0.04, 0.04, 1.4, 0.1, 3.4, 1.4, 0.04]},
                  {"adaptive": {}})
    with pytest.raises(ParameterError, match="K_I: expected 1 or 6 values, got 2"):
        check_run(sim, {"K_I": [0.8, 0.8]}, {"adaptive": {}})
    assert check_run(sim, {}, {"adaptive": {}}, 2.0) == 2.0


def test_out_must_be_a_writable_directory(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(ParameterError, match="exists and is not a directory"):
        output_directory(tmp_path / "file")
    with pytest.raises(ParameterError, match="cannot write there"):
        output_directory(tmp_path / "file" / "below")
    assert output_directory(tmp_path / "a" / "b").is_dir()


TOOLS = {"experiment": (experiment.main, ["--case", "adaptive"]),
         "studies": (studies.main, ["ki"]),
         "launcher": (launcher.main, ["--case", "adaptive"])}


@pytest.mark.parametrize("tool", TOOLS)
@pytest.mark.parametrize("probe", ["typo-in-controller", "empty", "integer-float", "list",
                                   "bad-duration", "negative-inertia", "out-is-a-file"])
def test_every_tool_exits_2_with_one_line(tmp_path, capsys, tool, probe):
    main, args = TOOLS[tool]
    out = tmp_path / "out"
    extra = []
    if probe in FILES:
        extra = ["--params", str(write(tmp_path, FILES[probe][0]))]
        message = FILES[probe][1]
    elif probe == "bad-duration":
        extra, message = ["--duration", "nan"], "--duration: nan is not finite"
    elif probe == "negative-inertia":
        extra = ["--params", str(write(tmp_path, "simulator:\n  ros__parameters:\n    paper_p: "
                                                 "[4.81, 1.29, 0.05, 0.05, -1.3, 0.12, 3.62, "
                                                 "1.29, 0.05]\n"))]
        message = "p5 = -1.3: the inertia terms p1..p6 must be positive"
    else:
        out.write_text("a file")
        message = "exists and is not a directory"
    assert main([*args, "--out", str(out), *extra]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"{tool}: error: ") and message in err and err.count("\n") == 1, err
    if probe != "out-is-a-file":
        assert not out.exists()                         # nothing done


def test_a_node_refusing_its_parameters_is_shown_by_the_launcher(tmp_path):
    """What the file's rules cannot see (a weights file in a missing directory) reaches the
    launcher's user as the node's own message; a relation of node settings (the table's
    rule fault_timeout >= stale_timeout) is refused before any node starts, with the same
    message."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "ROS_DOMAIN_ID": "0",
           "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}

    def launch(text: str, out: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "coord_nn_control.launcher", "--case",
                               "adaptive", "--duration", "0.1", "--params",
                               str(write(tmp_path, text)), "--out", str(tmp_path / out)],
                              capture_output=True, text=True, env=env, cwd=ROOT, timeout=300)

    done = launch(f"controller:\n  ros__parameters:\n    weights_file: "
                  f"{tmp_path / 'missing' / 'w.npz'}\n", "out")
    assert done.returncode == 2, done.stderr
    assert "launcher: error: the controller exited with 2: controller: invalid parameters: " \
           "weights_file: cannot save checkpoints to" in done.stderr
    assert "Traceback" not in done.stderr
    done = launch("controller:\n  ros__parameters:\n    stale_timeout: 0.5\n"
                  "    fault_timeout: 0.1\n", "refused")
    assert done.returncode == 2, done.stderr
    assert done.stderr.startswith("launcher: error: ") and done.stderr.endswith(
        "p.yaml: /controller: fault_timeout (0.1) must not be shorter than stale_timeout "
        "(0.5)\n"), done.stderr
    assert not (tmp_path / "refused").exists()


def test_summaries_record_the_guards_and_split_the_error(tmp_path):
    """An infeasible trajectory (amplitude 2 m in x) is refused before the run; run anyway
    (``check=False``) its summary says so: the torques clamp, the hold latches on a singular
    arm; a feasible one is ok, its position and angle errors apart."""
    sim = sim_params()
    chain = build_chain(sim)
    small = {"nodes_D": 27, "nodes_C": 20, "nodes_G": 27}
    results = {}
    for name, amplitude in (("feasible", [-0.25, -0.25, 0.1]), ("infeasible", [2.0, -0.25, 0.1])):
        # the paper's start (x_od(0) far from the object): the measured start would blend
        # into the sinusoid within the reference's limits and hide the guards
        ctrl, _ = build_controller(controller_params({**small, "trajectory_amplitude":
                                                      amplitude, "reference_start": "stamp"}),
                                   sim)
        if name == "infeasible":
            with pytest.raises(ReferenceRejected,
                               match=r"t = 0 s, pose .*arm 1: .*out of reach"):
                run_sampled(chain, ctrl, sim.initial_pose, sim.initial_velocity, 0.4)
        log = run_sampled(chain, ctrl, sim.initial_pose, sim.initial_velocity, 0.4,
                          check=name == "feasible")
        a = log.arrays()
        safety = safety_summary(a, log.first_fault())
        results[name] = (a, safety, figures_of_merit(a), run_status(
            safety, log.interrupted, log.diverged_at is not None or log.error is not None))
    a, safety, merit, status = results["feasible"]
    assert status == "ok" and safety["torque_clamps"] == 0 and safety["first_fault"] is None
    err = a["x_d"] - a["x_o"]
    assert merit["rms_e_xy_tail"] == pytest.approx(
        np.sqrt(np.mean(np.sum(err[a["t"] >= 0.2, :2] ** 2, axis=1))), rel=1e-12)
    assert merit["max_e_theta"] == pytest.approx(np.abs(err[:, 2]).max(), rel=1e-12)
    assert merit["rms_e_o_tail"] > merit["rms_e_xy_tail"]
    _, safety, _, status = results["infeasible"]
    assert status in ("fault", "diverged"), safety
    assert safety["torque_clamps"] > 100 and safety["holds"] >= 1
    assert safety["first_fault"]["kind"] == "singular" and 0 < safety["first_fault"]["t"] < 0.4
