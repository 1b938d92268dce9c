"""The delay study (coord_nn_control.spatial_delay): a short run of the exact model with every
command one tick late writes its table and JSON, every tick applying the previous answer; a
gain that SpatialGains does not have is refused with exit status 2."""
import json

import pytest

pytest.importorskip("mujoco")
pytest.importorskip("pinocchio")

from coord_nn_control import spatial_delay  # noqa: E402


def test_a_short_study_writes_its_table(tmp_path, capsys):
    out = tmp_path / "delay"
    assert spatial_delay.main(["--out", str(out), "--case", "exact-model", "--delay", "1",
                               "--late", "--duration", "0.05"]) == 0
    (row,) = json.loads((out / "delay.json").read_text())["runs"]
    print(row)
    assert row["status"] == "ok" and row["lag"] == "d = 1"
    assert row["late_ticks"] == row["steps"] == 50
    assert row["rms_position_tail_m"] < 1e-5
    assert "| exact-model | d = 1 |" in (out / "delay.md").read_text()


def test_an_unknown_gain_is_refused(tmp_path, capsys):
    assert spatial_delay.main(["--out", str(tmp_path), "--gain", "K_X=1"]) == 2
    assert "NAME=VALUE" in capsys.readouterr().err
