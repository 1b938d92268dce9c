"""The sampled loop of :func:`coord_nn_control.closed_loop.run_sampled`, stepped in compiled
blocks.

:func:`run_fused` gives the same run as ``run_sampled`` (``test/loop/test_fused_loop.py``: every
logged quantity to 1e-12) with the controller step and the plant step of whole blocks of
steps in one compiled call, :func:`_block`: the controller's compiled tracking step
(:func:`coord_nn_control.kernels._tracking_step`, the law of :mod:`coord_nn_control.law`) and
the plant's zero-order-hold step (:func:`coord_sim.kernels.zoh`), with the log written into
the preallocated arrays of a :class:`SampledLog`. A block runs while the controller's compiled
step applies (:meth:`AdaptiveController.kernel_law`, the clock started, adaptation by the
paper's Euler step or off) and stops before the first step it leaves to the checked path
(a guard in sight, a bad number), before a reference item of the schedule, at a failed plant
step or a divergence; that step runs through :meth:`AdaptiveController.step` and the plant's
:func:`coord_sim.integrate.zoh_step` as in ``run_sampled``, and the next block starts after
it. Blocks are at most :data:`BLOCK` steps, so an interrupt ends the run between blocks.

numba's cache of :func:`_block` is keyed to this file alone: after a change of the law, the
controller's or the plant's kernels, change this file too (its compiled block inlines them),
or delete ``__pycache__/fused_loop._block-*``.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from coord_nn_control import kernels
from coord_nn_control.closed_loop import DIVERGENCE_FORCE, _Progress, _weight_norm, \
    run_guard
from coord_nn_control.controller import AdaptiveController, ControlOutput, Measurement
from coord_nn_control.estimators import Weights
from coord_nn_control.kernels import (LawGains, StepInput, StepOutput, _tracking_step,
                                      paper_reference)
from coord_sim import kernels as plant
from coord_sim.closed_chain import ClosedChain
from coord_sim.integrate import SampledStep, zoh_step

#: Steps per compiled block at most (an interrupt waits for the block: ~30 ms).
BLOCK = 1000
#: Steps per block when the reference is tabulated in Python first (not the plain sinusoid).
TABLE_BLOCK = 100
#: How a block ended: all steps done, the next step left to the checked path, the last step
#: done diverged, the plant step after the last step done failed.
DONE, CHECKED, DIVERGED, PLANT = 0, 1, 2, 3
#: SafetyReport.adaptation as logged (index).
ADAPTATION = ("off", "on", "frozen", "dead_zone")


class SampledLog:
    """The time series of a sampled run in preallocated arrays, ``rows`` of them filled:
    the same series as :class:`~coord_nn_control.closed_loop.RunLog` (``arrays``,
    ``first_fault``) with the models as arrays (``D_M``, ``D_hat``, ``C_M``, ``C_hat``
    (N, n, n), ``G_M``, ``G_hat`` (N, n)) and the safety reports as arrays (``holding``,
    ``latched``, ``speed``, ``condition``, ``reference_condition``, ``clamped``,
    ``rate_limited``, ``adaptation`` (index into :data:`ADAPTATION`), ``projected``); the
    reports with faults are kept in ``faults`` by row."""

    SERIES = ("t", "x_o", "dx_o", "x_d", "dx_d", "tau", "F_I", "e_I", "D_M", "D_hat", "C_M",
              "C_hat", "G_M", "G_hat", "weight_norm", "holding", "latched", "speed",
              "condition", "reference_condition", "clamped", "rate_limited", "adaptation",
              "projected")

    def __init__(self, rows: int, m: int, n: int):
        shapes = {"t": (), "x_o": (n,), "dx_o": (n,), "x_d": (n,), "dx_d": (n,),
                  "tau": (m, n), "F_I": (m, n), "e_I": (m, n), "D_M": (n, n), "D_hat": (n, n),
                  "C_M": (n, n), "C_hat": (n, n), "G_M": (n,), "G_hat": (n,)}
        self.data = {k: np.zeros((rows, *shapes.get(k, ()))) for k in self.SERIES}
        self.rows = 0
        self.faults: dict[int, tuple] = {}
        self.diverged_at: float | None = None
        self.error: str | None = None
        self.interrupted = False
        self.wall_time_s = self.cpu_time_s = 0.0
        self.warnings: tuple = ()

    @property
    def t(self) -> np.ndarray:
        """The times of the rows filled."""
        return self.data["t"][:self.rows]

    def add(self, k: int, t: float, out: ControlOutput, weight_norm: float, model) -> None:
        """Row ``k`` from one step of :meth:`AdaptiveController.step`; ``model`` = (D_M,
        C_M, G_M) at its state."""
        d, est, s = self.data, out.estimate, out.safety
        values = {"t": t, "x_o": out.x_o, "dx_o": out.dx_o, "x_d": out.ref.x,
                  "dx_d": out.ref.dx, "tau": out.tau, "F_I": out.F_I, "e_I": out.e_I,
                  "D_M": model[0], "D_hat": est.D, "C_M": model[1], "C_hat": est.C,
                  "G_M": model[2], "G_hat": est.G, "weight_norm": weight_norm,
                  "holding": s.holding, "latched": s.latched, "speed": s.speed,
                  "condition": s.condition, "reference_condition": s.reference_condition,
                  "clamped": s.clamped, "rate_limited": s.rate_limited,
                  "adaptation": ADAPTATION.index(s.adaptation), "projected": s.projected}
        for name, v in values.items():
            d[name][k] = v
        if s.faults:
            self.faults[k] = s.faults
        self.rows = k + 1

    def first_fault(self) -> dict | None:
        """The first fault any step reported (kind, time, message), or None."""
        return self.faults[min(self.faults)][0].as_dict() if self.faults else None

    def arrays(self) -> dict[str, np.ndarray]:
        """The series of the rows filled, named as :meth:`RunLog.arrays` names them (with
        ``norms``, the Frobenius norms of D_M, D^_M, C_M, C^_M, G_M, G^_M), and the rest."""
        k = self.rows
        out = {name: v[:k] for name, v in self.data.items()}
        out["norms"] = np.stack([np.linalg.norm(out[c].reshape(k, -1), axis=1) for c in (
            "D_M", "D_hat", "C_M", "C_hat", "G_M", "G_hat")], axis=1) if k else np.empty(0)
        return out


class _Plant:
    """The plant's measured state between steps in the compiled zoh buffers (``vectors``
    (4, 3): x_o, x_o', x_o'', G_M; ``arms`` (5, m, 3): q, q', q'', F_e, F_I; ``mats``;
    ``model`` (2, 3, 3): D_M, C_M)."""

    def __init__(self, chain: ClosedChain):
        self.args = chain.kernel_parameters
        m = chain.m
        self.vectors, self.arms = np.empty((4, 3)), np.empty((5, m, 3))
        self.mats, self.model = np.empty((6, m, 3, 3)), np.empty((2, 3, 3))
        self.y = np.empty(6)                  # x_o, x_o' of the last step of a block

    def load(self, step: SampledStep | None, s=None, F_e=None, model=None) -> None:
        """The state of a plant step taken in Python (``step``, or ``s``, ``F_e`` and the
        ``model`` at the start)."""
        if step is not None:
            s, F_e, model = step.state, step.dynamics.F_e, step.model
        self.vectors[0], self.vectors[1], self.vectors[3] = s.x_o, s.dx_o, model.G_M
        self.arms[0], self.arms[1], self.arms[3] = s.q, s.dq, F_e
        self.model[0], self.model[1] = model.D_M, model.C_M

    def measurement(self, t: float) -> Measurement:
        """The measurement at ``t`` (fresh arrays: the controller keeps them)."""
        v, a = self.vectors, self.arms
        return Measurement(t, a[0].copy(), a[1].copy(), a[3].copy(), v[0].copy(), v[1].copy())

    def true_model(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.model[0].copy(), self.model[1].copy(), self.vectors[3].copy()


def _reference(ctrl: AdaptiveController, k0: int, k1: int, dt: float, lag: float):
    """The reference of steps k0..k1-1 for :func:`_block`: (sinusoid, table, steps): the
    plain paper sinusoid (evaluated in the block) if it is the reference at every clock from
    step k0 on, else the table of :meth:`ReferenceGenerator.at` over at most
    :data:`TABLE_BLOCK` steps."""
    paper = ctrl.reference.plain_paper(k0 * dt - lag)
    if paper is not None:
        return (paper.offset, paper.amplitude, paper.omega, paper.phase), \
            np.empty((0, 3, 3)), k1
    k1 = min(k1, k0 + TABLE_BLOCK)
    table = np.stack([ctrl.reference.at(k * dt - lag) for k in range(k0, k1)])
    empty = np.empty(0)
    return (empty, empty, empty, empty), table, k1


def run_fused(chain: ClosedChain, ctrl: AdaptiveController, x0, dx0, duration: float,
              label: str = "run", progress: bool = False, schedule=(),
              check: bool = True) -> SampledLog:
    """:func:`coord_nn_control.closed_loop.run_sampled` (same arguments, same run) in
    compiled blocks; the log is a :class:`SampledLog`."""
    dt, steps = ctrl.dt, int(round(duration / ctrl.dt))
    pending = sorted(schedule, key=lambda i: i.at)
    log = SampledLog(steps + 1, chain.m, chain.n)
    if check:
        report = ctrl.check_run(x0, dx0, steps * dt, pending)
        log.warnings = report.warnings if report is not None else ()
    tick = _Progress(label, steps, progress)
    s = chain.state(x0, dx0)
    zero = np.zeros((chain.m, chain.n))
    st = _Plant(chain)
    st.load(None, s, chain.forward_dynamics(s, zero).F_e,
            chain.sampled(np.concatenate([s.x_o, s.dx_o]), zero)[2])
    compiled = chain.kernel_parameters is not None
    k = 0
    with run_guard(log, dt, lambda: k):
        while k <= steps:
            while pending and pending[0].at <= k * dt + 1e-9:
                pending.pop(0).apply(ctrl)
            end = steps + 1
            if pending:                # the first step the next item applies before
                at = pending[0].at
                nxt = max(k + 1, math.floor((at - 1e-9) / dt) - 1)
                while not at <= nxt * dt + 1e-9:
                    nxt += 1
                end = min(end, nxt)
            args = ctrl.kernel_law() if compiled else None
            if args is not None and not (ctrl.state.clock_pending or ctrl.state.start_pending) \
                    and (args[3].update or not (ctrl.gains.adapt and ctrl.estimator.adaptive)):
                k, status = _run_block(ctrl, st, log, args, k, min(end, k + BLOCK), steps)
                tick(k - 1)
                if status == DIVERGED:
                    log.diverged_at = (k - 1) * dt
                    break
                if status == PLANT:         # the detailed error, or numpy's step
                    st.load(zoh_step(chain, st.y[:3], st.y[3:], log.data["tau"][k - 1], dt))
                if status != CHECKED or k > steps:
                    continue
            # one step as run_sampled takes it
            meas = st.measurement(k * dt)
            used = ctrl.weights
            out = ctrl.step(meas)
            model = st.true_model() if out.x_o is meas.x_o and out.dx_o is meas.dx_o else \
                _model_tuple(chain.sampled(np.concatenate([out.x_o, out.dx_o]), out.tau)[2])
            log.add(k, k * dt, out, _weight_norm(used), model)
            if np.abs(out.F_I).max() > DIVERGENCE_FORCE:
                log.diverged_at = k * dt
                break
            if k == steps:
                break
            st.load(zoh_step(chain, meas.x_o, meas.dx_o, out.tau, dt))
            tick(k)
            k += 1
    return log


def _model_tuple(model) -> tuple:
    return model.D_M, model.C_M, model.G_M


def _run_block(ctrl: AdaptiveController, st: "_Plant", log: SampledLog, args: tuple, k0: int,
               k1: int, steps: int) -> tuple[int, int]:
    """Steps k0..k1-1 in one :func:`_block` call from the controller's state, which is then
    that of the last step done; returns (the next step, how the block ended)."""
    chain_c, net, guard, gains = args
    dt, lag, m, n = ctrl.dt, ctrl.state.lag, ctrl.kin.m, ctrl.kin.n
    paper, table, k1 = _reference(ctrl, k0, k1, dt, lag)
    w, prev = ctrl.weights, ctrl.state.tau_prev
    F_Ic_prev = ctrl.state.F_Ic_prev.copy()
    tau_prev = F_Ic_prev.copy() if prev is None else prev.copy()
    current = (w.D.copy(), w.C.copy(), w.G.copy())
    nodes = (net.b_D.shape[0], net.b_C.shape[0], 0 if net.shared_xi else net.b_G.shape[0])
    outs = kernels.outputs(m, n, nodes, w)
    last_q, last_dq = np.empty((m, n)), np.empty((m, n))
    d = log.data
    status, kd, n_rate, n_clamp, swapped = _block(
        *chain_c, *net, *guard, *gains, *st.args, *paper, table, lag, k0, k1, steps,
        DIVERGENCE_FORCE, st.vectors, st.arms, st.mats, st.model, st.y, last_q, last_dq,
        F_Ic_prev, tau_prev, prev is not None, *current, *outs,
        d["t"], d["x_o"], d["dx_o"], d["x_d"], d["dx_d"], d["tau"], d["F_I"], d["e_I"],
        d["D_M"], d["D_hat"], d["C_M"], d["C_hat"], d["G_M"], d["G_hat"], d["weight_norm"],
        d["condition"], d["reference_condition"], d["clamped"], d["rate_limited"])
    if kd == k0:
        return kd, status
    rows = slice(k0, kd)
    d["holding"][rows], d["speed"][rows], d["projected"][rows] = 0.0, 1.0, 0.0
    d["latched"][rows] = ctrl.faults.latched
    d["adaptation"][rows] = ADAPTATION.index("on" if gains.update else "off")
    log.rows = kd
    weights = None
    if gains.update:
        weights = Weights(*(outs[6:9] if swapped else current))
    last = kd - 1
    ctrl.state = ctrl.commit_compiled(ctrl.state, last_q, last_dq, st.y[:3].copy(),
                                      st.y[3:].copy(), F_Ic_prev, d["G_hat"][last].copy(),
                                      weights, last * dt, d["tau"][last].copy(), n_rate,
                                      n_clamp)
    return kd, status


@njit(cache=True)
def _block(
    lengths, bases, elbows, points, angles, b_D, a_D, s_D, b_C, a_C, s_C, b_G, a_G, s_G,
    shared_xi, joint_inputs, ref_arm, sv_min, thresholds, torque_step, torque_limit,
    K_D, Lambda, K_I, F_Id, hold_K_p, hold_K_d, scalars, paper_law, update, dt,
    P, printed, p_lengths, p_bases, p_elbows, p_points, p_angles, mass, inertia, gravity,
    min_sv, offset, amplitude, omega, phase, table, lag, k0, k1, steps, divergence,
    vectors, arms, mats, model, y, last_q, last_dq, F_Ic_prev, tau_prev, has_prev,
    W_D, W_C, W_G, o_vectors, o_arms, DC, xi_D, xi_C, xi_G, V_D, V_C, V_G,
    t_log, x_log, dx_log, xd_log, dxd_log, tau_log, FI_log, eI_log, DM_log, Dh_log, CM_log,
    Ch_log, GM_log, Gh_log, wn_log, kappa_log, kref_log, clamp_log, rate_log):
    """Steps k0..k1-1 of the sampled loop (the last is ``steps``): per step the measurement
    of the plant buffers, the reference (the sinusoid ``offset, amplitude, omega, phase`` at
    the clock ``k dt - lag``, or row k - k0 of ``table``), the controller's compiled tracking
    step into the log, then the plant's zero-order-hold step under the limited torque.
    ``y``, ``last_q``, ``last_dq``: the state of the last step done; ``F_Ic_prev``,
    ``tau_prev``: its F_Ic and torque. Returns (status, next step, rate-limited and clamped
    elements, whether the current weights are ``V_*``)."""
    chain = kernels.Chain(lengths, bases, elbows, points, angles)
    net = kernels.Network(b_D, a_D, s_D, b_C, a_C, s_C, b_G, a_G, s_G, shared_xi,
                          joint_inputs, ref_arm)
    guard = kernels.Guard(sv_min, thresholds, torque_step, torque_limit)
    gains = LawGains(K_D, Lambda, K_I, F_Id, hold_K_p, hold_K_d, scalars, paper_law, update, dt)
    m, n = last_q.shape
    ref = np.empty((3, n))
    n_rate = n_clamp = 0
    swapped = False
    x, dx, q, dq, F_e = vectors[0], vectors[1], arms[0], arms[1], arms[3]
    for k in range(k0, k1):
        t = k * dt
        t_ref = t - lag
        if table.shape[0] > 0:
            ref[:, :] = table[k - k0]
        else:
            paper_reference(offset, amplitude, omega, phase, t_ref, ref)
        W, V = (V_D, V_C, V_G) if swapped else (W_D, W_C, W_G), \
            (W_D, W_C, W_G) if swapped else (V_D, V_C, V_G)
        out = StepOutput(o_vectors, o_arms, DC, xi_D, xi_C, xi_G, V[0], V[1], V[2])
        status, kappa, kappa_ref, nrate, nclamp = _tracking_step(
            chain, net, guard, gains,
            StepInput(t_ref, ref, q, dq, F_e, x, dx, F_Ic_prev, tau_prev, has_prev or k > k0,
                      W[0], W[1], W[2]), out)
        if status != kernels.OK:
            return CHECKED, k, n_rate, n_clamp, swapped
        norm = 0.0
        for a in (W[0].ravel(), W[1].ravel(), W[2].ravel()):
            norm += np.dot(a, a)             # (BLAS, as Weights.norm)
        wn_log[k] = math.sqrt(norm)
        if update:
            swapped = not swapped
        n_rate += nrate
        n_clamp += nclamp
        tau, F_Ic = o_arms[0], o_arms[1]
        t_log[k] = t
        x_log[k], dx_log[k], xd_log[k], dxd_log[k] = x, dx, ref[0], ref[1]
        tau_log[k], FI_log[k], eI_log[k] = tau, o_arms[2], o_arms[3]
        DM_log[k], CM_log[k], GM_log[k] = model[0], model[1], vectors[3]
        Dh_log[k], Ch_log[k], Gh_log[k] = DC[0], DC[1], o_vectors[1]
        kappa_log[k], kref_log[k], clamp_log[k], rate_log[k] = kappa, kappa_ref, nclamp, nrate
        y[:3], y[3:] = x, dx
        last_q[:, :], last_dq[:, :] = q, dq
        F_Ic_prev[:, :], tau_prev[:, :] = F_Ic, tau
        big = 0.0
        for v in o_arms[2].ravel():
            big = max(big, abs(v))
        if big > divergence:
            return DIVERGED, k + 1, n_rate, n_clamp, swapped
        if k == steps:
            break
        if plant.zoh(P, printed, p_lengths, p_bases, p_elbows, p_points, p_angles, mass,
                     inertia, gravity, min_sv, y, tau, dt, vectors, arms, mats,
                     model) != plant.OK:
            return PLANT, k + 1, n_rate, n_clamp, swapped
    return DONE, k1, n_rate, n_clamp, swapped
