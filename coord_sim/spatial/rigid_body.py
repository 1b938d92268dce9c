"""The box in 3-D: pose coordinates, grasp Jacobians (eqs 8, 12) and its dynamics (eq 7).

Pose coordinates ``x_o = [p, phi]``: the centre of mass ``p`` (world) and roll-pitch-yaw
``phi = (r, p, y)`` with ``R = Rz(y) Ry(p) Rx(r)`` (URDF's convention); ``x_o'`` is their time
derivative. The world angular velocity is ``omega = E(phi) phi'``; ``E`` is singular at pitch
+-pi/2 only. With ``T = diag(I, E)`` the twist ``[p', omega] = T x_o'``, and everything in pose
coordinates follows from the twist form by ``T``: ``J_oi = J_oi^tw T``, ``D_o = T^T D^tw T``,
``C_o = T^T (D^tw T' + C^tw T)``, ``G_o = T^T G^tw`` (so ``D_o' - 2 C_o`` stays skew).

Tip velocities are twists ``[v, omega]`` of the tip-frame origin in world axes (Pinocchio's
LOCAL_WORLD_ALIGNED), forces wrenches ``[f, n]`` at that origin in world axes.
"""
from __future__ import annotations

import numpy as np


def skew(v) -> np.ndarray:
    """``S(v)`` with ``S(v) w = v x w``."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def rotation(phi) -> np.ndarray:
    """``R = Rz(y) Ry(p) Rx(r)`` of roll-pitch-yaw ``phi``."""
    r, p, y = phi
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def roll_pitch_yaw(R: np.ndarray) -> np.ndarray:
    """Inverse of :func:`rotation` for |pitch| < pi/2."""
    return np.array([np.arctan2(R[2, 1], R[2, 2]),
                     np.arctan2(-R[2, 0], np.hypot(R[2, 1], R[2, 2])),
                     np.arctan2(R[1, 0], R[0, 0])])


def pose_matrix(x_o) -> np.ndarray:
    """Homogeneous transform of pose coordinates ``[p, phi]``."""
    T = np.eye(4)
    T[:3, :3] = rotation(x_o[3:])
    T[:3, 3] = x_o[:3]
    return T


def pose_coordinates(T: np.ndarray) -> np.ndarray:
    """``[p, phi]`` of a homogeneous transform."""
    return np.concatenate([T[:3, 3], roll_pitch_yaw(T[:3, :3])])


def euler_rates(phi) -> np.ndarray:
    """``E(phi)`` with ``omega = E phi'`` (world axes): columns ``Rz Ry e_x``, ``Rz e_y``,
    ``e_z``."""
    _, p, y = phi
    cp, sp, cy, sy = np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array([[cy * cp, -sy, 0.0], [sy * cp, cy, 0.0], [-sp, 0.0, 1.0]])


def euler_rates_dot(phi, dphi) -> np.ndarray:
    """``E'`` along ``phi'``."""
    _, p, y = phi
    _, dp, dy = dphi
    cp, sp, cy, sy = np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array([[-sy * dy * cp - cy * sp * dp, -cy * dy, 0.0],
                     [cy * dy * cp - sy * sp * dp, -sy * dy, 0.0],
                     [-cp * dp, 0.0, 0.0]])


def twist_map(x_o) -> np.ndarray:
    """``T = diag(I, E)``: the twist ``[p', omega] = T x_o'``."""
    T = np.eye(6)
    T[3:, 3:] = euler_rates(x_o[3:])
    return T


def twist_map_dot(x_o, dx_o) -> np.ndarray:
    """``T'`` along ``x_o'``."""
    Td = np.zeros((6, 6))
    Td[3:, 3:] = euler_rates_dot(x_o[3:], dx_o[3:])
    return Td


def grasp_jacobian(x_o, point) -> np.ndarray:
    """``J_oi`` (6 x 6) with tip twist ``= J_oi x_o'`` (eq 12) for a grasp at ``point`` (box
    frame): ``[[I, -S(l) E], [0, E]]``, ``l = R point``."""
    E = euler_rates(x_o[3:])
    J = np.eye(6)
    J[:3, 3:] = -skew(rotation(x_o[3:]) @ point) @ E
    J[3:, 3:] = E
    return J


def grasp_jacobians(x_o, points) -> np.ndarray:
    """:func:`grasp_jacobian` of every grasp ``points`` (m, 3) at one pose (m, 6, 6), with
    ``R`` and ``E`` evaluated once."""
    E, R = euler_rates(x_o[3:]), rotation(x_o[3:])
    J = np.zeros((len(points), 6, 6))
    J[:, :3, :3] = J[:, 3:, 3:] = np.eye(3)
    for Ji, point in zip(J, points):
        Ji[:3, 3:] = -skew(R @ point) @ E
        Ji[3:, 3:] = E
    return J


def grasp_jacobian_dot(x_o, dx_o, point) -> np.ndarray:
    """``J_oi'`` along ``x_o'``: ``[[0, -S(l') E - S(l) E'], [0, E']]``, ``l' = omega x l``."""
    E, Ed = euler_rates(x_o[3:]), euler_rates_dot(x_o[3:], dx_o[3:])
    lever = rotation(x_o[3:]) @ point
    dlever = skew(E @ dx_o[3:]) @ lever
    Jd = np.zeros((6, 6))
    Jd[:3, 3:] = -skew(dlever) @ E - skew(lever) @ Ed
    Jd[3:, 3:] = Ed
    return Jd


def box_dynamics(mass: float, inertia, gravity: float, x_o, dx_o):
    """``D_o``, ``C_o``, ``G_o`` of the box in pose coordinates (eq 7): the Newton-Euler twist
    form ``D^tw = diag(m I, R I_b R^T)``, ``C^tw = diag(0, S(omega) I_w)``,
    ``G^tw = [0, 0, m g, 0, 0, 0]`` mapped by ``T``."""
    R = rotation(x_o[3:])
    T, Td = twist_map(x_o), twist_map_dot(x_o, dx_o)
    D_tw = np.zeros((6, 6))
    D_tw[:3, :3] = mass * np.eye(3)
    D_tw[3:, 3:] = I_w = R @ np.diag(inertia) @ R.T
    C_tw = np.zeros((6, 6))
    C_tw[3:, 3:] = skew(T[3:, 3:] @ dx_o[3:]) @ I_w
    G = np.zeros(6)
    G[2] = mass * gravity
    return T.T @ D_tw @ T, T.T @ (D_tw @ Td + C_tw @ T), T.T @ G
