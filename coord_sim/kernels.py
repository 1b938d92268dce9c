"""Compiled (numba) evaluation of the closed chain for time integration.

The same mathematics as :mod:`coord_sim.closed_chain` (eqs 5, 13-21), written for m arms of 3
links in the P form of Section 5 (a physical 3-link arm maps to P exactly, NOTES.md), so that an
RK4 step costs microseconds instead of a millisecond of small numpy calls. The numpy
implementation stays the reference and the public API; ``test_kernels.py`` checks that both
agree. Errors come back as a status code; the caller re-evaluates with numpy to raise the
detailed error.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

OK, UNREACHABLE, SINGULAR, NONFINITE = 0, 1, 2, 3


@njit(cache=True)
def _wrap(a):
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@njit(cache=True)
def _inv3(M, out):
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
def chain(P, printed, lengths, bases, elbows, points, angles, mass, inertia, gravity,
          min_sv, y, tau, q, dq, J_e, dJ_e, J_o, dJ_o, A, dA, ddx, ddq, F_e, DM, CM, GM):
    """Evaluate the chain at ``y = [x_o, x_o']`` under ``tau`` (m, 3), filling the outputs
    (as :class:`ChainState`, :class:`ChainDynamics` and :class:`ObjectSpaceModel` hold
    them). Returns a status code.

    ``P`` (m, 9) with p7..p9 at the chain's gravity; ``printed`` (m,) selects the printed
    Coriolis matrix per arm.
    """
    m = P.shape[0]
    th, w = y[2], y[5]
    ct, st = math.cos(th), math.sin(th)
    DM[:, :] = 0.0
    CM[:, :] = 0.0
    GM[:] = 0.0
    rhs = np.zeros(3)
    Jinvs = np.empty((m, 3, 3))
    D = np.empty((3, 3))
    C = np.empty((3, 3))
    G = np.empty(3)
    drift = np.empty((m, 3))
    bias = np.empty((m, 3))
    Ds = np.empty((m, 3, 3))
    for i in range(m):
        l1, l2, l3 = lengths[i, 0], lengths[i, 1], lengths[i, 2]
        # grasp pose and grasp Jacobians (eq 12)
        lx = ct * points[i, 0] - st * points[i, 1]
        ly = st * points[i, 0] + ct * points[i, 1]
        px, py, phi = y[0] + lx, y[1] + ly, th + angles[i]
        # inverse kinematics, elbow branch = sign of q2
        wx = px - l3 * math.cos(phi) - bases[i, 0]
        wy = py - l3 * math.sin(phi) - bases[i, 1]
        c2 = (wx * wx + wy * wy - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
        if abs(c2) > 1.0:
            return UNREACHABLE
        q2 = elbows[i] * math.acos(c2)
        q1 = _wrap(math.atan2(wy, wx) - math.atan2(l2 * math.sin(q2), l1 + l2 * math.cos(q2)))
        q3 = _wrap(phi - q1 - q2)
        q[i, 0], q[i, 1], q[i, 2] = q1, q2, q3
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
        det = _inv3(J, Jinv)
        fro = 0.0
        for r in range(3):
            for c in range(3):
                fro += J[r, c] * J[r, c]
        if det == 0.0:
            return SINGULAR
        if 2.0 * abs(det) / fro < min_sv:                # sigma_min >= 2 |det| / |J|_F^2
            if np.linalg.svd(J)[1].min() < min_sv:
                return SINGULAR
        Jo = J_o[i]
        Jo[:, :] = 0.0
        Jo[0, 0] = Jo[1, 1] = Jo[2, 2] = 1.0
        Jo[0, 2], Jo[1, 2] = -ly, lx
        dJo = dJ_o[i]
        dJo[:, :] = 0.0
        dJo[0, 2], dJo[1, 2] = -lx * w, -ly * w
        # A = J_e^-1 J_o, q' = A x_o' (eq 14)
        Ai = A[i]
        Ai[:, :] = Jinv @ Jo
        dq[i] = Ai @ y[3:]
        d1, d2, d3 = dq[i, 0], dq[i, 1], dq[i, 2]
        f1, f2 = d1, d1 + d2
        f3 = f2 + d3
        dJ = dJ_e[i]
        dJ[0, 2], dJ[1, 2] = -c3_ * f3, -s3_ * f3
        dJ[0, 1], dJ[1, 1] = -(c2_ * f2 + c3_ * f3), -(s2_ * f2 + s3_ * f3)
        dJ[0, 0], dJ[1, 0] = -(c1 * f1 + c2_ * f2 + c3_ * f3), -(s1 * f1 + s2_ * f2 + s3_ * f3)
        dJ[2, 0] = dJ[2, 1] = dJ[2, 2] = 0.0
        dA[i] = Jinv @ (dJo - dJ @ Ai)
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
            dD = np.zeros((3, 3, 3))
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
        drift[i] = dA[i] @ y[3:]
        bias[i] = C @ dq[i] + G
        Ds[i] = D
        DM += Ai.T @ D @ Ai
        CM += Ai.T @ (D @ dA[i] + C @ Ai)
        GM += Ai.T @ G
        rhs += Ai.T @ (tau[i] - bias[i] - D @ drift[i])
    DM[0, 0] += mass
    DM[1, 1] += mass
    DM[2, 2] += inertia
    rhs[1] -= mass * gravity
    GM[1] += mass * gravity
    ddx[:] = np.linalg.solve(DM, rhs)
    for i in range(m):
        ddq[i] = A[i] @ ddx + drift[i]
        wrench = tau[i] - Ds[i] @ ddq[i] - bias[i]
        F_e[i] = Jinvs[i].T @ wrench                       # J_e^-T (tau - D q'' - C q' - G)
    for v in ddx:
        if not math.isfinite(v):
            return NONFINITE
    return OK


@njit(cache=True)
def rk4(P, printed, lengths, bases, elbows, points, angles, mass, inertia, gravity, min_sv,
        y, tau, dt, out):
    """One RK4 step of ``dt`` with ``tau`` held; the new state goes to ``out``. Status code."""
    m = P.shape[0]
    q, dq, ddq, F_e = np.empty((m, 3)), np.empty((m, 3)), np.empty((m, 3)), np.empty((m, 3))
    J_e, dJ_e, J_o = np.empty((m, 3, 3)), np.empty((m, 3, 3)), np.empty((m, 3, 3))
    dJ_o, A, dA = np.empty((m, 3, 3)), np.empty((m, 3, 3)), np.empty((m, 3, 3))
    ddx, DM, CM, GM = np.empty(3), np.empty((3, 3)), np.empty((3, 3)), np.empty(3)
    k = np.empty((4, 6))
    z = y.copy()
    for stage in range(4):
        if stage > 0:
            h = dt if stage == 3 else 0.5 * dt
            z[:] = y + h * k[stage - 1]
        status = chain(P, printed, lengths, bases, elbows, points, angles, mass, inertia,
                       gravity, min_sv, z, tau, q, dq, J_e, dJ_e, J_o, dJ_o, A, dA, ddx, ddq,
                       F_e, DM, CM, GM)
        if status != OK:
            return status
        k[stage, :3] = z[3:]
        k[stage, 3:] = ddx
    out[:] = y + dt / 6.0 * (k[0] + 2.0 * k[1] + 2.0 * k[2] + k[3])
    return OK
