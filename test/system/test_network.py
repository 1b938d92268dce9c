"""Discovery and security at start-up (msg_config.network): the
package's processes discover on this host only unless the user chose a range, log their
domain id, range and static peers, and do not run unsecured when DDS security is enforced but
not available (the PyPI Fast DDS has no security plugins)."""
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from coord_nn_control.launcher import main as launcher
from msg_config.network import (NetworkError, SecurityRequest, check_security,
                                confine_discovery, describe_network, middleware_security,
                                security_request)

from conftest import next_domain_id

ROOT = Path(__file__).resolve().parents[2]
NETWORK_VARIABLES = ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS", "ROS_LOCALHOST_ONLY",
                     "ROS_SECURITY_ENABLE", "ROS_SECURITY_STRATEGY", "ROS_SECURITY_KEYSTORE")


@pytest.mark.parametrize("env, expected", [
    ({}, "LOCALHOST"), ({"ROS_AUTOMATIC_DISCOVERY_RANGE": ""}, "LOCALHOST"),
    ({"ROS_STATIC_PEERS": "10.0.0.7"}, "LOCALHOST"),
    ({"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}, "SUBNET"),
    ({"ROS_AUTOMATIC_DISCOVERY_RANGE": "OFF"}, "OFF")])
def test_discovery_is_confined_unless_a_range_is_chosen(env, expected):
    peers = env.get("ROS_STATIC_PEERS")
    assert confine_discovery(env) == expected
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == expected
    assert env.get("ROS_STATIC_PEERS") == peers


def test_an_unknown_range_is_refused():
    with pytest.raises(NetworkError, match="'subnet' is not one of OFF, LOCALHOST, SUBNET"):
        confine_discovery({"ROS_AUTOMATIC_DISCOVERY_RANGE": "subnet"})


def test_the_network_line_names_domain_range_and_peers():
    assert describe_network(23, {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}) == \
        "ROS domain 23, discovery LOCALHOST, static peers none"
    assert describe_network(5, {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET",
                                "ROS_STATIC_PEERS": "10.0.0.1; host2"}) == \
        "ROS domain 5, discovery SUBNET, static peers 10.0.0.1, host2"
    assert "ROS_LOCALHOST_ONLY=1" in describe_network(0, {"ROS_LOCALHOST_ONLY": "1",
                                                          "ROS_STATIC_PEERS": "10.0.0.1"})


def test_the_security_request_is_read_like_rcl():
    assert security_request({}, []) is None
    assert security_request({"ROS_SECURITY_ENABLE": "1"}, []) is None      # rcl: "true" only
    env = {"ROS_SECURITY_ENABLE": "true", "ROS_SECURITY_STRATEGY": "Enforce",
           "ROS_SECURITY_KEYSTORE": "/ks"}
    assert security_request(env, ["prog", "--ros-args", "-p", "a:=1", "--enclave", "/x/sim"]) \
        == SecurityRequest(enforce=True, keystore="/ks", enclave="/x/sim")
    assert security_request(env, ["prog", "--enclave", "/not/a/ros/arg"]).enclave == "/"
    assert security_request({"ROS_SECURITY_ENABLE": "true"}, None).strategy == "Permissive"


def test_the_pypi_middleware_has_no_dds_security():
    """The probe's answer for the wheels of requirements-ros.txt (Fast DDS 2.14 without
    -DSECURITY=ON), and it leaves the environment as it found it."""
    before = {name: os.environ.get(name) for name in NETWORK_VARIABLES}
    supported, reason = middleware_security()
    assert not supported
    assert "doesn't have the security libraries" in reason and "\n" not in reason
    assert {name: os.environ.get(name) for name in NETWORK_VARIABLES} == before


def keystore(tmp_path: Path, *enclaves: str) -> Path:
    for enclave in enclaves:
        (tmp_path / "keystore" / "enclaves" / enclave.lstrip("/")).mkdir(parents=True)
    return tmp_path / "keystore"


def test_enforced_security_that_cannot_be_had_is_refused(tmp_path):
    ks = keystore(tmp_path, "/coord_nn_control/simulator")
    enforce = {"ROS_SECURITY_ENABLE": "true", "ROS_SECURITY_STRATEGY": "Enforce"}
    with pytest.raises(NetworkError, match="ROS_SECURITY_KEYSTORE is not set"):
        check_security([], dict(enforce))
    with pytest.raises(NetworkError, match="no enclave /other in the keystore"):
        check_security(["--ros-args", "-e", "/other"],
                       {**enforce, "ROS_SECURITY_KEYSTORE": str(ks)})
    with pytest.raises(NetworkError, match="Enforce.*the middleware has no DDS security"):
        check_security(["--ros-args", "-e", "/coord_nn_control/simulator"],
                       {**enforce, "ROS_SECURITY_KEYSTORE": str(ks)})


def test_permissive_security_that_cannot_be_had_runs_unsecured_and_says_so(tmp_path):
    env = {"ROS_SECURITY_ENABLE": "true", "ROS_SECURITY_KEYSTORE": str(keystore(tmp_path, "/a"))}
    warning = check_security(["--ros-args", "--enclave", "/a"], env)
    assert "running WITHOUT security" in warning and "no DDS security" in warning
    assert "ROS_SECURITY_ENABLE" not in env
    assert check_security([], {}) is None


def node_env(**values: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in NETWORK_VARIABLES}
    return {**env, "ROS_DOMAIN_ID": str(next_domain_id()), **values}


def run_simulator(env: dict[str, str], *ros_args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "coord_sim.node", "--ros-args", "-p",
                           "duration:=0.0", *ros_args], env=env, cwd=ROOT,
                          capture_output=True, text=True, timeout=120)


def test_a_node_started_without_settings_logs_that_it_is_confined():
    env = node_env()
    out = run_simulator(env)
    assert out.returncode == 0, out.stderr
    assert (f"ROS domain {env['ROS_DOMAIN_ID']}, discovery LOCALHOST, static peers none"
            in out.stderr)


def test_a_node_keeps_the_range_and_peers_it_is_given():
    out = run_simulator(node_env(ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET",
                                 ROS_STATIC_PEERS="10.231.9.9"))
    assert out.returncode == 0, out.stderr
    assert "discovery SUBNET, static peers 10.231.9.9" in out.stderr


def test_a_node_refuses_to_run_unsecured_under_enforce(tmp_path):
    out = run_simulator(node_env(ROS_SECURITY_ENABLE="true", ROS_SECURITY_STRATEGY="Enforce",
                                 ROS_SECURITY_KEYSTORE=str(keystore(tmp_path, "/sim"))),
                        "--enclave", "/sim")
    assert out.returncode == 2, out.stderr
    (line,) = [line for line in out.stderr.splitlines() if line.startswith("simulator:")]
    assert "DDS security is required" in line and "not starting" in line
    assert "run complete" not in out.stderr and "Traceback" not in out.stderr


def test_a_node_under_permissive_warns_and_runs_unsecured(tmp_path):
    out = run_simulator(node_env(ROS_SECURITY_ENABLE="true",
                                 ROS_SECURITY_KEYSTORE=str(keystore(tmp_path, "/sim"))),
                        "--enclave", "/sim")
    assert out.returncode == 0, out.stderr
    assert "running WITHOUT security (ROS_SECURITY_STRATEGY=Permissive)" in out.stderr
    assert "run complete" in out.stderr


def test_the_launcher_refuses_to_run_unsecured_under_enforce(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("ROS_SECURITY_ENABLE", "true")
    monkeypatch.setenv("ROS_SECURITY_STRATEGY", "Enforce")
    monkeypatch.setenv("ROS_SECURITY_KEYSTORE",
                       str(keystore(tmp_path, "/coord_nn_control/recorder")))
    assert launcher(["--case", "adaptive", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("launcher: DDS security is required") and "\n" not in err
    assert not (tmp_path / "out" / "adaptive").exists()


def discovery_sockets(pid: int) -> set[int]:
    """The UDP ports process ``pid`` has bound."""
    out = subprocess.run(["ss", "-Hunap"], capture_output=True, text=True, check=True).stdout
    return {int(line.split()[3].rsplit(":", 1)[1]) for line in out.splitlines()
            if f"pid={pid}," in line}


@pytest.mark.skipif(shutil.which("ss") is None, reason="no ss command")
@pytest.mark.parametrize("range_, multicast", [(None, False), ("SUBNET", True)])
def test_a_confined_node_does_not_listen_for_multicast_discovery(range_, multicast):
    """A confined node binds no socket to its domain's multicast discovery port (RTPS:
    7400 + 250 * domain id); under SUBNET it does."""
    env = node_env(**({"ROS_AUTOMATIC_DISCOVERY_RANGE": range_} if range_ else {}))
    port = 7400 + 250 * int(env["ROS_DOMAIN_ID"])
    proc = subprocess.Popen([sys.executable, "-m", "coord_sim.node", "--ros-args", "-p",
                             "mode:=realtime", "-p", "rate:=50.0", "-p", "duration:=600.0"],
                            env=env, cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    try:
        for line in proc.stderr:
            if "realtime run" in line:
                break
        assert proc.poll() is None
        ports = discovery_sockets(proc.pid)
        assert port + 10 in ports                   # its unicast discovery port: it is up
        assert (port in ports) == multicast
    finally:
        proc.terminate()
        proc.wait(10)


@pytest.mark.skipif(shutil.which("make") is None, reason="no make command")
@pytest.mark.parametrize("given, expected", [(None, "LOCALHOST"), ("SUBNET", "SUBNET")])
def test_make_confines_discovery_unless_a_range_is_given(given, expected):
    """The Makefile's recipes (make demo, make test) get LOCALHOST unless the caller set a
    range."""
    env = {k: v for k, v in os.environ.items() if k != "ROS_AUTOMATIC_DISCOVERY_RANGE"}
    if given:
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = given
    out = subprocess.run(["make", "-s", "--eval",
                          "show-range: ; @echo range=$$ROS_AUTOMATIC_DISCOVERY_RANGE",
                          "show-range"], cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=30)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == f"range={expected}"
