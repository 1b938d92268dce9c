"""The controller's safe hold (docs/safety.md): where it holds, with which gravity estimate,
and its torque. :func:`safe_hold` takes the controller's state and returns the hold's parts
with the new state (the hold target captured, F_Ic(k-1), the reference to re-enter from the
measured state); the controller (:mod:`coord_nn_control.controller`) only installs it."""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from coord_nn_control.estimators import Estimate
from coord_nn_control.safety import Fault, FaultKind, hold_force
from coord_nn_control.trajectory import Reference
from coord_sim.errors import CoordSimError

if TYPE_CHECKING:                                   # the controller imports this module
    from coord_nn_control.controller import AdaptiveController, ControllerState


@dataclass(frozen=True)
class MeasuredState:
    """A usable measured state: joints q, q' (m, n), object pose and velocity (n,)."""

    q: np.ndarray
    dq: np.ndarray
    x: np.ndarray
    dx: np.ndarray


@dataclass(frozen=True)
class HoldTarget:
    """Where the hold holds: the last good pose and G^_M estimated there."""

    q: np.ndarray
    x: np.ndarray
    G: np.ndarray


def _finite(*arrays) -> bool:
    return all(bool(np.isfinite(a).all()) for a in arrays)


def hold_gravity(ctrl: AdaptiveController, st: ControllerState, q: np.ndarray,
                 x: np.ndarray) -> np.ndarray:
    """G^_M at joints ``q`` and pose ``x`` (at rest), from the weights ``hold_gravity`` names
    (the initial ones unless they are zero) and, if they fail, from the other (e.g. corrupted
    current weights), else zero."""
    n, init, weights = ctrl.kin.n, ctrl.estimator.initial, st.weights
    if init is None:                                   # a model estimator: no weights
        candidates = [weights]
    else:
        initial_first = ctrl.gains.hold_initial and init.norm() > 0
        order = (init, weights) if initial_first else (weights, init)
        candidates = [w for w in order if _finite(w.D, w.C, w.G)]
    for w in candidates:
        try:
            G = ctrl.estimator.estimate(x, np.zeros(n), q[ctrl.ref_arm], np.zeros(n), w).G
        except (CoordSimError, np.linalg.LinAlgError):
            continue
        if _finite(G):
            return G
    return np.zeros(n)


def hold_target(ctrl: AdaptiveController, st: ControllerState,
                current: MeasuredState | None) -> HoldTarget | None:
    """``st``'s hold target, or one captured now: the last tracking step's pose and its
    G^_M (``hold_gravity`` 'current'), else that pose (or the current one) with
    :func:`hold_gravity`; None with no pose at all."""
    if st.hold_target is not None:
        return st.hold_target
    good = st.last_good
    if good is not None and not ctrl.gains.hold_initial:
        return good                                     # G^_M of the last tracking step
    at = good or current
    if at is None:
        return None
    return HoldTarget(at.q.copy(), at.x.copy(), hold_gravity(ctrl, st, at.q, at.x))


def safe_hold(ctrl: AdaptiveController, st: ControllerState, state: MeasuredState | None,
              F_e, faults: list, t_f: float) -> tuple[dict, ControllerState]:
    """The safe hold's parts: ``u_M = G^_M(x_hold) + K_hold_p (x_hold - x) - K_hold_d x'``,
    ``F_Ic = F_Id``, the torque by (32) minus the joint damping ``K_hold_q q'``; and the
    controller's next state built from ``st``.

    ``x_hold`` is the pose of the last tracking step (fixed while the hold lasts; the current
    pose if there was none) with G^_M estimated there (:func:`hold_target`). ``x, x'`` is the
    current ``state`` if usable, else the last usable measured state at rest (x' = 0: no
    damping from a velocity that is not known), so the hold is then gravity compensation at
    the last good pose. With no usable state ever, the torque is zero (a NO_HOLD_POSE fault
    in ``faults``).

    The joint damping is not in the object-space formula: near a singularity the arms'
    inertia seen from the object grows like 1/sigma_min^2 and K_hold_d x' cannot stop them,
    while ``K_hold_q q'`` grows with it (q' = J_e^-1 J_o x_o')."""
    g, n, m = ctrl.gains, ctrl.kin.n, ctrl.kin.m
    zero = np.zeros((m, n))
    current = state or (None if st.last_state is None else MeasuredState(
        st.last_state.q, np.zeros((m, n)), st.last_state.x, np.zeros(n)))
    target = hold_target(ctrl, st, current)
    # tracking resumes with the reference from the measured state
    new = st.evolve(start_pending=True, hold_target=target)
    if target is None or current is None:
        faults.append(Fault(FaultKind.NO_HOLD_POSE, t_f, "no usable state to hold at: zero "
                            "torque"))
        x = np.zeros(n) if current is None else current.x
        return dict(tau=zero, u_M=np.zeros(n), F_Ic=zero, x=x, dx=np.zeros(n),
                    ref=Reference(x, np.zeros(n), np.zeros(n)), e=np.zeros(n),
                    de=np.zeros(n), r=np.zeros(n), F_I=zero, e_I=zero,
                    estimate=Estimate(np.zeros((n, n)), np.zeros((n, n)), np.zeros(n))), new
    x, dx = current.x, current.dx
    u_M = hold_force(target.G, target.x, x, dx, g.hold_K_p, g.hold_K_d,
                     ctrl.kinematics.angles)
    pinv_T, P = ctrl.grasp_maps(x)
    F_Id = P @ g.F_Id.ravel()
    F_Ic = (F_Id if _finite(F_Id) else np.zeros(m * n)).reshape(m, n)
    tau = ctrl.joint_torque(ctrl.kinematics.tip_jacobians(current.q), pinv_T, u_M, F_Ic)
    tau = tau - np.where(np.isfinite(g.hold_K_q), g.hold_K_q, 0.0) * current.dq
    if not _finite(tau):
        tau = zero
    F_I = (P @ F_e.ravel()).reshape(m, n) if F_e is not None else zero
    return dict(tau=tau, u_M=u_M, F_Ic=F_Ic, x=x, dx=dx,
                ref=Reference(target.x, np.zeros(n), np.zeros(n)), e=target.x - x, de=-dx,
                r=-dx, F_I=F_I, e_I=F_Ic - F_I,
                estimate=Estimate(np.zeros((n, n)), np.zeros((n, n)), target.G)), \
        new.evolve(F_Ic_prev=F_Ic)
