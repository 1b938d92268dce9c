"""The composed process's handoff of the simulator's state to the controller, without ROS.

In one process (:mod:`coord_nn_control.composed`) the simulator hands each state it has
just published straight to the controller, in the same callback, as ros2_control's hardware
interface hands state to the controllers of its process: no decoding of the five state
messages, no pairing of them by stamp, no executor event per message. The topics are still
published for every other subscriber.

The arrays are those the messages carry (:mod:`msg_config.step_messages`): joint angles and
rates (m, n), the object pose as a position and a unit quaternion ``(x, y, z, w)``, its twist
``[v, omega]`` (6) and each arm's wrench ``[f, n]`` (m, 6). :class:`StateHandoff` turns them
into the controller's instant as the conversions of :mod:`msg_config.topics` turn the
messages, so the controller sees the same numbers: planar, the yaw of the quaternion and the
in-plane components; spatial, the joints and the 6-D wrenches only (its object state comes
from arm 1's joints).
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np

#: ``offer(stamp, entry)``: a complete instant (stamp ns, values by key) to the controller.
Offer = Callable[[int, dict], None]
#: The in-plane components of a twist or wrench ``[x, y, z, rx, ry, rz]``: x, y and rz.
_PLANAR = [0, 1, 5]


def planar_pose(position, orientation) -> np.ndarray:
    """``(x, y, theta)`` of a position and a yaw quaternion, theta in [-pi, pi] (as
    :func:`msg_config.topics.pose_array` reads a pose)."""
    qz, qw = float(orientation[2]), float(orientation[3])
    if qw < 0:                           # q and -q are the same rotation
        qz, qw = -qz, -qw
    return np.array([float(position[0]), float(position[1]), 2.0 * math.atan2(qz, qw)])


class StateHandoff:
    """Hands the simulator's state to ``offer`` as the controller's instant for ``m`` arms of
    ``n`` joints (``spatial``: the ur5-pair controller's inputs, else the planar ones). Called
    as ``handoff(stamp, q, dq, position, orientation, twist, wrench)`` with the arrays of the
    published messages (see the module)."""

    def __init__(self, m: int, n: int, spatial: bool, offer: Offer):
        self.m, self.n, self.spatial, self.offer = m, n, spatial, offer

    def __call__(self, stamp: int, q, dq, position, orientation, twist, wrench) -> None:
        shape = (self.m, self.n)
        entry: dict = {"joints": (np.array(q, dtype=float).reshape(shape),
                                  np.array(dq, dtype=float).reshape(shape))}
        F = np.array(wrench, dtype=float) if self.spatial else \
            np.asarray(wrench, dtype=float)[:, _PLANAR]
        for i in range(self.m):
            entry[i] = F[i]
        if not self.spatial:
            entry["pose"] = planar_pose(position, orientation)
            entry["twist"] = np.asarray(twist, dtype=float)[_PLANAR]
        self.offer(stamp, entry)
