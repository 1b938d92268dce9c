"""Compiled (numba) control step: the whole law of one tracking step in one call.

The law's functions of :mod:`coord_nn_control.law` (the ones the checked path of
:class:`coord_nn_control.controller.AdaptiveController` calls too: reference signals
(25)-(28), RBF activations and GL products (29)-(31), motion law (34), the internal-force
laws (33) / ``filtered``, torque (32), the paper's Euler step of (35)-(37)) with their inputs
packed in named tuples (:class:`Chain`, :class:`Network`, :class:`Guard`, :class:`LawGains`,
:class:`StepInput`, :class:`StepOutput`), the singular values of the arms' J_e for the
singularity guard and the torque limits, for the usual case: every number finite and every
arm far from a singularity. Anything else (a non-finite input, gain, reference, result or
weight, an arm near the slowdown or the singular-value threshold) returns a status other than OK and the caller runs its checked
path, which finds and reports the fault exactly as before; ``test/loop/test_fast_step.py``
checks that both agree.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from coord_nn_control.law import (R, XR1, XR2, all_finite, gl_rows, internal_force_command,
                                  joint_torque, matvec, motion_force, rbf_activations,
                                  reference_signals)
from coord_sim.kernels import grasp_maps, inverse_kinematics, tip_jacobian

OK, FALLBACK = 0, 1
#: Entries of the constants' header before the result array's offsets
#: (:data:`coord_nn_control.step_buffer.HEADER`), and of the whole header (with the 13
#: offsets of :data:`coord_nn_control.step_buffer.SECTIONS` and the result size).
N_HEADER = 11
HEADER_SIZE = N_HEADER + 14


@njit(cache=True)
def _rotation(x0, x1, x2, y0, y1, y2):
    """One Jacobi rotation of the column pair x, y (:func:`singular_values3`): whether it
    rotated and the new columns."""
    alpha = x0 * x0 + x1 * x1 + x2 * x2
    beta = y0 * y0 + y1 * y1 + y2 * y2
    gamma = x0 * y0 + x1 * y1 + x2 * y2
    if abs(gamma) <= 1e-15 * math.sqrt(alpha * beta):
        return False, x0, x1, x2, y0, y1, y2
    zeta = (beta - alpha) / (2.0 * gamma)
    t = 1.0 / (abs(zeta) + math.sqrt(1.0 + zeta * zeta))
    if zeta < 0.0:
        t = -t
    c = 1.0 / math.sqrt(1.0 + t * t)
    s = c * t
    return (True, c * x0 - s * y0, c * x1 - s * y1, c * x2 - s * y2, s * x0 + c * y0,
            s * x1 + c * y1, s * x2 + c * y2)


@njit(cache=True)
def singular_values3(J, out):
    """Singular values of a 3 x 3 matrix (descending, into ``out``) by one-sided Jacobi
    rotations of its columns (Hestenes), accurate to rounding relative to each value; the
    columns are held in scalars."""
    a0, a1, a2 = J[0, 0], J[1, 0], J[2, 0]
    b0, b1, b2 = J[0, 1], J[1, 1], J[2, 1]
    c0, c1, c2 = J[0, 2], J[1, 2], J[2, 2]
    for _ in range(30):
        ra, a0, a1, a2, b0, b1, b2 = _rotation(a0, a1, a2, b0, b1, b2)
        rb, a0, a1, a2, c0, c1, c2 = _rotation(a0, a1, a2, c0, c1, c2)
        rc, b0, b1, b2, c0, c1, c2 = _rotation(b0, b1, b2, c0, c1, c2)
        if not (ra or rb or rc):
            break
    s0 = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    s1 = math.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
    s2 = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
    if s0 < s1:
        s0, s1 = s1, s0
    if s1 < s2:
        s1, s2 = s2, s1
    if s0 < s1:
        s0, s1 = s1, s0
    out[0], out[1], out[2] = s0, s1, s2


@njit(cache=True)
def limit_torque(tau, previous, has_previous, step, limit, out):
    """``out = tau`` clipped to ``previous +- step`` (if ``has_previous``), then to
    ``+-limit``; returns (elements rate-limited, elements clamped)."""
    rate_limited = clamped = 0
    for i in range(tau.shape[0]):
        for j in range(tau.shape[1]):
            v = tau[i, j]
            if has_previous:
                lo, hi = previous[i, j] - step[i, j], previous[i, j] + step[i, j]
                if v < lo or v > hi:
                    rate_limited += 1
                    v = lo if v < lo else hi
            bound = limit[i, j]
            if abs(v) > bound:
                clamped += 1
                v = -bound if v < -bound else bound
            out[i, j] = v
    return rate_limited, clamped


def guard_thresholds(min_singular_value: float, slowdown: float, hold: float,
                     lookahead: float, margin: float) -> tuple[float, np.ndarray]:
    """``sv_min`` and ``thresholds`` of :func:`control_step` for the controller's guard
    (``hold`` <= 0: guard off). Each threshold is moved by the relative ``margin`` towards
    the checked path, which therefore decides every case within rounding of a threshold."""
    if hold <= 0:
        return min_singular_value * (1.0 + margin), np.full(3, np.inf)
    look = lookahead * slowdown
    return min_singular_value * (1.0 + margin), np.array(
        [look * (1.0 - margin), look * (1.0 + margin), slowdown * (1.0 - margin)])


class Chain(NamedTuple):
    """The kinematics the controller knows (Assumption 3.3): per arm link lengths (m, 3),
    base (m, 2) and elbow branch (m,); grasp points (m, 2) and angles (m,) on the object."""

    lengths: np.ndarray
    bases: np.ndarray
    elbows: np.ndarray
    points: np.ndarray
    angles: np.ndarray


class Network(NamedTuple):
    """The RBF families of D, C, G as :func:`law.rbf_activations` takes them (``b`` (N, d),
    ``a`` (N,), ``inv_scale``); ``shared_xi``: G uses D's activations; ``joint_inputs``:
    the inputs are the joints of arm ``ref_arm`` instead of the object state."""

    b_D: np.ndarray
    a_D: np.ndarray
    s_D: float
    b_C: np.ndarray
    a_C: np.ndarray
    s_C: float
    b_G: np.ndarray
    a_G: np.ndarray
    s_G: float
    shared_xi: bool
    joint_inputs: bool
    ref_arm: int


class Guard(NamedTuple):
    """The singularity guard (:func:`guard_thresholds`) and the torque limits: per joint
    rate step (rate limit times dt) and absolute limit, (m, n)."""

    sv_min: float
    thresholds: np.ndarray
    torque_step: np.ndarray
    torque_limit: np.ndarray


class LawGains(NamedTuple):
    """The gains of one step: ``scalars`` = (k_s, boundary_layer, hold_K_q, gamma_D,
    gamma_C, gamma_G); ``paper_law``: (33) instead of the filtered law; ``update``: take the
    paper's Euler step of the weights; ``dt`` the period. The hold gains are only checked."""

    K_D: np.ndarray
    Lambda: np.ndarray
    K_I: np.ndarray
    F_Id: np.ndarray
    hold_K_p: np.ndarray
    hold_K_d: np.ndarray
    scalars: np.ndarray
    paper_law: bool
    update: bool
    dt: float


class StepInput(NamedTuple):
    """One step's inputs: the reference clock ``t_ref`` and the desired motion ``ref``
    (3, n) there, the measurement (joints (m, n), wrist wrenches (m, n), object state (n,)),
    the filter state F_Ic(k-1), the last command (if ``has_prev``) and the weights."""

    t_ref: float
    ref: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    F_e: np.ndarray
    x: np.ndarray
    dx: np.ndarray
    F_Ic_prev: np.ndarray
    tau_prev: np.ndarray
    has_prev: bool
    W_D: np.ndarray
    W_C: np.ndarray
    W_G: np.ndarray


class StepOutput(NamedTuple):
    """The result buffers: ``vectors`` (10, n) = (u_M, G^, x_od, x_od', x_od'', then the
    reference signals e_o, e_o', r_o, x_or', x_or''), ``arms`` (4, m, n) = (tau limited, F_Ic,
    F_I, e_I), ``DC`` (2, n, n) = (D^, C^), the activations (xi_G of size 0 when shared with
    D) and the new weights (written only with ``update``)."""

    vectors: np.ndarray
    arms: np.ndarray
    DC: np.ndarray
    xi_D: np.ndarray
    xi_C: np.ndarray
    xi_G: np.ndarray
    new_D: np.ndarray
    new_C: np.ndarray
    new_G: np.ndarray


def outputs(m: int, n: int, nodes: tuple[int, int, int], weights) -> StepOutput:
    """Empty result buffers for ``m`` arms, ``n`` coordinates, ``nodes`` activations per
    family (0 for G when shared) and weights shaped as ``weights``."""
    return StepOutput(np.empty((10, n)), np.empty((4, m, n)), np.empty((2, n, n)),
                      np.empty(nodes[0]), np.empty(nodes[1]), np.empty(nodes[2]),
                      np.empty(weights.D.shape), np.empty(weights.C.shape),
                      np.empty(weights.G.shape))


@njit(cache=True)
def unpack(K, gains):
    """The (:class:`Chain`, :class:`Network`, :class:`Guard`, :class:`LawGains`) of the
    constants ``K`` packed by :func:`coord_nn_control.step_buffer.pack_constants` and the gain
    arrays ``gains`` (K_D, Lambda, K_I, F_Id, hold_K_p, hold_K_d one after the other:
    :func:`coord_nn_control.step_buffer.packed_gains`), as views."""
    m, n = int(K[0]), int(K[1])
    N_D, N_C, N_G = int(K[2]), int(K[3]), int(K[5])
    mn = m * n
    o = HEADER_SIZE
    lengths, o = K[o:o + 3 * m].reshape((m, 3)), o + 3 * m
    bases, o = K[o:o + 2 * m].reshape((m, 2)), o + 2 * m
    elbows, o = K[o:o + m], o + m
    points, o = K[o:o + 2 * m].reshape((m, 2)), o + 2 * m
    angles, o = K[o:o + m], o + m
    b_D, o = K[o:o + N_D * n].reshape((N_D, n)), o + N_D * n
    a_D, s_D, o = K[o:o + N_D], K[o + N_D], o + N_D + 1
    b_C, o = K[o:o + 2 * N_C * n].reshape((N_C, 2 * n)), o + 2 * N_C * n
    a_C, s_C, o = K[o:o + N_C], K[o + N_C], o + N_C + 1
    b_G, o = K[o:o + N_G * n].reshape((N_G, n)), o + N_G * n
    a_G, s_G, o = K[o:o + N_G], K[o + N_G], o + N_G + 1
    sv_min, thresholds, o = K[o], K[o + 1:o + 4], o + 4
    torque_step, o = K[o:o + mn].reshape((m, n)), o + mn
    torque_limit, o = K[o:o + mn].reshape((m, n)), o + mn
    scalars, dt = K[o:o + 6], K[o + 6]
    K_D, Lambda, K_I = gains[:n], gains[n:2 * n], gains[2 * n:2 * n + mn]
    F_Id = gains[2 * n + mn:2 * n + 2 * mn].reshape((m, n))
    hold_K_p, hold_K_d = gains[2 * n + 2 * mn:3 * n + 2 * mn], gains[3 * n + 2 * mn:4 * n + 2 * mn]
    return (Chain(lengths, bases, elbows, points, angles),
            Network(b_D, a_D, s_D, b_C, a_C, s_C, b_G, a_G, s_G, K[6] != 0.0, K[7] != 0.0,
                    int(K[8])),
            Guard(sv_min, thresholds, torque_step, torque_limit),
            LawGains(K_D, Lambda, K_I, F_Id, hold_K_p, hold_K_d, scalars, K[9] != 0.0,
                     K[10] != 0.0, dt))


@njit(cache=True)
def _section(K, buf, k, shape):
    """Section k of the result array ``buf`` (offsets in the header of ``K``)."""
    o = int(K[N_HEADER + k])
    return buf[o:o + int(K[N_HEADER + k + 1]) - o].reshape(shape)


@njit(cache=True)
def control_step(K, gains, t_ref, ref, q, dq, F_e, x, dx, F_Ic_prev, tau_prev, has_prev, W,
                 w_off, buf):
    """One tracking step: the law of :mod:`coord_nn_control.law` with the constants ``K``
    and the gain arrays ``gains`` (:func:`unpack`) at the reference clock ``t_ref`` with the
    desired motion ``ref`` (3, n) (:class:`coord_nn_control.reference_generator.
    ReferenceGenerator`'s; the kernel only uses it), the measurement ``q, q', F_e`` (m, n),
    ``x_o, x_o'`` (n,), the filter state F_Ic(k-1), the last command (if ``has_prev``) and
    the weights in ``W`` from ``w_off`` on, all results into the result array ``buf``
    (:class:`coord_nn_control.step_buffer.Layout`; copies of the measured q and x_o, of G^_M
    and of the limited torque too, when the step succeeds). The singularity guard's thresholds
    (:func:`guard_thresholds`): every arm's smallest singular value of J_e above ``sv_min``;
    ``thresholds`` = (look_lo, look_hi, slow): the condition number kappa outside [look_lo,
    look_hi) and below ``slow``, and from look_hi on the reference pose reachable with
    kappa_ref below ``slow`` (the clock keeps full speed). Returns (status, kappa, kappa_ref,
    rate_limited, clamped).

    Few arguments (the constants and the results one array each): numba types and unboxes
    every argument of a call, and this call happens every control period."""
    chain, net, guard, law_gains = unpack(K, gains)
    m, n = int(K[0]), int(K[1])
    N_D, N_C, N_Gxi, N_Gw = int(K[2]), int(K[3]), int(K[4]), int(K[5])
    o1 = w_off + n * n * N_D
    o2 = o1 + n * n * N_C
    out = StepOutput(_section(K, buf, 0, (10, n)), _section(K, buf, 1, (4, m, n)),
                     _section(K, buf, 2, (2, n, n)), _section(K, buf, 3, (N_D,)),
                     _section(K, buf, 4, (N_C,)), _section(K, buf, 5, (N_Gxi,)),
                     _section(K, buf, 10, (n, n, N_D)), _section(K, buf, 11, (n, n, N_C)),
                     _section(K, buf, 12, (n, N_Gw)))
    inp = StepInput(t_ref, ref, q, dq, F_e, x, dx, F_Ic_prev, tau_prev, has_prev,
                    W[w_off:o1].reshape((n, n, N_D)), W[o1:o2].reshape((n, n, N_C)),
                    W[o2:o2 + n * N_Gw].reshape((n, N_Gw)))
    result = _tracking_step(chain, net, guard, law_gains, inp, out)
    if result[0] == OK:
        _section(K, buf, 6, (m, n))[:, :] = q
        _section(K, buf, 7, (n,))[:] = x
        _section(K, buf, 8, (n,))[:] = out.vectors[1]
        _section(K, buf, 9, (m, n))[:, :] = out.arms[0]
    return result


@njit(cache=True)
def _tracking_step(chain, net, guard, gains, inp, out):
    """The body of :func:`control_step`."""
    q, dq, x, dx, ref = inp.q, inp.dq, inp.x, inp.dx, inp.ref
    m, n = q.shape
    mn = m * n
    vectors, scalars = out.vectors, gains.scalars
    u_M, G_hat, signals = vectors[0], vectors[1], vectors[5:10]
    tau, F_Ic, F_I, e_I = out.arms[0], out.arms[1], out.arms[2], out.arms[3]
    fallback = (FALLBACK, math.nan, math.nan, 0, 0)
    if not (math.isfinite(inp.t_ref) and all_finite(scalars) and all_finite(q)
            and all_finite(dq) and all_finite(inp.F_e) and all_finite(x) and all_finite(dx)
            and all_finite(inp.F_Ic_prev) and all_finite(gains.K_D)
            and all_finite(gains.Lambda) and all_finite(gains.K_I) and all_finite(gains.F_Id)
            and all_finite(gains.hold_K_p) and all_finite(gains.hold_K_d) and all_finite(ref)):
        return fallback
    # scratch of the step in one allocation
    scratch = np.empty(9 * m + 3 + 4 * n + mn * n + mn * mn + mn)
    J_e = scratch[:9 * m].reshape((m, 3, 3))
    o = 9 * m
    sigma, z, zc, rv = scratch[o:o + 3], scratch[o + 3:o + 3 + n], \
        scratch[o + 3 + n:o + 3 + 3 * n], scratch[o + 3 + 3 * n:o + 3 + 4 * n]
    o += 3 + 4 * n
    pinv_T, P = scratch[o:o + mn * n].reshape((mn, n)), \
        scratch[o + mn * n:o + mn * n + mn * mn].reshape((mn, mn))
    raw = scratch[o + mn * n + mn * mn:].reshape((m, n))
    # singularity guard: every arm's J_e and its singular values
    kappa = 0.0
    for i in range(m):
        tip_jacobian(chain.lengths[i], q[i], J_e[i])
        singular_values3(J_e[i], sigma)
        if not sigma[2] > guard.sv_min:
            return fallback
        kappa = max(kappa, sigma[0] / sigma[2])
    look_lo, look_hi, slow = guard.thresholds[0], guard.thresholds[1], guard.thresholds[2]
    if not (kappa < slow and (kappa < look_lo or kappa >= look_hi)):
        return fallback
    vectors[2:5] = ref
    reference_signals(ref, x, dx, gains.Lambda, signals)
    # the look-ahead: condition number at the reference pose
    kappa_ref = math.nan
    if kappa >= look_hi:
        kappa_ref, ct, st = 0.0, math.cos(ref[0, 2]), math.sin(ref[0, 2])
        q_ref, J_ref = np.empty(3), np.empty((3, 3))
        points = chain.points
        for i in range(m):
            if not inverse_kinematics(chain.lengths[i], chain.bases[i], chain.elbows[i],
                                      ref[0, 0] + ct * points[i, 0] - st * points[i, 1],
                                      ref[0, 1] + st * points[i, 0] + ct * points[i, 1],
                                      ref[0, 2] + chain.angles[i], q_ref):
                return fallback
            tip_jacobian(chain.lengths[i], q_ref, J_ref)
            singular_values3(J_ref, sigma)
            kappa_ref = max(kappa_ref, sigma[0] / sigma[2])
        if not kappa_ref < slow:
            return fallback
    # estimate (29)-(31)
    a = net.ref_arm
    for k in range(n):
        z[k] = q[a, k] if net.joint_inputs else x[k]
        zc[k], zc[n + k] = z[k], (dq[a, k] if net.joint_inputs else dx[k])
    xi_G = out.xi_D if net.shared_xi else out.xi_G
    rbf_activations(net.b_D, net.a_D, net.s_D, z, out.xi_D)
    rbf_activations(net.b_C, net.a_C, net.s_C, zc, out.xi_C)
    if not net.shared_xi:
        rbf_activations(net.b_G, net.a_G, net.s_G, z, xi_G)
    # the GL products (29)-(31) and, in the same pass, the Euler step of (35)-(37)
    dt, r, update = gains.dt, signals[R], gains.update
    bad = 0
    for k in range(n):
        for j in range(n):
            rv[j] = r[k] * signals[XR2, j]
        bad += gl_rows(inp.W_D[k], out.xi_D, out.DC[0, k], update, dt, scalars[3], rv,
                       out.new_D[k])
        for j in range(n):
            rv[j] = r[k] * signals[XR1, j]
        bad += gl_rows(inp.W_C[k], out.xi_C, out.DC[1, k], update, dt, scalars[4], rv,
                       out.new_C[k])
    bad += gl_rows(inp.W_G, xi_G, G_hat, update, dt, scalars[5], r, out.new_G)
    motion_force(out.DC[0], out.DC[1], G_hat, signals, gains.K_D, scalars[0], scalars[1], u_M)
    # internal force (9), (33) or the filtered law
    if not grasp_maps(chain.points, x[2], pinv_T, P):
        return fallback
    F_I_flat, e_I_flat, F_Ic_flat = F_I.reshape(mn), e_I.reshape(mn), F_Ic.reshape(mn)
    matvec(P, np.ascontiguousarray(inp.F_e).reshape(mn), F_I_flat)
    internal_force_command(P, F_I_flat, np.ascontiguousarray(gains.F_Id).reshape(mn), gains.K_I,
                           np.ascontiguousarray(inp.F_Ic_prev).reshape(mn), gains.paper_law,
                           F_Ic_flat, e_I_flat)
    joint_torque(J_e, pinv_T, u_M, F_Ic, raw)
    if not (all_finite(raw) and all_finite(F_Ic) and all_finite(u_M) and all_finite(G_hat)):
        return fallback
    if bad:                       # a non-finite new weight: the checked path reports it
        return fallback
    nrate, nclamp = limit_torque(raw, inp.tau_prev, inp.has_prev, guard.torque_step,
                                 guard.torque_limit, tau)
    return (OK, kappa, kappa_ref, nrate, nclamp)


@njit(cache=True)
def paper_reference(offset, amplitude, omega, phase, tau, out):
    """``out`` (3, n) = x_od, x_od', x_od'' of the Section 5 sinusoids at ``tau``
    (:class:`coord_nn_control.trajectory.SinusoidTrajectory`'s expressions in its order; the
    reference generator's per-step evaluation of the paper source)."""
    for k in range(offset.shape[0]):
        arg = omega[k] * tau + phase[k]
        c = math.cos(arg)
        out[0, k] = offset[k] + amplitude[k] * c
        out[1, k] = -amplitude[k] * omega[k] * math.sin(arg)
        out[2, k] = -amplitude[k] * (omega[k] * omega[k]) * c
