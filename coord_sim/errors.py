"""Error types of the physics core and the input checks that raise them."""
from __future__ import annotations

import numpy as np


class CoordSimError(Exception):
    """Base class of every error the physics core raises on purpose."""


class InvalidInputError(CoordSimError, ValueError):
    """An argument has the wrong shape, type or a non-finite value."""


class UnreachablePoseError(CoordSimError, ValueError):
    """An inverse-kinematics target lies outside an arm's workspace."""


class SingularConfigurationError(CoordSimError, ArithmeticError):
    """A Jacobian or inertia matrix is (numerically) singular."""


def check_singular_values(J_e: np.ndarray, floor: float) -> None:
    """SingularConfigurationError naming every arm whose J_e (stacked, (m, n, n)) has a
    smallest singular value below ``floor``."""
    sigma = np.linalg.svd(J_e, compute_uv=False).min(axis=-1)
    bad = np.flatnonzero(sigma < floor)
    if bad.size:
        raise SingularConfigurationError(
            f"arm(s) {(bad + 1).tolist()} singular: smallest singular values of J_e "
            f"{sigma[bad].tolist()} < {floor}")


def float_array(value, shape: tuple[int, ...], name: str) -> np.ndarray:
    """Return ``value`` as a float array of ``shape`` (finite or not), or raise
    InvalidInputError."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{name}: not a numeric array ({exc})") from None
    if arr.shape != shape:
        raise InvalidInputError(f"{name}: expected shape {shape}, got {arr.shape}")
    return arr


def finite_array(value, shape: tuple[int, ...], name: str) -> np.ndarray:
    """Return ``value`` as a float array of ``shape``, or raise InvalidInputError.

    >>> finite_array([1, 2], (2,), "q")
    array([1., 2.])
    """
    arr = float_array(value, shape, name)
    if not np.isfinite(arr).all():
        raise InvalidInputError(f"{name}: contains non-finite values {arr.tolist()}")
    return arr
