"""Safety guards of the controller core (no rclpy): faults, torque limits, the safe hold and
the singularity guard. :class:`coord_nn_control.controller.AdaptiveController` applies them
in every ``step``; this module holds the pieces that do not need the control law.

* :class:`FaultKind`, :class:`Fault`, :class:`FaultMonitor`: what went wrong, first and last,
  counted per kind, with a latched flag that only :meth:`FaultMonitor.clear` resets (a fault
  may be reported without latching, e.g. a short gap in the measurements);
* :class:`Supervisor`: the decisions on them, the singular-arm fault, whether a step
  holds (a fault now, or the latch closed) and the reports;
* :class:`TorqueLimiter`: ``|tau| <= torque_limit`` per joint and
  ``|tau(k) - tau(k-1)| <= torque_rate_limit * dt`` between consecutive commands, counting
  every element it changes;
* :func:`hold_force`: the safe hold's object-space force,
  ``u_M = G^_M(x_hold) + K_p (x_hold - x) - K_d x'``;
* :func:`condition_numbers` and :func:`time_scale`: the singularity guard. Above the
  condition number ``singular_slowdown`` the reference's clock runs at
  ``s = (singular_hold - kappa) / (singular_hold - singular_slowdown)`` in (0, 1); at
  ``singular_hold`` the controller holds (MoveIt Servo's scheme: slow down near a
  singularity, stop past a hard threshold, there condition number 30).
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from coord_nn_control.kernels import limit_torque
from coord_sim.arm import wrap_angle

__all__ = ["Fault", "FaultKind", "FaultMonitor", "FaultStatus", "SafetyReport", "TorqueLimiter",
           "condition_numbers", "hold_force", "per_joint", "time_scale"]


class FaultKind(str, Enum):
    """Why the controller holds (the value is what a node reports)."""

    NON_FINITE_INPUT = "non_finite_input"            # a measurement field is NaN or inf
    NON_FINITE_PARAMETER = "non_finite_parameter"    # a gain or a trajectory parameter
    NON_FINITE_REFERENCE = "non_finite_reference"    # x_od(t), x_od'(t) or x_od''(t)
    NON_FINITE_WEIGHTS = "non_finite_weights"        # a network weight (corrupted array)
    NON_FINITE_OUTPUT = "non_finite_output"          # the law gave NaN/inf from finite input
    SINGULAR = "singular"                            # J_e past singular_hold/min_singular_value
    INVALID_STATE = "invalid_state"                  # e.g. an unreachable pose (model estimator)
    STALE = "stale"                                  # no fresh measurement (reported by a node)
    LIVELINESS_LOST = "liveliness_lost"              # the measurements' publisher is gone (node)
    NO_HOLD_POSE = "no_hold_pose"                    # a hold without any usable state: tau = 0


@dataclass(frozen=True)
class Fault:
    """One detected fault: its kind, the measurement time and a readable message."""

    kind: FaultKind
    t: float
    message: str

    def as_dict(self) -> dict:
        return {"kind": self.kind.value, "t": self.t, "message": self.message}


@dataclass(frozen=True)
class FaultStatus:
    """Snapshot of a :class:`FaultMonitor` (for diagnostics): ``latched`` is True from the
    first latching fault until :meth:`FaultMonitor.clear`; ``first`` is that fault (the
    cause), ``last`` the latest fault of any kind."""

    latched: bool
    first: Fault | None
    last: Fault | None
    counts: dict[str, int]

    def as_dict(self) -> dict:
        return {"latched": self.latched,
                "first": self.first.as_dict() if self.first else None,
                "last": self.last.as_dict() if self.last else None,
                "counts": dict(self.counts)}


class FaultMonitor:
    """Faults seen since the last :meth:`clear`: the first latching one (the cause), the last
    one, counts per kind, and the latched flag."""

    def __init__(self) -> None:
        self.counts: Counter = Counter()
        self.first: Fault | None = None
        self.last: Fault | None = None

    @property
    def latched(self) -> bool:
        return self.first is not None

    def report(self, fault: Fault, latch: bool = True) -> None:
        """Count ``fault``; with ``latch`` it closes the latch (and is ``first`` if none is)."""
        self.counts[fault.kind] += 1
        if latch and self.first is None:
            self.first = fault
        self.last = fault

    def clear(self) -> None:
        """Acknowledge: the latch opens and the counts start again."""
        self.counts.clear()
        self.first = self.last = None

    def status(self) -> FaultStatus:
        return FaultStatus(self.latched, self.first, self.last,
                           {k.value: v for k, v in self.counts.items()})


class Supervisor:
    """The fault and hold decisions of one controller: the singular-arm fault, whether a
    step holds (a fault in this step, or the latch closed with ``latch``), and the reports
    to the :class:`FaultMonitor` ``monitor``."""

    def __init__(self, monitor: FaultMonitor, latch: bool, min_singular_value: float,
                 singular_hold: float):
        self.monitor, self.latch = monitor, bool(latch)
        self.min_singular_value, self.singular_hold = float(min_singular_value), \
            float(singular_hold)

    @property
    def blocked(self) -> bool:
        """The latch holds the controller until :meth:`FaultMonitor.clear`."""
        return self.latch and self.monitor.latched

    def holds(self, faults: list) -> bool:
        """Whether a step with ``faults`` holds."""
        return bool(faults) or self.blocked

    def singular(self, J_e: np.ndarray, t: float) -> tuple[float, Fault | None]:
        """The largest condition number of the arms' J_e (m, n, n) and the SINGULAR fault if
        an arm's smallest singular value is below ``min_singular_value`` or (``singular_hold``
        > 0) its condition number reaches ``singular_hold``."""
        kappas, smallest = condition_numbers(J_e)
        kappa = float(kappas.max())
        worst = int(np.argmax(kappas))
        if smallest.min() < self.min_singular_value or \
                (self.singular_hold > 0 and kappa >= self.singular_hold):
            return kappa, Fault(FaultKind.SINGULAR, t,
                                f"arm {worst + 1}: condition number of J_e {kappa:.4g}, "
                                f"smallest singular value {smallest[worst]:.3g}")
        return kappa, None

    def report(self, faults, latch: bool = True) -> None:
        """Count and (with ``latch``) latch every fault of a step."""
        for fault in faults:
            self.monitor.report(fault, latch)


@dataclass(frozen=True)
class SafetyReport:
    """What the guards did in one control step (part of every ControlOutput).

    ``holding``: the torque is the safe hold; ``faults``: faults found in this step;
    ``latched``: a fault is latched (see :class:`FaultMonitor`); ``speed``: the reference
    clock's rate s (1: full speed, 0: stopped); ``condition``: the largest condition number of
    the arms' J_e (nan if unknown); ``reference_condition``: the same at the reference pose
    one step ahead (inf: out of reach; nan: not computed); ``clamped`` / ``rate_limited``:
    torque elements changed by the torque limit / the rate limit in this step;
    ``adaptation``: 'on', 'off' (adaptation switched off or no networks), 'frozen' (holding
    or bad update) or 'dead_zone' (|r_o| inside the dead zone); ``projected``: the weight
    projection acted.
    """

    holding: bool = False
    faults: tuple[Fault, ...] = ()
    latched: bool = False
    speed: float = 1.0
    condition: float = math.nan
    reference_condition: float = math.nan
    clamped: int = 0
    rate_limited: int = 0
    adaptation: str = "off"
    projected: bool = False


def per_joint(values, m: int, n: int, name: str) -> np.ndarray:
    """One value, one per joint (n, the same for every arm) or one per joint of every arm
    (m n) as an (m, n) array; 0 becomes inf (that limit is off)."""
    v = np.asarray(values, dtype=float).ravel()
    if v.size == 1:
        out = np.full((m, n), v[0])
    elif v.size == n:
        out = np.tile(v, (m, 1))
    elif v.size == m * n:
        out = v.reshape(m, n).copy()
    else:
        raise ValueError(f"{name}: expected 1, {n} or {m * n} values, got {v.size}")
    return np.where(out > 0, out, np.inf)


@dataclass
class TorqueLimiter:
    """``|tau| <= limit`` (m, n) and ``|tau - tau_prev| <= rate * dt`` between consecutive
    commands (rate (m, n), N m/s); inf switches an element's limit off.

    The rate limit applies from the second command on: the first command after construction
    or :meth:`reset` has no predecessor (nothing is known about the torque applied before)
    and is bounded by the torque limit only. The absolute limit is applied last, so it always
    holds. Non-finite torques are the caller's business (the controller never passes any).
    """

    limit: np.ndarray
    rate: np.ndarray
    dt: float
    previous: np.ndarray | None = None
    total_clamped: int = 0
    total_rate_limited: int = 0
    rate_step: np.ndarray = field(init=False, repr=False)   # rate * dt, the largest change

    def __post_init__(self) -> None:
        self.rate_step = self.rate * self.dt

    def reset(self) -> None:
        self.previous = None

    def apply(self, tau: np.ndarray) -> tuple[np.ndarray, int, int]:
        """``(limited torque, elements rate-limited, elements clamped)``; remembers the result
        as the previous command."""
        tau = np.asarray(tau, dtype=float)
        out = np.empty_like(tau)
        has_previous = self.previous is not None
        rate_limited, clamped = limit_torque(tau, self.previous if has_previous else tau,
                                             has_previous, self.rate_step, self.limit, out)
        self.record(out, rate_limited, clamped)
        return out, rate_limited, clamped

    def record(self, out: np.ndarray, rate_limited: int, clamped: int) -> None:
        """Remember a limited command (from :meth:`apply` or the compiled step) and count."""
        self.previous = out.copy()
        self.total_clamped += clamped
        self.total_rate_limited += rate_limited


def condition_numbers(J_e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Condition numbers ``sigma_max / sigma_min`` and smallest singular values of each arm's
    J_e (m, n, n); inf where J_e is exactly singular."""
    sigma = np.linalg.svd(J_e, compute_uv=False)
    smallest = sigma[:, -1]
    kappa = np.divide(sigma[:, 0], smallest, out=np.full(smallest.shape, np.inf),
                      where=smallest > 0)
    return kappa, smallest


def time_scale(kappa: float, slowdown: float, hold: float) -> float:
    """Rate s of the reference's clock at condition number ``kappa``: 1 up to ``slowdown``,
    falling linearly to 0 at ``hold`` (where the controller holds); ``hold <= 0`` switches
    the guard off (s = 1); nan counts as past ``hold``.

    >>> time_scale(10.0, 17.0, 30.0), time_scale(23.5, 17.0, 30.0), time_scale(31.0, 17.0, 30.0)
    (1.0, 0.5, 0.0)
    """
    if hold <= 0 or kappa <= slowdown:
        return 1.0
    if not kappa < hold:
        return 0.0
    return (hold - kappa) / (hold - slowdown)


def hold_force(G_hold: np.ndarray, x_hold: np.ndarray, x: np.ndarray, dx: np.ndarray,
               K_p: np.ndarray, K_d: np.ndarray, angles: tuple[int, ...] = (2,)) -> np.ndarray:
    """The safe hold's object-space force ``u_M = G^_M(x_hold) + K_p (x_hold - x) - K_d x'``
    (the differences of the pose's ``angles`` coordinates wrapped to [-pi, pi)); a
    non-finite term counts as zero, so the hold is finite whatever else is corrupted."""
    err = x_hold - x
    for k in angles:
        err[k] = wrap_angle(err[k])
    terms = (G_hold, K_p * err, -K_d * dx)
    return sum(np.where(np.isfinite(v), v, 0.0) for v in terms)
