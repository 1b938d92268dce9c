"""Weight checkpoints (coord_nn_control.checkpoint): round trip; a truncated file, a flipped
byte, altered weights, another layout and NaN weights are each rejected with a clear
CheckpointError; a writer that dies mid-write leaves the old or the new checkpoint, never a
broken one.

How the guards were checked: with ``save`` writing straight to the target instead of the
temporary file + rename (``_write`` into ``open(path, "wb")``),
``test_a_failed_write_leaves_the_old_checkpoint`` fails (the target holds half a file) and
``test_killed_writer_leaves_a_whole_checkpoint`` (test/system/test_checkpoint_writer.py)
failed in 4 runs of 4 (a kill lands inside the write and ``load`` reports a truncated file;
without the metadata padding, 1 run of 3); with the checksum comparison removed from
``load``, ``test_altered_weights_fail_the_checksum`` fails; with the finiteness check removed,
``test_nan_weights_are_rejected`` fails; with the layout comparison removed,
``test_other_layout_is_rejected`` fails (the shapes differ, so it fails later with a shape
message, not the layout message the test asserts)."""
import io
import json

import numpy as np
import pytest

from coord_nn_control import checkpoint as ck
from coord_nn_control.controller import build_controller
from coord_nn_control.estimators import Weights
from coord_nn_control.params import controller_params
from coord_sim.params import sim_params

SMALL = {"nodes_D": 27, "nodes_C": 20, "nodes_G": 27, "initial_weights": "zero"}


@pytest.fixture(scope="module")
def ctrl():
    return build_controller(controller_params(SMALL), sim_params())[0]


def weights_like(ctrl, seed):
    rng = np.random.default_rng(seed)
    w = ctrl.estimator.initial
    return Weights(*(rng.normal(size=a.shape) for a in (w.D, w.C, w.G)))


def test_round_trip_keeps_weights_and_extra(ctrl, tmp_path):
    w = weights_like(ctrl, 1)
    path = ck.save(tmp_path / "w.npz", ctrl.estimator, w, extra={"t": 12.5, "steps": 12500})
    back, extra = ck.load(path, ctrl.estimator)
    for a, b in zip((w.D, w.C, w.G), (back.D, back.C, back.G)):
        np.testing.assert_array_equal(a, b)
    assert extra == {"t": 12.5, "steps": 12500}
    with np.load(path) as z:                       # still a plain .npz with D, C, G
        np.testing.assert_array_equal(z["G"], w.G)
        meta = json.loads(str(z["meta"][()]))
    assert meta["version"] == ck.FORMAT_VERSION and meta["layout"]["D"]["nodes"] == 27
    assert [p.name for p in tmp_path.iterdir()] == ["w.npz"]      # no temporary left
    ctrl.set_weights(back)                          # and the controller takes them
    np.testing.assert_array_equal(ctrl.weights.C, w.C)
    ctrl.reset()


def test_truncated_file_is_rejected(ctrl, tmp_path):
    path = ck.save(tmp_path / "w.npz", ctrl.estimator, weights_like(ctrl, 2))
    data = path.read_bytes()
    for keep in (0, 100, len(data) // 2, len(data) - 10):
        path.write_bytes(data[:keep])
        with pytest.raises(ck.CheckpointError, match="unreadable or truncated"):
            ck.load(path, ctrl.estimator)


def test_flipped_byte_is_rejected(ctrl, tmp_path):
    """A flipped byte inside the stored G array (the zip's CRC or our checksum catches it)."""
    w = weights_like(ctrl, 3)
    path = ck.save(tmp_path / "w.npz", ctrl.estimator, w)
    data = bytearray(path.read_bytes())
    at = bytes(data).find(np.ascontiguousarray(w.G).tobytes()[:16]) + 5
    assert at > 5
    data[at] ^= 0x10
    path.write_bytes(bytes(data))
    with pytest.raises(ck.CheckpointError, match="unreadable|checksum"):
        ck.load(path, ctrl.estimator)


def _rewrite(path, **arrays):
    """Rewrite the checkpoint's arrays as a consistent zip (so only our checks can object)."""
    with np.load(path) as z:
        content = {k: z[k] for k in z.files}
    content.update(arrays)
    buf = io.BytesIO()
    np.savez(buf, **content)
    path.write_bytes(buf.getvalue())


def test_altered_weights_fail_the_checksum(ctrl, tmp_path):
    w = weights_like(ctrl, 4)
    path = ck.save(tmp_path / "w.npz", ctrl.estimator, w)
    D = w.D.copy()
    D[1, 2, 3] += 1e-9
    _rewrite(path, D=D)
    with pytest.raises(ck.CheckpointError, match="checksum mismatch"):
        ck.load(path, ctrl.estimator)


def test_nan_weights_are_rejected(ctrl, tmp_path):
    w = weights_like(ctrl, 5)
    G = w.G.copy()
    G[0, 0] = np.nan
    with pytest.raises(ck.CheckpointError, match="non-finite"):        # never saved
        ck.save(tmp_path / "w.npz", ctrl.estimator, Weights(w.D, w.C, G))
    assert not (tmp_path / "w.npz").exists()
    # a NaN file with a matching checksum (written by something else) is still rejected
    path = ck.save(tmp_path / "w.npz", ctrl.estimator, w)
    with np.load(path) as z:
        meta = json.loads(str(z["meta"][()]))
    meta["sha256"] = ck.weights_sha256([w.D, w.C, G])
    _rewrite(path, G=G, meta=np.array(json.dumps(meta)))
    with pytest.raises(ck.CheckpointError, match="non-finite"):
        ck.load(path, ctrl.estimator)
    weights, reason = ck.load_or_initial(path, ctrl.estimator)
    assert weights is ctrl.estimator.initial and "non-finite" in reason


def test_other_layout_is_rejected(ctrl, tmp_path):
    other = build_controller(controller_params({**SMALL, "nodes_G": 64}), sim_params())[0]
    path = ck.save(tmp_path / "w.npz", other.estimator, weights_like(other, 6))
    with pytest.raises(ck.CheckpointError, match=r"layout differs.*G\.nodes: checkpoint 64"):
        ck.load(path, ctrl.estimator)
    wide = build_controller(controller_params({**SMALL, "variance": 5.0}), sim_params())[0]
    path = ck.save(tmp_path / "v.npz", wide.estimator, weights_like(wide, 7))
    with pytest.raises(ck.CheckpointError, match="variance"):
        ck.load(path, ctrl.estimator)
    with pytest.raises(ck.CheckpointError, match="no network weights"):
        ck.save(tmp_path / "m.npz", build_controller(controller_params(
            {"estimator": "model"}), sim_params())[0].estimator, weights_like(ctrl, 8))


def test_a_failed_write_leaves_the_old_checkpoint(ctrl, tmp_path, monkeypatch):
    """The writer fails half-way through the data: the target keeps the old checkpoint and
    the temporary file is gone."""
    path = ck.save(tmp_path / "w.npz", ctrl.estimator, weights_like(ctrl, 9),
                   extra={"version": "old"})

    def half_then_fail(f, data):
        f.write(data[:len(data) // 2])
        raise OSError("disk full (simulated)")

    monkeypatch.setattr(ck, "_write", half_then_fail)
    with pytest.raises(ck.CheckpointError, match="disk full"):
        ck.save(path, ctrl.estimator, weights_like(ctrl, 10), extra={"version": "new"})
    assert ck.load(path, ctrl.estimator)[1] == {"version": "old"}
    assert [p.name for p in tmp_path.iterdir()] == ["w.npz"]


def test_implausible_weights_are_rejected_with_the_reason(ctrl, tmp_path):
    """Weights 1e12 times too large, with a recomputed checksum, pass every other check."""
    w = ctrl.estimator.initial
    huge = Weights(*(a + 1e12 * np.ones_like(a) for a in (w.D, w.C, w.G)))
    path = ck.save(tmp_path / "w.npz", ctrl.estimator, huge)
    with pytest.raises(ck.CheckpointError, match=r"weights D are implausible: \|theta - "
                                                 r"theta0\| = 1.559e\+13, more than 10000 \(1 \+ \|theta0\|\)"):
        ck.load(path, ctrl.estimator)
    assert ck.load(path, ctrl.estimator, bound=0.0)[0].D.flat[0] == 1e12 + w.D.flat[0]
    ck.load(ck.save(tmp_path / "ok.npz", ctrl.estimator, weights_like(ctrl, 3)), ctrl.estimator)


def test_move_aside_keeps_the_file_under_a_dated_name(tmp_path):
    path = tmp_path / "w.npz"
    path.write_bytes(b"trained")
    first = ck.move_aside(path)
    path.write_bytes(b"again")
    second = ck.move_aside(path)
    assert first.name.startswith("w.npz.rejected-") and first != second
    assert (first.read_bytes(), second.read_bytes()) == (b"trained", b"again")
    assert not path.exists()
    with pytest.raises(ck.CheckpointError, match="cannot move"):
        ck.move_aside(tmp_path / "missing.npz")


def test_check_writable_refuses_what_save_would_fail(tmp_path):
    ck.check_writable(tmp_path / "w.npz")
    with pytest.raises(ck.CheckpointError, match="does not exist"):
        ck.check_writable(tmp_path / "no" / "w.npz")
    with pytest.raises(ck.CheckpointError, match="is a directory"):
        ck.check_writable(tmp_path)
