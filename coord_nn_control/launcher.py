"""Plain Python launcher: the Section 5 experiment through the ROS 2 node graph.

    python -m coord_nn_control.launcher [--case CASE ...] [--out DIR] [--params FILE]
        [--scenario planar|ur5-pair] [--duration S] [--mode lockstep|realtime]
        [--namespace NS] [--compose] [--recorder process|composed]
    ros2 run coord_nn_control launcher ...                       # the same, installed

For each case it writes ``DIR/CASE/params.yaml`` (the parameter file both nodes get), starts
the simulator and controller nodes as processes from it, records every topic of the graph to
``DIR/CASE/run.mcap`` (rosbag2's MCAP layout), waits until the simulator finishes, stops the
controller, and from the recording writes the same figures and ``summary.json`` as the offline
runner; ``DIR/comparison.md`` and ``DIR/summary.json`` cover the cases. With ``--compose`` the
two nodes run in one process (:mod:`coord_nn_control.composed`), from the same file; with
``--recorder composed`` as well the recorder is a third node of that process (nothing of the
graph runs in the launcher's).

``--scenario`` (default: the file's, else ``planar``) gives both nodes the ``scenario``
parameter (:mod:`coord_sim.scenario`) in the case file's ``/**`` section; ``--scenario
ur5-pair`` reads ``msg_config/params/ur5_pair.yaml`` unless ``--params`` names another file
(which must not set another scenario); the controller's parameters of each case are
:data:`coord_nn_control.spatial_node.CASE_PARAMETERS`, and the case's summary and figures are
the offline spatial experiment's (:mod:`coord_nn_control.spatial_experiment`), from the
recording.

Several systems run on one machine (one DDS domain) without cross-talk, each under a namespace
of its own (``--namespace /pair1``): every node gets ``-r __ns:=/pair1``, which moves the
graph's relative topics, and ``-r /clock:=/pair1/clock``, since ``/clock`` is global and under
``use_sim_time`` every node (and rclpy's time source) would otherwise hear every simulator's
clock. The case file keys the node sections by the nodes' qualified names (``/pair1/simulator``)
and the recorder node gets the same arguments; the recording holds the qualified topic names.

Before it starts anything the launcher confines discovery to this host unless the user chose a
range, checks the DDS security it is asked for (:mod:`msg_config.network`; every node gets
the enclave ``/coord_nn_control/NAME``), takes an exclusive lock on ``DIR`` (a second launcher
on the same ``--out`` is refused) and refuses a graph in which foreign nodes already publish
on its topics or take its commands (:func:`foreign_endpoints`, after a discovery wait); each
refusal is one line on stderr and exit status 2.

Bad input (the parameter file, ``--duration``, ``--out``) is found before any node starts:
one line, exit status 2; a node that refuses its parameters is reported with the line of its
log that says why. SIGINT or SIGTERM (Ctrl-C reaches the nodes too) ends the run: the nodes
are stopped, the recording closed, the summary and figures of the part that ran written with
``status: interrupted``, exit status 130.
"""
from __future__ import annotations

import argparse
import fcntl
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Iterable, Sequence, TextIO

import numpy as np
import rclpy
import yaml
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from rclpy.signals import SignalHandlerOptions

from coord_nn_control import spatial_node
from coord_nn_control.experiment import CASE_NOTES, CASES, load_parameters
from coord_nn_control.inputs import (EXIT_BAD_INPUT, EXIT_INTERRUPTED, Interrupted, StopRequest,
                                     check_duration, check_run, fail, output_directory)
from coord_nn_control.parameter_file import (SCENARIO_FILES, load_node_parameters,
                                             read_parameter_file)
from coord_nn_control.report import (METRIC_DEFINITIONS, case_line, figures_of_merit, run_status,
                                     safety_summary, write_case, write_comparison)
from coord_nn_control.tools.recording import TopicRecorder, first_publish_time, read_messages
from coord_nn_control.tools.recording import summary as recording_summary
from coord_sim.params import build_chain
from coord_sim.scenario import SCENARIO_PARAMS, scenario_params
from msg_config import topics as T
from msg_config.network import NetworkError, check_security, confine_discovery
from msg_config.schema import ParameterError, ParamSet, namespace_prefix, node_section

NODES = {"simulator": "coord_sim.node", "controller": "coord_nn_control.node"}
#: The SROS2 enclave of node NAME (the launcher's recorder: ``recorder``) is ENCLAVE_ROOT/NAME.
ENCLAVE_ROOT = "/coord_nn_control"
LOCK_FILE = ".launcher.lock"


class LaunchRefused(RuntimeError):
    """The launcher must not start (the message says why, in one line)."""


def enclave_arguments(name: str) -> list[str]:
    """The ROS arguments that give process ``name`` its SROS2 enclave."""
    return ["--enclave", f"{ENCLAVE_ROOT}/{name}"]


class IncompleteRecording(RuntimeError):
    """The recording lacks states the controller answered (the message says how many)."""


class NodeFailure(RuntimeError):
    """A node ended or failed to start; ``code`` is its exit status (2: invalid
    parameters), the message says why (from its log)."""

    def __init__(self, name: str, code: int | None, message: str):
        super().__init__(message)
        self.name, self.code = name, code


def graph_topics(m: int) -> list[tuple[str, type]]:
    """Every topic of the graph with its type."""
    return [(T.JOINT_STATES, T.JOINT_STATE_TYPE), (T.OBJECT_POSE, T.POSE_TYPE),
            (T.OBJECT_TWIST, T.TWIST_TYPE), (T.CLOCK, T.CLOCK_TYPE), (T.MARKERS, T.MARKER_TYPE),
            (T.SIMULATOR_STATUS, T.STATUS_TYPE), (T.CONTROLLER_STATUS, T.STATUS_TYPE),
            (T.CONTROLLER_DIAGNOSTICS, T.DIAGNOSTICS_TYPE),
            *((T.wrench_topic(i), T.WRENCH_TYPE) for i in range(1, m + 1)),
            *((T.command_topic(i), T.COMMAND_TYPE) for i in range(1, m + 1))]


def graph_recorder(node: Node, path: Path, m: int,
                   clock_qos: QoSProfile = T.CLOCK_QOS) -> TopicRecorder:
    """A recorder of every topic of the graph of ``m`` arms on ``node`` into ``path``: the
    recorder's QoS, ``clock_qos`` (best effort) for ``/clock``, the status topics' own QoS."""
    return TopicRecorder(node, path, graph_topics(m), T.RECORDER_QOS,
                         qos_overrides={T.CLOCK: clock_qos, T.SIMULATOR_STATUS: T.STATUS_QOS,
                                        T.CONTROLLER_STATUS: T.STATUS_QOS})


def case_overrides(case: str, sim: ParamSet) -> dict[str, Any]:
    """Controller parameters of a case in the graph; ``exact-model`` gives the model estimator
    the simulator's own parameters (paper model only)."""
    overrides = dict(CASES[case])
    if case == "exact-model":
        if sim.arm_model != "paper":
            raise ParameterError("exact-model through the graph needs arm_model 'paper'")
        overrides.update(nominal_p=sim.paper_p, nominal_object_mass=sim.object_mass,
                         nominal_object_inertia=sim.object_inertia)
    return overrides


def file_scenario(path: Path, scenario: str | None = None, namespace: str | None = None,
                  node: str = "simulator") -> ParamSet:
    """The scenario parameters ``node`` (under ``namespace``) reads from ``path``, their
    ``scenario`` set to ``scenario`` if given; ParameterError when the file sets another."""
    names = {p.name for p in SCENARIO_PARAMS}
    own = {k: v for k, v in load_node_parameters(path, node, namespace).items()
           if k in names}
    if scenario is not None and own.setdefault("scenario", scenario) != scenario:
        raise ParameterError(f"--scenario {scenario}: {path} sets scenario {own['scenario']!r}")
    return scenario_params(own)


def case_parameter_file(base: Path, case: str, sim: ParamSet, out: Path,
                        duration: float | None, mode: str, namespace: str | None = None,
                        scenario: str = "planar") -> Path:
    """The base file with the case's controller overrides, the run length and mode, and
    ``use_sim_time`` (and a ``scenario`` other than planar) for every node; under
    ``namespace`` the node sections are keyed by the nodes' fully qualified names (a plain
    ``simulator:`` section is only ``/simulator``'s)."""
    data = {node_section(key, namespace) if key in NODES else key: {"ros__parameters": values}
            for key, values in read_parameter_file(base).items()}
    data.setdefault("/**", {}).setdefault("ros__parameters", {})["use_sim_time"] = True
    if scenario != "planar":
        data["/**"]["ros__parameters"]["scenario"] = scenario
    sim_section = data.setdefault(node_section("simulator", namespace), {}).setdefault(
        "ros__parameters", {})
    sim_section["mode"] = mode
    if duration is not None:
        sim_section["duration"] = float(duration)
    data.setdefault(node_section("controller", namespace), {}).setdefault(
        "ros__parameters", {}).update(case_overrides(case, sim) if scenario == "planar"
                                      else spatial_node.CASE_PARAMETERS[case])
    path = out / "params.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=100))
    return path


def topic_name(topic: str, namespace: str | None = None) -> str:
    """The fully qualified name of graph topic ``topic`` under ``namespace`` (None: the root);
    ``/clock`` too, as :func:`namespace_arguments` remaps it."""
    return f"{namespace_prefix(namespace)}/{topic.lstrip('/')}"


def namespace_arguments(namespace: str | None) -> list[str]:
    """ROS arguments that put a node under ``namespace``, its ``/clock`` included (none for
    None)."""
    if not namespace:
        return []
    return ["-r", f"__ns:={namespace_prefix(namespace)}",
            "-r", f"{T.CLOCK}:={topic_name(T.CLOCK, namespace)}"]


def start_node(name: str, params_file: Path, out: Path, namespace: str | None = None,
               args: Sequence[str] = (), ros_args: Sequence[str] = (),
               wrapper: Sequence[str] = ()):
    """Start node ``name`` (of NODES, ``composed`` or ``fault_relay``) as a process from
    ``params_file``
    with command-line ``args`` and ROS arguments ``ros_args`` (after the file's, e.g.
    ``-p name:=value``), under ``namespace`` if given, through the command ``wrapper`` if
    given (e.g. ``ip netns exec NS``); its output goes to ``out/NAME.log``. Returns the
    process and the open log file."""
    log = open(out / f"{name}.log", "w")
    module = {**NODES, "fault_relay": "coord_nn_control.tools.fault_relay",
              "composed": "coord_nn_control.composed"}[name]
    # SIGINT blocked in the child until the node module installs its handler
    # (msg_config.quiet_start unblocks it): one while the interpreter starts (Ctrl-C reaches
    # the launcher's whole process group) would end it with 'Fatal Python error:
    # init_import_site'. The mask is this thread's only, and restored at once.
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        proc = subprocess.Popen(
            [*wrapper, sys.executable, "-m", module, *args, "--ros-args", "--params-file",
             str(params_file), *ros_args, *namespace_arguments(namespace),
             *enclave_arguments(name)],
            stdout=log, stderr=subprocess.STDOUT, env=os.environ.copy())
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
    return proc, log


def stop_process(proc: subprocess.Popen, grace: float = 5.0) -> int:
    """SIGINT, then SIGKILL after ``grace`` seconds; returns the exit code."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(grace)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


def stop_processes(procs: dict[str, subprocess.Popen], logs: Iterable) -> dict[str, int]:
    """Stop every process (:func:`stop_process`) and close the logs; the exit codes by name."""
    codes = {name: stop_process(proc) for name, proc in procs.items()}
    for f in logs:
        f.close()
    return codes


def node_failure(name: str, out: Path, code: int | None) -> str:
    """Why node ``name`` ended: its exit status and the last line of its log (the invalid
    parameter, or the error), so the user need not open the log."""
    try:
        lines = [line.strip() for line in (out / f"{name}.log").read_text(
            errors="replace").splitlines() if line.strip()]
    except OSError:
        lines = []
    said = next((line for line in reversed(lines) if "invalid parameters" in line),
                lines[-1] if lines else "")
    status = f"exited with {code}" if code is not None else "did not come up"
    return f"the {name} {status}" + (f": {said}" if said else "") + \
        f" (log: {out / name}.log)"


def _check_stop(stop: StopRequest | None) -> None:
    """Raise Interrupted at a point where the recording is consistent, if a signal came."""
    if stop is not None:
        stop.check()


def run_graph(params_file: Path, out: Path, m: int, timeout: float,
              namespace: str | None = None,
              wrappers: dict[str, Sequence[str]] | None = None,
              stop: StopRequest | None = None, compose: bool = False,
              record_inside: bool = False) -> dict[str, Any]:
    """Start both nodes from ``params_file`` (under ``namespace`` if given; node NAME through
    the command ``wrappers[NAME]`` if given, see :func:`start_node`; with ``compose`` both
    in one process, ``composed``, whose end is the simulator's), record the graph to
    ``out/run.mcap`` until the simulator exits (with ``record_inside`` the composed process
    records it itself, :func:`run_composed_recording`); returns the wall time (with start-up)
    and the run time (from the first state), exit codes and the recording's summary. With
    ``stop``, a signal ends the run between two spins (Interrupted, after the nodes are
    stopped and the recording closed)."""
    if record_inside:
        if not compose:
            raise ValueError("the recorder runs inside the composed process only")
        return run_composed_recording(params_file, out, timeout, namespace, stop)
    out.mkdir(parents=True, exist_ok=True)
    context = Context()
    rclpy.init(context=context, args=["--ros-args", *enclave_arguments("recorder")],
               signal_handler_options=SignalHandlerOptions.NO)
    recorder_node = Node("recorder", context=context,
                         cli_args=["--ros-args", *namespace_arguments(namespace)],
                         parameter_overrides=[Parameter("use_sim_time", value=True)])
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(recorder_node)
    recorder = graph_recorder(recorder_node, out / "run.mcap", m)
    procs, logs = {}, {}
    start = time.perf_counter()
    # the recorder hears a node's topics before the run can begin, so that it records from
    # state 0 on: the controller first (it publishes nothing before the first state), then
    # the simulator, whose lock-step start waits for two subscribers (the controller and
    # the recorder: it may see the controller first, and then it would not wait for us)
    outputs = {"controller": [T.CONTROLLER_DIAGNOSTICS,
                              *(T.command_topic(i) for i in range(1, m + 1))],
               "simulator": [T.JOINT_STATES, T.OBJECT_POSE, T.OBJECT_TWIST,
                             *(T.wrench_topic(i) for i in range(1, m + 1))]}
    ros_args = {"controller": [], "simulator": ["-p", "start_subscribers:=2"]}
    if compose:
        # a '-p' would reach the controller too, and '-p node:name:=value' names no node
        # under a namespace: the simulator's start_subscribers from a file of its own
        start_file = out / "composed.yaml"
        start_file.write_text(yaml.safe_dump({node_section("simulator", namespace): {
            "ros__parameters": {"start_subscribers": 2}}}))
        outputs = {"composed": [topic for topics in outputs.values() for topic in topics]}
        ros_args = {"composed": ["--params-file", str(start_file)]}
    plant = "composed" if compose else "simulator"
    try:
        for name, topics in outputs.items():
            procs[name], logs[name] = start_node(name, params_file, out, namespace,
                                                 ros_args=ros_args[name],
                                                 wrapper=(wrappers or {}).get(name, ()))
            while not recorder.matched(topics):
                executor.spin_once(timeout_sec=0.05)
                _check_stop(stop)
                if procs[name].poll() is not None or time.perf_counter() - start > timeout:
                    raise NodeFailure(name, procs[name].poll(),
                                      node_failure(name, out, procs[name].poll()))
        first_state = None
        states = recorder_node.resolve_topic_name(T.JOINT_STATES)
        while procs[plant].poll() is None:
            executor.spin_once(timeout_sec=0.05)
            _check_stop(stop)
            if first_state is None and recorder.counts.get(states):
                first_state = time.perf_counter()
            if time.perf_counter() - start > timeout:
                raise TimeoutError(f"the run did not finish within {timeout} s")
            if not compose and procs["controller"].poll() is not None:
                raise NodeFailure("controller", procs["controller"].returncode,
                                  node_failure("controller", out,
                                               procs["controller"].returncode))
        end = time.perf_counter()
        settle = time.perf_counter()
        while time.perf_counter() - settle < 0.5:          # the last command in flight
            executor.spin_once(timeout_sec=0.05)
        _check_stop(stop)          # the simulator may have ended on the same signal
    finally:
        codes = stop_processes(procs, logs.values())
        recorder.close()
        executor.shutdown()
        recorder_node.destroy_node()
        rclpy.try_shutdown(context=context)
    if codes[plant] != 0:
        raise NodeFailure(plant, codes[plant], node_failure(plant, out, codes[plant]))
    return {"wall_time_s": end - start, "run_time_s": end - (first_state or start),
            "exit_codes": codes, "recording": recording_summary(out / "run.mcap")}


def run_composed_recording(params_file: Path, out: Path, timeout: float,
                           namespace: str | None = None,
                           stop: StopRequest | None = None) -> dict[str, Any]:
    """:func:`run_graph` with the recorder a node of the composed process (``composed
    --record out/run.mcap``): nothing of the graph runs in the launcher's process. The run
    time counts from the first state's source timestamp in the recording."""
    out.mkdir(parents=True, exist_ok=True)
    recording = out / "run.mcap"
    start_file = out / "composed.yaml"     # the simulator waits for the controller and recorder
    start_file.write_text(yaml.safe_dump({node_section("simulator", namespace): {
        "ros__parameters": {"start_subscribers": 2}}}))
    start = time.perf_counter()
    proc, log = start_node("composed", params_file, out, namespace,
                           args=["--record", str(recording)],
                           ros_args=["--params-file", str(start_file)])
    try:
        while proc.poll() is None:
            try:
                proc.wait(0.05)
            except subprocess.TimeoutExpired:
                pass
            _check_stop(stop)
            if time.perf_counter() - start > timeout:
                raise TimeoutError(f"the run did not finish within {timeout} s")
        end, end_wall = time.perf_counter(), time.time()
    finally:
        codes = stop_processes({"composed": proc}, [log])
    if codes["composed"] != 0:
        raise NodeFailure("composed", codes["composed"],
                          node_failure("composed", out, codes["composed"]))
    first = first_publish_time(recording, topic_name(T.JOINT_STATES, namespace))
    run_time = end_wall - first / 1e9 if first is not None else end - start
    return {"wall_time_s": end - start, "run_time_s": run_time, "exit_codes": codes,
            "recording": recording_summary(recording)}


def recorded_messages(path: Path, m: int, n: int, states: dict[str, Any],
                      namespace: str | None = None):
    """The recording of a graph under ``namespace``: the state messages of each topic of
    ``states`` (graph topic -> conversion of a message) by stamp (ns), the controller's
    diagnostics (as :func:`msg_config.topics.diagnostics_arrays`) and each arm's commands
    in order, cut to the steps both have."""
    by_topic = {topic_name(t, namespace): t for t in states}
    found: dict[str, dict[int, Any]] = {t: {} for t in states}
    diags, commands = [], [[] for _ in range(m)]
    diagnostics = topic_name(T.CONTROLLER_DIAGNOSTICS, namespace)
    command_topics = {topic_name(T.command_topic(i + 1), namespace): i for i in range(m)}
    for topic, _, msg in read_messages(path, native=True):
        if topic in by_topic:
            t = by_topic[topic]
            found[t][T.time_nanoseconds(msg.header.stamp)] = states[t](msg)
        elif topic == diagnostics:
            diags.append(T.diagnostics_arrays(msg))
        elif topic in command_topics:
            commands[command_topics[topic]].append(T.command_array(msg, n))
    steps = min(len(diags), *(len(c) for c in commands))
    stamps = [T.to_nanoseconds(float(d["t"][0])) for d in diags[:steps]]
    missing = [s for s in stamps if any(s not in found[t] for t in states)]
    if missing:
        raise IncompleteRecording(
            f"{path}: {len(missing)} of the {len(stamps)} answered states have no recorded "
            f"{' or '.join(sorted(states))} (the first at t = {missing[0] / 1e9:g} s): the "
            "recorder fell behind the graph and the publishers' histories overwrote what it "
            "had not taken; a recorder inside the composed process (--compose --recorder "
            "composed) takes every message")
    return found, diags[:steps], [c[:steps] for c in commands]


def run_arrays(diags: list[dict], commands: list[list], x, dx, x_d, dx_d, norms, m: int,
               n: int) -> dict[str, np.ndarray]:
    """The arrays of :meth:`RunLog.arrays` from the diagnostics and commands of a recording
    and the object's pose ``x``, rate ``dx``, their references and the model norms."""
    def series(label: str, default: float) -> np.ndarray:
        return np.array([d[label][0] if label in d else default for d in diags])

    return {"t": np.array([d["t"][0] for d in diags]), "x_o": x, "dx_o": dx,
            "holding": series("holding", 0.0), "speed": series("speed", 1.0),
            "clamped": series("clamped", 0.0), "rate_limited": series("rate_limited", 0.0),
            "x_d": x_d, "dx_d": dx_d,
            "tau": np.stack([np.array(c) for c in commands], axis=1),
            "F_I": np.array([d["F_I"].reshape(m, n) for d in diags]),
            "e_I": np.array([d["e_I"].reshape(m, n) for d in diags]),
            "norms": np.array(norms),
            "weight_norm": np.array([d["norm_weights"][0] for d in diags])}


def recorded_run(path: Path, sim: ParamSet,
                 namespace: str | None = None) -> dict[str, np.ndarray]:
    """The run's arrays (as :meth:`RunLog.arrays`) from a recording of the graph under
    ``namespace``: states by stamp, the controller's diagnostics and commands in order (with
    the guards' ``holding``, ``speed``, ``clamped``, ``rate_limited``), true model norms from
    the simulator's parameters."""
    chain = build_chain(sim)
    m, n = chain.m, chain.n
    found, diags, commands = recorded_messages(
        path, m, n, {T.OBJECT_POSE: T.pose_array, T.OBJECT_TWIST: T.twist_array}, namespace)
    stamps = [T.to_nanoseconds(float(d["t"][0])) for d in diags]
    x = np.array([found[T.OBJECT_POSE][s] for s in stamps])
    dx = np.array([found[T.OBJECT_TWIST][s] for s in stamps])
    norms = []
    for d, xi, dxi in zip(diags, x, dx):
        model = chain.model(chain.state(xi, dxi))
        norms.append([np.linalg.norm(model.D_M), d["norm_D_hat"][0],
                      np.linalg.norm(model.C_M), d["norm_C_hat"][0],
                      np.linalg.norm(model.G_M), d["norm_G_hat"][0]])
    return run_arrays(diags, commands, x, dx, x + np.array([d["e_o"] for d in diags]),
                      dx + np.array([d["de_o"] for d in diags]), norms, m, n)


def recorded_spatial_run(path: Path, cell, trajectory, joint_names, steps: int,
                         namespace: str | None = None) -> dict[str, np.ndarray]:
    """:func:`recorded_run` of a ur5-pair graph on ``cell`` (joints ``joint_names``, (m,
    6)) for the run's ``steps`` (the answer to the last state, never applied, is left out,
    as in :func:`coord_nn_control.spatial_loop.run`): the controller's pose ``x_o = x_od -
    e_o`` (from arm 1's joints, Remark 4.1) and rate ``x_od' - e_o'`` with ``x_od'`` of the
    box ``trajectory`` at the stamp (the reference clock while its speed is 1), true model
    norms of the cell's Pinocchio model at that state and the recorded joints (nan for a
    step whose joint state the recording lacks)."""
    from coord_sim.spatial.pinocchio_chain import PinocchioChain

    chain = PinocchioChain(cell)
    m, n = cell.m, chain.n
    found, diags, commands = recorded_messages(
        path, m, n, {T.JOINT_STATES: lambda msg: T.joint_state_arrays(msg, joint_names)[0]},
        namespace)
    diags, commands = diags[:steps], [c[:steps] for c in commands]
    x_d = np.array([d["x_od"] for d in diags])
    x = x_d - np.array([d["e_o"] for d in diags])
    dx_d = np.array([trajectory(d["t"][0])[1] for d in diags])
    dx = dx_d - np.array([d["de_o"] for d in diags])
    norms = []
    for d, xi, dxi in zip(diags, x, dx):
        q = found[T.JOINT_STATES].get(T.to_nanoseconds(float(d["t"][0])))
        model = None if q is None else chain.model(chain.state(xi, dxi, q))
        true = [np.nan] * 3 if model is None else \
            [np.linalg.norm(v) for v in (model.D_M, model.C_M, model.G_M)]
        norms.append([true[0], d["norm_D_hat"][0], true[1], d["norm_C_hat"][0],
                      true[2], d["norm_G_hat"][0]])
    return run_arrays(diags, commands, x, dx, x_d, dx_d, norms, m, n)


def lock_output(out: Path) -> TextIO:
    """Take the exclusive lock of output directory ``out`` (``out/.launcher.lock``, holding
    the owner's pid); it lasts while the returned file is open, and the kernel drops it when
    its process dies, so a stale lock file does not block. Raises LaunchRefused if another
    process holds it."""
    out.mkdir(parents=True, exist_ok=True)
    lock = open(out / LOCK_FILE, "a+")
    try:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        lock.seek(0)
        owner = lock.read().strip() or "unknown"
        lock.close()
        raise LaunchRefused(f"another launcher (pid {owner}) is writing to {out}; "
                            "choose another --out") from None
    lock.truncate(0)
    lock.write(f"{os.getpid()}\n")
    lock.flush()
    return lock


def foreign_endpoints(node: Node, m: int, namespace: str | None = None) -> list[str]:
    """The endpoints ``node`` knows of that would disturb a run under ``namespace``: every
    publisher on one of its topics (a second simulator or controller, a stray command) and
    every subscriber to its commands (another simulator, which they would drive), as
    ``/node publishes /topic`` lines."""
    commands = {T.command_topic(i) for i in range(1, m + 1)}
    found = set()
    for topic, _ in graph_topics(m):
        name = topic_name(topic, namespace)
        endpoints = [("publishes", info) for info in node.get_publishers_info_by_topic(name)]
        if topic in commands:
            endpoints += [("subscribes to", info)
                          for info in node.get_subscriptions_info_by_topic(name)]
        for verb, info in endpoints:
            found.add(f"{info.node_namespace.rstrip('/')}/{info.node_name} {verb} {name}")
    return sorted(found)


def discover_foreign_endpoints(m: int, namespace: str | None, wait: float) -> list[str]:
    """:func:`foreign_endpoints` of the graph as a node of a fresh context discovers it in
    ``wait`` seconds."""
    context = Context()
    rclpy.init(context=context, args=["--ros-args", *enclave_arguments("recorder")])
    try:
        node = Node("launcher_graph_check", context=context, enable_rosout=False,
                    start_parameter_services=False)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        end = time.monotonic() + wait
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        found = foreign_endpoints(node, m, namespace)
        executor.shutdown()
        node.destroy_node()
        return found
    finally:
        rclpy.try_shutdown(context=context)


def check_before_start(out: Path, m: int, namespace: str | None,
                       discovery_wait: float) -> TextIO:
    """The launcher's guards, in order: discovery confined unless chosen, DDS security as
    asked (msg_config.network), the lock of ``out``, no foreign node on the graph's topics.
    Returns the held lock; raises LaunchRefused."""
    try:
        confine_discovery(os.environ)
        warning = check_security(["--ros-args", *enclave_arguments("recorder")], os.environ)
    except NetworkError as exc:
        raise LaunchRefused(str(exc)) from None
    if warning:
        print(f"launcher: {warning}", file=sys.stderr, flush=True)
    lock = lock_output(out)
    try:
        foreign = (discover_foreign_endpoints(m, namespace, discovery_wait)
                   if discovery_wait > 0 else [])
        if foreign:
            raise LaunchRefused(f"foreign nodes already use the graph's topics "
                                f"({'; '.join(foreign)}); stop them or choose another "
                                "--namespace")
    except BaseException:
        lock.close()
        raise
    return lock


def recorded_fault(path: Path, namespace: str | None = None) -> dict | None:
    """The first latched fault the controller reported on ``controller/status`` in a
    recording (kind, time, message), or None."""
    status = topic_name(T.CONTROLLER_STATUS, namespace)
    for topic, _, msg in read_messages(path, native=True):
        if topic != status:
            continue
        try:
            fields = T.status_fields(msg)
        except T.MessageError:
            continue
        if isinstance(fields.get("fault"), dict):
            return fields["fault"]
    return None


def graph_summary(case: str, out: Path, run_sim: ParamSet, mode: str, info: dict[str, Any],
                  params_file: Path, namespace: str | None,
                  interrupted: bool = False) -> dict[str, Any]:
    """The case's summary from its recording (also of a run that a signal stopped), with
    its figures; the simulator's failure (``info["failure"]``) counts as diverged."""
    arrays = recorded_run(out / "run.mcap", run_sim, namespace)
    merit = figures_of_merit(arrays)
    safety = safety_summary(arrays, recorded_fault(out / "run.mcap", namespace))
    run_time = info.get("run_time_s") or float("nan")
    summary = {"case": case, "note": CASE_NOTES[case], "loop": f"ros-graph-{mode}",
               "status": run_status(safety, interrupted, bool(info.get("failure"))),
               **safety, **merit, "error": info.get("failure"),
               "wall_time_s": info.get("wall_time_s"), "run_time_s": run_time,
               "steps_per_second": (len(arrays["t"]) - 1) / run_time,
               "real_time_factor": merit["duration_s"] / run_time,
               "metric_definitions": METRIC_DEFINITIONS,
               "recording": recording_summary(out / "run.mcap"),
               "parameter_file": str(params_file)}
    write_case(out, arrays, summary, f"{case} (ROS graph)")
    return summary


def recorded_fit_errors(path: Path, namespace: str | None = None) -> list[float]:
    """The fit errors the spatial controller reported in its ``configured`` event (zeros
    when none is recorded)."""
    status = topic_name(T.CONTROLLER_STATUS, namespace)
    for topic, _, msg in read_messages(path, native=True):
        if topic == status:
            fields = T.status_fields(msg)
            if fields.get("event") == "configured" and "fit_errors" in fields:
                return list(fields["fit_errors"])
    return [0.0, 0.0, 0.0]


def spatial_graph_summary(case: str, out: Path, params_file: Path, mode: str,
                          info: dict[str, Any], namespace: str | None,
                          interrupted: bool = False) -> dict[str, Any]:
    """:func:`graph_summary` of a ur5-pair case: the offline spatial experiment's summary
    (:func:`coord_nn_control.spatial_experiment.case_summary`) of the recording, with the
    graph's times, and its figures."""
    from coord_nn_control.spatial_experiment import case_summary, write_case as write_spatial
    from coord_nn_control.spatial_feasibility import TrajectoryInfeasible, check_trajectory
    from coord_sim.scenario import joint_names, spatial_cell
    from coord_sim.spatial.pinocchio_chain import PinocchioChain

    sim, _ = load_parameters(params_file, namespace)
    scenario = file_scenario(params_file, "ur5-pair", namespace)
    cell = spatial_cell(scenario, sim.gravity)
    settings = spatial_node.spatial_settings(
        file_scenario(params_file, "ur5-pair", namespace, "controller"))
    trajectory = settings.trajectory(cell.x_o0)
    recording = out / "run.mcap"
    arrays = recorded_spatial_run(recording, cell, trajectory, joint_names(scenario),
                                  round(sim.duration / sim.time_step), namespace)
    try:
        feasibility = check_trajectory(PinocchioChain(cell), trajectory, sim.duration)
    except TrajectoryInfeasible as exc:
        feasibility = {"infeasible": str(exc)}
    fault = recorded_fault(recording, namespace)
    error = info.get("failure") or (f"the controller holds: {fault.get('kind')}: "
                                    f"{fault.get('message')}" if fault else None)
    run_time = info.get("run_time_s") or float("nan")
    summary = case_summary(case, arrays, cell, settings, feasibility,
                           recorded_fit_errors(recording, namespace),
                           info.get("wall_time_s"), error, interrupted, f"ros-graph-{mode}")
    summary.update({"run_time_s": run_time,
                    "steps_per_second": (len(arrays["t"]) - 1) / run_time,
                    "real_time_factor": summary.get("duration_s", 0.0) / run_time,
                    "recording": recording_summary(recording),
                    "parameter_file": str(params_file)})
    write_spatial(out, arrays, summary)
    return summary


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--case", action="append", help=f"one of {', '.join(CASES)} or 'all' "
                    "(repeatable; default: adaptive and non-adaptive, the paper's two runs)")
    ap.add_argument("--out", type=Path, default=Path("results/graph"))
    ap.add_argument("--params", type=Path, help="the parameter file (default: the "
                    "scenario's, msg_config/params/section5.yaml or ur5_pair.yaml)")
    ap.add_argument("--scenario", choices=tuple(SCENARIO_FILES), help="the plant of both "
                    "nodes (default: the parameter file's, else planar)")
    ap.add_argument("--duration", type=float, help="override the run length (s)")
    ap.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    ap.add_argument("--namespace", help="run the graph under this namespace (its /clock too)")
    ap.add_argument("--compose", action="store_true", help="run the simulator and the "
                    "controller in one process (coord_nn_control.composed)")
    ap.add_argument("--recorder", choices=("process", "composed"), default="process",
                    help="where the recorder runs: in the launcher's process (default) or, "
                    "with --compose, as a node of the composed process")
    ap.add_argument("--timeout", type=float, default=1800.0, help="wall-clock limit per case")
    ap.add_argument("--discovery-wait", type=float, default=1.0,
                    help="seconds to look for foreign nodes on the graph's topics before "
                    "starting (0: do not look)")
    args = ap.parse_args(argv)
    cases = args.case or ["adaptive", "non-adaptive"]
    cases = list(CASES) if "all" in cases else cases
    unknown = [c for c in cases if c not in CASES]
    if unknown:
        ap.error(f"unknown case(s) {unknown}; choose from {list(CASES)}")
    if args.recorder == "composed" and not args.compose:
        ap.error("--recorder composed needs --compose")
    if args.discovery_wait < 0:
        ap.error(f"--discovery-wait must be >= 0, not {args.discovery_wait}")
    stop = StopRequest(raise_at_once=False)
    args.params = args.params or SCENARIO_FILES[args.scenario or "planar"]
    try:
        try:
            args.scenario = file_scenario(args.params, args.scenario).scenario
            sim, ctrl = load_parameters(args.params)
            if args.scenario == "planar":
                check_run(sim, ctrl, {c: case_overrides(c, sim) for c in cases}, args.duration)
            else:
                check_duration(sim.duration if args.duration is None else args.duration,
                               sim.time_step, "duration" if args.duration is None
                               else "--duration")
            output_directory(args.out)
        except ParameterError as exc:
            return fail("launcher", exc)
        try:
            lock = check_before_start(args.out, arms(args.params, args.scenario),
                                      args.namespace, args.discovery_wait)
        except LaunchRefused as exc:
            print(f"launcher: {exc}", file=sys.stderr)
            return EXIT_BAD_INPUT
        with lock:
            return _run_cases(args, cases, sim, stop)
    finally:
        stop.restore()


def arms(path: Path, scenario: str, namespace: str | None = None) -> int:
    """The number of arms the simulator (under ``namespace``) reads from ``path`` in
    ``scenario``."""
    if scenario == "planar":
        return len(load_parameters(path, namespace)[0].arm_bases) // 2
    return len(file_scenario(path, scenario, namespace).base_poses) // 6


def _run_cases(args, cases: list[str], sim: ParamSet, stop: StopRequest) -> int:
    """Run every case through the graph; on a signal, the summary of the part that ran
    (status interrupted) and exit status 130; a node that fails ends the launcher with its
    reason (2 if it refused its parameters)."""
    summaries: dict[str, dict] = {}
    code = 0
    for case in cases:
        if stop.requested:
            print(f"launcher: interrupted ({stop.requested}) before {case}", file=sys.stderr,
                  flush=True)
            break
        out = args.out / case
        out.mkdir(parents=True, exist_ok=True)
        print(f"{case}: running through the ROS graph ({args.mode})", file=sys.stderr,
              flush=True)
        params_file = case_parameter_file(args.params, case, sim, out, args.duration,
                                          args.mode, args.namespace, args.scenario)
        run_sim, _ = load_parameters(params_file, args.namespace)
        interrupted, info = False, {}
        try:
            info = run_graph(params_file, out, arms(params_file, args.scenario, args.namespace),
                             args.timeout, args.namespace, stop=stop, compose=args.compose,
                             record_inside=args.recorder == "composed")
        except Interrupted:
            interrupted = True
        except NodeFailure as exc:
            if exc.code == EXIT_BAD_INPUT or not (out / "run.mcap").exists():
                write_comparison(args.out, summaries)
                return fail("launcher", exc)
            info, code = {"failure": str(exc)}, 1
        stop.hold()
        if (out / "run.mcap").exists():
            try:
                summary = (graph_summary(case, out, run_sim, args.mode, info, params_file,
                                         args.namespace,
                                         interrupted or stop.requested is not None)
                           if args.scenario == "planar" else spatial_graph_summary(
                               case, out, params_file, args.mode, info, args.namespace,
                               interrupted or stop.requested is not None))
            except IncompleteRecording as exc:
                write_comparison(args.out, summaries)
                fail("launcher", exc)
                return 1
            summaries[case] = summary
            print(case_line(case, summary, f"{len(summary.get('figures', []))} figures",
                            f"{summary['steps_per_second']:.0f} steps/s"),
                  file=sys.stderr, flush=True)
        if stop.requested:
            print(f"launcher: interrupted ({stop.requested}); the summaries of what ran are in "
                  f"{args.out}", file=sys.stderr, flush=True)
            break
    print(write_comparison(args.out, summaries))
    return EXIT_INTERRUPTED if stop.requested else code


if __name__ == "__main__":
    sys.exit(main())
