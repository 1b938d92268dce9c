"""Interrupted runs keep what ran: SIGINT to ``experiment`` in the middle
of a case, and SIGINT to the launcher's process group (as Ctrl-C sends it) at random moments
of a run: exit status 130 without a traceback, ``summary.json`` with ``status:
interrupted``, node logs without ``[FATAL]`` callbacks or aborts, a valid MCAP. The suite
signals the launcher at 3 moments (``SIGINT_RUNS=20`` for the 20 of docs/strict_inputs.md:
the same seed, so the first 3 are the suite's)."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from coord_nn_control.tools.recording import summary as recording_summary

from conftest import next_domain_id

ROOT = Path(__file__).resolve().parents[2]
#: Small networks: the controller comes up in a few seconds.
SMALL_FILE = """\
controller:
  ros__parameters:
    nodes_D: 27
    nodes_C: 20
    nodes_G: 27
"""
BAD_LOG_WORDS = ("Traceback", "[FATAL]", "Fatal Python error", "Aborted")


def start(args, tmp_path, domain):
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain), "PYTHONPATH": str(ROOT),
           "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    err = open(tmp_path / "stderr.txt", "w")
    proc = subprocess.Popen([sys.executable, "-m", *args], cwd=ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=err, start_new_session=True)
    return proc, err


def wait_for(path: Path, text: str, proc, timeout: float) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end and proc.poll() is None:
        if text in path.read_text():
            return
        time.sleep(0.05)
    raise AssertionError(f"{text!r} not seen: {path.read_text()[-2000:]}")


def test_sigint_during_an_experiment_keeps_the_part_that_ran(tmp_path):
    params = tmp_path / "small.yaml"
    params.write_text(SMALL_FILE)
    out = tmp_path / "out"
    proc, err = start(["coord_nn_control.experiment", "--case", "adaptive", "--case",
                       "non-adaptive", "--duration", "20.0", "--params", str(params),
                       "--out", str(out)], tmp_path, 0)
    try:
        wait_for(tmp_path / "stderr.txt", "adaptive: 10 %", proc, 180)
        os.killpg(proc.pid, signal.SIGINT)
        code = proc.wait(120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        err.close()
    text = (tmp_path / "stderr.txt").read_text()
    assert code == 130, text
    assert "Traceback" not in text
    s = json.loads((out / "adaptive" / "summary.json").read_text())
    assert s["status"] == "interrupted"
    assert 2.0 <= s["duration_s"] < 20.0
    assert s["rms_e_xy_tail"] > 0 and len(s["figures"]) == 7
    assert not (out / "non-adaptive").exists()
    assert json.loads((out / "summary.json").read_text())["adaptive"]["status"] == "interrupted"


def interrupt_launcher(tmp_path: Path, delay: float, domain: int) -> dict:
    """Start the launcher (0.4 s lock-step run), SIGINT its process group ``delay`` s after
    it says it starts the graph; returns what a test checks."""
    params = tmp_path / "small.yaml"
    params.write_text(SMALL_FILE)
    out = tmp_path / "out"
    proc, err = start(["coord_nn_control.launcher", "--case", "adaptive", "--duration", "0.4",
                       "--params", str(params), "--out", str(out)], tmp_path, domain)
    try:
        wait_for(tmp_path / "stderr.txt", "running through the ROS graph", proc, 120)
        time.sleep(delay)
        os.killpg(proc.pid, signal.SIGINT)
        code = proc.wait(60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        err.close()
    case = out / "adaptive"
    logs = {p.name: p.read_text() for p in case.glob("*.log")}
    return {"code": code, "stderr": (tmp_path / "stderr.txt").read_text(), "logs": logs,
            "mcap": case / "run.mcap", "summary": case / "summary.json",
            "comparison": out / "summary.json"}


def check_interrupted_launch(r: dict) -> None:
    assert r["code"] in (0, 130), r["stderr"]
    assert "Traceback" not in r["stderr"], r["stderr"]
    for name, text in r["logs"].items():
        for word in BAD_LOG_WORDS:
            assert word not in text, f"{name}: {text[-3000:]}"
    assert r["comparison"].exists()
    if r["mcap"].exists():
        assert recording_summary(r["mcap"])["profile"] == "ros2"
        s = json.loads(r["summary"].read_text())
        assert s["status"] == ("interrupted" if r["code"] == 130 else "ok")


#: Moments (s after the launcher starts the graph) of the SIGINTs.
DELAYS = np.random.default_rng(2026).uniform(0.0, 8.0, int(os.environ.get("SIGINT_RUNS", "3")))


@pytest.mark.parametrize("delay", DELAYS.round(2))
def test_sigint_to_the_launcher_at_a_random_moment(tmp_path, delay):
    check_interrupted_launch(interrupt_launcher(tmp_path, float(delay), next_domain_id()))
