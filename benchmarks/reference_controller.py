"""A straightforward per-element implementation of the control law, for comparisons.

:class:`ReferenceController` computes exactly what
:meth:`coord_nn_control.controller.AdaptiveController.step` computes, but element by element
with plain Python floats and explicit loops, the way the paper writes the law down:

* activations per node, ``xi_i = exp(-|z - c_i|^2 / s)`` (``math.exp``);
* the GL product per element, ``D^_kj = sum_i theta_kji xi_i`` (loops over k, j and nodes);
* the motion law (34) per component, the internal-force command (33) or the sampled-data
  ``filtered`` law (as ``AdaptiveController.internal_force_command``), the torque (32) per arm
  with the pseudo-inverse ``(J_o^T)^+ = J_o (J_o^T J_o)^-1`` from a 3 x 3 inverse;
* the adaptive laws (35)-(37) per element and node, one Euler step of length dt.

It is built from an existing :class:`AdaptiveController` (its centres, variance, weights,
gains, kinematics and internal-force filter state are copied) and then runs on its own: it is
the yardstick that any optimisation of the vectorised core must keep matching
(``test/loop/test_reference.py``) and the per-element baseline of the benchmarks. Only the
singular-configuration guard falls back to the chain's SVD check, when the cheap determinant
bound (computed here per element) does not already settle it.
"""
from __future__ import annotations

import math

import numpy as np

from coord_nn_control.controller import (AdaptiveController, ControllerInputError,
                                         ControlOutput, Measurement)
from coord_nn_control.estimators import Estimate, NetworkEstimator, Weights
from coord_nn_control.trajectory import Reference
from coord_sim.errors import SingularConfigurationError

__all__ = ["ReferenceController"]


def _as_lists(value, shape: tuple[int, ...], name: str):
    """``value`` as nested Python lists of floats of ``shape``; raises ControllerInputError
    on a wrong shape or a non-finite element."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ControllerInputError(f"{name}: not a numeric array ({exc})") from None
    if arr.shape != shape:
        raise ControllerInputError(f"{name}: expected shape {shape}, got {arr.shape}")
    out = arr.tolist()
    flat = out if arr.ndim <= 1 else [v for row in out for v in row]
    for v in ([out] if arr.ndim == 0 else flat):
        if not math.isfinite(v):
            raise ControllerInputError(f"{name}: contains non-finite values {out}")
    return out


def _inverse3(a):
    """Inverse of a 3 x 3 matrix (lists) by cofactors."""
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = a
    c00 = a11 * a22 - a12 * a21
    c01 = a12 * a20 - a10 * a22
    c02 = a10 * a21 - a11 * a20
    det = a00 * c00 + a01 * c01 + a02 * c02
    if det == 0.0 or not math.isfinite(det):
        raise SingularConfigurationError("J_o^T J_o is singular")
    return [[c00 / det, (a02 * a21 - a01 * a22) / det, (a01 * a12 - a02 * a11) / det],
            [c01 / det, (a00 * a22 - a02 * a20) / det, (a02 * a10 - a00 * a12) / det],
            [c02 / det, (a01 * a20 - a00 * a21) / det, (a00 * a11 - a01 * a10) / det]]


class _Family:
    """One RBF family as plain lists: centres (N rows of d), 1/s."""

    def __init__(self, family):
        self.centres = family.centres.tolist()
        self.inv_scale = 1.0 / (family.variance * (1.0 if family.convention == "sigma2"
                                                   else 2.0))
        self.n_nodes = len(self.centres)

    def activations(self, z: list[float]) -> list[float]:
        """xi_i = exp(-|z - c_i|^2 / s), node by node."""
        xi = []
        for c in self.centres:
            dist2 = 0.0
            for d in range(len(z)):
                diff = z[d] - c[d]
                dist2 += diff * diff
            xi.append(math.exp(-dist2 * self.inv_scale))
        return xi


class ReferenceController:
    """Per-element twin of ``ctrl`` (an :class:`AdaptiveController` with a
    :class:`NetworkEstimator`): the same ``step(Measurement) -> ControlOutput``, the same
    weight updates, computed with Python loops. ``weights`` is a :class:`Weights` of arrays.

    Runtime gain changes are not mirrored: build a new one after ``ctrl.set_params``.
    """

    def __init__(self, ctrl: AdaptiveController):
        est = ctrl.estimator
        if not isinstance(est, NetworkEstimator):
            raise TypeError("ReferenceController needs a controller with RBF networks "
                            f"(NetworkEstimator), got {type(est).__name__}")
        fam_D, fam_C, fam_G = est.families
        self._fam_D, self._fam_C = _Family(fam_D), _Family(fam_C)
        self._G_shares_D = fam_G is fam_D
        self._fam_G = self._fam_D if self._G_shares_D else _Family(fam_G)
        self.joint_inputs = est.joint_inputs
        # weights: D[k][j][i], C[k][j][i], G[k][i] as Python floats
        w = ctrl.weights
        self._W_D, self._W_C, self._W_G = w.D.tolist(), w.C.tolist(), w.G.tolist()
        # gains
        g = ctrl.gains
        self.K_D = [float(v) for v in g.K_D]
        self.Lambda = [float(v) for v in g.Lambda]
        self.k_s, self.boundary_layer = float(g.k_s), float(g.boundary_layer)
        self.K_I = [float(v) for v in g.K_I]
        self.law = g.law
        self.gammas = tuple(float(v) for v in g.gammas)
        self.adapt = bool(g.adapt) and est.adaptive
        self.F_Id = [v for row in g.F_Id.tolist() for v in row]       # stacked, mn
        tr = ctrl.reference.paper            # the paper source's sinusoid (stamp start)
        self._traj = [[float(v) for v in a]
                      for a in (tr.offset, tr.amplitude, tr.omega, tr.phase)]
        self.measured_object = g.measured_object
        # kinematics (Assumption 3.3)
        kin = ctrl.kin
        self.m, self.n = kin.m, kin.n
        self._kin = kin
        self.lengths = kin.lengths.tolist()
        self.bases = kin._bases.tolist()
        self.points = kin.obj.points.tolist()
        self.angles = kin.obj.angles.tolist()
        self.min_singular_value = kin.min_singular_value
        self.ref_arm = ctrl.ref_arm
        self.dt = ctrl.dt
        self._F_Ic_prev = [v for row in ctrl.state.F_Ic_prev.tolist() for v in row]

    @property
    def weights(self) -> Weights:
        return Weights(np.array(self._W_D), np.array(self._W_C), np.array(self._W_G))

    # --- kinematics, per element ------------------------------------------------------------
    def _tip_jacobian(self, i: int, q_i: list[float]):
        """J_ei (3 x n): column j = [-sum_{k>=j} l_k sin phi_k, sum_{k>=j} l_k cos phi_k, 1]."""
        n, lengths = self.n, self.lengths[i]
        phi, acc = [], 0.0
        for j in range(n):
            acc += q_i[j]
            phi.append(acc)
        J = [[0.0] * n for _ in range(3)]
        for j in range(n):
            sx = sy = 0.0
            for k in range(n - 1, j - 1, -1):
                sx += lengths[k] * math.sin(phi[k])
                sy += lengths[k] * math.cos(phi[k])
            J[0][j], J[1][j], J[2][j] = -sx, sy, 1.0
        return J

    def _lever(self, theta: float):
        """R(theta) r_i for every grasp."""
        c, s = math.cos(theta), math.sin(theta)
        return [(rx * c - ry * s, rx * s + ry * c) for rx, ry in self.points]

    def _grasp_jacobians(self, theta: float):
        """J_oi = [[1, 0, -l_y], [0, 1, l_x], [0, 0, 1]] per arm."""
        return [[[1.0, 0.0, -ly], [0.0, 1.0, lx], [0.0, 0.0, 1.0]]
                for lx, ly in self._lever(theta)]

    def _check_singular(self, J_e) -> None:
        """sigma_min >= 2 |det J| / |J|_F^2 per arm; the SVD check only when that fails."""
        for J in J_e:
            (a, b, c), (d, e, f), (g, h, k) = J
            det = a * (e * k - f * h) - b * (d * k - f * g) + c * (d * h - e * g)
            frob = sum(v * v for row in J for v in row)
            if not 2.0 * abs(det) / frob >= self.min_singular_value:
                self._kin.check_singular(np.array(J_e))
                return

    def _object_state_from_arm(self, q_i, dq_i):
        """Remark 4.1: x_o from arm i's tip (forward kinematics), x_o' = J_oi^-1 J_ei q_i'."""
        i = self.ref_arm
        bx, by = self.bases[i]
        x, y, phi = bx, by, 0.0
        for j in range(self.n):
            phi += q_i[j]
            x += self.lengths[i][j] * math.cos(phi)
            y += self.lengths[i][j] * math.sin(phi)
        theta = (phi - self.angles[i] + math.pi) % (2.0 * math.pi) - math.pi
        lx, ly = self._lever(theta)[i]
        x_o = [x - lx, y - ly, theta]
        J = self._tip_jacobian(i, q_i)
        v = [sum(J[r][j] * dq_i[j] for j in range(self.n)) for r in range(3)]
        # J_oi^-1 v: dtheta = v_3, dx = v_1 + l_y dtheta, dy = v_2 - l_x dtheta
        return x_o, [v[0] + ly * v[2], v[1] - lx * v[2], v[2]]

    # --- the law ----------------------------------------------------------------------------
    def step(self, meas: Measurement) -> ControlOutput:
        """One control step, as AdaptiveController.step, element by element."""
        m, n = self.m, self.n
        mn = m * n
        q = _as_lists(meas.q, (m, n), "q")
        dq = _as_lists(meas.dq, (m, n), "dq")
        F_e = _as_lists(meas.F_e, (m, n), "F_e")
        t = _as_lists(meas.t, (), "t")
        if self.measured_object:
            if meas.x_o is None or meas.dx_o is None:
                raise ControllerInputError("object_state_source is 'measured' but the "
                                           "measurement has no object state")
            x, dx = _as_lists(meas.x_o, (n,), "x_o"), _as_lists(meas.dx_o, (n,), "dx_o")
        else:
            x, dx = self._object_state_from_arm(q[self.ref_arm], dq[self.ref_arm])

        # reference signals (25)-(28)
        off, amp, omega, phase = self._traj
        xd, dxd, ddxd = [], [], []
        for k in range(n):
            arg = omega[k] * t + phase[k]
            c, s = math.cos(arg), math.sin(arg)
            xd.append(off[k] + amp[k] * c)
            dxd.append(-amp[k] * omega[k] * s)
            ddxd.append(-amp[k] * omega[k] ** 2 * c)
        e = [xd[k] - x[k] for k in range(n)]
        de = [dxd[k] - dx[k] for k in range(n)]
        xr1 = [dxd[k] + self.Lambda[k] * e[k] for k in range(n)]
        xr2 = [ddxd[k] + self.Lambda[k] * de[k] for k in range(n)]
        r = [xr1[k] - dx[k] for k in range(n)]

        # activations per node and the GL product per element (29)-(31)
        if self.joint_inputs:
            z3, z6 = q[self.ref_arm], q[self.ref_arm] + dq[self.ref_arm]
        else:
            z3, z6 = x, x + dx
        xi_D = self._fam_D.activations(z3)
        xi_C = self._fam_C.activations(z6)
        xi_G = xi_D if self._G_shares_D else self._fam_G.activations(z3)
        D_hat = [[0.0] * n for _ in range(n)]
        C_hat = [[0.0] * n for _ in range(n)]
        G_hat = [0.0] * n
        for k in range(n):
            for j in range(n):
                w, acc = self._W_D[k][j], 0.0
                for i in range(len(xi_D)):
                    acc += w[i] * xi_D[i]
                D_hat[k][j] = acc
                w, acc = self._W_C[k][j], 0.0
                for i in range(len(xi_C)):
                    acc += w[i] * xi_C[i]
                C_hat[k][j] = acc
            w, acc = self._W_G[k], 0.0
            for i in range(len(xi_G)):
                acc += w[i] * xi_G[i]
            G_hat[k] = acc

        # motion law (34), per component
        u_M = []
        for k in range(n):
            if self.boundary_layer == 0.0:
                sliding = 1.0 if r[k] > 0 else (-1.0 if r[k] < 0 else 0.0)
            else:
                sliding = min(1.0, max(-1.0, r[k] / self.boundary_layer))
            u = G_hat[k] + self.K_D[k] * r[k] + self.k_s * sliding
            for j in range(n):
                u += D_hat[k][j] * xr2[j] + C_hat[k][j] * xr1[j]
            u_M.append(u)

        # J_o stacked (mn x n), (J_o^T J_o)^-1 and the projector P = I - J_o (J_o^T J_o)^-1 J_o^T
        J_o = [row for Ji in self._grasp_jacobians(x[2]) for row in Ji]
        JtJ = [[sum(J_o[a][b] * J_o[a][c] for a in range(mn)) for c in range(n)]
               for b in range(n)]
        inv = _inverse3(JtJ)
        pinvT = [[sum(J_o[a][b] * inv[b][c] for b in range(n)) for c in range(n)]
                 for a in range(mn)]                             # J_o (J_o^T J_o)^-1
        P = [[(1.0 if a == b else 0.0) - sum(pinvT[a][c] * J_o[b][c] for c in range(n))
              for b in range(mn)] for a in range(mn)]

        # internal force: measured F_I = P F_e (9), e_I, the command (33) or the filtered law
        F_e_flat = [v for row in F_e for v in row]
        F_I = [sum(P[a][b] * F_e_flat[b] for b in range(mn)) for a in range(mn)]
        F_Id = [sum(P[a][b] * self.F_Id[b] for b in range(mn)) for a in range(mn)]
        e_I = [F_Id[a] - F_I[a] for a in range(mn)]
        paper = [F_Id[a] + self.K_I[a] * e_I[a] for a in range(mn)]
        if self.law == "paper":
            pre = paper
        else:
            prev = self._F_Ic_prev
            pre = [prev[a] + (paper[a] - prev[a]) / (1.0 + self.K_I[a]) for a in range(mn)]
        F_Ic = [sum(P[a][b] * pre[b] for b in range(mn)) for a in range(mn)]

        # torque (32) per arm: tau_i = J_ei^T (((J_o^T)^+ u_M)_i + F_Ic,i)
        J_e = [self._tip_jacobian(i, q[i]) for i in range(m)]
        self._check_singular(J_e)
        tau = []
        for i in range(m):
            F_i = [sum(pinvT[i * n + a][c] * u_M[c] for c in range(n)) + F_Ic[i * n + a]
                   for a in range(n)]
            tau.append([sum(J_e[i][a][j] * F_i[a] for a in range(n)) for j in range(n)])
        if not all(math.isfinite(v) for row in tau for v in row):
            raise ControllerInputError(f"non-finite torque from finite input at t={t}")
        self._F_Ic_prev = F_Ic

        # adaptive laws (35)-(37), one Euler step per element and node
        if self.adapt:
            dt = self.dt
            g_D, g_C, g_G = self.gammas
            for k in range(n):
                for j in range(n):
                    a_D = dt * g_D * r[k] * xr2[j]
                    w = self._W_D[k][j]
                    for i in range(len(xi_D)):
                        w[i] += a_D * xi_D[i]
                    a_C = dt * g_C * r[k] * xr1[j]
                    w = self._W_C[k][j]
                    for i in range(len(xi_C)):
                        w[i] += a_C * xi_C[i]
                a_G = dt * g_G * r[k]
                w = self._W_G[k]
                for i in range(len(xi_G)):
                    w[i] += a_G * xi_G[i]

        arr = np.array
        xi = (arr(xi_D), arr(xi_C), arr(xi_G))
        return ControlOutput(arr(tau), arr(u_M), arr(F_Ic).reshape(m, n), arr(x), arr(dx),
                             Reference(arr(xd), arr(dxd), arr(ddxd)), arr(e), arr(de), arr(r),
                             arr(F_I).reshape(m, n), arr(e_I).reshape(m, n),
                             Estimate(arr(D_hat), arr(C_hat), arr(G_hat), xi))
