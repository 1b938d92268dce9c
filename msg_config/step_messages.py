"""The messages the nodes send and take every step, as CDR bytes (:mod:`msg_config.codec`):
the simulator's state (:class:`StateMessages`), the controller's commands and diagnostics
(:class:`ControllerMessages`), and the decoders of the raw subscriptions (:data:`DECODERS`).

The bytes are those of the message objects of :mod:`msg_config.topics` with the same values
(``test/unit/test_codec.py``); publishing them skips building a Python message and rclpy's
conversion of it, taking them skips rclpy's deserialisation into one.
"""
from __future__ import annotations

import math
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from msg_config import codec
from msg_config import topics as T


class StateMessages:
    """The simulator's per-step messages for the joint names ``names`` ((m, n), arm after
    arm) in ``frame``: each method takes the stamp (ns) and the state's arrays."""

    def __init__(self, names: Sequence[Sequence[str]], frame: str):
        self._clock = codec.clock_template()
        self._pose = codec.pose_template(frame)
        self._twist = codec.twist_template(frame)
        self._wrench = codec.wrench_template(frame)
        self._joints = codec.joint_state_template([name for arm in names for name in arm])

    def clock(self, stamp: int) -> bytes:
        return self._clock.fill(stamp)

    def pose(self, stamp: int, x_o) -> bytes:
        """As :func:`msg_config.topics.pose_msg`: z = 0, yaw as a quaternion."""
        x, y, theta = (float(v) for v in x_o)
        return self._pose.fill(stamp, (x, y, 0.0),
                               (0.0, 0.0, math.sin(theta / 2), math.cos(theta / 2)))

    def twist(self, stamp: int, dx_o) -> bytes:
        return self._twist.fill(stamp, (dx_o[0], dx_o[1], 0.0), (0.0, 0.0, dx_o[2]))

    def wrench(self, stamp: int, F) -> bytes:
        return self._wrench.fill(stamp, (F[0], F[1], 0.0), (0.0, 0.0, F[2]))

    def pose_quaternion(self, stamp: int, position, orientation) -> bytes:
        """A pose from its position (3) and unit quaternion ``(x, y, z, w)``."""
        return self._pose.fill(stamp, position, orientation)

    def twist6(self, stamp: int, v) -> bytes:
        """A twist from ``[linear, angular]`` (6)."""
        return self._twist.fill(stamp, v[:3], v[3:])

    def wrench6(self, stamp: int, F) -> bytes:
        """A wrench from ``[force, torque]`` (6)."""
        return self._wrench.fill(stamp, F[:3], F[3:])

    def joint_state(self, stamp: int, q, dq, tau) -> bytes:
        return self._joints.fill(stamp, q, dq, tau)


class ControllerMessages:
    """The controller's per-step messages for m arms of n joints."""

    def __init__(self, m: int, n: int):
        layout = T.diagnostics_layout(m, n)
        self._sizes = [(d.label, d.size) for d in layout.dim]
        self._command = codec.multi_array_template([], n)
        self._diagnostics = codec.multi_array_template(
            [(d.label, d.size, d.stride) for d in layout.dim], sum(s for _, s in self._sizes))

    def command(self, tau) -> bytes:
        """One arm's n torques (as :func:`msg_config.topics.command_msg`)."""
        return self._command.fill(None, tau)

    def diagnostics(self, values: Mapping[str, Any]) -> bytes:
        """``controller/diagnostics`` from one array-like per segment label (as
        :func:`msg_config.topics.diagnostics_msg`); MessageError on a segment's length."""
        parts = []
        for label, size in self._sizes:
            part = np.asarray(values[label], dtype=float).ravel()
            if part.size != size:
                raise T.MessageError(f"diagnostics {label}: {part.size} values, expected {size}")
            parts.append(part)
        return self._diagnostics.fill(None, np.concatenate(parts))


#: The decoder of each per-step input type: bytes to a view the conversions of
#: :mod:`msg_config.topics` read; MessageError when the bytes are malformed.
DECODERS: dict[type, Callable[[bytes], Any]] = {
    T.JOINT_STATE_TYPE: codec.joint_state, T.POSE_TYPE: codec.pose, T.TWIST_TYPE: codec.twist,
    T.WRENCH_TYPE: codec.wrench, T.COMMAND_TYPE: codec.multi_array}
