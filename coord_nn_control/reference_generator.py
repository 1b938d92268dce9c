"""The reference generator: x_od, x_od', x_od'' of the object as functions of the reference
clock tau, from one of four sources, with bumpless switches (no rclpy).

* ``paper``: the Section 5 sinusoid (:class:`~coord_nn_control.trajectory.SinusoidTrajectory`),
  an absolute-time function of tau (the default; unblended it is exactly the sinusoid);
* ``trajectory``: waypoints with times (relative to the switch), optionally with velocities
  and accelerations, interpolated C2 by scipy from the reference state at the switch; it ends
  at rest unless the last waypoint gives a velocity (then the reference stops within the
  limits after it);
* ``target``: a pose reached by one quintic per axis from the current state (x0, v0, a0) to
  (target, 0, 0) with one common duration, the shortest that keeps the speed and acceleration
  within the limits;
* ``hold``: the reference stops where it is, its velocity and acceleration brought to zero
  within the limits.

Every switch is bumpless: pose, velocity and acceleration of the reference are continuous at
the switch. A switch into ``paper`` (which cannot start from an arbitrary state) adds an offset
blend ``x(tau) = paper(tau) + d(tau - tau0)``, ``d`` a quintic from the mismatch at tau0 to
zero. :meth:`ReferenceGenerator.start` takes over from a measured state (pose and velocity,
acceleration 0): the reference begins there and blends into the active source.

Limits: the translation speed is the norm of (x', y'), the rotation speed |theta'|, and the
same for the accelerations (:class:`Limits`). Planned durations are the shortest whose sampled
path stays within them (a scan over durations, then bisection); a state that already exceeds
them is not made worse.

:class:`FeasibilityChecker` samples a planned path and refuses one that an arm cannot reach
(with a margin), that comes near a singular arm (condition number of J_e at or above
``singular_slowdown``), that exceeds the limits or is non-finite; poses outside the networks'
input box and velocities outside their velocity box are warnings. ``set_trajectory``,
``set_target`` and ``use_paper`` check the new plan before it replaces the current one and
raise :class:`ReferenceRejected` (a ValueError naming the first time, pose and arm that fails),
leaving the reference untouched.
"""
from __future__ import annotations

import bisect
import copy
import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.interpolate import BPoly, BSpline, CubicSpline, PPoly, make_interp_spline

from coord_nn_control.kernels import paper_reference
from coord_nn_control.safety import condition_numbers
from coord_nn_control.trajectory import Reference, SinusoidTrajectory
from coord_sim.arm import inverse_kinematics_3r, tip_jacobians

__all__ = ["SOURCES", "FeasibilityChecker", "FeasibilityReport", "Limits", "ReferenceGenerator",
           "ReferenceItem", "ReferenceRejected", "ReferenceStatus", "load_sequence",
           "parse_sequence", "sample_times"]

SOURCES = ("paper", "trajectory", "target", "hold")

#: Durations scanned for a planned motion (s): geometric from SCAN_MIN to SCAN_MAX. SCAN_MIN is
#: also the shortest motion planned: a start far beyond the limits (say, a large acceleration)
#: is not undone in less (no jerk limit otherwise).
SCAN_MIN, SCAN_MAX, SCAN_POINTS = 0.1, 300.0, 40
#: Samples per planned motion when its duration is chosen, and the margin under the limits
#: that covers the peaks between samples.
PLAN_SAMPLES, PLAN_MARGIN = 121, 0.995
#: Durations of each of the two refining scans between the bracketing scanned durations.
REFINE_POINTS = 33
#: The checker's sample spacing (s) and its bounds on the number of samples.
CHECK_STEP, CHECK_MIN_SAMPLES, CHECK_MAX_SAMPLES = 0.005, 200, 200_000
#: Relative tolerance of the checker's limit test (a planned path sits just below a limit).
LIMIT_TOLERANCE = 1e-6


class ReferenceRejected(ValueError):
    """A trajectory, target or paper trajectory that cannot be followed: ``reason`` says why,
    ``t`` (reference clock, s), ``pose`` and ``arm`` (1-based) where it first fails (None when
    they do not apply, e.g. unordered times)."""

    def __init__(self, reason: str, t: float | None = None, pose=None, arm: int | None = None):
        self.reason, self.t, self.arm = reason, t, arm
        self.pose = None if pose is None else [float(v) for v in pose]
        where = []
        if t is not None:
            where.append(f"t = {t:.4g} s")
        if self.pose is not None:
            where.append("pose (" + ", ".join(f"{v:.4g}" for v in self.pose) + ")")
        if arm is not None:
            where.append(f"arm {arm}")
        super().__init__(f"{', '.join(where)}: {reason}" if where else reason)


@dataclass(frozen=True)
class Limits:
    """Speed and acceleration limits of the reference: translation (norm of the x, y
    components; m/s, m/s^2) and rotation (|theta'|; rad/s, rad/s^2)."""

    velocity: tuple[float, float] = (1.2, 0.5)
    acceleration: tuple[float, float] = (4.0, 2.0)

    def __post_init__(self):
        for name in ("velocity", "acceleration"):
            v = getattr(self, name)
            if len(v) != 2 or not all(math.isfinite(x) and x > 0 for x in v):
                raise ValueError(f"{name} limits must be two positive finite numbers, got {v}")

    def ratios(self, V: np.ndarray, A: np.ndarray) -> np.ndarray:
        """Per sample (rows of V, A (k, 3)): the largest of the four quantities over its limit."""
        vt, vr = self.velocity
        at, ar = self.acceleration
        return np.maximum.reduce([np.hypot(V[:, 0], V[:, 1]) / vt, np.abs(V[:, 2]) / vr,
                                  np.hypot(A[:, 0], A[:, 1]) / at, np.abs(A[:, 2]) / ar])

    def relaxed(self, v: np.ndarray, a: np.ndarray) -> "Limits":
        """The limits for a motion starting at velocity ``v`` and acceleration ``a``: each
        one raised to 1.01 times the start's value where that is beyond it (a state already
        too fast may stay as fast, not become faster)."""
        return Limits((max(self.velocity[0], 1.01 * math.hypot(v[0], v[1])),
                       max(self.velocity[1], 1.01 * abs(v[2]))),
                      (max(self.acceleration[0], 1.01 * math.hypot(a[0], a[1])),
                       max(self.acceleration[1], 1.01 * abs(a[2]))))

    def describe(self, v: np.ndarray, a: np.ndarray) -> str | None:
        """Which limit the state (v, a) exceeds (beyond the tolerance), or None."""
        tol = 1.0 + LIMIT_TOLERANCE
        checks = (("speed", math.hypot(v[0], v[1]), self.velocity[0], "m/s"),
                  ("rotation speed", abs(v[2]), self.velocity[1], "rad/s"),
                  ("acceleration", math.hypot(a[0], a[1]), self.acceleration[0], "m/s^2"),
                  ("angular acceleration", abs(a[2]), self.acceleration[1], "rad/s^2"))
        for name, value, limit, unit in checks:
            if not value <= limit * tol:
                return f"too fast: {name} {value:.4g} {unit} exceeds the limit {limit:.4g} {unit}"
        return None


# --- plans: piecewise polynomials and the sinusoid --------------------------------------------
class _Poly:
    """A piecewise polynomial (n axes) on [breaks[0], breaks[-1]] in the power basis of each
    piece's local time, highest power first (scipy's PPoly convention); before its start it is
    its start state, after its end its end pose at rest (every plan built here ends at rest,
    blends at zero)."""

    def __init__(self, breaks: np.ndarray, coeffs: np.ndarray):
        self.breaks = np.asarray(breaks, dtype=float)      # (m + 1,)
        c = np.asarray(coeffs, dtype=float)                 # (k + 1, m, n)
        k1, m, n = c.shape
        self.n, self.degree = n, k1 - 1
        self._exps = np.arange(k1 - 1, -1, -1, dtype=float)
        d1 = c[:-1] * self._exps[:-1, None, None]
        d2 = d1[:-1] * self._exps[1:-1, None, None]
        pad = np.zeros((1, m, n))
        # per piece: powers (k+1,) @ M (k+1, 3n) = [x | x' | x'']
        self._M = np.concatenate([c, np.concatenate([pad, d1]), np.concatenate([pad, pad, d2])],
                                 axis=2).transpose(1, 0, 2).copy()           # (m, k+1, 3n)
        self._start = self._eval_piece(0, 0.0)
        self._end = np.zeros((3, n))
        self._end[0] = self._eval_piece(m - 1, self.breaks[-1] - self.breaks[-2])[0]

    @property
    def start(self) -> float:
        return float(self.breaks[0])

    @property
    def end(self) -> float:
        return float(self.breaks[-1])

    def _eval_piece(self, i: int, s: float) -> np.ndarray:
        return (s ** self._exps @ self._M[i]).reshape(3, self.n)

    def at(self, tau: float) -> np.ndarray:
        """(3, n): x, x', x'' at tau."""
        b = self.breaks
        if tau >= b[-1]:
            return self._end.copy()
        if not tau > b[0]:
            return self._start.copy() if tau <= b[0] else self._eval_piece(0, tau - b[0])
        i = min(bisect.bisect_right(b, tau) - 1, b.size - 2)
        return self._eval_piece(i, tau - b[i])

    def sample(self, taus: np.ndarray) -> np.ndarray:
        """(k, 3, n) at the times ``taus`` (k,)."""
        b, m = self.breaks, self.breaks.size - 1
        taus = np.asarray(taus, dtype=float)
        i = np.clip(np.searchsorted(b, taus, side="right") - 1, 0, m - 1)
        s = np.clip(taus, b[0], b[-1]) - b[i]
        out = np.einsum("kp,kpj->kj", s[:, None] ** self._exps, self._M[i]).reshape(-1, 3, self.n)
        out[taus >= b[-1]] = self._end
        out[taus < b[0]] = self._start
        return out


def _durations(T) -> np.ndarray:
    """T (a number or m of them) as an (m, 1) column."""
    return np.asarray(T, dtype=float).reshape(-1, 1)


def _quintic(T, x0, v0, a0, x1, v1, a1) -> np.ndarray:
    """Coefficients (6, m, n), highest power first, of the quintic with the given boundary
    states at local times 0 and T (the minimum-jerk boundary-value polynomial), for m
    durations T (m = 1 for a number)."""
    x0, v0, a0, x1, v1, a1 = (np.asarray(v, dtype=float) for v in (x0, v0, a0, x1, v1, a1))
    T = _durations(T)
    x0, v0, a0 = (np.broadcast_to(v, (T.shape[0], v.size)) for v in (x0, v0, a0))
    h = x1 - x0
    c3 = (20 * h - (8 * v1 + 12 * v0) * T - (3 * a0 - a1) * T**2) / (2 * T**3)
    c4 = (-30 * h + (14 * v1 + 16 * v0) * T + (3 * a0 - 2 * a1) * T**2) / (2 * T**4)
    c5 = (12 * h - 6 * (v1 + v0) * T + (a1 - a0) * T**2) / (2 * T**5)
    return np.stack([c5, c4, c3, a0 / 2, v0, x0])


def _stop(T, x0, v0, a0) -> np.ndarray:
    """Coefficients (6, m, n) of the stop from (x0, v0, a0) in T: the velocity is the cubic
    from (v0, a0) to (0, 0), the position its integral (a quartic, at rest at T)."""
    x0, v0, a0 = (np.asarray(v, dtype=float) for v in (x0, v0, a0))
    T = _durations(T)
    x0, v0, a0 = (np.broadcast_to(v, (T.shape[0], v.size)) for v in (x0, v0, a0))
    c2 = (-3 * v0 - 2 * a0 * T) / T**2
    c3 = (2 * v0 + a0 * T) / T**3
    return np.stack([np.zeros_like(x0), c3 / 4, c2 / 3, a0 / 2, v0, x0])


def _shifted(c: np.ndarray, s1: float) -> np.ndarray:
    """Coefficients (k + 1, n), highest first, of p(s1 + u) in u for p of coefficients ``c``."""
    out = np.empty_like(c)
    for j in range(c.shape[1]):
        p = np.polynomial.Polynomial(c[::-1, j])(np.polynomial.Polynomial([s1, 1.0]))
        coef = np.zeros(c.shape[0])
        coef[:p.coef.size] = p.coef
        out[:, j] = coef[::-1]
    return out


#: Axis groups that stop with durations of their own (translation, rotation).
GROUPS = ((0, 1), (2,))


def _stop_poly(tau: float, x0, v0, a0, limits: "Limits") -> tuple[_Poly, bool]:
    """The stop from (x0, v0, a0) at tau, each axis group (translation, rotation) in its own
    shortest duration within the limits (a group at rest waits); returns (plan, limited)."""
    x0, v0, a0 = (np.asarray(v, dtype=float) for v in (x0, v0, a0))
    n = x0.size
    durations, limited = [], False
    for group in GROUPS:
        g = list(group)
        if not (np.any(v0[g]) or np.any(a0[g])):
            durations.append(0.0)
            continue
        mask = np.zeros(n, dtype=bool)
        mask[g] = True

        def make(T, mask=mask):
            return _stop(T, x0, np.where(mask, v0, 0.0), np.where(mask, a0, 0.0))

        T, lim = _shortest(make, limits)
        durations.append(T)
        limited |= lim
    per_axis = np.zeros(n)
    for group, T in zip(GROUPS, durations):
        per_axis[list(group)] = T
    ends = sorted({T for T in durations if T > 0})
    if not ends:
        return _rest(tau, x0), False
    full = np.stack([_stop(T, x0, v0, a0)[:, 0, j] if T > 0 else
                     np.r_[np.zeros(5), x0[j]] for j, T in enumerate(per_axis)], axis=1)
    breaks, pieces, prev = [0.0], [], 0.0
    for end in ends:
        piece = _shifted(full, prev)
        for j, T in enumerate(per_axis):
            if T <= prev:                            # this axis has stopped: at rest
                piece[:, j] = 0.0
                piece[-1, j] = _Poly(np.array([0.0, max(T, 1e-9)]),
                                     full[:, None, j:j + 1]).at(T)[0, 0] if T > 0 else x0[j]
        pieces.append(piece)
        breaks.append(end)
        prev = end
    return _Poly(tau + np.array(breaks), np.stack(pieces, axis=1)), limited


def _rest(tau: float, x) -> _Poly:
    """A plan that stays at ``x`` from ``tau`` on."""
    c = np.zeros((6, 1, len(x)))
    c[-1, 0] = x
    return _Poly(np.array([tau, tau]), c)


def _paper_at(p: SinusoidTrajectory, tau: float) -> np.ndarray:
    """(3, n): the sinusoid at tau, SinusoidTrajectory's expressions in the same order, compiled
    (it runs every step, where numpy's small-array overhead would dominate; NaN for a
    non-finite argument, as numpy gives)."""
    out = np.empty((3, p.offset.size))
    paper_reference(p.offset, p.amplitude, p.omega, p.phase, float(tau), out)
    return out


@dataclass
class _Plan:
    """The base motion of one source from ``tau0`` on: the sinusoid (paper) or a piecewise
    polynomial; ``end``: when it is done (inf for paper); ``target``: the pose a target plan
    reaches."""

    kind: str
    tau0: float
    poly: _Poly | None = None
    paper: SinusoidTrajectory | None = None
    target: np.ndarray | None = None
    limited: bool = False              # no duration kept within the limits (the best one used)

    @property
    def end(self) -> float:
        return math.inf if self.poly is None else self.poly.end

    def at(self, tau: float) -> np.ndarray:
        if self.poly is not None:
            return self.poly.at(tau)
        return _paper_at(self.paper, tau)

    def sample(self, taus: np.ndarray) -> np.ndarray:
        if self.poly is not None:
            return self.poly.sample(taus)
        ref = self.paper(taus[:, None])            # the sinusoids, one row per time
        return np.stack([ref.x, ref.dx, ref.ddx], axis=1)


@dataclass
class _Entry:
    """The reference from ``tau`` until the next entry: ``plan`` plus the offset ``blend``
    (None: none)."""

    tau: float
    plan: _Plan
    blend: _Poly | None = None

    def at(self, tau: float) -> np.ndarray:
        out = self.plan.at(tau)
        if self.blend is not None and tau < self.blend.end:
            out = out + self.blend.at(tau)
        return out

    def sample(self, taus: np.ndarray) -> np.ndarray:
        out = self.plan.sample(taus)
        if self.blend is not None:
            out = out + self.blend.sample(taus)
        return out


def _shortest(make, limits: Limits, base=None) -> tuple[float, bool]:
    """The shortest duration T for which ``make(T)`` (coefficients (6, m, n) on [0, T] for m
    durations), plus the base motion ``base(s) -> (k, 3, n)`` at local times s if given, stays
    within the limits (sampled; relaxed by :meth:`Limits.relaxed` for a start beyond them):
    a geometric scan of durations, then two finer linear scans between the last one too short
    and the first long enough (each scan one vectorised evaluation: a few milliseconds, since
    :meth:`ReferenceGenerator.start` plans inside a control step). Returns (T, limited):
    ``limited`` when no duration up to SCAN_MAX is within the limits (T is then the best one
    found)."""
    # uniform, and dense near the start, where a start far beyond the limits changes fast
    frac = np.union1d(np.linspace(0.0, 1.0, PLAN_SAMPLES), np.geomspace(1e-4, 0.1, 30))
    powers = frac[:, None] ** np.arange(5, -1, -1, dtype=float)        # (k, 6)
    d1 = np.arange(5, 0, -1, dtype=float)[:, None]
    d2 = (np.arange(5, 1, -1) * np.arange(4, 0, -1)).astype(float)[:, None]

    state0 = make(1.0)[:, 0, :]                         # at s = 0: (v, a) do not depend on T
    v0, a0 = state0[-2].copy(), 2.0 * state0[-3]
    if base is not None:
        b0 = base(np.zeros(1))[0]
        v0, a0 = v0 + b0[1], a0 + b0[2]
    limits = limits.relaxed(v0, a0)
    exps = np.arange(5, -1, -1, dtype=float)

    def peaks(Ts):
        """Peak ratio to the limits for each duration of Ts (m,)."""
        T = Ts[:, None]                                      # (m, 1)
        c = make(Ts).transpose(1, 0, 2)                      # (m, 6, n), in local time
        cs = c * (T ** exps)[:, :, None]                     # in the fraction s / T
        x = powers @ cs                                      # (m, k, n)
        v = (powers[:, 1:] @ (cs[:, :-1] * d1)) / T[:, :, None]
        a = (powers[:, 2:] @ (cs[:, :-2] * d2)) / (T * T)[:, :, None]
        ref = np.stack([x, v, a], axis=2)                    # (m, k, 3, n)
        if base is not None:
            s = (frac[None, :] * T).ravel()
            ref = ref + base(s).reshape(ref.shape)
        m, k = ref.shape[:2]
        r = limits.ratios(ref[:, :, 1].reshape(m * k, -1), ref[:, :, 2].reshape(m * k, -1))
        return r.reshape(m, k).max(axis=1)

    grid = np.geomspace(SCAN_MIN, SCAN_MAX, SCAN_POINTS)
    p = peaks(grid)
    ok = np.flatnonzero(p <= PLAN_MARGIN)
    if ok.size == 0:
        return float(grid[int(np.argmin(p))]), True
    i = int(ok[0])
    if i == 0:
        return float(grid[0]), False
    lo, hi = grid[i - 1], grid[i]
    for _ in range(2):
        fine = np.linspace(lo, hi, REFINE_POINTS)[1:]
        ok = np.flatnonzero(peaks(fine) <= PLAN_MARGIN)
        j = int(ok[0]) if ok.size else fine.size - 1
        lo, hi = (fine[j - 1] if j > 0 else lo), fine[j]
    return float(hi), False


# --- feasibility ------------------------------------------------------------------------------
@dataclass(frozen=True)
class FeasibilityReport:
    """What the checker found on a path that passed: its extent and the warnings (the first
    sample of each kind: outside the networks' pose box or velocity box)."""

    t0: float
    t1: float
    samples: int
    max_condition: float
    min_reach_margin: float
    warnings: tuple[str, ...] = ()


class FeasibilityChecker:
    """Checks a sampled reference path against the chain's kinematics and the limits.

    ``lengths`` (m, 3), ``bases`` (m, 2), ``elbows`` (m,) of the arms, ``points`` (m, 2) and
    ``angles`` (m,) of the grasps; ``reach_margin`` (m): every wrist must stay at least this far
    inside its arm's reach annulus; ``singular_slowdown``: the condition number of every J_e
    must stay below it; ``limits``: speed and acceleration; ``box`` (lower, upper) and
    ``velocity_box``: the networks' input box (warnings only)."""

    def __init__(self, lengths, bases, elbows, points, angles, reach_margin: float,
                 singular_slowdown: float, limits: Limits, box=None, velocity_box=None):
        self.lengths = np.asarray(lengths, dtype=float)
        self.bases = np.asarray(bases, dtype=float)
        self.elbows = np.asarray(elbows, dtype=float)
        self.points = np.asarray(points, dtype=float)
        self.angles = np.asarray(angles, dtype=float)
        self.reach_margin = float(reach_margin)
        self.singular_slowdown = float(singular_slowdown)
        self.limits = limits
        self.box = None if box is None else (np.asarray(box[0], dtype=float),
                                             np.asarray(box[1], dtype=float))
        self.velocity_box = None if velocity_box is None else np.asarray(velocity_box, float)

    @classmethod
    def of_chain(cls, chain, reach_margin: float, singular_slowdown: float, limits: Limits,
                 box=None, velocity_box=None) -> "FeasibilityChecker":
        """The checker of a :class:`coord_sim.closed_chain.ClosedChain`'s kinematics."""
        return cls(chain.lengths, chain.bases, chain.elbows, chain.obj.points,
                   chain.obj.angles, reach_margin, singular_slowdown, limits, box, velocity_box)

    @staticmethod
    def waypoints(times, poses, vels=None, accs=None, n: int = 3):
        """Validated waypoints: times (k,) finite, positive, strictly increasing; poses (k, n);
        vels and accs None or k entries each None or (n,). ReferenceRejected otherwise."""
        try:
            t = np.asarray(times, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise ReferenceRejected(f"times must be numbers, got {times!r}") from None
        if t.size == 0:
            raise ReferenceRejected("empty trajectory: no waypoint times")
        if not np.isfinite(t).all():
            raise ReferenceRejected(f"non-finite waypoint time in {t.tolist()}")
        if t[0] <= 0.0:
            raise ReferenceRejected(f"the first waypoint time must be after the switch (> 0 s "
                                    f"from now), got {t[0]:.4g} s")
        bad = np.flatnonzero(np.diff(t) <= 0.0)
        if bad.size:
            i = int(bad[0])
            raise ReferenceRejected(f"waypoint times not strictly increasing: {t[i]:.4g} s then "
                                    f"{t[i + 1]:.4g} s (waypoints {i + 1} and {i + 2})")
        try:
            X = np.asarray(poses, dtype=float)
        except (TypeError, ValueError):
            raise ReferenceRejected("poses must be numbers") from None
        if X.shape != (t.size, n):
            raise ReferenceRejected(f"poses: expected shape ({t.size}, {n}) for {t.size} times, "
                                    f"got {X.shape}")
        if not np.isfinite(X).all():
            i = int(np.flatnonzero(~np.isfinite(X).all(axis=1))[0])
            raise ReferenceRejected(f"non-finite pose at waypoint {i + 1}", float(t[i]), X[i])

        def per_point(values, name):
            if values is None:
                return [None] * t.size
            if len(values) != t.size:
                raise ReferenceRejected(f"{name}: expected {t.size} entries, got {len(values)}")
            out = []
            for i, v in enumerate(values):
                if v is None:
                    out.append(None)
                    continue
                a = np.asarray(v, dtype=float)
                if a.shape != (n,) or not np.isfinite(a).all():
                    raise ReferenceRejected(f"{name} of waypoint {i + 1}: expected {n} finite "
                                            f"numbers, got {v!r}")
                out.append(a)
            return out

        return t, X, per_point(vels, "velocities"), per_point(accs, "accelerations")

    def check(self, taus: np.ndarray, path: np.ndarray, what: str = "reference",
              from_state: bool = False) -> FeasibilityReport:
        """Check the path (k, 3, n) sampled at ``taus``: raises ReferenceRejected at the first
        failing sample (non-finite, out of reach, near-singular, too fast), else returns the
        report with the warnings. ``from_state``: the path starts from the reference's current
        state, which may already be beyond the speed limits (e.g. after the limits were
        lowered): then it may stay that fast but not become faster."""
        taus = np.asarray(taus, dtype=float)
        if taus.size == 0:
            raise ReferenceRejected(f"{what}: empty path")
        X, V, A = path[:, 0], path[:, 1], path[:, 2]
        k, m = taus.size, self.lengths.shape[0]
        fails: list[tuple[int, str, int | None]] = []      # (sample, reason, arm)
        finite = np.isfinite(path).all(axis=(1, 2))
        if not finite.all():
            fails.append((int(np.argmin(finite)), f"{what}: non-finite pose, velocity or "
                          "acceleration", None))
        Xf = np.where(finite[:, None], X, 0.0)
        # every arm's wrist inside its reach annulus less the margin, then J_e's condition
        ct, st = np.cos(Xf[:, 2]), np.sin(Xf[:, 2])
        kappa_max, margin_min = 0.0, math.inf
        for i in range(m):
            l1, l2, l3 = self.lengths[i]
            px, py = self.points[i]
            tip = np.stack([Xf[:, 0] + ct * px - st * py, Xf[:, 1] + st * px + ct * py,
                            Xf[:, 2] + self.angles[i]], axis=1)
            wx = tip[:, 0] - l3 * np.cos(tip[:, 2]) - self.bases[i, 0]
            wy = tip[:, 1] - l3 * np.sin(tip[:, 2]) - self.bases[i, 1]
            dist = np.hypot(wx, wy)
            outer, inner = l1 + l2 - self.reach_margin, abs(l1 - l2) + self.reach_margin
            margin = np.minimum(l1 + l2 - dist, dist - abs(l1 - l2))
            margin_min = min(margin_min, float(margin[finite].min(initial=math.inf)))
            out = finite & ((dist > outer) | (dist < inner))
            if out.any():
                j = int(np.argmax(out))
                fails.append((j, f"out of reach: wrist {dist[j]:.4g} m from the base, the arm "
                              f"reaches {abs(l1 - l2):.4g} to {l1 + l2:.4g} m and the margin is "
                              f"{self.reach_margin:.4g} m", i + 1))
            ok = finite & ~out
            if ok.any():
                idx = np.flatnonzero(ok)
                q = inverse_kinematics_3r(np.repeat(self.lengths[i:i + 1], idx.size, 0),
                                          np.repeat(self.bases[i:i + 1], idx.size, 0),
                                          np.full(idx.size, self.elbows[i]), tip[idx])
                kappa = condition_numbers(tip_jacobians(
                    np.repeat(self.lengths[i:i + 1], idx.size, 0), q))[0]
                kappa_max = max(kappa_max, float(kappa.max()))
                near = np.flatnonzero(~(kappa < self.singular_slowdown))
                if near.size:
                    j = int(idx[near[0]])
                    fails.append((j, f"near a singular configuration: condition number of J_e "
                                  f"{kappa[near[0]]:.4g}, not below singular_slowdown "
                                  f"{self.singular_slowdown:.4g}", i + 1))
        limits = self.limits.relaxed(V[0], A[0]) if from_state and finite[0] else self.limits
        ratios = limits.ratios(np.where(finite[:, None], V, 0.0),
                               np.where(finite[:, None], A, 0.0))
        fast = finite & (ratios > 1.0 + LIMIT_TOLERANCE)
        if fast.any():
            j = int(np.argmax(fast))
            fails.append((j, limits.describe(V[j], A[j]) or "too fast", None))
        if fails:
            j, reason, arm = min(fails, key=lambda f: (f[0], f[2] is None))
            raise ReferenceRejected(f"{what} rejected: {reason}", float(taus[j]), X[j], arm)
        warnings = []
        if self.box is not None:
            lo, hi = self.box
            outside = ((X < lo) | (X > hi)).any(axis=1)
            if outside.any():
                j = int(np.argmax(outside))
                warnings.append(f"t = {taus[j]:.4g} s: pose {np.round(X[j], 4).tolist()} outside "
                                f"the networks' input box {lo.tolist()} .. {hi.tolist()}")
        if self.velocity_box is not None:
            outside = (np.abs(V) > self.velocity_box).any(axis=1)
            if outside.any():
                j = int(np.argmax(outside))
                warnings.append(f"t = {taus[j]:.4g} s: velocity {np.round(V[j], 4).tolist()} "
                                f"outside the networks' velocity box +-"
                                f"{self.velocity_box.tolist()}")
        return FeasibilityReport(float(taus[0]), float(taus[-1]), k, kappa_max, margin_min,
                                 tuple(warnings))


def sample_times(t0: float, t1: float, step: float = CHECK_STEP) -> np.ndarray:
    """Sample times over [t0, t1] at most ``step`` apart (bounded counts)."""
    span = max(t1 - t0, 0.0)
    k = int(min(max(math.ceil(span / step) + 1, CHECK_MIN_SAMPLES), CHECK_MAX_SAMPLES))
    return np.linspace(t0, t1, k) if span > 0 else np.full(1, t0)


# --- the generator ------------------------------------------------------------------------
@dataclass(frozen=True)
class ReferenceStatus:
    """What a node reports: the active ``source``; ``tau`` the reference clock asked about;
    ``done``: the trajectory has ended / the target is reached / the hold has stopped (by the
    reference; never for paper); ``blending``: a start or switch blend into paper (or a start
    blend onto a trajectory) is still on; ``end``: reference clock at which the source is done
    (inf for paper); ``target``: the target pose (target source) or None; ``limited``: the plan
    could not keep within the limits (its state already beyond them)."""

    source: str
    tau: float
    done: bool
    blending: bool
    end: float
    target: tuple | None = None
    limited: bool = False
    started: bool = False              # (the controller's) a tracking step since the clock began
    target_reached: bool = False       # (the controller's) done, and the object within tolerance

    def as_dict(self) -> dict:
        return {"source": self.source, "tau": self.tau, "done": self.done,
                "blending": self.blending, "end": self.end,
                "target": None if self.target is None else list(self.target),
                "limited": self.limited, "started": self.started,
                "target_reached": self.target_reached}


class ReferenceGenerator:
    """x_od, x_od', x_od'' as functions of the reference clock tau (see the module).

    ``paper``: the sinusoid of the paper source; ``limits``: the speed and acceleration limits
    of every planned motion; ``checker``: the feasibility checker every trajectory, target and
    paper switch must pass (None: no check); ``source``: 'paper' or 'hold' initially (a hold
    from the first :meth:`start`)."""

    HISTORY = 16                                # entries kept for evaluations before a switch

    def __init__(self, paper: SinusoidTrajectory, limits: Limits = Limits(),
                 checker: FeasibilityChecker | None = None, source: str = "paper",
                 paper_horizon: float | None = None):
        if source not in ("paper", "hold"):
            raise ValueError(f"initial source must be 'paper' or 'hold', got {source!r}")
        self.limits = limits
        self.checker = checker
        self.paper_horizon = paper_horizon
        self.last_report: FeasibilityReport | None = None
        self._initial = (paper, source)
        self.reset()

    # --- state ---------------------------------------------------------------------------
    def reset(self) -> None:
        """Back to the initial source (the paper unblended, or a hold waiting for start)."""
        paper, source = self._initial
        self._paper = paper
        plan = _Plan("paper", -math.inf, paper=paper) if source == "paper" else \
            _Plan("hold", -math.inf, poly=None, paper=None)
        self._entries = [_Entry(-math.inf, plan)]

    @property
    def entries(self) -> tuple:
        """The plan's entries, oldest first: each source switch from its clock on, with its
        plan and blend (the last is active)."""
        return tuple(self._entries)

    @property
    def paper(self) -> SinusoidTrajectory:
        """The sinusoid of the paper source (also while another source is active)."""
        return self._paper

    def _entry(self, tau: float) -> _Entry:
        e = self._entries
        if not tau < e[-1].tau:                     # the usual case (also for NaN tau)
            return e[-1]
        for entry in reversed(e):
            if entry.tau <= tau:
                return entry
        return e[0]

    @property
    def source(self) -> str:
        """The active source (of the latest switch)."""
        return self._entries[-1].plan.kind

    def finite(self) -> bool:
        """The paper sinusoid's numbers are finite (a corrupted array in memory is not)."""
        p = self._paper
        return bool(np.isfinite(np.concatenate([p.offset, p.amplitude, p.omega,
                                                p.phase])).all())

    def at(self, tau: float) -> np.ndarray:
        """(3, n): x_od, x_od', x_od'' at the reference clock tau (NaN for a hold or target
        waiting for :meth:`start`; NaN for a NaN tau)."""
        entry = self._entries[-1]
        if tau < entry.tau:
            entry = self._entry(tau)
        plan, blend = entry.plan, entry.blend
        if plan.poly is not None:
            out = plan.poly.at(tau)
        elif plan.kind == "paper":
            out = _paper_at(plan.paper, tau)
        else:
            return np.full((3, self._paper.offset.size), math.nan)    # waiting for start
        if blend is not None and not tau >= blend.end:
            out += blend.at(tau)
        return out

    def plain_paper(self, tau: float) -> SinusoidTrajectory | None:
        """The paper sinusoid if :meth:`at` is it, unblended, at every clock from ``tau`` on
        (until the next switch), else None."""
        entry = self._entries[-1]
        plan, blend = entry.plan, entry.blend
        if not tau >= entry.tau or plan.poly is not None or plan.kind != "paper" or \
                (blend is not None and not tau >= blend.end):
            return None
        return plan.paper

    def __call__(self, tau: float) -> Reference:
        x = self.at(tau)
        return Reference(x[0], x[1], x[2])

    def sample(self, taus) -> np.ndarray:
        """(k, 3, n) at the increasing times ``taus``, across switches."""
        taus = np.asarray(taus, dtype=float)
        out = np.empty((taus.size, 3, self._paper.offset.size))
        starts = [e.tau for e in self._entries]
        idx = np.searchsorted(starts, taus, side="right") - 1
        for i in np.unique(idx):
            mask = idx == i
            entry = self._entries[max(int(i), 0)]
            if entry.plan.poly is None and entry.plan.kind != "paper":
                out[mask] = math.nan
            else:
                out[mask] = entry.sample(taus[mask])
        return out

    def done(self, tau: float) -> bool:
        """The active trajectory has ended, the target is reached or the hold has stopped, by
        the reference at tau (False for paper)."""
        entry = self._entry(tau)
        blend_on = entry.blend is not None and tau < entry.blend.end
        return entry.plan.kind != "paper" and tau >= entry.plan.end and not blend_on

    def status(self, tau: float) -> ReferenceStatus:
        entry = self._entry(tau)
        plan = entry.plan
        blending = entry.blend is not None and tau < entry.blend.end
        target = None if plan.target is None else tuple(float(v) for v in plan.target)
        end = plan.end if entry.blend is None else max(plan.end, entry.blend.end)
        return ReferenceStatus(plan.kind, float(tau), self.done(tau), blending, end, target,
                               plan.limited)

    # --- switches ------------------------------------------------------------------------
    def _waiting(self, tau: float) -> bool:
        """The active plan waits for :meth:`start` (a hold or target with no state yet)."""
        plan = self._entry(tau).plan
        return plan.kind in ("hold", "target") and plan.poly is None

    def _state(self, tau: float) -> np.ndarray:
        x = self.at(tau)
        if not np.isfinite(x).all():
            raise ReferenceRejected("the reference has no usable state to switch from "
                                    "(not started, or non-finite)", tau)
        return x

    def _commit(self, tau: float, entry: _Entry) -> None:
        kept = [e for e in self._entries if e.tau < tau]
        self._entries = (kept + [entry])[-self.HISTORY:]

    def _check(self, entry: _Entry, t0: float, t1: float, what: str) -> None:
        if self.checker is None:
            return
        probe = copy.copy(self)
        probe._entries = [entry]
        taus = sample_times(t0, t1)
        self.last_report = self.checker.check(taus, probe.sample(taus), what, from_state=True)

    def _paper_window(self) -> float:
        """How far ahead a paper switch is checked: ``paper_horizon``, else the sinusoid's
        longest period (10 s if it does not move), at most 60 s."""
        if self.paper_horizon is not None:
            return self.paper_horizon
        w = np.abs(self._paper.omega)[np.abs(self._paper.amplitude) > 0]
        w = w[w > 0]
        return min(2 * math.pi / w.min(), 60.0) if w.size else 10.0

    def _blend_into(self, tau: float, plan: _Plan, state: np.ndarray) -> _Poly | None:
        """The offset blend from ``state`` (3, n) at tau onto ``plan``: None if they agree."""
        base = plan.at(tau)
        d0 = state - base
        if not np.any(d0):
            return None
        zero = np.zeros(d0.shape[1])

        def make(T):
            return _quintic(T, d0[0], d0[1], d0[2], zero, zero, zero)

        T, _ = _shortest(make, self.limits, lambda s: plan.sample(tau + s))
        return _Poly(np.array([tau, tau + T]), make(T))

    def replace_paper(self, paper: SinusoidTrajectory) -> None:
        """Replace the sinusoid before the reference has started (no blend: nothing has been
        followed yet)."""
        self._paper = paper
        self._initial = (paper, self._initial[1])
        self._entries = [replace(e, plan=_Plan("paper", e.plan.tau0, paper=paper))
                         if e.plan.kind == "paper" else e for e in self._entries]

    def use_paper(self, tau: float, paper: SinusoidTrajectory | None = None) -> None:
        """Switch to the paper sinusoid (``paper`` replaces it if given) at tau, blended from
        the reference's state; checked over the blend and the window after it. ``paper`` given
        while another source is active only replaces the stored sinusoid."""
        new = paper if paper is not None else self._paper
        if paper is not None and self.source != "paper":
            self._paper = new
            self._initial = (new, self._initial[1])
            return
        plan = _Plan("paper", tau, paper=new)
        if self._waiting(tau):                                   # not started yet
            self._paper = new
            self._initial = (new, self._initial[1])
            self._commit(tau, _Entry(tau, plan))
            return
        entry = _Entry(tau, plan, self._blend_into(tau, plan, self._state(tau)))
        t1 = (entry.blend.end if entry.blend is not None else tau) + self._paper_window()
        self._check(entry, tau, t1, "paper trajectory")
        self._paper = new
        self._initial = (new, self._initial[1])
        self._commit(tau, entry)

    def set_trajectory(self, tau: float, times, poses, vels=None, accs=None) -> None:
        """Follow waypoints from tau: ``times`` (s after tau, increasing, > 0), ``poses`` (k, n),
        optional ``vels`` / ``accs`` (k entries, each None or (n,)). Interpolated from the
        reference state at tau, C2: with velocities and accelerations at every waypoint by
        quintic Hermite pieces (``BPoly.from_derivatives``), with velocities only by the same
        with accelerations from a cubic spline through the velocities, with positions only
        (a velocity/acceleration allowed at the last waypoint) by a quintic spline
        (``make_interp_spline(k=5)``) whose end conditions are the start state and the end
        state (at rest unless given). A last waypoint not at rest is followed by a stop within
        the limits. Checked first; ReferenceRejected leaves the reference untouched."""
        n = self._paper.offset.size
        t, X, V, A = FeasibilityChecker.waypoints(times, poses, vels, accs, n)
        s0 = self._state(tau)
        T = np.concatenate([[0.0], t])
        P = np.vstack([s0[0], X])
        inner_v = [v is not None for v in V[:-1]]
        inner_a = [a is not None for a in A[:-1]]
        v_end = V[-1] if V[-1] is not None else np.zeros(n)
        a_end = A[-1] if A[-1] is not None else np.zeros(n)
        if all(inner_v):
            if all(inner_a):
                acc = [s0[2]] + A[:-1] + [a_end]
            else:
                if any(inner_a):
                    raise ReferenceRejected("accelerations at some waypoints but not all: give "
                                            "them at every waypoint or none")
                vel_pts = np.vstack([s0[1]] + V[:-1] + [v_end])
                cs = CubicSpline(T, vel_pts, bc_type=((1, s0[2]), (1, a_end)))
                acc = list(cs(T, 1))
            vel = [s0[1]] + V[:-1] + [v_end]
            coeffs = []
            for j in range(n):
                bp = BPoly.from_derivatives(T, [[P[i, j], vel[i][j], acc[i][j]]
                                                for i in range(T.size)])
                coeffs.append(PPoly.from_bernstein_basis(bp).c)
            c = np.stack(coeffs, axis=2)
            breaks = T
        else:
            if any(inner_v) or any(inner_a):
                raise ReferenceRejected("velocities or accelerations at some waypoints but not "
                                        "all: give them at every waypoint, or only at the last")
            spline = make_interp_spline(T, P, k=5, bc_type=([(1, s0[1]), (2, s0[2])],
                                                            [(1, v_end), (2, a_end)]))
            pieces = [PPoly.from_spline(BSpline(spline.t, spline.c[:, j], spline.k))
                      for j in range(n)]
            x = pieces[0].x
            keep = np.flatnonzero(np.diff(x) > 0)
            breaks = np.concatenate([x[keep], [x[keep[-1] + 1]]])
            c = np.stack([p.c[:, keep] for p in pieces], axis=2)
        c = np.concatenate([np.zeros((max(6 - c.shape[0], 0),) + c.shape[1:]), c])
        breaks = breaks + tau
        if np.any(v_end) or np.any(a_end):          # a stop after the last waypoint
            stop, _ = _stop_poly(breaks[-1], P[-1], v_end, a_end, self.limits)
            c = np.concatenate([c, _coeffs_of(stop)], axis=1)
            breaks = np.concatenate([breaks, stop.breaks[1:]])
        plan = _Plan("trajectory", tau, poly=_Poly(breaks, c))
        entry = _Entry(tau, plan)
        self._check(entry, tau, plan.end, "trajectory")
        self._commit(tau, entry)

    def _target_plan(self, tau: float, state: np.ndarray, pose: np.ndarray) -> _Plan:
        x0, v0, a0 = state
        zero = np.zeros_like(x0)
        if not (np.any(pose - x0) or np.any(v0) or np.any(a0)):
            return _Plan("target", tau, poly=_rest(tau, pose), target=pose)

        def make(T):
            return _quintic(T, x0, v0, a0, pose, zero, zero)

        T, limited = _shortest(make, self.limits)
        if limited and (np.any(v0) or np.any(a0)):
            # no single quintic from this state keeps within the limits (a start with a large
            # acceleration): stop first, then the quintic from rest (C2 at the junction)
            stop, stop_limited = _stop_poly(tau, x0, v0, a0, self.limits)
            xs = stop.at(stop.end)[0]

            def rest(T):
                return _quintic(T, xs, zero, zero, pose, zero, zero)

            Tq, rest_limited = _shortest(rest, self.limits)
            return _Plan("target", tau, poly=_Poly(
                np.concatenate([stop.breaks, [stop.end + Tq]]),
                np.concatenate([_coeffs_of(stop), rest(Tq)], axis=1)),
                target=pose, limited=stop_limited or rest_limited)
        return _Plan("target", tau, poly=_Poly(np.array([tau, tau + T]), make(T)),
                     target=pose, limited=limited)

    def set_target(self, tau: float, pose) -> None:
        """Reach ``pose`` (n,) from the reference's state at tau: one quintic per axis with the
        shortest common duration within the limits. Checked first; ReferenceRejected leaves
        the reference untouched."""
        n = self._paper.offset.size
        try:
            p = np.asarray(pose, dtype=float)
        except (TypeError, ValueError):
            raise ReferenceRejected(f"target pose must be {n} numbers, got {pose!r}") from None
        if p.shape != (n,) or not np.isfinite(p).all():
            raise ReferenceRejected(f"target pose must be {n} finite numbers, got {pose!r}")
        if self._waiting(tau):
            # not started: the target is planned from the state start() takes over from;
            # now only the pose itself is checked
            entry = _Entry(tau, _Plan("target", tau, target=p))
            if self.checker is not None:
                self.last_report = self.checker.check(
                    np.array([tau]), np.stack([p, np.zeros(n), np.zeros(n)])[None], "target")
            self._commit(tau, entry)
            return
        plan = self._target_plan(tau, self._state(tau), p)
        entry = _Entry(tau, plan)
        self._check(entry, tau, plan.end, "target")
        self._commit(tau, entry)

    def _hold_plan(self, tau: float, state: np.ndarray) -> _Plan:
        x0, v0, a0 = state
        if not (np.any(v0) or np.any(a0)):
            return _Plan("hold", tau, poly=_rest(tau, x0))
        poly, limited = _stop_poly(tau, x0, v0, a0, self.limits)
        return _Plan("hold", tau, poly=poly, limited=limited)

    def hold(self, tau: float) -> None:
        """Stop the reference where it is at tau, within the limits (never refused)."""
        if self._waiting(tau):                        # a hold from where start() takes over
            self._commit(tau, _Entry(tau, _Plan("hold", tau)))
            return
        self._commit(tau, _Entry(tau, self._hold_plan(tau, self._state(tau))))

    def start(self, tau: float, x, dx) -> None:
        """Take over from a measured state at tau: the reference begins at pose ``x`` with
        velocity ``dx`` (acceleration 0) and blends into the active source (paper, trajectory:
        an offset blend within the limits; target: the target re-planned from there; hold:
        a stop from there). Not checked (the object is where it is). Calling it again at the
        same tau replaces the first call."""
        x, dx = np.asarray(x, dtype=float), np.asarray(dx, dtype=float)
        state = np.stack([x, dx, np.zeros_like(x)])
        base = self._entry(tau).plan       # (a start at this tau kept its source's plan)
        if base.kind == "target":
            entry = _Entry(tau, self._target_plan(tau, state, base.target))
        elif base.kind == "hold":
            entry = _Entry(tau, self._hold_plan(tau, state))
        else:
            entry = _Entry(tau, base, self._blend_into(tau, base, state))
        self._commit(tau, entry)

    def shift(self, delta: float) -> None:
        """Move every planned (non-paper) motion by ``delta`` in tau (the clock began again):
        a trajectory or target continues where it was; the paper source restarts unblended."""
        if self.source == "paper":
            self._entries = [_Entry(-math.inf, _Plan("paper", -math.inf, paper=self._paper))]
            return
        entry = self._entries[-1]
        plan = copy.copy(entry.plan)
        if plan.poly is not None:
            plan.poly = _Poly(plan.poly.breaks + delta, _coeffs_of(plan.poly))
        plan.tau0 += delta
        self._entries = [_Entry(entry.tau + delta, plan)]


def _coeffs_of(poly: _Poly) -> np.ndarray:
    """The power-basis coefficients (k + 1, m, n) a _Poly was built from."""
    n = poly.n
    return poly._M[:, :, :n].transpose(1, 0, 2).copy()


# --- reference sequences (offline runs) ------------------------------------------------------
@dataclass(frozen=True)
class ReferenceItem:
    """One switch of a reference sequence: at run time ``at`` (s), ``kind`` 'trajectory'
    (``args`` = times, poses, vels, accs), 'target' (``args`` = (pose,)), 'hold' or 'paper'."""

    at: float
    kind: str
    args: tuple = ()

    def apply(self, target, tau: float | None = None) -> None:
        """Apply to a :class:`ReferenceGenerator` at clock ``tau``, or (``tau`` None) to a
        controller at its own clock (``set_trajectory``, ``set_target``, ``hold_reference``,
        ``use_paper``)."""
        if tau is None:
            {"trajectory": target.set_trajectory, "target": target.set_target,
             "hold": target.hold_reference, "paper": target.use_paper}[self.kind](*self.args)
        else:
            {"trajectory": target.set_trajectory, "target": target.set_target,
             "hold": target.hold, "paper": target.use_paper}[self.kind](tau, *self.args)


def parse_sequence(data) -> tuple[list[ReferenceItem], float | None]:
    """Items and the run length of a reference sequence (docs/reference.md): a list of items,
    or a mapping with ``items`` and optionally ``duration`` (s). Each item has ``at`` (s of the
    run) and one of ``trajectory: {times, poses, velocities?, accelerations?}`` (times in s
    after ``at``), ``target: [x, y, theta]``, ``hold: true``, ``paper: true``. ValueError
    naming the item on anything else."""
    duration = None
    if isinstance(data, dict):
        unknown = sorted(set(data) - {"items", "duration"})
        if unknown:
            raise ValueError(f"reference sequence: unknown keys {unknown} (items, duration)")
        duration = data.get("duration")
        if duration is not None and not (isinstance(duration, (int, float))
                                         and math.isfinite(duration) and duration > 0):
            raise ValueError(f"reference sequence: duration must be a positive number, got "
                             f"{duration!r}")
        data = data.get("items")
    if not isinstance(data, list) or not data:
        raise ValueError("reference sequence: expected a non-empty list of items")
    items = []
    for i, item in enumerate(data, 1):
        if not isinstance(item, dict) or "at" not in item:
            raise ValueError(f"reference item {i}: expected a mapping with 'at', got {item!r}")
        at = item["at"]
        if not isinstance(at, (int, float)) or not math.isfinite(at) or at < 0:
            raise ValueError(f"reference item {i}: 'at' must be a time >= 0 s, got {at!r}")
        kinds = [k for k in ("trajectory", "target", "hold", "paper") if k in item]
        extra = sorted(set(item) - {"at", "trajectory", "target", "hold", "paper"})
        if len(kinds) != 1 or extra:
            raise ValueError(f"reference item {i}: expected 'at' and exactly one of "
                             f"trajectory, target, hold, paper; got {sorted(item)}")
        kind = kinds[0]
        if kind == "trajectory":
            spec = item["trajectory"]
            if not isinstance(spec, dict) or "times" not in spec or "poses" not in spec:
                raise ValueError(f"reference item {i}: trajectory needs 'times' and 'poses'")
            extra = sorted(set(spec) - {"times", "poses", "velocities", "accelerations"})
            if extra:
                raise ValueError(f"reference item {i}: unknown trajectory keys {extra}")
            args = (spec["times"], spec["poses"], spec.get("velocities"),
                    spec.get("accelerations"))
        elif kind == "target":
            args = (item["target"],)
        else:
            if item[kind] is not True:
                raise ValueError(f"reference item {i}: write '{kind}: true'")
            args = ()
        items.append(ReferenceItem(float(at), kind, args))
    return sorted(items, key=lambda it: it.at), duration


def load_sequence(path) -> tuple[list[ReferenceItem], float | None]:
    """:func:`parse_sequence` of a YAML file."""
    import yaml

    with open(path) as f:
        return parse_sequence(yaml.safe_load(f))
