"""The launcher end to end: both nodes as processes, the recording, the report; the recorded
run equals the offline sampled-data loop."""
import json
import os

import pytest

from coord_nn_control.launcher import graph_topics, main
from coord_nn_control.tools.recording import summary

from conftest import next_domain_id, offline_parity


@pytest.fixture(scope="module")
def launched(tmp_path_factory):
    out = tmp_path_factory.mktemp("graph")
    os.environ["ROS_DOMAIN_ID"] = str(next_domain_id())
    try:
        assert main(["--case", "adaptive", "--duration", "0.2", "--out", str(out)]) == 0
    finally:
        os.environ.pop("ROS_DOMAIN_ID")
    return out


def test_launcher_records_every_topic_and_writes_the_report(launched):
    case = launched / "adaptive"
    rec = summary(case / "run.mcap")
    assert rec["profile"] == "ros2"
    counts = {topic: t["count"] for topic, t in rec["topics"].items()}
    assert set(counts) == {"/" + name.lstrip("/") for name, _ in graph_topics(2)}
    for topic in ("/joint_states", "/object/pose", "/arm1/wrench", "/arm2/wrench",
                  "/controller/diagnostics", "/arm1/effort_controller/commands"):
        assert counts[topic] == 201, topic
    s = json.loads((case / "summary.json").read_text())
    assert s["duration_s"] == pytest.approx(0.2)
    assert s["steps_per_second"] > 0 and s["rms_e_o"] > 0
    for name in s["figures"]:
        assert (case / name).stat().st_size > 10_000
    assert "adaptive" in (launched / "comparison.md").read_text()


def test_recorded_run_equals_the_offline_sampled_loop(launched):
    offline_parity(launched / "adaptive" / "params.yaml", launched / "adaptive" / "run.mcap")
