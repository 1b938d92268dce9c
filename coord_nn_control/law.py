"""The adaptive control law of Section 4, written once.

Pure numba functions on plain float arrays, one per equation group. The controller's checked
path (:class:`coord_nn_control.controller.AdaptiveController`), the continuous loop
(:func:`coord_nn_control.closed_loop.continuous_law`) and the compiled step
(:func:`coord_nn_control.kernels.control_step`) all call these, so a change of the law is a
change here. Results go to ``out`` buffers the caller owns (the compiled step allocates
nothing per equation); the chain kinematics they need (tip Jacobians, grasp maps, inverse
kinematics) are :mod:`coord_sim.kernels`' compiled ones.

Layout: ``n`` object coordinates, ``m`` arms, forces stacked arm by arm in ``mn`` vectors.

Worked example (one coordinate, Lambda = 2, K_D = 10, k_s = 0, estimates zero): x_od = 1,
x_od' = x_od'' = 0, x_o = 0.9 at rest gives e_o = 0.1, x_or' = 0.2, r_o = 0.2 and
u_M = K_D r_o = 2 N.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

#: Rows of :func:`reference_signals`' output.
E, DE, R, XR1, XR2 = 0, 1, 2, 3, 4


@njit(cache=True)
def all_finite(a) -> bool:
    """Every element of ``a`` is finite."""
    for v in a.flat:
        if not math.isfinite(v):
            return False
    return True


@njit(cache=True)
def sign(v: float) -> float:
    """np.sign of a float."""
    return 1.0 if v > 0.0 else (-1.0 if v < 0.0 else v)


@njit(cache=True)
def matvec(A, v, out) -> None:
    """``out = A v``."""
    for i in range(A.shape[0]):
        acc = 0.0
        for j in range(A.shape[1]):
            acc += A[i, j] * v[j]
        out[i] = acc


@njit(cache=True)
def reference_signals(ref, x, dx, Lambda, out) -> None:
    """Reference signals (25)-(28) from the desired motion ``ref`` (3, n) = (x_od, x_od',
    x_od'') and the object state ``x, x'``: ``out`` (5, n) = (e_o, e_o', r_o, x_or', x_or'')
    with ``e_o = x_od - x_o`` (25), ``x_or' = x_od' + Lambda e_o`` (26),
    ``r_o = x_or' - x_o'`` (27), ``x_or'' = x_od'' + Lambda e_o'`` (28)."""
    for k in range(x.shape[0]):
        e = ref[0, k] - x[k]
        de = ref[1, k] - dx[k]
        xr1 = ref[1, k] + Lambda[k] * e
        out[E, k], out[DE, k] = e, de
        out[XR1, k] = xr1
        out[XR2, k] = ref[2, k] + Lambda[k] * de
        out[R, k] = xr1 - dx[k]


#: exp's range reduction x = k ln 2 + r (Cody-Waite: ln 2 in two parts) and the smallest
#: argument whose exp is a normal number; below it :func:`exp_nonpositive` gives 0.
LN2_HI, LN2_LO, INV_LN2 = 6.93147180369123816490e-01, 1.90821492927058770002e-10, \
    1.44269504088896338700e+00
EXP_FLOOR = -708.0
#: The exponent :func:`exp_nonpositive` marks an underflow with.
_UNDERFLOW = -2000.0


@njit(cache=True)
def exp_nonpositive(x, k) -> None:
    """``x = exp(x)`` in place for arguments <= 0, within 2 ulp of ``math.exp`` (``k`` a
    scratch array of x's size): ``exp(r) 2^k`` with ``x = k ln 2 + r``, ``|r| <= ln 2 / 2``,
    ``exp(r)`` by its Taylor series to r^12 (below 1e-17 relative there) and ``2^k`` added
    to the exponent bits. Written without calls so that the compiler vectorises both loops,
    several times faster than a libm ``exp`` per element. Arguments below EXP_FLOOR give 0
    (exp there is below 3e-308, where an activation no longer counts); NaN stays NaN."""
    for i in range(x.shape[0]):
        v = x[i]
        under = v < EXP_FLOOR
        if under:
            v = EXP_FLOOR
        kk = np.floor(v * INV_LN2 + 0.5)
        r = (v - kk * LN2_HI) - kk * LN2_LO
        x[i] = 1.0 + r * (1.0 + r * (0.5 + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (
            1.0 / 120.0 + r * (1.0 / 720.0 + r * (1.0 / 5040.0 + r * (1.0 / 40320.0 + r * (
                1.0 / 362880.0 + r * (1.0 / 3628800.0 + r * (1.0 / 39916800.0 + r * (
                    1.0 / 479001600.0))))))))))))
        k[i] = _UNDERFLOW if under else (kk if kk == kk else 0.0)
    bits = x.view(np.int64)
    for i in range(x.shape[0]):
        e = k[i]
        bits[i] = bits[i] + (np.int64(e) << 52) if e > _UNDERFLOW else 0


@njit(cache=True)
def rbf_activations(b, a, inv_scale, z, xi) -> None:
    """Gaussian activations ``xi_i = exp(-|z - c_i|^2 / s)`` as
    ``exp(min(a_i + b_i . z - |z|^2 / s, 0))`` (:meth:`coord_nn_control.rbf.RBFFamily.xi`:
    ``b = 2 c / s``, ``a = -|c|^2 / s``), the exponentials by :func:`exp_nonpositive`. The
    products ``b_i . z`` of 3 and 6 inputs (the planar networks) are written out, the same
    sums in the same order as the loop that serves every other size."""
    zz = 0.0
    for k in range(z.shape[0]):
        zz += z[k] * z[k]
    c, d = inv_scale * zz, z.shape[0]
    if d == 3:
        z0, z1, z2 = z[0], z[1], z[2]
        for i in range(b.shape[0]):
            xi[i] = min(b[i, 0] * z0 + b[i, 1] * z1 + b[i, 2] * z2 + a[i] - c, 0.0)
    elif d == 6:
        z0, z1, z2, z3, z4, z5 = z[0], z[1], z[2], z[3], z[4], z[5]
        for i in range(b.shape[0]):
            xi[i] = min(b[i, 0] * z0 + b[i, 1] * z1 + b[i, 2] * z2 + b[i, 3] * z3
                        + b[i, 4] * z4 + b[i, 5] * z5 + a[i] - c, 0.0)
    else:
        for i in range(b.shape[0]):
            arg = 0.0
            for k in range(d):
                arg += b[i, k] * z[k]
            xi[i] = min(arg + a[i] - c, 0.0)
    exp_nonpositive(xi, np.empty(xi.shape[0]))


@njit(cache=True)
def gl_rows(W, xi, out, update, dt, gamma, rv, new) -> int:
    """``out[r] = W[r] . xi`` for the rows of ``W`` (R, N), each summed in node order, three
    rows at a time (independent sums, so the adds overlap); with ``update`` also one Euler
    step ``new[r] = W[r] + dt gamma rv[r] xi`` (35)-(37) in the same pass over the weights.
    Returns the number of non-finite new weights (0 without ``update``)."""
    rows, nodes = W.shape
    bad = 0
    r0 = 0
    while r0 < rows:
        r1 = min(r0 + 3, rows)
        if r1 - r0 == 3:
            w0, w1, w2 = W[r0], W[r0 + 1], W[r0 + 2]
            a0 = a1 = a2 = 0.0
            for i in range(nodes):
                a0 += w0[i] * xi[i]
                a1 += w1[i] * xi[i]
                a2 += w2[i] * xi[i]
            out[r0], out[r0 + 1], out[r0 + 2] = a0, a1, a2
        else:
            for r in range(r0, r1):
                acc = 0.0
                for i in range(nodes):
                    acc += W[r, i] * xi[i]
                out[r] = acc
        if update:
            for r in range(r0, r1):
                bad += _weight_row(W[r], dt, gamma, rv[r], xi, new[r])
        r0 = r1
    return bad


@njit(cache=True)
def gl_matrix(W, xi, out) -> None:
    """GL product (4) of a matrix family: ``out[k, j] = theta_kj . xi`` (29), (30)."""
    for k in range(W.shape[0]):
        gl_rows(W[k], xi, out[k], False, 0.0, 0.0, xi, W[k])


@njit(cache=True)
def motion_force(D, C, G, signals, K_D, k_s, boundary_layer, out) -> None:
    """Motion law (34): ``u_M = D^_M x_or'' + C^_M x_or' + G^_M + K_D r_o + k_s sgn(r_o)``,
    with ``sat(r_o / boundary_layer)`` for sgn when ``boundary_layer`` > 0; ``signals`` as
    :func:`reference_signals` gives them."""
    n = G.shape[0]
    for k in range(n):
        Dx = 0.0
        Cx = 0.0
        for j in range(n):
            Dx += D[k, j] * signals[XR2, j]
        for j in range(n):
            Cx += C[k, j] * signals[XR1, j]
        r = signals[R, k]
        slide = sign(r) if boundary_layer == 0.0 else min(max(r / boundary_layer, -1.0), 1.0)
        out[k] = Dx + Cx + G[k] + K_D[k] * r + k_s * slide


@njit(cache=True)
def internal_force_solve(P, K_I, b):
    """The internal force ``y = P y`` with ``P (I + K_I) y = P b``: ``(P (I + K_I) P)^+ b``,
    the inverse of ``I + K_I`` (diagonal, K_I >= 0) on the internal forces, the range of the
    projector ``P`` (9). ``P (I + K_I) P + (I - P)`` is the same map on the internal forces
    and the identity on their complement, so it is invertible and one solve gives ``y``
    (docs/strict_inputs.md derives it). For one common K_I it is ``P b / (1 + K_I)``."""
    mn = P.shape[0]
    M, d, y = np.empty((mn, mn)), np.empty(mn), np.empty(mn)
    for a in range(mn):
        for c in range(mn):
            acc = 0.0
            for k in range(mn):
                acc += P[a, k] * (1.0 + K_I[k]) * P[k, c]
            M[a, c] = acc + (1.0 if a == c else 0.0) - P[a, c]
    matvec(P, b, d)
    matvec(P, np.linalg.solve(M, d), y)
    return y


@njit(cache=True)
def uniform(K_I) -> bool:
    """One common K_I for every component: ``(I + K_I)`` then commutes with ``P`` and its
    inverse on the internal forces is ``1 / (1 + K_I)``."""
    for v in K_I:
        if v != K_I[0]:
            return False
    return True


@njit(cache=True)
def internal_force_command(P, F_I, F_Id, K_I, F_Ic_prev, paper_law, F_Ic, e_I) -> None:
    """Internal-force command from the measured internal force ``F_I`` (mn,) (9), all
    stacked: ``e_I = P F_Id - F_I`` and

    * ``paper_law``: (33), ``F_Ic = P (F_Id + K_I e_I)``;
    * else the sampled-data ``filtered`` law, ``F_Ic = P (F_Ic(k-1) + (I + K_I)_P^-1
      (F_Id + K_I e_I - F_Ic(k-1)))`` with ``(I + K_I)_P^-1`` the inverse of ``I + K_I`` on
      the internal forces (:func:`internal_force_solve`; ``1 / (1 + K_I)`` for one common
      K_I). Its fixed point is (33) solved with ``F_I = F_Ic + w``; in the sampled loop,
      where ``F_I(k+1) = F_Ic(k) + w``, it gets there in one step for any K_I >= 0, while
      (33) multiplies the error by ``-K_I`` every step.

    Example (one common K_I = 0.8, F_Id = 0, F_Ic(k-1) = 0, F_I = w): the filtered law
    commands ``-0.8 w / 1.8``, after which the measured internal force is ``w / 1.8`` and
    the next command ``-0.8 w / 1.8`` again: the fixed point."""
    mn = F_I.shape[0]
    F_Id_int, step = np.empty(mn), np.empty(mn)
    matvec(P, F_Id, F_Id_int)
    same = uniform(K_I)
    for l in range(mn):
        e = F_Id_int[l] - F_I[l]
        e_I[l] = e
        paper = F_Id_int[l] + K_I[l] * e
        if paper_law:
            step[l] = paper
        elif same:
            step[l] = F_Ic_prev[l] + (paper - F_Ic_prev[l]) / (1.0 + K_I[l])
        else:
            step[l] = paper - F_Ic_prev[l]
    if not (paper_law or same):
        y = internal_force_solve(P, K_I, step)
        for l in range(mn):
            step[l] = F_Ic_prev[l] + y[l]
    matvec(P, step, F_Ic)


@njit(cache=True)
def continuous_internal_force(P, F_Id, K_I, F_I0, F_Ic) -> None:
    """(33) solved exactly in continuous time, where the internal force is
    ``F_I = F_I0 + F_Ic`` (``F_I0`` that of the motion torque alone):
    ``P (I + K_I) F_Ic = P ((I + K_I) P F_Id - K_I F_I0)`` on the internal forces; for one
    common K_I ``F_Ic = P (P F_Id - K_I / (1 + K_I) F_I0)``."""
    mn = F_I0.shape[0]
    F_Id_int, b = np.empty(mn), np.empty(mn)
    matvec(P, F_Id, F_Id_int)
    if uniform(K_I):
        for l in range(mn):
            b[l] = F_Id_int[l] - K_I[l] / (1.0 + K_I[l]) * F_I0[l]
        matvec(P, b, F_Ic)
    else:
        for l in range(mn):
            b[l] = (1.0 + K_I[l]) * F_Id_int[l] - K_I[l] * F_I0[l]
        F_Ic[:] = internal_force_solve(P, K_I, b)


@njit(cache=True)
def joint_torque(J_e, pinv_T, u_M, F_Ic, tau) -> None:
    """Joint torque (32): ``tau_i = J_ei^T (((J_o^T)^+ u_M)_i + F_Ic,i)`` per arm i;
    ``J_e`` (m, n, n), ``pinv_T`` (mn, n), ``F_Ic`` and ``tau`` (m, n)."""
    m, n = F_Ic.shape
    F = np.empty(n)
    for i in range(m):
        for k in range(n):
            acc = 0.0
            for j in range(u_M.shape[0]):
                acc += pinv_T[n * i + k, j] * u_M[j]
            F[k] = acc + F_Ic[i, k]
        for j in range(n):
            acc = 0.0
            for k in range(n):
                acc += J_e[i, k, j] * F[k]
            tau[i, j] = acc


@njit(cache=True)
def _weight_row(W, dt, gamma, rv, xi, out) -> int:
    """``out = W + dt gamma rv xi`` over one network's weights (N,); the number of
    non-finite new weights (a loop without branches, which vectorises)."""
    bad = 0
    for i in range(W.shape[0]):
        w = W[i] + dt * (gamma * (rv * xi[i]))
        out[i] = w
        bad += not abs(w) <= 1.7976931348623157e308
    return bad


@njit(cache=True)
def weight_step_matrix(W, dt, gamma, r, v, xi, out) -> bool:
    """One Euler step of (35) / (36): ``theta_kj + dt gamma_k (r_o,k v_j) xi`` with
    ``v = x_or''`` (D) or ``x_or'`` (C); False if a new weight is non-finite."""
    bad = 0
    for k in range(W.shape[0]):
        for j in range(W.shape[1]):
            bad += _weight_row(W[k, j], dt, gamma, r[k] * v[j], xi, out[k, j])
    return bad == 0


@njit(cache=True)
def weight_step_vector(W, dt, gamma, r, xi, out) -> bool:
    """One Euler step of (37): ``theta_k + dt gamma r_o,k xi``; False if a new weight is
    non-finite."""
    bad = 0
    for k in range(W.shape[0]):
        bad += _weight_row(W[k], dt, gamma, r[k], xi, out[k])
    return bad == 0


@njit(cache=True)
def weight_rates_matrix(gamma, r, v, xi, out) -> None:
    """Rates (35) / (36) of a matrix family: ``theta_kj' = gamma r_o,k v_j xi`` with
    ``v = x_or''`` (D) or ``x_or'`` (C)."""
    for k in range(out.shape[0]):
        for j in range(out.shape[1]):
            rv = r[k] * v[j]
            for i in range(xi.shape[0]):
                out[k, j, i] = gamma * (rv * xi[i])


@njit(cache=True)
def weight_rates_vector(gamma, r, xi, out) -> None:
    """Rates (37) of a vector family: ``theta_k' = gamma r_o,k xi``."""
    for k in range(out.shape[0]):
        for i in range(xi.shape[0]):
            out[k, i] = gamma * (r[k] * xi[i])


@njit(cache=True)
def leak(W, W0, rate, rates) -> None:
    """The leakage of the sigma and e-modification remedies, in place:
    ``rates -= rate (theta - theta0)`` (``W``, ``W0``, ``rates`` flat, one family)."""
    for i in range(rates.shape[0]):
        rates[i] = rates[i] - rate * (W[i] - W0[i])


@njit(cache=True)
def project(W, W0, bound) -> bool:
    """The projection remedy, in place: the deviation ``theta - theta0`` of one family
    (flat) scaled back onto the ball of radius ``bound`` (Frobenius norm); True if it
    acted."""
    acc = 0.0
    for i in range(W.shape[0]):
        d = W[i] - W0[i]
        acc += d * d
    size = math.sqrt(acc)
    if not size > bound:
        return False
    scale = bound / size
    for i in range(W.shape[0]):
        W[i] = W0[i] + (W[i] - W0[i]) * scale
    return True
