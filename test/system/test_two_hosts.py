"""Two hosts: two network namespaces joined by a veth pair stand for
two machines on one link (10.231.0.1/24 and 10.231.0.2/24, a private test range that exists
only inside them; each namespace has its own ``lo``, so LOCALHOST there is that "host" only).

* discovery: a simulator started with the package's defaults in one namespace is not seen
  from the other on the same domain; started with ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` it
  is (multicast over the veth); a host that lists it as a static peer reaches it even so,
  unless it runs with the package's loopback-only Fast DDS profile;
* lock-step: the simulator and the launcher's recorder in one namespace, the controller in
  the other, discovery opened to the link by SUBNET; the 2 s run equals the offline loop to
  1e-9;
* real time: the same at 200 steps per second with discovery by static peers
  (``ROS_STATIC_PEERS`` with the other end's address, range LOCALHOST); the controller tracks
  a gentle trajectory with a bounded error after a settling time.

Needs ``ip netns`` (root, CAP_NET_ADMIN); skipped otherwise.
"""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from coord_nn_control.experiment import load_parameters
from coord_nn_control.launcher import case_parameter_file, topic_name
from msg_config import topics as T
from coord_nn_control.parameter_file import DEFAULT_PARAMETER_FILE
from coord_nn_control.tools.recording import read_messages

from conftest import next_domain_id, offline_parity
from test_process_faults import CONTROLLER, gentle_trajectory

ROOT = Path(__file__).resolve().parents[2]
LOOPBACK_PROFILE = ROOT / "msg_config" / "params" / "fastdds_loopback.xml"
ADDRESSES = ("10.231.0.1", "10.231.0.2")
PREFIX = 24
M = 2
TIMEOUT = 180.0          # generous: only reached when something is wrong
#: The real-time run: 200 steps per wall-clock second of 1 ms each (a fifth of real time, so
#: that a loaded 2-core machine keeps up), watchdogs for a Python graph (test_process_faults).
RATE = 200.0
REALTIME_DURATION = 2.0
SETTLE = 0.5
#: Bound on the object's pose error (m, rad) from SETTLE after the controller's first step: the
#: controller joins a real-time run late (discovery; the simulator holds the object meanwhile)
#: and starts from there (docs/two_hosts.md has the measured errors).
TRACKING_BOUND = 0.015


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10)


class NamespacePair:
    """Two network namespaces joined by a veth pair, ``lo`` up in each; deleted by
    :meth:`close` (deleting a namespace deletes its end of the pair and the other's)."""

    def __init__(self):
        tag = f"h{os.getpid() % 100000}"
        self.names = (f"cnc{tag}a", f"cnc{tag}b")
        self.links = (f"cv{tag}a", f"cv{tag}b")
        self.created: list[str] = []

    def open(self) -> None:
        for ns in self.names:
            self._check(_ip("netns", "add", ns))
            self.created.append(ns)
        self._check(_ip("link", "add", self.links[0], "type", "veth", "peer", "name",
                        self.links[1]))
        for ns, link, address in zip(self.names, self.links, ADDRESSES):
            self._check(_ip("link", "set", link, "netns", ns))
            self._check(_ip("-n", ns, "addr", "add", f"{address}/{PREFIX}", "dev", link))
            self._check(_ip("-n", ns, "link", "set", "lo", "up"))
            self._check(_ip("-n", ns, "link", "set", link, "up", "multicast", "on"))

    @staticmethod
    def _check(result: subprocess.CompletedProcess) -> None:
        if result.returncode != 0:
            raise RuntimeError(f"ip {' '.join(result.args[1:])}: {result.stderr.strip()}")

    def exec(self, index: int) -> list[str]:
        """The command prefix that runs a command in namespace ``index``."""
        return ["ip", "netns", "exec", self.names[index]]

    def close(self) -> None:
        _ip("link", "del", self.links[0])         # only there if open() failed half-way
        for ns in self.created:
            _ip("netns", "del", ns)
        self.created.clear()


def _netns_unavailable() -> str | None:
    if shutil.which("ip") is None:
        return "no ip command"
    if os.geteuid() != 0:
        return "ip netns needs root (CAP_NET_ADMIN)"
    return None


@pytest.fixture(scope="module")
def hosts():
    reason = _netns_unavailable()
    if reason:
        pytest.skip(reason)
    pair = NamespacePair()
    try:
        pair.open()
    except RuntimeError as exc:
        pair.close()
        pytest.skip(f"cannot create network namespaces: {exc}")
    try:
        yield pair
    finally:
        pair.close()
    assert not set(pair.names) & set(_ip("netns", "list").stdout.split())


def environment(domain: int, **values: str) -> dict[str, str]:
    """This process's environment with the discovery settings removed, then ``values``."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS")}
    return {**env, "ROS_DOMAIN_ID": str(domain), "PYTHONPATH": str(ROOT), **values}


#: A process that lists the nodes it discovers within its first seconds, as JSON.
LISTENER = """
import json, sys, time, rclpy
from rclpy.node import Node
rclpy.init()
node = Node("listener")
end, seen = time.monotonic() + float(sys.argv[1]), set()
while time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.1)
    seen.update(node.get_node_names())
print(json.dumps(sorted(seen - {"listener"})))
rclpy.shutdown()
"""


def nodes_seen_across(hosts, tmp_path, simulator_env: dict[str, str], seconds: float = 4.0,
                      listener_env: dict[str, str] | None = None):
    """Start a real-time simulator in namespace 0 with ``simulator_env``; the node names a
    listener in namespace 1 on the same domain discovers (by SUBNET unless ``listener_env``
    says otherwise)."""
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump({"simulator": {"ros__parameters": {
        "mode": "realtime", "rate": 100.0, "duration": 600.0, "publish_markers": False}}}))
    sim = subprocess.Popen([*hosts.exec(0), sys.executable, "-m", "coord_sim.node",
                            "--ros-args", "--params-file", str(params)],
                           env=simulator_env, cwd=ROOT, stdout=subprocess.DEVNULL,
                           stderr=subprocess.PIPE, text=True)
    try:
        for line in sim.stderr:                       # up and publishing
            if "realtime run" in line or sim.poll() is not None:
                break
        listener_env = listener_env or {**simulator_env,
                                        "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}
        out = subprocess.run([*hosts.exec(1), sys.executable, "-c", LISTENER, str(seconds)],
                             env=listener_env, cwd=ROOT, capture_output=True, text=True,
                             timeout=60)
        assert out.returncode == 0, out.stderr
        assert sim.poll() is None, "the simulator exited"
        return json.loads(out.stdout.strip().splitlines()[-1])
    finally:
        sim.terminate()
        sim.wait(10)


def test_a_default_started_node_is_not_discovered_from_another_host(hosts, tmp_path):
    domain = next_domain_id()
    assert nodes_seen_across(hosts, tmp_path, environment(domain)) == []
    opened = environment(domain, ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET")
    assert nodes_seen_across(hosts, tmp_path, opened) == ["simulator"]


def test_a_confined_node_is_reached_by_static_peers_unless_bound_to_loopback(hosts, tmp_path):
    """LOCALHOST stops a node announcing itself, not answering: Fast DDS binds its unicast
    ports on every interface, so a host that lists it as a static peer finds it; the
    package's loopback profile (msg_config/params/fastdds_loopback.xml) closes that."""
    domain = next_domain_id()
    prober = environment(domain, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                         ROS_STATIC_PEERS=ADDRESSES[0])
    assert nodes_seen_across(hosts, tmp_path, environment(domain),
                             listener_env=prober) == ["simulator"]
    loopback = environment(domain, FASTRTPS_DEFAULT_PROFILES_FILE=str(LOOPBACK_PROFILE))
    assert nodes_seen_across(hosts, tmp_path, loopback, listener_env=prober) == []


#: Runs the launcher's run_graph in namespace 0 (simulator and recorder) with the controller in
#: namespace 1; argv: parameter file, output directory, controller wrapper as JSON.
DRIVER = """
import json, sys
from pathlib import Path
from coord_nn_control.launcher import run_graph
info = run_graph(Path(sys.argv[1]), Path(sys.argv[2]), {m}, {timeout},
                 wrappers={{"controller": json.loads(sys.argv[3])}})
print(json.dumps({{"exit_codes": info["exit_codes"], "run_time_s": info["run_time_s"]}}))
"""


def run_across(hosts, params: Path, out: Path, envs: tuple[dict, dict]) -> dict:
    """run_graph from namespace 0 with the controller in namespace 1, each side with its
    environment (the controller's through ``env``)."""
    controller = [*hosts.exec(1), "env", *(f"{k}={v}" for k, v in envs[1].items()
                                          if k.startswith("ROS_"))]
    driver = DRIVER.format(m=M, timeout=TIMEOUT)
    result = subprocess.run([*hosts.exec(0), sys.executable, "-c", driver, str(params),
                             str(out), json.dumps(controller)],
                            env=envs[0], cwd=ROOT, capture_output=True, text=True,
                            timeout=TIMEOUT + 30)
    assert result.returncode == 0, result.stderr[-3000:]
    info = json.loads(result.stdout.strip().splitlines()[-1])
    assert info["exit_codes"] == {"simulator": 0, "controller": 0}
    return info


def test_lockstep_across_two_hosts_equals_the_offline_loop(hosts, tmp_path):
    sim, _ = load_parameters(DEFAULT_PARAMETER_FILE)
    params = case_parameter_file(DEFAULT_PARAMETER_FILE, "adaptive", sim, tmp_path, 1.0,
                                 "lockstep")
    domain = next_domain_id()
    subnet = environment(domain, ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET")
    info = run_across(hosts, params, tmp_path, (subnet, subnet))
    assert "discovery SUBNET" in (tmp_path / "controller.log").read_text()
    graph, offline = offline_parity(params, tmp_path / "run.mcap")
    assert len(graph["t"]) == 1001
    deviation = max(np.abs(graph[k] - offline[k]).max() for k in ("x_o", "tau"))
    print(f"lock-step across two hosts: 1001 steps in {info['run_time_s']:.2f} s "
          f"({1000 / info['run_time_s']:.0f} steps/s), max deviation {deviation:.1e}")


def test_realtime_across_two_hosts_tracks(hosts, tmp_path):
    sim, _ = load_parameters(DEFAULT_PARAMETER_FILE)
    params = case_parameter_file(DEFAULT_PARAMETER_FILE, "adaptive", sim, tmp_path,
                                 REALTIME_DURATION, "realtime")
    data = yaml.safe_load(params.read_text())
    data["simulator"]["ros__parameters"].update(
        rate=RATE, state_deadline=0.1, command_timeout=0.2, publish_markers=False)
    data["controller"]["ros__parameters"].update(CONTROLLER, **gentle_trajectory(sim))
    params.write_text(yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=100))
    domain = next_domain_id()
    envs = tuple(environment(domain, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                             ROS_STATIC_PEERS=peer) for peer in reversed(ADDRESSES))
    info = run_across(hosts, params, tmp_path, envs)
    assert f"static peers {ADDRESSES[0]}" in (tmp_path / "controller.log").read_text()
    # the controller's own account of every step it served: its stamp and e_o = x_d - x_o
    diagnostics = [T.diagnostics_arrays(msg) for topic, _, msg in
                   read_messages(tmp_path / "run.mcap", native=True)
                   if topic == topic_name(T.CONTROLLER_DIAGNOSTICS)]
    t = np.array([d["t"][0] for d in diagnostics])
    error = np.array([np.abs(d["e_o"]).max() for d in diagnostics])
    tail = t >= t[0] + SETTLE
    print(f"real time across two hosts: {len(t)} steps served from t = {t[0]:.3f} s in "
          f"{info['run_time_s']:.2f} s, max |e_o| from {SETTLE} s later: {error[tail].max():.2e}")
    assert t[0] < REALTIME_DURATION / 2 and t[-1] >= REALTIME_DURATION - 0.05
    # most states answered (a loaded machine drops some: 88 to 93 % of all steps measured)
    assert tail.sum() > 0.75 * (REALTIME_DURATION - t[0] - SETTLE) / sim.time_step
    assert error[tail].max() < TRACKING_BOUND
