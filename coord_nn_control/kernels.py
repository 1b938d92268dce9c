"""Compiled (numba) control step: the whole law of one tracking step in one call.

The same mathematics as :class:`coord_nn_control.controller.AdaptiveController` (reference
signals (25)-(28), RBF activations and GL products (29)-(31), motion law (34), the
internal-force laws (33) / ``filtered``, torque (32), the paper's Euler step of (35)-(37)),
the singular values of the arms' J_e for the singularity guard and the torque limits, for
the usual case: every number finite and every arm far from a singularity. Anything else
(a non-finite input, gain, reference, result or weight, an arm near the slowdown or the
singular-value threshold) returns a status other than OK and the caller runs its checked
numpy path, which finds and reports the fault exactly as before. The numpy path stays the
reference; ``test/unit/test_fast_step.py`` checks that both agree.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from coord_sim.kernels import _inv3, inverse_kinematics

OK, FALLBACK = 0, 1


@njit(cache=True)
def singular_values3(J, out):
    """Singular values of a 3 x 3 matrix (descending, into ``out``) by one-sided Jacobi
    rotations of its columns (Hestenes), accurate to rounding relative to each value."""
    U = J.copy()
    for _ in range(30):
        rotated = False
        for p in range(2):
            for q in range(p + 1, 3):
                alpha = beta = gamma = 0.0
                for k in range(3):
                    alpha += U[k, p] * U[k, p]
                    beta += U[k, q] * U[k, q]
                    gamma += U[k, p] * U[k, q]
                if abs(gamma) <= 1e-15 * math.sqrt(alpha * beta):
                    continue
                rotated = True
                zeta = (beta - alpha) / (2.0 * gamma)
                t = 1.0 / (abs(zeta) + math.sqrt(1.0 + zeta * zeta))
                if zeta < 0.0:
                    t = -t
                c = 1.0 / math.sqrt(1.0 + t * t)
                s = c * t
                for k in range(3):
                    up, uq = U[k, p], U[k, q]
                    U[k, p] = c * up - s * uq
                    U[k, q] = s * up + c * uq
        if not rotated:
            break
    for j in range(3):
        out[j] = math.sqrt(U[0, j] * U[0, j] + U[1, j] * U[1, j] + U[2, j] * U[2, j])
    out.sort()
    out[0], out[2] = out[2], out[0]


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


@njit(cache=True)
def _all_finite(a):
    for v in a.flat:
        if not math.isfinite(v):
            return False
    return True


@njit(cache=True)
def _sign(v):
    """np.sign of a float."""
    return 1.0 if v > 0.0 else (-1.0 if v < 0.0 else v)


@njit(cache=True)
def _activations(b, a, inv_scale, z, xi):
    """xi = exp(min(a + b z - |z|^2 / s, 0)) (:meth:`RBFFamily.xi`)."""
    zz = 0.0
    for k in range(z.shape[0]):
        zz += z[k] * z[k]
    for i in range(b.shape[0]):
        arg = 0.0
        for k in range(z.shape[0]):
            arg += b[i, k] * z[k]
        xi[i] = math.exp(min(arg + a[i] - inv_scale * zz, 0.0))


@njit(cache=True)
def _matvec(A, v, out):
    """out = A v; for a family's weights the GL product (4): out[k] = theta_k . xi (31)."""
    for i in range(A.shape[0]):
        acc = 0.0
        for j in range(A.shape[1]):
            acc += A[i, j] * v[j]
        out[i] = acc


@njit(cache=True)
def _gl_matrix(W, xi, out):
    """GL product (4) of a matrix family: out[k, j] = theta_kj . xi (29), (30)."""
    for k in range(W.shape[0]):
        _matvec(W[k], xi, out[k])


@njit(cache=True)
def _euler_row(W, dt, gamma, rv, xi, out):
    """``out = W + dt gamma rv xi`` over one network's weights (N,); the number of
    non-finite new weights (a loop without branches, which vectorises)."""
    bad = 0
    for i in range(W.shape[0]):
        w = W[i] + dt * (gamma * (rv * xi[i]))
        out[i] = w
        bad += not abs(w) <= 1.7976931348623157e308
    return bad


@njit(cache=True)
def _euler_matrix(W, dt, gamma, r, v, xi, out):
    """``theta_kj + dt gamma (r_k v_j) xi`` (35), (36); False if a new weight is non-finite."""
    bad = 0
    for k in range(W.shape[0]):
        for j in range(W.shape[1]):
            bad += _euler_row(W[k, j], dt, gamma, r[k] * v[j], xi, out[k, j])
    return bad == 0


@njit(cache=True)
def _euler_vector(W, dt, gamma, r, xi, out):
    """``theta_k + dt gamma r_k xi`` (37); False if a new weight is non-finite."""
    bad = 0
    for k in range(W.shape[0]):
        bad += _euler_row(W[k], dt, gamma, r[k], xi, out[k])
    return bad == 0


@njit(cache=True)
def _tip_jacobian(lengths, q, J):
    """J_e of a 3-link arm (eq 11, :func:`coord_sim.arm.tip_jacobians`)."""
    phi = 0.0
    sx, cx = np.empty(3), np.empty(3)
    for j in range(3):
        phi += q[j]
        sx[j], cx[j] = lengths[j] * math.sin(phi), lengths[j] * math.cos(phi)
    J[0, 2], J[1, 2] = -sx[2], cx[2]
    J[0, 1], J[1, 1] = -(sx[2] + sx[1]), cx[2] + cx[1]
    J[0, 0], J[1, 0] = -(sx[2] + sx[1] + sx[0]), cx[2] + cx[1] + cx[0]
    J[2, 0] = J[2, 1] = J[2, 2] = 1.0


@njit(cache=True)
def _grasp_maps(points, theta, pinv_T, P):
    """``(J_o^T)^+ = J_o (J_o^T J_o)^-1`` and ``P = I - (J_o^T)^+ J_o^T`` (eq 9) of the
    stacked grasp Jacobians at object angle ``theta``
    (:func:`coord_sim.closed_chain.grasp_maps`); False if J_o^T J_o is singular."""
    m = points.shape[0]
    mn = 3 * m
    J = np.zeros((mn, 3))
    ct, st = math.cos(theta), math.sin(theta)
    for i in range(m):
        lx = points[i, 0] * ct + points[i, 1] * -st
        ly = points[i, 0] * st + points[i, 1] * ct
        J[3 * i, 0] = J[3 * i + 1, 1] = J[3 * i + 2, 2] = 1.0
        J[3 * i, 2], J[3 * i + 1, 2] = -ly, lx
    JtJ, inv = np.zeros((3, 3)), np.empty((3, 3))
    for a in range(3):
        for b in range(3):
            for k in range(mn):
                JtJ[a, b] += J[k, a] * J[k, b]
    if _inv3(JtJ, inv) == 0.0:
        return False
    for k in range(mn):
        for b in range(3):
            acc = 0.0
            for a in range(3):
                acc += J[k, a] * inv[a, b]
            pinv_T[k, b] = acc
    for k in range(mn):
        for l in range(mn):
            acc = 0.0
            for a in range(3):
                acc += pinv_T[k, a] * J[l, a]
            P[k, l] = (1.0 if k == l else 0.0) - acc
    return True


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


@njit(cache=True)
def control_step(lengths, bases, elbows, points, angles, b_D, a_D, s_D, b_C, a_C, s_C, b_G,
                 a_G, s_G, shared_xi, joint_inputs, ref_arm, sv_min, thresholds, torque_step,
                 torque_limit,
                 K_D, Lambda, K_I, F_Id, hold_K_p, hold_K_d, ref, scalars, paper_law, update,
                 dt, t_ref, q, dq, F_e, x, dx, F_Ic_prev,
                 tau_prev, has_prev, W_D, W_C, W_G, vectors, arms, DC, xi_D, xi_C, xi_G,
                 new_D, new_C, new_G):
    """One tracking step. ``ref`` (3, n) is the reference (x_od, x_od', x_od'') at the
    reference clock ``t_ref`` (:class:`coord_nn_control.reference_generator.ReferenceGenerator`
    computes it; the kernel only uses it). ``scalars`` = (k_s, boundary_layer, hold_K_q,
    gamma_D, gamma_C, gamma_G), checked finite like the arrays; ``update``: take the paper's Euler step of the
    weights. The singularity guard's thresholds (see :func:`guard_thresholds`): every arm's
    smallest singular value of J_e above ``sv_min``; ``thresholds`` = (look_lo, look_hi,
    slow): the condition number kappa outside [look_lo, look_hi) and below ``slow``, and from
    look_hi on the reference pose reachable with kappa_ref below ``slow`` (the clock keeps
    full speed). Returns (status, kappa, kappa_ref, rate_limited, clamped); the outputs go
    to the buffers (stacked: fewer arguments): ``vectors`` (10, n) = (u_M, x_od, x_od',
    x_od'', e_o, e_o', r_o, G^, x_or', x_or''), ``arms`` (4, m, n) = (tau limited, F_Ic,
    F_I, e_I), ``DC`` (2, n, n) = (D^, C^), xi_D, xi_C, xi_G (size 0 when shared with D),
    the new weights D, C, G (written only with ``update``)."""
    m, n = q.shape
    mn = m * n
    u_M, rx, rdx, rddx, e, de, r, G_hat, xr1, xr2 = (vectors[0], vectors[1], vectors[2],
                                                     vectors[3], vectors[4], vectors[5],
                                                     vectors[6], vectors[7], vectors[8],
                                                     vectors[9])
    tau, F_Ic, F_I, e_I = arms[0], arms[1], arms[2], arms[3]
    D_hat, C_hat = DC[0], DC[1]
    fallback = (FALLBACK, math.nan, math.nan, 0, 0)
    if not (math.isfinite(t_ref) and _all_finite(scalars) and _all_finite(q)
            and _all_finite(dq) and _all_finite(F_e) and _all_finite(x) and _all_finite(dx)
            and _all_finite(F_Ic_prev) and _all_finite(K_D) and _all_finite(Lambda)
            and _all_finite(K_I) and _all_finite(F_Id) and _all_finite(hold_K_p)
            and _all_finite(hold_K_d) and _all_finite(ref)):
        return fallback
    # singularity guard: every arm's J_e and its singular values
    J_e = np.empty((m, 3, 3))
    sigma = np.empty(3)
    kappa = 0.0
    for i in range(m):
        _tip_jacobian(lengths[i], q[i], J_e[i])
        singular_values3(J_e[i], sigma)
        if not sigma[2] > sv_min:
            return fallback
        kappa = max(kappa, sigma[0] / sigma[2])
    look_lo, look_hi, slow = thresholds[0], thresholds[1], thresholds[2]
    if not (kappa < slow and (kappa < look_lo or kappa >= look_hi)):
        return fallback
    # reference signals (25)-(28)
    for k in range(n):
        rx[k], rdx[k], rddx[k] = ref[0, k], ref[1, k], ref[2, k]
        e[k], de[k] = rx[k] - x[k], rdx[k] - dx[k]
        xr1[k] = rdx[k] + Lambda[k] * e[k]
        xr2[k] = rddx[k] + Lambda[k] * de[k]
        r[k] = xr1[k] - dx[k]
    # the look-ahead: condition number at the reference pose
    kappa_ref = math.nan
    if kappa >= look_hi:
        kappa_ref, ct, st = 0.0, math.cos(rx[2]), math.sin(rx[2])
        q_ref, J_ref = np.empty(3), np.empty((3, 3))
        for i in range(m):
            if not inverse_kinematics(lengths[i], bases[i], elbows[i],
                                      rx[0] + ct * points[i, 0] - st * points[i, 1],
                                      rx[1] + st * points[i, 0] + ct * points[i, 1],
                                      rx[2] + angles[i], q_ref):
                return fallback
            _tip_jacobian(lengths[i], q_ref, J_ref)
            singular_values3(J_ref, sigma)
            kappa_ref = max(kappa_ref, sigma[0] / sigma[2])
        if not kappa_ref < slow:
            return fallback
    # estimate (29)-(31)
    z, zc = np.empty(n), np.empty(2 * n)
    for k in range(n):
        z[k] = q[ref_arm, k] if joint_inputs else x[k]
        zc[k], zc[n + k] = z[k], (dq[ref_arm, k] if joint_inputs else dx[k])
    _activations(b_D, a_D, s_D, z, xi_D)
    _activations(b_C, a_C, s_C, zc, xi_C)
    if not shared_xi:
        _activations(b_G, a_G, s_G, z, xi_G)
    _gl_matrix(W_D, xi_D, D_hat)
    _gl_matrix(W_C, xi_C, C_hat)
    _matvec(W_G, xi_D if shared_xi else xi_G, G_hat)
    # motion law (34)
    k_s, layer = scalars[0], scalars[1]
    Dxr, Cxr = np.empty(n), np.empty(n)
    _matvec(D_hat, xr2, Dxr)
    _matvec(C_hat, xr1, Cxr)
    for k in range(n):
        slide = _sign(r[k]) if layer == 0.0 else min(max(r[k] / layer, -1.0), 1.0)
        u_M[k] = Dxr[k] + Cxr[k] + G_hat[k] + K_D[k] * r[k] + k_s * slide
    # internal force (9), (33) or the filtered law
    pinv_T, P = np.empty((mn, n)), np.empty((mn, mn))
    if not _grasp_maps(points, x[2], pinv_T, P):
        return fallback
    flat, F_Id_int, F_I_flat = np.empty(mn), np.empty(mn), np.empty(mn)
    for i in range(m):
        for j in range(n):
            flat[n * i + j] = F_e[i, j]
    _matvec(P, flat, F_I_flat)
    for i in range(m):
        for j in range(n):
            flat[n * i + j] = F_Id[i, j]
    _matvec(P, flat, F_Id_int)
    uniform = True
    for l in range(mn):
        uniform = uniform and K_I[l] == K_I[0]
        e_l = F_Id_int[l] - F_I_flat[l]
        paper = F_Id_int[l] + K_I[l] * e_l
        prev = F_Ic_prev[l // n, l % n]
        flat[l] = paper if paper_law else prev + (paper - prev) / (1.0 + K_I[l])
        F_I[l // n, l % n], e_I[l // n, l % n] = F_I_flat[l], e_l
    if not (paper_law or uniform):
        # per-component K_I: the step is (P (I + K_I) P)^+ (paper - prev), as
        # controller.internal_force_solve
        for l in range(mn):
            flat[l] = F_Id_int[l] + K_I[l] * (F_Id_int[l] - F_I_flat[l]) \
                - F_Ic_prev[l // n, l % n]
        M, d = np.empty((mn, mn)), np.empty(mn)
        _matvec(P, flat, d)
        for a in range(mn):
            for b in range(mn):
                acc = 0.0
                for c in range(mn):
                    acc += P[a, c] * (1.0 + K_I[c]) * P[c, b]
                M[a, b] = acc + (1.0 if a == b else 0.0) - P[a, b]
        y = np.linalg.solve(M, d)
        _matvec(P, y, d)
        for l in range(mn):
            flat[l] = F_Ic_prev[l // n, l % n] + d[l]
    F_Ic_flat, F = np.empty(mn), np.empty(mn)
    _matvec(P, flat, F_Ic_flat)
    _matvec(pinv_T, u_M, F)
    # torque (32): tau_i = J_ei^T (((J_o^T)^+ u_M)_i + F_Ic,i)
    raw = np.empty((m, n))
    for i in range(m):
        for j in range(n):
            F_Ic[i, j] = F_Ic_flat[n * i + j]
            F[n * i + j] += F_Ic[i, j]
        for j in range(n):
            acc = 0.0
            for k in range(n):
                acc += J_e[i, k, j] * F[n * i + k]
            raw[i, j] = acc
    if not (_all_finite(raw) and _all_finite(F_Ic) and _all_finite(u_M) and _all_finite(G_hat)):
        return fallback
    # the paper's adaptive laws (35)-(37), one Euler step
    if update and not (_euler_matrix(W_D, dt, scalars[3], r, xr2, xi_D, new_D)
                       and _euler_matrix(W_C, dt, scalars[4], r, xr1, xi_C, new_C)
                       and _euler_vector(W_G, dt, scalars[5], r, xi_D if shared_xi else xi_G,
                                         new_G)):
        return fallback
    nrate, nclamp = limit_torque(raw, tau_prev, has_prev, torque_step, torque_limit, tau)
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
