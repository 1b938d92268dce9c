"""Gaussian RBF networks of the controller (Sections 2 and 4): numerical core, no ROS.

Every element of D_M(x_o), C_M(x_o, x_o') and G_M(x_o) is a Gaussian RBF network that is
linear in its weights (eqs 22-24).  The paper's centres are "evenly distributed to span the
input space", i.e. the same centres for every element of a matrix, so one *family* of
networks shares one centre array ``c`` (N, d) and one activation vector xi(z) (N,), and its
weights form one array ``theta`` of shape ``out_shape + (N,)``:

* D family: ``out_shape = (n, n)``, input x_o (d = n);
* C family: ``out_shape = (n, n)``, input (x_o, x_o') (d = 2n);
* G family: ``out_shape = (n,)``,  input x_o.

The GL product [{Theta}^T . {Xi}] of eqs (1)-(4), used in (29)-(31), is then a single
``theta @ xi``, and the adaptive laws (35)-(37) use ``update_direction``:

    theta_D' = Gamma_D * fam_D.update_direction(xi_D, r_o, x_or'')    # (35)
    theta_C' = Gamma_C * fam_C.update_direction(xi_C, r_o, x_or')     # (36)
    theta_G' = Gamma_G * fam_G.update_direction(xi_G, r_o)            # (37)

with scalar gains (Gamma_kj = gamma I).  Gaussian: xi_i(z) = exp(-|z - c_i|^2 / s) with
s = v (convention "sigma2") or s = 2 v ("2sigma2"); the paper's variance v is 10.0.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike
from scipy.linalg import cho_factor, cho_solve
from scipy.spatial.distance import cdist

from coord_nn_control import law

__all__ = ["RBFInputError", "LAYOUTS", "CONVENTIONS", "PAPER_VARIANCE", "grid_axis_counts",
           "grid_centres", "qmc_centres", "centres", "box_samples", "RBFFamily", "FitReport",
           "fit_weights"]

LAYOUTS = ("grid", "sobol", "halton")
CONVENTIONS = ("sigma2", "2sigma2")
PAPER_VARIANCE = 10.0


class RBFInputError(ValueError):
    """An RBF argument has the wrong shape or type, or a non-finite value."""


# --------------------------------------------------------------------------- input checks
def _array(value: ArrayLike, name: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise RBFInputError(f"{name}: not a numeric array ({exc})") from None
    if not np.isfinite(arr).all():
        raise RBFInputError(f"{name}: contains non-finite values")
    return arr


def _shaped(value: ArrayLike, shape: tuple[int, ...], name: str) -> np.ndarray:
    arr = _array(value, name)
    if arr.shape != shape:
        raise RBFInputError(f"{name}: expected shape {shape}, got {arr.shape}")
    return arr


def _box(lower: ArrayLike, upper: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    lo = _array(lower, "lower")
    hi = _array(upper, "upper")
    if lo.ndim != 1 or lo.size == 0 or lo.shape != hi.shape:
        raise RBFInputError(f"lower/upper: expected two equal 1-D shapes, got {lo.shape}, "
                            f"{hi.shape}")
    if not (hi > lo).all():
        raise RBFInputError(f"box: need upper > lower on every axis, got {lo} .. {hi}")
    return lo, hi


def _count(count: object, name: str = "count") -> int:
    if isinstance(count, (bool, np.bool_)) or not isinstance(count, (int, np.integer)) \
            or count < 1:
        raise RBFInputError(f"{name}: expected a positive integer, got {count!r}")
    return int(count)


# --------------------------------------------------------------------------- centre layouts
def grid_axis_counts(count: int, d: int, widths: ArrayLike | None = None) -> tuple[int, ...]:
    """Points per axis of the balanced tensor grid with about ``count`` nodes.

    Rule: every axis gets k or k + 1 points, k = floor(count^(1/d)); the number a of axes with
    k + 1 points (0 <= a <= d) minimises |k^(d-a) (k+1)^a - count|, ties going to the smaller
    grid; the k + 1 axes are the widest ones (``widths``; ties and ``None``: the first axes).

    >>> grid_axis_counts(200, 3), grid_axis_counts(200, 6), grid_axis_counts(150, 3)
    ((6, 6, 6), (3, 3, 3, 2, 2, 2), (6, 5, 5))
    """
    count, d = _count(count), _count(d, "d")
    k = max(1, int(math.floor(count ** (1.0 / d))))
    while (k + 1) ** d <= count:
        k += 1
    while k > 1 and k ** d > count:
        k -= 1
    a = min(range(d + 1), key=lambda j: abs(k ** (d - j) * (k + 1) ** j - count))
    order = np.argsort(-np.ones(d) if widths is None else -np.asarray(widths, float),
                       kind="stable")
    per_axis = np.full(d, k)
    per_axis[order[:a]] = k + 1
    return tuple(int(p) for p in per_axis)


def grid_centres(lower: ArrayLike, upper: ArrayLike,
                 count: int | Sequence[int]) -> np.ndarray:
    """Evenly distributed centres: the full tensor grid spanning the box, shape (N, d).

    ``count`` is the target node number (axis counts by ``grid_axis_counts``; N is exactly
    their product, which may differ from ``count``) or an explicit sequence of per-axis
    counts.  Axes with >= 2 points include both box faces; an axis with 1 point uses its
    midpoint.  Row order: C order over the axes (last axis fastest).

    >>> grid_centres([0, 0], [1, 2], [2, 3]).tolist()
    [[0.0, 0.0], [0.0, 1.0], [0.0, 2.0], [1.0, 0.0], [1.0, 1.0], [1.0, 2.0]]
    """
    lo, hi = _box(lower, upper)
    d = lo.size
    if isinstance(count, (int, np.integer)) and not isinstance(count, (bool, np.bool_)):
        per_axis = grid_axis_counts(count, d, hi - lo)
    else:
        per_axis = tuple(_count(c, "count[i]") for c in np.atleast_1d(np.asarray(count)))
        if len(per_axis) != d:
            raise RBFInputError(f"count: expected {d} per-axis counts, got {len(per_axis)}")
    axes = [np.linspace(l, h, k) if k > 1 else np.array([0.5 * (l + h)])
            for l, h, k in zip(lo, hi, per_axis)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, d)


def _qmc(lo: np.ndarray, hi: np.ndarray, count: int, seed: int, method: str) -> np.ndarray:
    from scipy.stats import qmc  # scipy.stats takes over a second to import: only when sampled

    if method == "sobol":
        engine = qmc.Sobol(lo.size, scramble=True, rng=seed)
    elif method == "halton":
        engine = qmc.Halton(lo.size, scramble=True, rng=seed)
    else:
        raise RBFInputError(f"method: expected 'sobol' or 'halton', got {method!r}")
    with warnings.catch_warnings():  # Sobol' prefers powers of 2; any prefix is still fine
        warnings.filterwarnings("ignore", message=".*balance properties", category=UserWarning)
        unit = engine.random(count)
    return qmc.scale(unit, lo, hi)


def qmc_centres(lower: ArrayLike, upper: ArrayLike, count: int, seed: int = 0,
                method: str = "sobol") -> np.ndarray:
    """``count`` scrambled Sobol' or Halton points in the box, shape (count, d).

    Reproducible: the same ``seed`` gives the same centres.  For the 6-D inputs of the C
    networks, where a tensor grid is coarse (2-3 points per axis for ~200 nodes).
    """
    lo, hi = _box(lower, upper)
    return _qmc(lo, hi, _count(count), int(seed), method)


def centres(layout: str, lower: ArrayLike, upper: ArrayLike, count: int | Sequence[int],
            seed: int = 0) -> np.ndarray:
    """Centre array (N, d) of ``layout`` "grid" | "sobol" | "halton" over the box."""
    if layout == "grid":
        return grid_centres(lower, upper, count)
    if layout in ("sobol", "halton"):
        return qmc_centres(lower, upper, count, seed, layout)
    raise RBFInputError(f"layout: expected one of {LAYOUTS}, got {layout!r}")


def box_samples(lower: ArrayLike, upper: ArrayLike, count: int, seed: int = 0,
                method: str = "sobol") -> np.ndarray:
    """Scrambled QMC sample points (count, d) in the box, e.g. for ``fit_weights``."""
    return qmc_centres(lower, upper, count, seed, method)


# --------------------------------------------------------------------------- the family
class RBFFamily:
    """Gaussian RBF networks sharing one input and one centre array, eqs (22)-(24).

    ``centres`` (N, d); ``out_shape`` (n,) or (n, m) (an int means (n,)); ``variance`` v > 0
    with ``convention`` "sigma2" (xi = exp(-|z-c|^2 / v)) or "2sigma2" (exp(-|z-c|^2 / 2v)).
    Weights are plain arrays of shape ``weight_shape = out_shape + (N,)``; the family holds
    no state that changes during control.
    """

    __slots__ = ("_centres", "_out_shape", "_variance", "_convention", "_inv_scale", "_a", "_b")

    def __init__(self, centres: ArrayLike, out_shape: int | Sequence[int],
                 variance: float = PAPER_VARIANCE, convention: str = "sigma2") -> None:
        c = _array(centres, "centres")
        if c.ndim != 2 or c.shape[0] < 1 or c.shape[1] < 1:
            raise RBFInputError(f"centres: expected shape (N, d), got {c.shape}")
        out = (out_shape,) if isinstance(out_shape, (int, np.integer)) else tuple(out_shape)
        if len(out) not in (1, 2):
            raise RBFInputError(f"out_shape: expected (n,) or (n, m), got {out_shape!r}")
        out = tuple(_count(k, "out_shape[i]") for k in out)
        if not (isinstance(variance, (int, float, np.floating, np.integer))
                and math.isfinite(variance) and variance > 0):
            raise RBFInputError(f"variance: expected a finite positive number, got {variance!r}")
        if convention not in CONVENTIONS:
            raise RBFInputError(f"convention: expected one of {CONVENTIONS}, got "
                                f"{convention!r}")
        c = c.copy()
        c.flags.writeable = False
        self._centres = c
        self._out_shape = out
        self._variance = float(variance)
        self._convention = convention
        self._inv_scale = 1.0 / (self._variance * (1.0 if convention == "sigma2" else 2.0))
        # -|z - c|^2 / s = a + b z - |z|^2 / s, a = -|c|^2 / s, b = 2 c / s (one mat-vec)
        self._a = -self._inv_scale * np.einsum("ij,ij->i", c, c)
        self._b = 2.0 * self._inv_scale * c

    @classmethod
    def from_box(cls, lower: ArrayLike, upper: ArrayLike, count: int | Sequence[int],
                 out_shape: int | Sequence[int], *, layout: str = "grid",
                 variance: float = PAPER_VARIANCE, convention: str = "sigma2",
                 seed: int = 0) -> "RBFFamily":
        """Family whose centres are ``centres(layout, lower, upper, count, seed)``."""
        return cls(centres(layout, lower, upper, count, seed), out_shape, variance, convention)

    # read-only description
    centres = property(lambda self: self._centres, doc="Centre array (N, d), read-only.")
    out_shape = property(lambda self: self._out_shape, doc="(n,) or (n, m).")
    variance = property(lambda self: self._variance, doc="Gaussian variance v.")
    convention = property(lambda self: self._convention, doc='"sigma2" or "2sigma2".')
    n_nodes = property(lambda self: self._centres.shape[0], doc="N, nodes per network.")
    dim = property(lambda self: self._centres.shape[1], doc="d, input dimension.")
    weight_shape = property(lambda self: self._out_shape + (self._centres.shape[0],),
                            doc="out_shape + (N,).")

    def __repr__(self) -> str:
        return (f"RBFFamily(N={self.n_nodes}, d={self.dim}, out_shape={self._out_shape}, "
                f"variance={self._variance}, convention={self._convention!r})")

    def zeros(self) -> np.ndarray:
        """Zero initial weights, shape ``weight_shape``."""
        return np.zeros(self.weight_shape)

    @property
    def coefficients(self) -> tuple[np.ndarray, np.ndarray, float]:
        """``(b, a, 1 / s)`` with ``xi = exp(min(a + b z - |z|^2 / s, 0))``
        (:func:`coord_nn_control.law.rbf_activations`)."""
        return self._b, self._a, self._inv_scale

    def activations(self, z: ArrayLike) -> np.ndarray:
        """xi(z): (d,) -> (N,), or a batch (S, d) -> (S, N).  Any finite z (no box limit)."""
        zz = _array(z, "z")
        d = self._centres.shape[1]
        if zz.shape == (d,):
            return self.xi(zz)
        if zz.ndim == 2 and zz.shape[1] == d:
            return np.exp(cdist(zz, self._centres, "sqeuclidean") * -self._inv_scale)
        raise RBFInputError(f"z: expected shape ({d},) or (S, {d}), got {zz.shape}")

    def xi(self, z: np.ndarray) -> np.ndarray:
        """:meth:`activations` of one float input (d,) without input checks: the control
        loop's fast path, for inputs its caller has checked
        (:func:`coord_nn_control.law.rbf_activations`)."""
        xi = np.empty(self._centres.shape[0])
        law.rbf_activations(self._b, self._a, self._inv_scale, z, xi)
        return xi

    @staticmethod
    def direction(xi: np.ndarray, r: np.ndarray, v: np.ndarray | None = None) -> np.ndarray:
        """:meth:`update_direction` without checks: ``r_k v_j xi`` or ``r_k xi``."""
        return np.multiply.outer(r if v is None else np.outer(r, v), xi)

    def evaluate(self, weights: np.ndarray, xi: np.ndarray) -> np.ndarray:
        """GL product [{Theta}^T . {Xi}], eqs (4), (29)-(31): out[k, j] = theta_kj^T xi.

        ``xi`` from ``activations``: (N,) -> ``out_shape``, (S, N) -> (S,) + ``out_shape``.
        Raises RBFInputError on wrong shapes or a non-finite result (non-finite weights).
        """
        if getattr(weights, "shape", None) != self.weight_shape:
            raise RBFInputError(f"weights: expected shape {self.weight_shape}, got "
                                f"{np.shape(weights)}")
        n_nodes = self._centres.shape[0]
        xi_shape = np.shape(xi)
        if xi_shape == (n_nodes,):
            out = weights @ xi
        elif len(xi_shape) == 2 and xi_shape[1] == n_nodes:
            out = np.tensordot(xi, weights, axes=([1], [-1]))
        else:
            raise RBFInputError(f"xi: expected shape ({n_nodes},) or (S, {n_nodes}), got "
                                f"{xi_shape}")
        if not np.isfinite(out).all():
            raise RBFInputError("evaluate: non-finite result (non-finite weights or xi)")
        return out

    def evaluate_at(self, weights: np.ndarray, z: ArrayLike) -> np.ndarray:
        """``evaluate(weights, activations(z))``: network output at input(s) z."""
        return self.evaluate(weights, self.activations(z))

    def update_direction(self, xi: np.ndarray, r: ArrayLike,
                         v: ArrayLike | None = None) -> np.ndarray:
        """Direction of the adaptive laws (35)-(37), shape ``weight_shape``.

        Matrix family: out[k, j, :] = r_k v_j xi  (v = x_or'' for D (35), x_or' for C (36)).
        Vector family (v None): out[k, :] = r_k xi (37).  Multiply by Gamma yourself.
        """
        n_nodes = self._centres.shape[0]
        if np.shape(xi) != (n_nodes,):
            raise RBFInputError(f"xi: expected shape ({n_nodes},), got {np.shape(xi)}")
        rr = _shaped(r, self._out_shape[:1], "r")
        if len(self._out_shape) == 1:
            if v is not None:
                raise RBFInputError("v: a vector family (37) takes no v")
            return self.direction(xi, rr)
        if v is None:
            raise RBFInputError("v: a matrix family (35)/(36) needs v")
        return self.direction(xi, rr, _shaped(v, self._out_shape[1:], "v"))


# --------------------------------------------------------------------------- fitting
@dataclass(frozen=True)
class FitReport:
    """Fit errors of one family (all elements pooled) and conditioning of the solve.

    ``*_rel_rms`` = RMS error / RMS target; ``val_*`` over the independent validation
    sample; ``gram_condition`` of Phi^T Phi (2-norm; saturates near 1/eps when singular),
    ``ridge`` the absolute ridge = ``ridge_relative`` * trace(Phi^T Phi) / N.
    """

    n_samples: int
    n_validation: int
    rms: float
    max_abs: float
    rel_rms: float
    val_rms: float
    val_max_abs: float
    val_rel_rms: float
    val_element_rms: np.ndarray
    gram_condition: float
    regularised_condition: float
    ridge: float
    ridge_relative: float


def _targets(target_fn: Callable[[np.ndarray], ArrayLike], z: np.ndarray,
             shape: tuple[int, ...], name: str) -> np.ndarray:
    return _shaped(target_fn(z), (z.shape[0],) + shape, f"target_fn({name})")


def _errors(err: np.ndarray, target: np.ndarray) -> tuple[float, float, float]:
    rms = float(np.sqrt(np.mean(err ** 2)))
    scale = float(np.sqrt(np.mean(target ** 2)))
    rel = rms / scale if scale > 0 else (0.0 if rms == 0 else math.inf)
    return rms, float(np.max(np.abs(err))), rel


def fit_weights(family: RBFFamily, target_fn: Callable[[np.ndarray], ArrayLike],
                samples: ArrayLike, ridge: float = 1e-8,
                validation: ArrayLike | int | None = None,
                seed: int = 12345) -> tuple[np.ndarray, FitReport]:
    """Ridge least-squares weights of every element at once, and a ``FitReport``.

    ``target_fn`` maps inputs (S, d) to targets (S,) + ``out_shape``.  Solves
    (Phi^T Phi + lam I) W = Phi^T Y with one Cholesky factorisation shared by all elements,
    Phi = xi(samples) (S, N), lam = ``ridge`` * trace(Phi^T Phi) / N.  ``validation``: an
    array (V, d), or a count V (default S) of scrambled Halton points (``seed``) in the
    bounding box of ``samples``.
    """
    z = _array(samples, "samples")
    if z.ndim != 2 or z.shape[1] != family.dim or z.shape[0] < 1:
        raise RBFInputError(f"samples: expected shape (S, {family.dim}), got {z.shape}")
    if not (isinstance(ridge, (int, float, np.floating, np.integer)) and math.isfinite(ridge)
            and ridge >= 0):
        raise RBFInputError(f"ridge: expected a finite number >= 0, got {ridge!r}")
    if validation is None or isinstance(validation, (int, np.integer)):
        n_val = z.shape[0] if validation is None else _count(validation, "validation")
        lo, hi = z.min(axis=0), z.max(axis=0)
        hi = np.where(hi > lo, hi, lo + 1.0)
        zv = _qmc(lo, hi, n_val, int(seed), "halton")
    else:
        zv = _array(validation, "validation")
        if zv.ndim != 2 or zv.shape[1] != family.dim or zv.shape[0] < 1:
            raise RBFInputError(f"validation: expected shape (V, {family.dim}), got "
                                f"{zv.shape}")
    out = family.out_shape
    y = _targets(target_fn, z, out, "samples")
    yv = _targets(target_fn, zv, out, "validation")

    phi = family.activations(z)
    gram = phi.T @ phi
    lam = ridge * np.trace(gram) / family.n_nodes
    system = gram + lam * np.eye(family.n_nodes)
    try:
        factor = cho_factor(system, lower=False, check_finite=False)
    except np.linalg.LinAlgError:  # ridge = 0 and singular: minimum-norm least squares
        w = np.linalg.lstsq(phi, y.reshape(z.shape[0], -1), rcond=None)[0]
    else:
        w = cho_solve(factor, phi.T @ y.reshape(z.shape[0], -1), check_finite=False)
    weights = np.ascontiguousarray(np.moveaxis(w.reshape((family.n_nodes,) + out), 0, -1))

    err = family.evaluate(weights, phi) - y
    err_v = family.evaluate(weights, family.activations(zv)) - yv
    rms, max_abs, rel = _errors(err, y)
    v_rms, v_max, v_rel = _errors(err_v, yv)
    report = FitReport(
        n_samples=z.shape[0], n_validation=zv.shape[0], rms=rms, max_abs=max_abs,
        rel_rms=rel, val_rms=v_rms, val_max_abs=v_max, val_rel_rms=v_rel,
        val_element_rms=np.sqrt(np.mean(err_v ** 2, axis=0)),
        gram_condition=float(np.linalg.cond(gram)),
        regularised_condition=float(np.linalg.cond(system)),
        ridge=float(lam), ridge_relative=float(ridge))
    return weights, report
