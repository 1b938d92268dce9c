"""Weight checkpoints: saved atomically and durably, loaded only if they are what they claim.

A checkpoint is a numpy ``.npz`` (uncompressed) with the arrays ``D``, ``C``, ``G`` (so
``np.load`` still reads it as before) and ``meta``, a JSON string:

* ``format``: ``"coord_nn_control.weights"``, ``version``: :data:`FORMAT_VERSION`;
* ``layout``: per family (D, C, G) the weight shape, node count, input dimension, variance,
  variance convention and the sha256 of its centres, plus ``layout_sha256`` over all of it;
* ``sha256``: of the arrays' bytes (D, C, G in that order, float64 little-endian, C order);
* ``extra``: whatever the caller adds (time, steps; JSON values).

:func:`save` writes a temporary file in the target's directory, fsyncs it, renames it over the
target (``os.replace``, atomic on POSIX) and fsyncs the directory, so after a crash at any
point the target is the old checkpoint or the new one, never a mix; a failed save removes its
temporary file. :func:`load` checks the container, the format and version, the layout against
the estimator's, the shapes, the checksum, finiteness and plausibility (each family's
deviation from the estimator's initial weights within ``bound`` times ``1 + |initial|``,
:data:`DEFAULT_BOUND`), and raises :class:`CheckpointError` with the reason otherwise; the
caller then starts from its configured initial weights (:func:`load_or_initial`). A rejected
file is kept: :func:`move_aside` renames it before anything else is written there.
"""
from __future__ import annotations

import hashlib
import io
import json
import os
import tempfile
import time
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from coord_nn_control.estimators import Weights

__all__ = ["CheckpointError", "DEFAULT_BOUND", "FORMAT", "FORMAT_VERSION", "check_writable",
           "layout", "load", "load_or_initial", "move_aside", "save", "weights_sha256"]

FORMAT = "coord_nn_control.weights"
FORMAT_VERSION = 1
_NAMES = ("D", "C", "G")
#: Plausibility of loaded weights: each family's |theta - theta0| (Frobenius) at most this
#: times 1 + |theta0|. Generous: adaptation moves the Section 5 weights by a few units on
#: norms of 10-2500, so only a damaged or foreign file comes near it.
DEFAULT_BOUND = 1e4


class CheckpointError(ValueError):
    """A checkpoint cannot be written, or cannot be trusted (the message says why)."""


def _families(estimator):
    families = getattr(estimator, "families", None)
    if families is None or getattr(estimator, "initial", None) is None:
        raise CheckpointError(f"{type(estimator).__name__} has no network weights to "
                              "checkpoint")
    return families


def layout(estimator) -> dict[str, Any]:
    """The network layout of ``estimator`` (a NetworkEstimator) as JSON-able values, with
    ``layout_sha256`` over them."""
    out: dict[str, Any] = {}
    for name, fam in zip(_NAMES, _families(estimator)):
        centres = np.ascontiguousarray(fam.centres, dtype="<f8")
        out[name] = {"weight_shape": list(fam.weight_shape), "nodes": int(fam.n_nodes),
                     "input_dim": int(fam.dim), "variance": float(fam.variance),
                     "convention": fam.convention,
                     "centres_sha256": hashlib.sha256(centres.tobytes()).hexdigest()}
    out["joint_inputs"] = bool(getattr(estimator, "joint_inputs", False))
    out["layout_sha256"] = hashlib.sha256(
        json.dumps(out, sort_keys=True).encode()).hexdigest()
    return out


def weights_sha256(arrays) -> str:
    """sha256 of the D, C, G arrays' bytes (float64 little-endian, C order), shapes included."""
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a, dtype="<f8")
        h.update(repr(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _payload(weights: Weights, meta: dict) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, D=weights.D, C=weights.C, G=weights.G, meta=np.array(json.dumps(meta)))
    return buf.getvalue()


def _write(f, data: bytes) -> None:
    """Write the checkpoint's bytes to the open temporary file (a seam for the tests)."""
    f.write(data)


def save(path: str | Path, estimator, weights: Weights, extra: dict | None = None) -> Path:
    """Write ``weights`` of ``estimator``'s layout to ``path`` atomically and durably
    (temporary file in the same directory, fsync, rename, fsync of the directory). Raises
    CheckpointError for weights that do not fit the layout or are non-finite, or when the
    file cannot be written (nothing is left behind)."""
    path = Path(path)
    lay = layout(estimator)
    arrays = [np.asarray(getattr(weights, k), dtype=float) for k in _NAMES]
    for name, a in zip(_NAMES, arrays):
        if list(a.shape) != lay[name]["weight_shape"]:
            raise CheckpointError(f"weights {name}: shape {a.shape}, the layout has "
                                  f"{tuple(lay[name]['weight_shape'])}")
        if not np.isfinite(a).all():
            raise CheckpointError(f"weights {name}: non-finite values; not saved")
    meta = {"format": FORMAT, "version": FORMAT_VERSION, "layout": lay,
            "sha256": weights_sha256(arrays), "extra": extra or {}}
    data = _payload(Weights(*arrays), meta)
    directory = path.resolve().parent
    temporary = None
    try:
        fd, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=directory)
        with os.fdopen(fd, "wb") as f:
            _write(f, data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(temporary, 0o644)
        os.replace(temporary, path)
        temporary = None
        dir_fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
    except OSError as exc:
        raise CheckpointError(f"cannot write {path}: {exc}") from None
    finally:
        if temporary is not None and os.path.exists(temporary):
            os.unlink(temporary)
    return path


def _read(path: Path) -> tuple[dict, list[np.ndarray]]:
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise CheckpointError(f"{path}: cannot read ({exc})") from None
    try:
        with np.load(io.BytesIO(raw), allow_pickle=False) as z:
            missing = sorted({*_NAMES, "meta"} - set(z.files))
            if missing:
                raise CheckpointError(f"{path}: not a weight checkpoint (missing {missing})")
            meta_text = str(z["meta"][()])
            arrays = [np.array(z[k]) for k in _NAMES]
    except CheckpointError:
        raise
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile,
            zipfile.LargeZipFile) as exc:
        raise CheckpointError(f"{path}: unreadable or truncated ({type(exc).__name__}: "
                              f"{exc})") from None
    try:
        meta = json.loads(meta_text)
    except ValueError as exc:
        raise CheckpointError(f"{path}: metadata is not valid JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise CheckpointError(f"{path}: metadata is not a JSON object")
    return meta, arrays


def load(path: str | Path, estimator, bound: float = DEFAULT_BOUND) -> tuple[Weights, dict]:
    """The weights in ``path`` and the checkpoint's ``extra``, after checking format and
    version, that the layout (node counts, shapes, centres, variance, convention) equals
    ``estimator``'s, the shapes, the checksum, finiteness and plausibility (``bound``, see
    :data:`DEFAULT_BOUND`; 0: unchecked). Raises CheckpointError naming the first check that
    fails."""
    path = Path(path)
    meta, arrays = _read(path)
    if meta.get("format") != FORMAT:
        raise CheckpointError(f"{path}: format {meta.get('format')!r}, expected {FORMAT!r}")
    if meta.get("version") != FORMAT_VERSION:
        raise CheckpointError(f"{path}: format version {meta.get('version')!r}, this code "
                              f"reads {FORMAT_VERSION}")
    want, got = layout(estimator), meta.get("layout")
    if not isinstance(got, dict) or got.get("layout_sha256") != want["layout_sha256"]:
        diffs = []
        for name in _NAMES:
            a, b = (got or {}).get(name, {}), want[name]
            diffs += [f"{name}.{k}: checkpoint {a.get(k)!r}, controller {v!r}"
                      for k, v in b.items() if a.get(k) != v]
        raise CheckpointError(f"{path}: network layout differs from the controller's ("
                              + ("; ".join(diffs) or "layout hash differs") + ")")
    for name, a in zip(_NAMES, arrays):
        if list(a.shape) != want[name]["weight_shape"]:
            raise CheckpointError(f"{path}: weights {name} have shape {a.shape}, the layout "
                                  f"has {tuple(want[name]['weight_shape'])}")
    if weights_sha256(arrays) != meta.get("sha256"):
        raise CheckpointError(f"{path}: checksum mismatch (the weights were altered or "
                              "damaged)")
    for name, a in zip(_NAMES, arrays):
        if not np.isfinite(a).all():
            raise CheckpointError(f"{path}: weights {name} contain non-finite values")
    initial = getattr(estimator, "initial", None)
    if bound > 0 and initial is not None:
        for name, a in zip(_NAMES, arrays):
            w0 = np.asarray(getattr(initial, name), dtype=float)
            deviation, allowed = float(np.linalg.norm(a - w0)), bound * (1.0 + np.linalg.norm(w0))
            if deviation > allowed:
                raise CheckpointError(
                    f"{path}: weights {name} are implausible: |theta - theta0| = "
                    f"{deviation:.4g}, more than {bound:g} (1 + |theta0|) = {allowed:.4g} "
                    f"from the initial weights")
    extra = meta.get("extra", {})
    return Weights(*(a.astype(float) for a in arrays)), extra if isinstance(extra, dict) else {}


def load_or_initial(path: str | Path, estimator,
                    bound: float = DEFAULT_BOUND) -> tuple[Weights, str | None]:
    """``load``'s weights, or the estimator's initial weights and the reason when the
    checkpoint is missing or rejected."""
    try:
        return load(path, estimator, bound)[0], None
    except CheckpointError as exc:
        return estimator.initial, str(exc)


def check_writable(path: str | Path) -> None:
    """Raise CheckpointError unless a checkpoint can be saved at ``path``: its directory
    exists and is writable (:func:`save` writes a temporary file there and renames it), and
    ``path`` is not a directory."""
    path = Path(path)
    directory = path.resolve().parent
    if path.is_dir():
        raise CheckpointError(f"{path} is a directory, not a checkpoint file")
    if not directory.is_dir():
        raise CheckpointError(f"cannot save checkpoints to {path}: directory {directory} does "
                              "not exist")
    if not os.access(directory, os.W_OK | os.X_OK):
        raise CheckpointError(f"cannot save checkpoints to {path}: directory {directory} is "
                              "not writable")


def move_aside(path: str | Path) -> Path:
    """Rename a rejected checkpoint to ``NAME.rejected-YYYYmmddTHHMMSSZ`` (a suffix added if
    that exists) so that no later save overwrites it; returns the new path. Raises
    CheckpointError if it cannot be moved."""
    path = Path(path)
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    target, k = path.with_name(f"{path.name}.rejected-{stamp}"), 1
    while target.exists():
        target, k = path.with_name(f"{path.name}.rejected-{stamp}-{k}"), k + 1
    try:
        os.rename(path, target)
    except OSError as exc:
        raise CheckpointError(f"cannot move the rejected checkpoint {path} aside: "
                              f"{exc.strerror}") from None
    return target
