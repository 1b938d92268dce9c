"""Compiled (numba) evaluation of the closed chain for time integration.

The same mathematics as :mod:`coord_sim.closed_chain` (eqs 5, 13-21), written for m arms of 3
links in the P form of Section 5 (a physical 3-link arm maps to P exactly, NOTES.md), so that an
RK4 step costs microseconds instead of a millisecond of small numpy calls. The numpy
implementation stays the reference and the public API; ``test_kernels.py`` checks that both
agree. The grasp frames (eq 12), the tip Jacobian (eq 11) and the inverse kinematics are
written once, here: :class:`coord_sim.rigid_object.RigidObject` and :mod:`coord_sim.arm` call
them (:func:`chain` unrolls :func:`tip_jacobian` for 3 links, sharing its sines and cosines
with J_e' and G). Errors come back as a status code; the caller re-evaluates with numpy to
raise the detailed error.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

OK, UNREACHABLE, SINGULAR, NONFINITE = 0, 1, 2, 3


# 3 x 3 products written out: numba's ``@`` calls BLAS, whose call costs more than the product
@njit(cache=True)
def _mm(A, B, out):
    """out = A B."""
    for r in range(3):
        for c in range(3):
            out[r, c] = A[r, 0] * B[0, c] + A[r, 1] * B[1, c] + A[r, 2] * B[2, c]


@njit(cache=True)
def _tmm(A, B, out):
    """out = A^T B."""
    for r in range(3):
        for c in range(3):
            out[r, c] = A[0, r] * B[0, c] + A[1, r] * B[1, c] + A[2, r] * B[2, c]


@njit(cache=True)
def _mv(A, v, out):
    """out = A v."""
    for r in range(3):
        out[r] = A[r, 0] * v[0] + A[r, 1] * v[1] + A[r, 2] * v[2]


@njit(cache=True)
def _tmv(A, v, out):
    """out = A^T v."""
    for r in range(3):
        out[r] = A[0, r] * v[0] + A[1, r] * v[1] + A[2, r] * v[2]


@njit(cache=True)
def _wrap(a):
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@njit(cache=True)
def inv3(M, out):
    """Inverse of a 3x3 matrix by cofactors; returns the determinant (0: ``out`` untouched)."""
    a, b, c = M[0, 0], M[0, 1], M[0, 2]
    d, e, f = M[1, 0], M[1, 1], M[1, 2]
    g, h, k = M[2, 0], M[2, 1], M[2, 2]
    A, B, C = e * k - f * h, f * g - d * k, d * h - e * g
    det = a * A + b * B + c * C
    if det == 0.0:
        return 0.0
    out[0, 0], out[1, 0], out[2, 0] = A / det, B / det, C / det
    out[0, 1], out[1, 1], out[2, 1] = (c * h - b * k) / det, (a * k - c * g) / det, \
        (b * g - a * h) / det
    out[0, 2], out[1, 2], out[2, 2] = (b * f - c * e) / det, (c * d - a * f) / det, \
        (a * e - b * d) / det
    return det


@njit(cache=True)
def inverse_kinematics(lengths, base, elbow, px, py, phi, q):
    """Joint angles ``q`` (3,) of a 3-link arm whose tip reaches ``(px, py, phi)``, elbow
    branch = sign of q2 (:func:`coord_sim.arm.inverse_kinematics_3r`); False if out of
    reach."""
    l1, l2, l3 = lengths[0], lengths[1], lengths[2]
    wx = px - l3 * math.cos(phi) - base[0]
    wy = py - l3 * math.sin(phi) - base[1]
    c2 = (wx * wx + wy * wy - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
    if abs(c2) > 1.0:
        return False
    q2 = elbow * math.acos(c2)
    q1 = _wrap(math.atan2(wy, wx) - math.atan2(l2 * math.sin(q2), l1 + l2 * math.cos(q2)))
    q[0], q[1], q[2] = q1, q2, _wrap(phi - q1 - q2)
    return True


@njit(cache=True)
def grasp_lever(point, ct, st):
    """``R(theta) r_i`` (eq 12): the grasp point ``r_i`` (2,) of the object frame in world
    axes, at ``ct, st = cos theta, sin theta``; the tip sits at ``p_o + R(theta) r_i``."""
    return ct * point[0] - st * point[1], st * point[0] + ct * point[1]


@njit(cache=True)
def grasp_jacobian(lx, ly, J):
    """``J_oi`` (eq 12) of the grasp at lever ``(lx, ly)`` (:func:`grasp_lever`) into ``J``
    (3, 3): ``x_ei' = J_oi x_o'``, ``J_oi = [[1, 0, -ly], [0, 1, lx], [0, 0, 1]]``."""
    J[:, :] = 0.0
    J[0, 0] = J[1, 1] = J[2, 2] = 1.0
    J[0, 2], J[1, 2] = -ly, lx


@njit(cache=True)
def grasp_jacobian_dot(lx, ly, omega, dJ):
    """``J_oi'`` of the grasp at lever ``(lx, ly)`` at object angular rate ``omega`` into
    ``dJ`` (3, 3): zero but for the last column ``(-lx omega, -ly omega, 0)``."""
    dJ[:, :] = 0.0
    dJ[0, 2], dJ[1, 2] = -lx * omega, -ly * omega


@njit(cache=True)
def grasp_frames(points, angles, x_o, omega, poses, J, dJ):
    """Every grasp of the object at ``x_o`` (3,) turning at ``omega``: the tip poses
    ``[p_o + R(theta) r_i, theta + alpha_i]`` into ``poses`` (m, 3), ``J_oi`` into ``J`` and
    ``J_oi'`` into ``dJ`` (m, 3, 3), of grasp points ``points`` (m, 2) and tip angles
    ``angles`` (m,)."""
    ct, st = math.cos(x_o[2]), math.sin(x_o[2])
    for i in range(points.shape[0]):
        lx, ly = grasp_lever(points[i], ct, st)
        poses[i, 0], poses[i, 1], poses[i, 2] = x_o[0] + lx, x_o[1] + ly, x_o[2] + angles[i]
        grasp_jacobian(lx, ly, J[i])
        grasp_jacobian_dot(lx, ly, omega, dJ[i])


@njit(cache=True)
def tip_jacobian(lengths, q, J):
    """J_e (3, n) of a planar n-link arm (eq 11) into ``J``: column j is
    ``[-sum_{k>=j} l_k sin phi_k, sum_{k>=j} l_k cos phi_k, 1]`` with ``phi = cumsum(q)``.
    The one implementation: :func:`coord_sim.arm.tip_jacobians` calls it per arm."""
    n = q.shape[0]
    phi = 0.0
    for j in range(n):                    # the terms l_j sin phi_j, l_j cos phi_j first
        phi += q[j]
        J[0, j], J[1, j] = lengths[j] * math.sin(phi), lengths[j] * math.cos(phi)
    acc_s = acc_c = 0.0
    for j in range(n - 1, -1, -1):
        acc_s += J[0, j]
        acc_c += J[1, j]
        J[0, j], J[1, j], J[2, j] = -acc_s, acc_c, 1.0


@njit(cache=True)
def tip_jacobians(lengths, q, J):
    """:func:`tip_jacobian` of every arm: ``lengths`` and ``q`` (m, n), ``J`` (m, 3, n)."""
    for i in range(q.shape[0]):
        tip_jacobian(lengths[i], q[i], J[i])


@njit(cache=True)
def inverse(M, out):
    """Inverse of a square matrix by Gauss-Jordan elimination with partial pivoting into
    ``out``; False if a pivot is zero (singular)."""
    n = M.shape[0]
    A = M.copy()
    for r in range(n):
        for c in range(n):
            out[r, c] = 1.0 if r == c else 0.0
    for c in range(n):
        p = c
        for r in range(c + 1, n):
            if abs(A[r, c]) > abs(A[p, c]):
                p = r
        if A[p, c] == 0.0 or not math.isfinite(A[p, c]):
            return False
        if p != c:
            for k in range(n):
                A[p, k], A[c, k] = A[c, k], A[p, k]
                out[p, k], out[c, k] = out[c, k], out[p, k]
        pivot = A[c, c]
        for k in range(n):
            A[c, k] /= pivot
            out[c, k] /= pivot
        for r in range(n):
            if r != c and A[r, c] != 0.0:
                f = A[r, c]
                for k in range(n):
                    A[r, k] -= f * A[c, k]
                    out[r, k] -= f * out[c, k]
    return True


@njit(cache=True)
def stacked_grasp_maps(J, pinv_T, P):
    """``(J_o^T)^+ = J_o (J_o^T J_o)^-1`` (mn, n), which distributes an object force over
    the end-effectors (32), and ``P = I - (J_o^T)^+ J_o^T`` (mn, mn), which maps
    end-effector forces to their internal part (eq 9), of the stacked grasp Jacobians
    ``J`` (mn, n) for any m and n (the 3 x 3 inverse by cofactors, else Gauss-Jordan); False
    if J_o^T J_o is singular."""
    mn, n = J.shape
    JtJ, inv = np.zeros((n, n)), np.empty((n, n))
    for a in range(n):
        for b in range(n):
            for k in range(mn):
                JtJ[a, b] += J[k, a] * J[k, b]
    if n == 3:
        if inv3(JtJ, inv) == 0.0:
            return False
    elif not inverse(JtJ, inv):
        return False
    for k in range(mn):
        for b in range(n):
            acc = 0.0
            for a in range(n):
                acc += J[k, a] * inv[a, b]
            pinv_T[k, b] = acc
    for k in range(mn):
        for l in range(mn):
            acc = 0.0
            for a in range(n):
                acc += pinv_T[k, a] * J[l, a]
            P[k, l] = (1.0 if k == l else 0.0) - acc
    return True


@njit(cache=True)
def grasp_maps(points, theta, pinv_T, P):
    """:func:`stacked_grasp_maps` of the planar grasp Jacobians (eq 12) at object angle
    ``theta`` (grasp points (m, 2) in the object frame); False if J_o^T J_o is singular."""
    m = points.shape[0]
    mn = 3 * m
    J = np.empty((mn, 3))
    ct, st = math.cos(theta), math.sin(theta)
    for i in range(m):
        lx, ly = grasp_lever(points[i], ct, st)
        grasp_jacobian(lx, ly, J[3 * i:3 * i + 3])
    return stacked_grasp_maps(J, pinv_T, P)


@njit(cache=True)
def chain(P, printed, lengths, bases, elbows, points, angles, mass, inertia, gravity,
          min_sv, y, tau, q, dq, J_e, dJ_e, J_o, dJ_o, A, dA, ddx, ddq, F_e, F_I, DM, CM, GM):
    """Evaluate the chain at ``y = [x_o, x_o']`` under ``tau`` (m, 3), filling the outputs
    (as :class:`ChainState`, :class:`ChainDynamics` and :class:`ObjectSpaceModel` hold
    them; F_I is the internal part of F_e, eq 9). Returns a status code.

    ``P`` (m, 9) with p7..p9 at the chain's gravity; ``printed`` (m,) selects the printed
    Coriolis matrix per arm.
    """
    m = P.shape[0]
    th, w = y[2], y[5]
    ct, st = math.cos(th), math.sin(th)
    DM[:, :] = 0.0
    CM[:, :] = 0.0
    GM[:] = 0.0
    # scratch in two allocations (each costs about as much as the arithmetic of an arm)
    mats = np.empty((2 * m + 9, 3, 3))
    Jinvs, Ds = mats[:m], mats[m:2 * m]
    D, C, T1, T2, T3, JtJ = (mats[2 * m], mats[2 * m + 1], mats[2 * m + 2], mats[2 * m + 3],
                             mats[2 * m + 4], mats[2 * m + 5])
    vecs = np.empty((2 * m + 6, 3))
    drift, bias = vecs[:m], vecs[m:2 * m]
    G, v1, v2, rhs, JtF = vecs[2 * m], vecs[2 * m + 1], vecs[2 * m + 2], vecs[2 * m + 3], \
        vecs[2 * m + 4]
    rhs[:] = 0.0
    dD = mats[2 * m + 6:]                     # zeroed where it is used
    for i in range(m):
        l1, l2, l3 = lengths[i, 0], lengths[i, 1], lengths[i, 2]
        # grasp pose and grasp Jacobians (eq 12)
        lx, ly = grasp_lever(points[i], ct, st)
        if not inverse_kinematics(lengths[i], bases[i], elbows[i], y[0] + lx, y[1] + ly,
                                  th + angles[i], q[i]):
            return UNREACHABLE
        q1, q2, q3 = q[i, 0], q[i, 1], q[i, 2]
        # tip Jacobian (eq 11)
        a1, a2 = q1, q1 + q2
        a3 = a2 + q3
        s1, s2_, s3_ = l1 * math.sin(a1), l2 * math.sin(a2), l3 * math.sin(a3)
        c1, c2_, c3_ = l1 * math.cos(a1), l2 * math.cos(a2), l3 * math.cos(a3)
        J = J_e[i]
        J[0, 2], J[1, 2] = -s3_, c3_
        J[0, 1], J[1, 1] = -(s2_ + s3_), c2_ + c3_
        J[0, 0], J[1, 0] = -(s1 + s2_ + s3_), c1 + c2_ + c3_
        J[2, 0] = J[2, 1] = J[2, 2] = 1.0
        Jinv = Jinvs[i]
        det = inv3(J, Jinv)
        fro = 0.0
        for r in range(3):
            for c in range(3):
                fro += J[r, c] * J[r, c]
        if det == 0.0:
            return SINGULAR
        if 2.0 * abs(det) / fro < min_sv:                # sigma_min >= 2 |det| / |J|_F^2
            if np.linalg.svd(J)[1].min() < min_sv:
                return SINGULAR
        Jo, dJo = J_o[i], dJ_o[i]
        grasp_jacobian(lx, ly, Jo)
        grasp_jacobian_dot(lx, ly, w, dJo)
        # A = J_e^-1 J_o, q' = A x_o' (eq 14)
        Ai = A[i]
        _mm(Jinv, Jo, Ai)
        _mv(Ai, y[3:], dq[i])
        d1, d2, d3 = dq[i, 0], dq[i, 1], dq[i, 2]
        f1, f2 = d1, d1 + d2
        f3 = f2 + d3
        dJ = dJ_e[i]
        dJ[0, 2], dJ[1, 2] = -c3_ * f3, -s3_ * f3
        dJ[0, 1], dJ[1, 1] = -(c2_ * f2 + c3_ * f3), -(s2_ * f2 + s3_ * f3)
        dJ[0, 0], dJ[1, 0] = -(c1 * f1 + c2_ * f2 + c3_ * f3), -(s1 * f1 + s2_ * f2 + s3_ * f3)
        dJ[2, 0] = dJ[2, 1] = dJ[2, 2] = 0.0
        _mm(dJ, Ai, T1)
        for r in range(3):
            for c in range(3):
                T1[r, c] = dJo[r, c] - T1[r, c]
        _mm(Jinv, T1, dA[i])
        # D, C (Christoffel or printed) and G of the P model (Section 5)
        p1, p2, p3, p4, p5, p6, p7, p8, p9 = (P[i, 0], P[i, 1], P[i, 2], P[i, 3], P[i, 4],
                                              P[i, 5], P[i, 6], P[i, 7], P[i, 8])
        cq2, cq3, cq23 = math.cos(q2), math.cos(q3), math.cos(q2 + q3)
        sq2, sq3, sq23 = math.sin(q2), math.sin(q3), math.sin(q2 + q3)
        D[0, 0] = p1 + 2 * p2 * cq2 + 2 * p3 * cq3 + 2 * p4 * cq23
        D[0, 1] = D[1, 0] = p5 + p2 * cq2 + 2 * p3 * cq3 + p4 * cq23
        D[0, 2] = D[2, 0] = p6 + p3 * cq3 + p4 * cq23
        D[1, 1] = p5 + 2 * p3 * cq3
        D[1, 2] = D[2, 1] = p6 + p3 * cq3
        D[2, 2] = p6
        if printed[i]:
            C[0, 0] = -p2 * d2 * sq2 - p3 * d3 * sq3 - p4 * (d2 + d3) * sq23
            C[0, 1] = -p2 * (d2 + d3) * sq2 - p3 * d3 * sq3 - p4 * f3 * sq23
            C[0, 2] = -p3 * f3 * sq3 - p4 * f3 * sq23
            C[1, 0] = p2 * d1 * sq2 - p3 * d3 * sq3 + p4 * d1 * sq23
            C[1, 1] = -p3 * d3 * sq3
            C[1, 2] = -p3 * f3 * sq3
            C[2, 0] = p3 * (d1 + d2) * sq3 + p4 * d1 * sq23
            C[2, 1] = p3 * (d1 + d2) * sq3
            C[2, 2] = 0.0
        else:
            # Christoffel symbols of D: C_kj = sum_i 1/2 (dD_kj/dq_i + dD_ki/dq_j - dD_ij/dq_k) q_i'
            dD[:, :, :] = 0.0
            a11, a12, a13 = -2 * p2 * sq2 - 2 * p4 * sq23, -p2 * sq2 - p4 * sq23, -p4 * sq23
            dD[1, 0, 0], dD[1, 0, 1], dD[1, 1, 0] = a11, a12, a12
            dD[1, 0, 2], dD[1, 2, 0] = a13, a13
            b11 = -2 * p3 * sq3 - 2 * p4 * sq23
            b12 = -2 * p3 * sq3 - p4 * sq23
            b13 = -p3 * sq3 - p4 * sq23
            dD[2, 0, 0], dD[2, 0, 1], dD[2, 1, 0] = b11, b12, b12
            dD[2, 0, 2], dD[2, 2, 0] = b13, b13
            dD[2, 1, 1] = -2 * p3 * sq3
            dD[2, 1, 2], dD[2, 2, 1] = -p3 * sq3, -p3 * sq3
            for k in range(3):
                for j in range(3):
                    acc = 0.0
                    for r in range(3):
                        acc += (dD[r, k, j] + dD[j, k, r] - dD[k, r, j]) * dq[i, r]
                    C[k, j] = 0.5 * acc
        g3 = p9 * math.cos(a3)
        g2 = p8 * math.cos(a2) + g3
        G[0], G[1], G[2] = p7 * math.cos(a1) + g2, g2, g3
        # object-space model (eqs 17-21), accumulated arm by arm
        _mv(dA[i], y[3:], drift[i])
        _mv(C, dq[i], v1)
        for r in range(3):
            bias[i, r] = v1[r] + G[r]
        Ds[i] = D
        _tmm(Ai, D, T1)                                   # A_i^T D_i
        _mm(T1, Ai, T2)
        DM += T2
        _mm(D, dA[i], T2)
        _mm(C, Ai, T3)
        T2 += T3
        _tmm(Ai, T2, T3)
        CM += T3
        _tmv(Ai, G, v1)
        GM += v1
        _mv(D, drift[i], v1)
        for r in range(3):
            v2[r] = tau[i, r] - bias[i, r] - v1[r]
        _tmv(Ai, v2, v1)
        rhs += v1
    DM[0, 0] += mass
    DM[1, 1] += mass
    DM[2, 2] += inertia
    rhs[1] -= mass * gravity
    GM[1] += mass * gravity
    if inv3(DM, T1) == 0.0:
        return NONFINITE
    _mv(T1, rhs, ddx)
    JtJ[:, :] = 0.0
    JtF[:] = 0.0
    for i in range(m):
        _mv(A[i], ddx, v1)
        for r in range(3):
            ddq[i, r] = v1[r] + drift[i, r]
        _mv(Ds[i], ddq[i], v1)
        for r in range(3):
            v2[r] = tau[i, r] - v1[r] - bias[i, r]
        _tmv(Jinvs[i], v2, F_e[i])                          # J_e^-T (tau - D q'' - C q' - G)
        # internal force (eq 9): F_I = F_e - J_o (J_o^T J_o)^-1 J_o^T F_e
        _tmm(J_o[i], J_o[i], T2)
        JtJ += T2
        _tmv(J_o[i], F_e[i], v1)
        JtF += v1
    for v in ddx:
        if not math.isfinite(v):
            return NONFINITE
    if inv3(JtJ, T2) == 0.0:
        return SINGULAR
    _mv(T2, JtF, v2)
    for i in range(m):
        _mv(J_o[i], v2, v1)
        for r in range(3):
            F_I[i, r] = F_e[i, r] - v1[r]
    return OK


@njit(cache=True)
def rk4(P, printed, lengths, bases, elbows, points, angles, mass, inertia, gravity, min_sv,
        y, tau, dt, out):
    """One RK4 step of ``dt`` with ``tau`` held; the new state goes to ``out``. Status code.
    The scratch of the four stages is two allocations; the stage states and the weighted
    sum are written element by element (the same sums as the array expressions)."""
    m = P.shape[0]
    arms = np.empty((5, m, 3))
    q, dq, ddq, F_e, F_I = arms[0], arms[1], arms[2], arms[3], arms[4]
    mats = np.empty((6, m, 3, 3))
    J_e, dJ_e, J_o, dJ_o, A, dA = mats[0], mats[1], mats[2], mats[3], mats[4], mats[5]
    small = np.empty(39)
    ddx, GM = small[0:3], small[3:6]
    DM, CM = small[6:15].reshape((3, 3)), small[15:24].reshape((3, 3))
    z = small[24:30]
    k = np.empty((4, 6))
    for stage in range(4):
        if stage == 0:
            for j in range(6):
                z[j] = y[j]
        else:
            h = dt if stage == 3 else 0.5 * dt
            for j in range(6):
                z[j] = y[j] + h * k[stage - 1, j]
        status = chain(P, printed, lengths, bases, elbows, points, angles, mass, inertia,
                       gravity, min_sv, z, tau, q, dq, J_e, dJ_e, J_o, dJ_o, A, dA, ddx, ddq,
                       F_e, F_I, DM, CM, GM)
        if status != OK:
            return status
        for j in range(3):
            k[stage, j] = z[3 + j]
            k[stage, 3 + j] = ddx[j]
    w = dt / 6.0
    for j in range(6):
        out[j] = y[j] + w * (((k[0, j] + 2.0 * k[1, j]) + 2.0 * k[2, j]) + k[3, j])
    return OK


@njit(cache=True)
def _chain_into(P, printed, lengths, bases, elbows, points, angles, mass, inertia, gravity,
                min_sv, y, tau, vectors, arms, mats, model):
    """:func:`chain` with its outputs in stacked buffers: ``vectors`` (4, 3) = x_o, x_o',
    x_o'', G_M (the first two rows are ``y``'s place, not written here); ``arms`` (5, m, 3) =
    q, q', q'', F_e, F_I; ``mats`` (6, m, 3, 3) = J_e, J_e', J_o, J_o', A, A'; ``model``
    (2, 3, 3) = D_M, C_M."""
    return chain(P, printed, lengths, bases, elbows, points, angles, mass, inertia, gravity,
                 min_sv, y, tau, arms[0], arms[1], mats[0], mats[1], mats[2], mats[3],
                 mats[4], mats[5], vectors[2], arms[2], arms[3], arms[4], model[0], model[1],
                 vectors[3])


@njit(cache=True)
def sampled(P, printed, lengths, bases, elbows, points, angles, mass, inertia, gravity,
            min_sv, y, tau, vectors, arms, mats, model):
    """:func:`chain` at ``y`` (copied to the first two rows of ``vectors``) into the stacked
    buffers of :func:`_chain_into`. Status code."""
    state = vectors.reshape(12)[:6]
    state[:] = y
    return _chain_into(P, printed, lengths, bases, elbows, points, angles, mass, inertia,
                       gravity, min_sv, state, tau, vectors, arms, mats, model)


@njit(cache=True)
def zoh(P, printed, lengths, bases, elbows, points, angles, mass, inertia, gravity, min_sv,
        y, tau, dt, vectors, arms, mats, model):
    """:func:`rk4` from ``y``, then :func:`chain` at the end state under the same ``tau``
    (what a sensor reads before the next command), into the stacked buffers of
    :func:`_chain_into` (the end state in the first two rows of ``vectors``). Status code."""
    state = vectors.reshape(12)[:6]
    status = rk4(P, printed, lengths, bases, elbows, points, angles, mass, inertia, gravity,
                 min_sv, y, tau, dt, state)
    if status != OK:
        return status
    return _chain_into(P, printed, lengths, bases, elbows, points, angles, mass, inertia,
                       gravity, min_sv, state, tau, vectors, arms, mats, model)
