"""The adaptive neural-network coordinated controller of Section 4, one measurement at a time.

Per control step (period dt, torque held over the step):

1. object state ``x_o, x_o'``: measured, or from one arm's joints (Remark 4.1);
2. reference signals (25)-(28): ``e_o = x_od - x_o``, ``x_or' = x_od' + Lambda e_o``,
   ``r_o = x_or' - x_o'``, ``x_or'' = x_od'' + Lambda e_o'``;
3. motion law (34): ``u_M = D^_M x_or'' + C^_M x_or' + G^_M + K_D r_o + k_s sgn(r_o)``;
4. internal force (33): ``F_Ic = F_Id + K_I e_I``, ``e_I = F_Id - F_I`` with the measured
   ``F_I = (I - (J_o^T)^+ J_o^T) F_e`` (9), or the sampled-data ``filtered`` law;
5. torque (32): ``tau = J_e^T ((J_o^T)^+ u_M + F_Ic)``;
6. adaptation (35)-(37), one Euler step of length dt.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from coord_nn_control.estimators import (Estimate, ModelEstimator, NetworkEstimator, Weights,
                                         build_families, fit_summary, fit_to_model, input_boxes)
from coord_nn_control.trajectory import Reference, SinusoidTrajectory
from coord_sim.arm import tip_jacobians
from coord_sim.closed_chain import ClosedChain
from coord_sim.errors import CoordSimError, finite_array
from coord_sim.params import build_chain, sim_params
from msg_config.schema import ParamSet

#: Gains and switches that may change while the controller runs (the rest may not).
RUNTIME_GAINS = ("K_D", "Lambda", "k_s", "boundary_layer", "K_I", "internal_force_law",
                 "adapt", "gamma_D", "gamma_C", "gamma_G", "desired_internal_force",
                 "trajectory_offset", "trajectory_amplitude", "trajectory_omega",
                 "trajectory_phase", "object_state_source")


class ControllerInputError(CoordSimError, ValueError):
    """A measurement is malformed or non-finite; no torque is computed from it."""


@dataclass(frozen=True)
class Measurement:
    """What the controller sees at one instant: joint states (m, n) of every arm, the wrist
    wrenches F_e (m, n) measured under the torque held over the last step, and optionally
    the object state (n,)."""

    t: float
    q: np.ndarray
    dq: np.ndarray
    F_e: np.ndarray
    x_o: np.ndarray | None = None
    dx_o: np.ndarray | None = None


@dataclass(frozen=True)
class ControlOutput:
    """Torque command (m, n) and everything a user monitors at that step."""

    tau: np.ndarray
    u_M: np.ndarray
    F_Ic: np.ndarray
    x_o: np.ndarray
    dx_o: np.ndarray
    ref: Reference
    e_o: np.ndarray
    de_o: np.ndarray
    r_o: np.ndarray
    F_I: np.ndarray
    e_I: np.ndarray
    estimate: Estimate


@dataclass(frozen=True)
class Gains:
    """Diagonal gains as arrays; ``K_I`` has one entry per internal-force component (mn)."""

    K_D: np.ndarray
    Lambda: np.ndarray
    k_s: float
    boundary_layer: float
    K_I: np.ndarray
    law: str
    gammas: tuple[float, float, float]
    adapt: bool
    F_Id: np.ndarray
    trajectory: SinusoidTrajectory
    measured_object: bool

    @classmethod
    def from_params(cls, p: ParamSet, m: int, n: int) -> "Gains":
        K_I = np.asarray(p.K_I, dtype=float)
        if K_I.size not in (1, m * n):
            raise ValueError(f"K_I: expected 1 or {m * n} values, got {K_I.size}")
        F_Id = np.asarray(p.desired_internal_force, dtype=float)
        if F_Id.size != m * n:
            raise ValueError(f"desired_internal_force: expected {m * n} values, got {F_Id.size}")
        return cls(np.asarray(p.K_D), np.asarray(p.Lambda), p.k_s, p.boundary_layer,
                   np.broadcast_to(K_I, (m * n,)).copy(), p.internal_force_law,
                   (p.gamma_D, p.gamma_C, p.gamma_G), p.adapt, F_Id.reshape(m, n),
                   SinusoidTrajectory(*(np.asarray(v, dtype=float) for v in (
                       p.trajectory_offset, p.trajectory_amplitude, p.trajectory_omega,
                       p.trajectory_phase))),
                   p.object_state_source == "measured")


def grasp_maps(J_o_stacked: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(J_o^T)^+ = J_o (J_o^T J_o)^-1`` (mn x n), which distributes an object force over the
    end-effectors (32), and ``I - (J_o^T)^+ J_o^T``, which maps end-effector forces to their
    internal part (eq 9)."""
    J = J_o_stacked
    pinv_T = J @ np.linalg.inv(J.T @ J)
    return pinv_T, np.eye(J.shape[0]) - pinv_T @ J.T


class AdaptiveController:
    """The controller of Section 4 around an estimator of D_M, C_M, G_M.

    ``kinematics`` is a closed chain whose kinematics (lengths, bases, grasps) the controller
    knows (Assumption 3.3); its dynamics is not used. ``dt`` is the control period.
    """

    def __init__(self, p: ParamSet, estimator, kinematics: ClosedChain, dt: float):
        self.params = p
        self.estimator = estimator
        self.kin = kinematics
        self.dt = float(dt)
        self.gains = Gains.from_params(p, kinematics.m, kinematics.n)
        self.ref_arm = p.reference_arm - 1
        if not 0 <= self.ref_arm < kinematics.m:
            raise ValueError(f"reference_arm {p.reference_arm} is not one of the "
                             f"{kinematics.m} arms")
        self.weights = estimator.initial
        self._F_Ic_prev = np.zeros((kinematics.m, kinematics.n))   # nothing commanded yet

    # --- runtime changes ------------------------------------------------------------------
    def set_params(self, **changes) -> None:
        """Change runtime gains (names in RUNTIME_GAINS); validated before anything changes."""
        bad = sorted(set(changes) - set(RUNTIME_GAINS))
        if bad:
            raise ValueError(f"{bad} cannot change while the controller runs")
        p = self.params.replace(**changes)
        self.gains = Gains.from_params(p, self.kin.m, self.kin.n)
        self.params = p

    def reset(self) -> None:
        """Weights back to their initial values and the internal-force filter cleared."""
        self.weights = self.estimator.initial
        self._F_Ic_prev = np.zeros_like(self._F_Ic_prev)

    # --- the law --------------------------------------------------------------------------
    def _check(self, meas: Measurement):
        m, n = self.kin.m, self.kin.n
        try:
            q = finite_array(meas.q, (m, n), "q")
            dq = finite_array(meas.dq, (m, n), "dq")
            F_e = finite_array(meas.F_e, (m, n), "F_e")
            t = float(finite_array(meas.t, (), "t"))
            if self.gains.measured_object:
                if meas.x_o is None or meas.dx_o is None:
                    raise ControllerInputError("object_state_source is 'measured' but the "
                                               "measurement has no object state")
                x, dx = finite_array(meas.x_o, (n,), "x_o"), finite_array(meas.dx_o, (n,), "dx_o")
            else:
                x, dx = self.kin.object_state_from_arm(self.ref_arm, q[self.ref_arm],
                                                       dq[self.ref_arm])
        except CoordSimError as exc:
            if isinstance(exc, ControllerInputError):
                raise
            raise ControllerInputError(str(exc)) from None
        return t, q, dq, F_e, x, dx

    def motion(self, t: float, x, dx, q, dq, weights: Weights | None):
        """Reference signals (25)-(28), estimate (29)-(31) and motion law (34); with the
        weight rates (35)-(37) when adaptation is on (else None)."""
        g = self.gains
        ref = g.trajectory(t)
        e, de = ref.x - x, ref.dx - dx
        xr1 = ref.dx + g.Lambda * e
        xr2 = ref.ddx + g.Lambda * de
        r = xr1 - dx
        est = self.estimator.estimate(x, dx, q[self.ref_arm], dq[self.ref_arm], weights)
        sliding = np.sign(r) if g.boundary_layer == 0 else np.clip(r / g.boundary_layer, -1, 1)
        u_M = est.D @ xr2 + est.C @ xr1 + est.G + g.K_D * r + g.k_s * sliding
        rates = None
        if g.adapt and self.estimator.adaptive:
            rates = self.estimator.rates(est, r, xr1, xr2, g.gammas)
        return ref, e, de, r, u_M, est, rates

    def grasp_maps(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:func:`grasp_maps` at object pose ``x``."""
        obj = self.kin.obj
        return grasp_maps(obj._grasp_jacobians(obj._lever(x[2])).reshape(-1, self.kin.n))

    def torque(self, q: np.ndarray, pinv_T: np.ndarray, u_M, F_Ic: np.ndarray) -> np.ndarray:
        """Torque (32): ``tau = J_e^T ((J_o^T)^+ u_M + F_Ic)``; raises
        SingularConfigurationError near a singular arm."""
        J_e = tip_jacobians(self.kin._lengths, q)
        self.kin.check_singular(J_e)
        F = (pinv_T @ u_M).reshape(F_Ic.shape) + F_Ic
        return (J_e.transpose(0, 2, 1) @ F[..., None])[..., 0]

    def internal_force_command(self, P: np.ndarray, F_I: np.ndarray):
        """``(F_Ic, e_I)`` from the measured internal force F_I (m, n): (33) or the filtered
        law, with ``e_I = F_Id - F_I`` (F_Id projected onto the internal forces).

        ``filtered``: ``F_Ic(k) = F_Ic(k-1) + (I + K_I)^-1 (F_Id + K_I e_I(k) - F_Ic(k-1))``.
        Its fixed point is the paper's (33) solved with ``F_I = F_Ic + w``; in the sampled
        loop (where ``F_I(k+1) = F_Ic(k) + w``) it reaches it in one step for any K_I >= 0,
        while (33) multiplies the error by ``-K_I`` every step.
        """
        g = self.gains
        F_Id = P @ g.F_Id.ravel()
        e_I = F_Id - F_I.ravel()
        paper = F_Id + g.K_I * e_I
        if g.law == "paper":
            return (P @ paper).reshape(F_I.shape), e_I.reshape(F_I.shape)
        prev = self._F_Ic_prev.ravel()
        return (P @ (prev + (paper - prev) / (1.0 + g.K_I))).reshape(F_I.shape), \
            e_I.reshape(F_I.shape)

    def step(self, meas: Measurement) -> ControlOutput:
        """One sampled-data control step: torque to hold over the next period, then the
        weights advance one Euler step. Raises ControllerInputError on malformed input and
        SingularConfigurationError near a singular arm; never returns a non-finite torque."""
        t, q, dq, F_e, x, dx = self._check(meas)
        ref, e, de, r, u_M, est, rates = self.motion(t, x, dx, q, dq, self.weights)
        pinv_T, P = self.grasp_maps(x)
        F_I = (P @ F_e.ravel()).reshape(F_e.shape)
        F_Ic, e_I = self.internal_force_command(P, F_I)
        tau = self.torque(q, pinv_T, u_M, F_Ic)
        if not np.isfinite(tau).all():
            raise ControllerInputError(f"non-finite torque from finite input at t={t}")
        self._F_Ic_prev = F_Ic
        if rates is not None:
            self.weights = self.weights.axpy(self.dt, rates)
        return ControlOutput(tau, u_M, F_Ic, x, dx, ref, e, de, r, F_I, e_I, est)


def build_controller(p: ParamSet, sim: ParamSet | None = None, true_chain: ClosedChain | None = None):
    """The controller of parameters ``p``: kinematics from ``p``'s shared entries, a nominal
    chain with ``nominal_p, nominal_object_mass, nominal_object_inertia`` for the weight fit
    and the model estimators. Returns ``(controller, info)`` with the fit errors in ``info``.

    ``true_chain`` replaces the nominal chain of a ``model`` estimator (the exact-model
    baseline, offline only).
    """
    shared = {k: p[k] for k in ("arm_bases", "elbows", "link_lengths", "grasp_points",
                                "grasp_angles", "gravity", "min_singular_value")}
    base = sim or sim_params()
    nominal = build_chain(base.replace(arm_model="paper", coriolis="christoffel",
                                       paper_p=p.nominal_p, object_mass=p.nominal_object_mass,
                                       object_inertia=p.nominal_object_inertia, **shared))
    info: dict = {}
    if p.estimator == "network":
        families = build_families(p, input_boxes(p, nominal))
        if p.initial_weights == "zero":
            initial = Weights(families[0].zeros(), families[1].zeros(), families[2].zeros())
        else:
            initial, reports = fit_to_model(families, nominal, p)
            info["fit"] = fit_summary(reports)
        estimator = NetworkEstimator(*families, initial, p.network_input == "joints")
    else:
        estimator = ModelEstimator(true_chain or nominal, p.estimator == "gravity")
    return AdaptiveController(p, estimator, nominal, p.time_step), info
