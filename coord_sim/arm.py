"""Planar serial arms with revolute joints: kinematics and joint-space dynamics (eq 5).

Conventions (NOTES.md): world x right, y up, gravity along -y; ``q[0]`` is measured from the +x
axis, the other joints relative to the previous link; the tip pose is ``(x, y, phi)`` with
``phi = sum(q)``.

Two dynamic models share one kinematic base class:

* :class:`PaperArm`, the 3-link model of Section 5 written with the parameter vector P;
* :class:`PhysicalArm`, any number of links from masses, lengths, centres of mass and inertias.

Both give ``D(q)``, ``dD/dq`` and ``G(q)``; the Coriolis matrix follows from ``dD/dq`` by
Christoffel symbols, so ``D' - 2C`` is skew-symmetric by construction.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from coord_sim import kernels
from coord_sim.errors import InvalidInputError, UnreachablePoseError, finite_array

#: The gravitational acceleration the paper's P vector was printed for (p7..p9 contain g).
PAPER_GRAVITY = 9.81


def wrap_angle(angle):
    """Wrap angles to [-pi, pi)."""
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


def _reverse_cumsum(x: np.ndarray) -> np.ndarray:
    return np.cumsum(x[..., ::-1], axis=-1)[..., ::-1]


# Kinematics of a stack of arms: lengths (m, n), q and dq (m, n); used per arm and per chain.
def tip_jacobians(lengths: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Tip Jacobians (m, 3, n): column j is ``[-sum_{k>=j} l_k sin phi_k,
    sum_{k>=j} l_k cos phi_k, 1]`` with ``phi = cumsum(q)`` (the compiled
    :func:`coord_sim.kernels.tip_jacobians`)."""
    q = np.ascontiguousarray(q, dtype=float)
    J = np.empty((q.shape[0], 3, q.shape[1]))
    kernels.tip_jacobians(np.ascontiguousarray(lengths, dtype=float), q, J)
    return J


def tip_jacobians_dot(lengths: np.ndarray, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """Time derivatives of :func:`tip_jacobians` along ``dq`` (m, 3, n)."""
    phi, dphi = np.cumsum(q, axis=-1), np.cumsum(dq, axis=-1)
    dJ = np.zeros((q.shape[0], 3, q.shape[1]))
    dJ[:, 0] = -_reverse_cumsum(lengths * np.cos(phi) * dphi)
    dJ[:, 1] = -_reverse_cumsum(lengths * np.sin(phi) * dphi)
    return dJ


def inverse_kinematics_3r(lengths: np.ndarray, bases: np.ndarray, elbows: np.ndarray,
                          poses: np.ndarray) -> np.ndarray:
    """Joint angles (m, 3) of 3-link arms whose tips reach ``poses`` (m, 3); ``elbows`` (m,)
    is the sign of q2 (the compiled :func:`coord_sim.kernels.inverse_kinematics` per arm).
    Raises UnreachablePoseError naming the first arm out of reach."""
    lengths, bases, poses = (np.ascontiguousarray(a, dtype=float) for a in (lengths, bases, poses))
    q = np.empty((poses.shape[0], 3))
    for i in range(poses.shape[0]):
        if not kernels.inverse_kinematics(lengths[i], bases[i], float(elbows[i]), poses[i, 0],
                                          poses[i, 1], poses[i, 2], q[i]):
            l1, l2, l3 = lengths[i]
            wx = poses[i, 0] - l3 * np.cos(poses[i, 2]) - bases[i, 0]
            wy = poses[i, 1] - l3 * np.sin(poses[i, 2]) - bases[i, 1]
            raise UnreachablePoseError(
                f"arm {i + 1}: tip pose {poses[i].tolist()} out of reach: wrist at distance "
                f"{np.hypot(wx, wy):.4f} from the base, reachable range "
                f"[{abs(l1 - l2):.4f}, {l1 + l2:.4f}]")
    return q


def christoffel_coriolis(dD: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """Coriolis matrix from the inertia derivative by Christoffel symbols of the first kind.

    ``dD[i, k, j] = dD_kj / dq_i``; returns ``C`` with
    ``C_kj = sum_i 1/2 (dD_kj/dq_i + dD_ki/dq_j - dD_ij/dq_k) dq_i``.
    """
    n = dq.shape[0]
    return 0.5 * ((dq @ dD.reshape(n, n * n)).reshape(n, n) + (dD @ dq).T - dq @ dD)


class PlanarArm:
    """Kinematics of a planar serial arm; subclasses add the dynamics.

    Parameters
    ----------
    lengths : link lengths (n,), the last one up to the tip (grasp point).
    base : position of joint 1 in the world frame (2,).
    elbow : +1 or -1, the sign of ``q[1]`` that inverse kinematics returns.
    """

    def __init__(self, lengths, base=(0.0, 0.0), elbow: int = 1):
        lengths = np.asarray(lengths, dtype=float)
        if lengths.ndim != 1 or lengths.size < 1:
            raise InvalidInputError(f"lengths: expected a non-empty vector, got {lengths!r}")
        self.lengths = finite_array(lengths, lengths.shape, "lengths")
        if np.any(self.lengths <= 0):
            raise InvalidInputError(f"lengths must be positive, got {self.lengths.tolist()}")
        self.base = finite_array(base, (2,), "base")
        if elbow not in (1, -1):
            raise InvalidInputError(f"elbow must be +1 or -1, got {elbow!r}")
        self.elbow = int(elbow)
        self.n = self.lengths.size

    def _q(self, q) -> np.ndarray:
        return finite_array(q, (self.n,), "q")

    def forward_kinematics(self, q) -> np.ndarray:
        """Tip pose ``[x, y, phi]`` in the world frame."""
        phi = np.cumsum(self._q(q))
        return np.array([self.base[0] + self.lengths @ np.cos(phi),
                         self.base[1] + self.lengths @ np.sin(phi), phi[-1]])

    def jacobian(self, q) -> np.ndarray:
        """Tip Jacobian ``J_e`` (3 x n) with ``x_e' = J_e q'`` (eq 11)."""
        return tip_jacobians(self.lengths[None], self._q(q)[None])[0]

    def jacobian_dot(self, q, dq) -> np.ndarray:
        """Time derivative ``J_e'`` of the tip Jacobian along ``q'``."""
        dq = finite_array(dq, (self.n,), "dq")
        return tip_jacobians_dot(self.lengths[None], self._q(q)[None], dq[None])[0]

    def inverse_kinematics(self, pose) -> np.ndarray:
        """Joint angles that put the tip at ``pose = [x, y, phi]`` (3 links only).

        The elbow branch is the sign of ``q[1]`` given at construction.
        Raises UnreachablePoseError when the wrist point is out of reach.

        >>> arm = PaperArm(PAPER_P, lengths=(1.0, 1.0, 0.2))
        >>> np.round(arm.forward_kinematics(arm.inverse_kinematics([1.0, 1.0, 0.3])), 12)
        array([1. , 1. , 0.3])
        """
        if self.n != 3:
            raise InvalidInputError(f"inverse kinematics needs 3 links, this arm has {self.n}")
        pose = finite_array(pose, (3,), "pose")
        return inverse_kinematics_3r(self.lengths[None], self.base[None],
                                     np.array([self.elbow]), pose[None])[0]

    # --- dynamics, eq (5): D(q) q'' + C(q, q') q' + G(q) + J_e^T F_e = tau ---------------
    # Public methods check their arguments; subclasses implement the unchecked _methods.
    def inertia_matrix(self, q) -> np.ndarray:
        """Symmetric positive definite inertia matrix ``D(q)`` (n x n)."""
        return self._inertia(self._q(q))

    def inertia_derivative(self, q) -> np.ndarray:
        """``dD[i] = dD/dq_i`` (n x n x n)."""
        return self._inertia_derivative(self._q(q))

    def coriolis_matrix(self, q, dq) -> np.ndarray:
        """Coriolis and centrifugal matrix ``C(q, q')`` from Christoffel symbols of ``D``."""
        return self._coriolis(self._q(q), finite_array(dq, (self.n,), "dq"))

    def gravity_vector(self, q) -> np.ndarray:
        """Gravity torques ``G(q) = dU/dq``."""
        return self._gravity(self._q(q))

    def potential_energy(self, q) -> float:
        """Potential energy ``U(q)`` whose gradient is :meth:`gravity_vector`."""
        return self._potential(self._q(q))

    def kinetic_energy(self, q, dq) -> float:
        """``1/2 q'^T D(q) q'``."""
        dq = finite_array(dq, (self.n,), "dq")
        return 0.5 * float(dq @ self.inertia_matrix(q) @ dq)

    def _coriolis(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        return christoffel_coriolis(self._inertia_derivative(q), dq)

    def _inertia(self, q: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _inertia_derivative(self, q: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _gravity(self, q: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _potential(self, q: np.ndarray) -> float:
        raise NotImplementedError


class PaperArm(PlanarArm):
    """The 3-link arm of Section 5 with parameter vector ``P = [p1 .. p9]``.

    ``P`` is used as printed: p7..p9 hold g, and ``gravity`` scales them by
    ``gravity / PAPER_GRAVITY`` (0 switches gravity off). ``coriolis="printed"`` selects the
    Coriolis matrix as printed in the paper, which is not consistent with ``D`` (NOTES.md);
    the default ``"christoffel"`` is.
    """

    def __init__(self, P, lengths=(1.0, 1.0, 0.2), base=(0.0, 0.0), elbow: int = 1,
                 gravity: float = PAPER_GRAVITY, coriolis: str = "christoffel"):
        super().__init__(lengths, base, elbow)
        if self.n != 3:
            raise InvalidInputError("the paper's P model is a 3-link arm")
        self.P = finite_array(P, (9,), "P")
        if coriolis not in ("christoffel", "printed"):
            raise InvalidInputError(f"coriolis must be 'christoffel' or 'printed', got {coriolis!r}")
        self.coriolis = coriolis
        self._p = tuple(float(v) for v in self.P[:6])
        self._pg = tuple(float(v) * float(gravity) / PAPER_GRAVITY for v in self.P[6:9])

    def _inertia(self, q) -> np.ndarray:
        p1, p2, p3, p4, p5, p6 = self._p
        c2, c3, c23 = math.cos(q[1]), math.cos(q[2]), math.cos(q[1] + q[2])
        d12 = p5 + p2 * c2 + 2 * p3 * c3 + p4 * c23
        d13 = p6 + p3 * c3 + p4 * c23
        d23 = p6 + p3 * c3
        return np.array([[p1 + 2 * p2 * c2 + 2 * p3 * c3 + 2 * p4 * c23, d12, d13],
                         [d12, p5 + 2 * p3 * c3, d23], [d13, d23, p6]])

    def _inertia_derivative(self, q) -> np.ndarray:
        _, p2, p3, p4, _, _ = self._p
        s2, s3, s23 = math.sin(q[1]), math.sin(q[2]), math.sin(q[1] + q[2])
        a11, a12, a13 = -2 * p2 * s2 - 2 * p4 * s23, -p2 * s2 - p4 * s23, -p4 * s23
        b11, b12, b13 = -2 * p3 * s3 - 2 * p4 * s23, -2 * p3 * s3 - p4 * s23, -p3 * s3 - p4 * s23
        b22, b23 = -2 * p3 * s3, -p3 * s3
        return np.array([np.zeros((3, 3)),
                         [[a11, a12, a13], [a12, 0.0, 0.0], [a13, 0.0, 0.0]],
                         [[b11, b12, b13], [b12, b22, b23], [b13, b23, 0.0]]])

    def _coriolis(self, q, dq) -> np.ndarray:
        if self.coriolis == "christoffel":
            return super()._coriolis(q, dq)
        return printed_coriolis(self.P, q, dq)

    def _gravity(self, q) -> np.ndarray:
        p7, p8, p9 = self._pg
        a1 = q[0]
        a2 = a1 + q[1]
        g3 = p9 * math.cos(a2 + q[2])
        g2 = p8 * math.cos(a2) + g3
        return np.array([p7 * math.cos(a1) + g2, g2, g3])

    def _potential(self, q) -> float:
        p7, p8, p9 = self._pg
        a1 = q[0]
        a2 = a1 + q[1]
        return p7 * math.sin(a1) + p8 * math.sin(a2) + p9 * math.sin(a2 + q[2])


def printed_coriolis(P, q, dq) -> np.ndarray:
    """The Coriolis matrix exactly as printed in Section 5 (inconsistent with D; NOTES.md)."""
    _, p2, p3, p4 = P[:4]
    _, q2, q3 = q
    d1, d2, d3 = dq
    s2, s3, s23 = math.sin(q2), math.sin(q3), math.sin(q2 + q3)
    d123 = d1 + d2 + d3
    return np.array([
        [-p2 * d2 * s2 - p3 * d3 * s3 - p4 * (d2 + d3) * s23,
         -p2 * (d2 + d3) * s2 - p3 * d3 * s3 - p4 * d123 * s23,
         -p3 * d123 * s3 - p4 * d123 * s23],
        [p2 * d1 * s2 - p3 * d3 * s3 + p4 * d1 * s23, -p3 * d3 * s3, -p3 * d123 * s3],
        [p3 * (d1 + d2) * s3 + p4 * d1 * s23, p3 * (d1 + d2) * s3, 0.0],
    ])


@dataclass(frozen=True)
class Link:
    """Physical parameters of one link: mass (kg), length (m), distance of the centre of mass
    from the link's joint along the link (m), inertia about the centre of mass (kg m^2)."""

    mass: float
    length: float
    com: float
    inertia: float


class PhysicalArm(PlanarArm):
    """A planar arm of any number of links built from physical link parameters.

    ``D(q) = sum_i m_i Jv_i^T Jv_i + I_i Jw_i^T Jw_i`` with ``Jv_i`` the Jacobian of the centre
    of mass of link i; ``G(q) = dU/dq`` with ``U = g sum_i m_i y_ci``.
    """

    def __init__(self, links, base=(0.0, 0.0), elbow: int = 1, gravity: float = PAPER_GRAVITY):
        links = tuple(links)
        super().__init__([link.length for link in links], base, elbow)
        self.masses = finite_array([link.mass for link in links], (self.n,), "link masses")
        self.coms = finite_array([link.com for link in links], (self.n,), "link coms")
        self.inertias = finite_array([link.inertia for link in links], (self.n,), "link inertias")
        if np.any(self.masses <= 0) or np.any(self.inertias < 0):
            raise InvalidInputError("link masses must be positive and inertias non-negative")
        self.links = links
        self.gravity = float(gravity)
        # lever[i, a]: length of link a that moves the centre of mass of link i
        self._lever = np.tril(np.broadcast_to(self.lengths, (self.n, self.n)), -1) \
            + np.diag(self.coms)
        self._reach = np.triu(np.ones((self.n, self.n)))   # [j <= a]

    def _com_jacobians(self, phi):
        """Jv[i] (2 x n) of every link's centre of mass; and the lever arms per (i, a)."""
        lx, ly = self._lever * -np.sin(phi), self._lever * np.cos(phi)   # (i, a)
        # Jv[i, :, j] = sum_{a >= j} lever[i, a] * [-sin, cos](phi_a)
        return np.stack([lx @ self._reach.T, ly @ self._reach.T], axis=1), lx, ly

    def _inertia(self, q) -> np.ndarray:
        jv, _, _ = self._com_jacobians(np.cumsum(q))
        jw = self._reach.T          # jw[i, j] = [j <= i]
        return np.einsum("i,iaj,iak->jk", self.masses, jv, jv) \
            + np.einsum("i,ij,ik->jk", self.inertias, jw, jw)

    def _inertia_derivative(self, q) -> np.ndarray:
        phi = np.cumsum(q)
        jv, lx, ly = self._com_jacobians(phi)
        dD = np.empty((self.n, self.n, self.n))
        for k in range(self.n):
            # d/dq_k of [-sin, cos](phi_a) is [-cos, -sin](phi_a) for a >= k
            mask = self._reach[k]                                  # [k <= a]
            dx, dy = -ly * mask, lx * mask
            djv = np.stack([dx @ self._reach.T, dy @ self._reach.T], axis=1)
            t = np.einsum("i,iaj,iak->jk", self.masses, djv, jv)
            dD[k] = t + t.T
        return dD

    def _gravity(self, q) -> np.ndarray:
        jv, _, _ = self._com_jacobians(np.cumsum(q))
        return self.gravity * (self.masses @ jv[:, 1, :])

    def _potential(self, q) -> float:
        phi = np.cumsum(q)
        y_com = self.base[1] + self._lever @ np.sin(phi)
        return self.gravity * float(self.masses @ y_com)


def paper_parameters(links, gravity: float = PAPER_GRAVITY) -> np.ndarray:
    """The P vector of Section 5 for three physical links (mapping of NOTES.md).

    >>> links = [Link(1.0, 1.0, 0.5, 0.1)] * 3
    >>> np.round(paper_parameters(links, gravity=10.0), 3)
    array([ 4.05,  1.5 ,  0.5 ,  0.5 ,  1.7 ,  0.35, 25.  , 15.  ,  5.  ])
    """
    (m1, l1, c1, i1), (m2, l2, c2, i2), (m3, _, c3, i3) = (
        (k.mass, k.length, k.com, k.inertia) for k in links)
    return np.array([
        m1 * c1**2 + m2 * (l1**2 + c2**2) + m3 * (l1**2 + l2**2 + c3**2) + i1 + i2 + i3,
        (m2 * c2 + m3 * l2) * l1,
        m3 * c3 * l2,
        m3 * c3 * l1,
        m2 * c2**2 + m3 * (l2**2 + c3**2) + i2 + i3,
        m3 * c3**2 + i3,
        (m1 * c1 + m2 * l1 + m3 * l1) * gravity,
        (m2 * c2 + m3 * l2) * gravity,
        m3 * c3 * gravity,
    ])


#: Section 5's P1 = P2 (actual values) and its estimate P^.
PAPER_P = np.array([4.81, 1.29, 0.05, 0.05, 1.30, 0.12, 3.62, 1.29, 0.05])
PAPER_P_HAT = np.array([4.70, 1.40, 0.04, 0.04, 1.40, 0.10, 3.40, 1.40, 0.04])
