"""Estimates of the object-space model D^_M, C^_M, G^_M used by the motion law (34).

* :class:`NetworkEstimator`: the RBF networks of eqs (29)-(31), adapted by (35)-(37);
* :class:`ModelEstimator`: the analytic model of a closed chain (exact or nominal parameters),
  or only its gravity term (the PD-plus-gravity baseline); it does not adapt.

Robust adaptation (:class:`Robustness`, parameter ``adaptation_robustness``): the paper's laws
(35)-(37) integrate every correlation of r_o with the activations, so measurement noise and
disturbances the networks cannot represent make the weights drift. The classical remedies,
each with ``theta0`` the initial weights (the fit to the nominal model, or zero) and
``Gamma xi r`` the paper's rate of one weight:

* ``sigma``: leakage ``theta' = Gamma xi r - sigma (theta - theta0)`` (sigma in 1/s);
* ``e_modification``: ``theta' = Gamma xi r - nu |r_o| (theta - theta0)`` (nu =
  ``e_modification_gain``), a leak that vanishes with the tracking error;
* ``projection``: after each Euler step, each family's deviation ``theta_F - theta0_F`` is
  scaled back onto the ball of radius ``weight_bound`` (Frobenius norm, one radius per
  family D, C, G): a radius around the initial weights, not a bound on ``|theta_F|``, so the
  prior knowledge in theta0 is kept whatever its norm (~4000 for the Section 5 fit). Scaling
  onto a ball is the projection onto a convex set, so it never moves the weights away from
  any true weights inside the ball (the Lyapunov argument survives);
* ``dead_zone``: no adaptation while ``|r_o| < dead_zone`` (Euclidean norm).
"""
from __future__ import annotations

import math
import threading
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from coord_nn_control import law
from coord_nn_control.rbf import FitReport, RBFFamily, box_samples, fit_weights
from coord_sim import kernels
from coord_sim.arm import PaperArm, PhysicalArm, tip_jacobians, wrap_angle
from coord_sim.closed_chain import ClosedChain
from coord_sim.rigid_object import RigidObject
from msg_config.schema import ParamSet


@dataclass(frozen=True)
class Weights:
    """Network weights: D (n, n, N_D), C (n, n, N_C), G (n, N_G)."""

    D: np.ndarray
    C: np.ndarray
    G: np.ndarray

    def axpy(self, a: float, rates: "Weights") -> "Weights":
        """``self + a * rates`` (one Euler step of the adaptive laws)."""
        return Weights(self.D + a * rates.D, self.C + a * rates.C, self.G + a * rates.G)

    def norm(self) -> float:
        """Frobenius norm of all weights together."""
        return math.sqrt(sum(float(np.dot(v, v)) for v in (self.D.ravel(), self.C.ravel(),
                                                            self.G.ravel())))

    def flat(self) -> np.ndarray:
        return np.concatenate([self.D.ravel(), self.C.ravel(), self.G.ravel()])

    def unflat(self, v: np.ndarray) -> "Weights":
        """Weights of this layout from a flat vector."""
        a, b = self.D.size, self.D.size + self.C.size
        return Weights(v[:a].reshape(self.D.shape), v[a:b].reshape(self.C.shape),
                       v[b:].reshape(self.G.shape))


#: Values of the parameter ``adaptation_robustness``.
ROBUSTNESS = ("none", "sigma", "e_modification", "projection", "dead_zone")


@dataclass(frozen=True)
class Robustness:
    """Which remedy against weight drift (see the module docstring) and its constants."""

    kind: str = "none"
    sigma: float = 0.0
    e_gain: float = 0.0
    bound: tuple[float, float, float] = (math.inf, math.inf, math.inf)
    dead_zone: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in ROBUSTNESS:
            raise ValueError(f"adaptation_robustness: {self.kind!r} is not one of "
                             f"{list(ROBUSTNESS)}")

    def finite(self) -> bool:
        """The constants the chosen remedy uses are finite (a bound may be inf)."""
        return all(math.isfinite(v) for v in (self.sigma, self.e_gain, self.dead_zone)) \
            and not any(math.isnan(b) for b in self.bound)


@dataclass(frozen=True)
class Estimate:
    """D^_M, C^_M, G^_M at one state, with the activations the adaptive laws reuse."""

    D: np.ndarray
    C: np.ndarray
    G: np.ndarray
    xi: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None


class NetworkEstimator:
    """RBF networks for every element of D_M, C_M, G_M (eqs 22-24, 29-31).

    Inputs are ``x_o`` and ``(x_o, x_o')``, or with ``joint_inputs`` the reference arm's
    ``q_i`` and ``(q_i, q_i')`` (Remark 4.1).
    """

    adaptive = True

    def __init__(self, fam_D: RBFFamily, fam_C: RBFFamily, fam_G: RBFFamily,
                 initial: Weights, joint_inputs: bool = False):
        self.families = (fam_D, fam_C, fam_G)
        self.initial = initial
        self.joint_inputs = joint_inputs
        # D and G networks with the same centres share their activations
        self.shared_xi = (fam_D.variance, fam_D.convention) == (fam_G.variance, fam_G.convention) \
            and np.array_equal(fam_D.centres, fam_G.centres)

    def estimate(self, x, dx, q_ref, dq_ref, weights: Weights) -> Estimate:
        """Eqs (29)-(31) at checked float inputs: one activation vector per family and one
        ``theta . xi`` per element (the GL product of eq 4), by :mod:`coord_nn_control.law`."""
        fam_D, fam_C, fam_G = self.families
        z, dz = (q_ref, dq_ref) if self.joint_inputs else (x, dx)
        xi_D = fam_D.xi(z)
        xi_C = fam_C.xi(np.concatenate((z, dz)))
        xi_G = xi_D if self.shared_xi else fam_G.xi(z)
        n = weights.G.shape[0]
        D, C, G = np.empty((n, n)), np.empty((n, n)), np.empty(n)
        law.gl_matrix(weights.D, xi_D, D)
        law.gl_matrix(weights.C, xi_C, C)
        law.matvec(weights.G, xi_G, G)
        return Estimate(D, C, G, (xi_D, xi_C, xi_G))

    def rates(self, est: Estimate, r, xr1, xr2, gammas) -> Weights:
        """Adaptive laws (35)-(37): ``theta_Dkj' = Gamma_D xi_D x_or''_j r_k``,
        ``theta_Ckj' = Gamma_C xi_C x_or'_j r_k``, ``theta_Gk' = Gamma_G xi_G r_k``."""
        (xi_D, xi_C, xi_G), (g_D, g_C, g_G) = est.xi, gammas
        n = r.shape[0]
        D, C = np.empty((n, n, xi_D.size)), np.empty((n, n, xi_C.size))
        G = np.empty((n, xi_G.size))
        law.weight_rates_matrix(g_D, r, xr2, xi_D, D)
        law.weight_rates_matrix(g_C, r, xr1, xi_C, C)
        law.weight_rates_vector(g_G, r, xi_G, G)
        return Weights(D, C, G)

    def robust_rates(self, rates: Weights, r: np.ndarray, weights: Weights,
                     rob: Robustness) -> Weights | None:
        """The paper's ``rates`` with the leakage of ``sigma`` / ``e_modification``
        (:func:`coord_nn_control.law.leak`); None in the dead zone (no update).
        ``projection`` acts in :meth:`advance` instead."""
        if rob.kind == "dead_zone":
            return None if float(np.linalg.norm(r)) < rob.dead_zone else rates
        if rob.kind == "sigma":
            rate = rob.sigma
        elif rob.kind == "e_modification":
            rate = rob.e_gain * float(np.linalg.norm(r))
        else:
            return rates
        out = []
        for v, w, w0 in zip(_families(rates), _families(weights), _families(self.initial)):
            v = v.copy()
            law.leak(w.ravel(), w0.ravel(), rate, v.ravel())
            out.append(v)
        return Weights(*out)

    def advance(self, weights: Weights, dt: float, rates: Weights,
                rob: Robustness) -> tuple[Weights, bool]:
        """One Euler step of the adaptive laws and, with ``projection``, each family's
        deviation from the initial weights scaled back to ``weight_bound``
        (:func:`coord_nn_control.law.project`); returns the new weights and whether the
        projection acted."""
        new = weights.axpy(dt, rates)
        if rob.kind != "projection":
            return new, False
        acted = False
        for w, w0, bound in zip(_families(new), _families(self.initial), rob.bound):
            acted |= law.project(w.ravel(), np.ascontiguousarray(w0).ravel(), bound)
        return new, acted


def _families(w: Weights) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return w.D, w.C, w.G


class ModelEstimator:
    """The analytic D_M, C_M, G_M of ``chain`` (eqs 18-20); ``gravity_only`` keeps G_M alone.

    ``joint_positions`` (inverse kinematics, x_o -> q (m, n)) is for chains whose state needs
    the joint angles (:class:`coord_sim.spatial.pinocchio_chain.PinocchioChain`); the planar
    chain finds them itself."""

    adaptive = False
    initial = None

    def __init__(self, chain: ClosedChain, gravity_only: bool = False, joint_positions=None):
        self.chain, self.gravity_only = chain, gravity_only
        self.joint_positions = joint_positions

    def estimate(self, x, dx, q_ref, dq_ref, weights=None) -> Estimate:
        state = self.chain.state(x, dx) if self.joint_positions is None else \
            self.chain.state(x, dx, self.joint_positions(x))
        model = self.chain.model(state)
        if self.gravity_only:
            zero = np.zeros_like(model.D_M)
            return Estimate(zero, zero, model.G_M)
        return Estimate(model.D_M, model.C_M, model.G_M)


def input_boxes(p: ParamSet, chain: ClosedChain, samples: int = 2000):
    """Input boxes (lower, upper) of the D/G inputs and the C inputs.

    Object inputs: ``box_lower..box_upper`` and ``+-velocity_box``. Joint inputs (Remark 4.1):
    the range of the reference arm's ``q, q'`` over the object box, from inverse kinematics.
    """
    lo, hi = np.asarray(p.box_lower), np.asarray(p.box_upper)
    vel = np.asarray(p.velocity_box)
    if p.network_input == "object":
        return (lo, hi), (np.concatenate([lo, -vel]), np.concatenate([hi, vel]))
    q, dq = joint_samples(chain, p.reference_arm - 1,
                          box_samples(np.concatenate([lo, -vel]), np.concatenate([hi, vel]),
                                      samples, seed=p.centre_seed + 1))
    z = np.hstack([q, dq])
    return (q.min(axis=0), q.max(axis=0)), (z.min(axis=0), z.max(axis=0))


def _values(*values) -> tuple:
    """Exact, hashable images of numbers, arrays and strings (bit patterns and shapes)."""
    out = []
    for v in values:
        if isinstance(v, str):
            out.append(v)
        else:
            a = np.ascontiguousarray(v, dtype=float)
            out.append((a.shape, a.tobytes()))
    return tuple(out)


def chain_key(chain: ClosedChain) -> tuple | None:
    """Every value the kinematics and model of ``chain`` depend on, as a hashable key; None
    unless the chain, its arms and its object are the known classes (nothing is memoised)."""
    if type(chain) is not ClosedChain or type(chain.obj) is not RigidObject:
        return None
    arms = []
    for arm in chain.arms:
        if type(arm) is PaperArm:
            own = _values(arm.P, arm._p, arm._pg, arm.coriolis)
        elif type(arm) is PhysicalArm:
            own = _values(arm.masses, arm.coms, arm.inertias, arm.gravity, arm._lever)
        else:
            return None
        arms.append((type(arm).__name__, own, _values(arm.lengths, arm.base, arm.elbow)))
    o = chain.obj
    return tuple(arms), _values(o.mass, o.inertia, o.gravity, o.points, o.angles,
                                chain.min_singular_value)


#: Memo of the model evaluations of the weight fit (joint samples and targets), keyed by the
#: values they depend on (:func:`chain_key`, the sample points); read-only arrays, handed out
#: as copies; the least recently used entries are dropped beyond ``_MEMO_SIZE``.
_MEMO: OrderedDict = OrderedDict()
_MEMO_SIZE = 256
_MEMO_LOCK = threading.Lock()


def _memoised(key, compute) -> tuple[np.ndarray, ...]:
    """``compute()`` (a tuple of arrays), memoised under ``key`` (None: not memoised)."""
    if key is None:
        return compute()
    with _MEMO_LOCK:
        hit = _MEMO.get(key)
        if hit is not None:
            _MEMO.move_to_end(key)
    if hit is None:
        hit = tuple(np.array(a, dtype=float) for a in compute())
        for a in hit:
            a.flags.writeable = False
        with _MEMO_LOCK:
            _MEMO[key] = hit
            while len(_MEMO) > _MEMO_SIZE:
                _MEMO.popitem(last=False)
    return tuple(a.copy() for a in hit)


def _points_key(chain: ClosedChain, *parts, z: np.ndarray) -> tuple | None:
    key = chain_key(chain)
    return None if key is None else (key, parts, _values(z))


def joint_samples(chain: ClosedChain, arm: int, z: np.ndarray):
    """Joint states ``q, q'`` of ``arm`` at object states ``z = [x_o, x_o']`` (S, 6)."""
    z = np.asarray(z, dtype=float)

    def compute():
        q, dq = chain_models(chain, z)[:2]
        return q[:, arm], dq[:, arm]

    return _memoised(_points_key(chain, "joints", int(arm), z=z), compute)


def object_states_from_arm(chain: ClosedChain, arm: int, q: np.ndarray,
                           dq: np.ndarray) -> np.ndarray:
    """Object states ``[x_o, x_o']`` (S, 6) from arm ``arm``'s joint states ``q, q'`` (S, 3)
    alone (Remark 4.1): :meth:`coord_sim.closed_chain.ClosedChain.object_state_from_arm` for a
    batch (forward kinematics of the tip, ``x_o' = J_oi^-1 J_ei q_i'`` from eq 13)."""
    reference = chain.arms[arm]
    phi = np.cumsum(q, axis=1)
    theta = wrap_angle(phi[:, -1] - chain.obj.angles[arm])
    c, s = np.cos(theta), np.sin(theta)
    rx, ry = chain.obj.points[arm]
    lever = np.stack([c * rx - s * ry, s * rx + c * ry], axis=1)
    base, lengths = reference.base, reference.lengths
    x_o = np.stack([base[0] + np.cos(phi) @ lengths - lever[:, 0],
                    base[1] + np.sin(phi) @ lengths - lever[:, 1], theta], axis=1)
    J_e = tip_jacobians(np.tile(lengths, (q.shape[0], 1)), q)
    J_o = np.tile(np.eye(3), (q.shape[0], 1, 1))              # J_oi of eq (12)
    J_o[:, 0, 2], J_o[:, 1, 2] = -lever[:, 1], lever[:, 0]
    dx_o = np.linalg.solve(J_o, J_e @ dq[..., None])[..., 0]
    return np.hstack([x_o, dx_o])


def chain_models(chain: ClosedChain, z: np.ndarray) -> tuple[np.ndarray, ...]:
    """Joint states ``q, q'`` (S, m, 3) and the object-space model ``D_M, C_M`` (S, 3, 3),
    ``G_M`` (S, 3) (eqs 14, 18-20) of ``chain`` at the object states ``z = [x_o, x_o']``
    (S, 6): the compiled chain (:func:`coord_sim.kernels.sampled`, equal to ``state`` and
    ``model`` to rounding) at every point it evaluates, ``state`` and ``model`` at the others
    (all of them for a chain without a compiled form). Raises what ``state`` raises at the
    first unreachable or singular point."""
    S, m = z.shape[0], chain.m
    q, dq = np.empty((S, m, 3)), np.empty((S, m, 3))
    D, C, G = np.empty((S, 3, 3)), np.empty((S, 3, 3)), np.empty((S, 3))
    args = chain.kernel_parameters
    tau = np.zeros((m, 3))
    vectors, arms = np.empty((4, 3)), np.empty((5, m, 3))
    mats, model = np.empty((6, m, 3, 3)), np.empty((2, 3, 3))
    for k, y in enumerate(np.ascontiguousarray(z, dtype=float)):
        if args is not None and kernels.sampled(*args, y, tau, vectors, arms, mats,
                                                model) == kernels.OK:
            q[k], dq[k], D[k], C[k], G[k] = arms[0], arms[1], model[0], model[1], vectors[3]
        else:
            s = chain.state(y[:3], y[3:])
            M = chain.model(s)
            q[k], dq[k], D[k], C[k], G[k] = s.q, s.dq, M.D_M, M.C_M, M.G_M
    return q, dq, D, C, G


def build_families(p: ParamSet, boxes):
    """The D, C and G families of the parameters ``p`` over ``boxes`` (see input_boxes)."""
    (lo3, hi3), (lo6, hi6) = boxes
    common = dict(variance=p.variance, convention=p.variance_convention, seed=p.centre_seed)
    n = lo3.size
    return (RBFFamily.from_box(lo3, hi3, p.nodes_D, (n, n), layout=p.layout_D, **common),
            RBFFamily.from_box(lo6, hi6, p.nodes_C, (n, n), layout=p.layout_C, **common),
            RBFFamily.from_box(lo3, hi3, p.nodes_G, n, layout=p.layout_G, **common))


def fit_to_model(families, chain: ClosedChain, p: ParamSet) -> tuple[Weights, dict]:
    """Least-squares weights of every network to the model of ``chain`` and the fit report
    per family (D, C, G).

    Training and validation states are drawn in the object box (``box_lower..box_upper``,
    ``+-velocity_box``) and mapped to the networks' inputs, so joint inputs (Remark 4.1) are
    fitted only where the closed chain can be.
    """
    arm = p.reference_arm - 1
    lo = np.concatenate([p.box_lower, -np.asarray(p.velocity_box)])
    hi = np.concatenate([p.box_upper, p.velocity_box])

    def to_inputs(z):
        if p.network_input == "object":
            return z
        q, dq = joint_samples(chain, arm, z)
        return np.hstack([q, dq])

    def models(z):
        if z.shape[1] == 3:
            z = np.hstack([z, np.zeros_like(z)])
        if p.network_input == "joints":
            z = object_states_from_arm(chain, arm, z[:, :3], z[:, 3:])
        return dict(zip(("D_M", "C_M", "G_M"), chain_models(chain, z)[2:]))

    def memoised_target(name):
        def evaluate(z):
            z = np.asarray(z, dtype=float)
            key = _points_key(chain, "target", name, p.network_input, arm, z=z)
            return _memoised(key, lambda: (models(z)[name],))[0]
        return evaluate

    targets = tuple(memoised_target(name) for name in ("D_M", "C_M", "G_M"))
    weights, reports = [], {}
    for k, (key, fam, target) in enumerate(zip("DCG", families, targets)):
        train = to_inputs(box_samples(lo, hi, p.fit_samples, seed=p.centre_seed + 2 + k))
        check = to_inputs(box_samples(lo, hi, max(p.fit_samples // 2, 1),
                                      seed=p.centre_seed + 10 + k, method="halton"))
        d = fam.dim
        w, reports[key] = fit_weights(fam, target, train[:, :d], p.fit_ridge,
                                      validation=check[:, :d])
        weights.append(w)
    return Weights(*weights), reports


def fit_summary(reports: dict[str, FitReport]) -> dict[str, dict[str, float]]:
    """The fit errors per family as plain numbers (for summaries and logs)."""
    return {k: {"val_rms": r.val_rms, "val_max_abs": r.val_max_abs,
                "val_rel_rms": r.val_rel_rms, "gram_condition": r.gram_condition}
            for k, r in reports.items()}
