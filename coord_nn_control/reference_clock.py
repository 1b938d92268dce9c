"""The reference clock (docs/reference.md): the time the reference generator is read at. It
runs with the measurement time ``t`` less a lag, which grows while the singularity guard
slows the clock (rate s < 1) or a hold stops it (s = 0), and it starts at the first usable
measurement by ``reference_start``. Each function takes the controller's state and returns
the new one (:class:`~coord_nn_control.controller.ControllerState`: ``t_last``, ``lag``,
``speed_prev``, ``clock_pending``, ``start_pending``, ``restart_clock``)."""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from coord_nn_control.reference_generator import ReferenceGenerator
from msg_config.schema import ParamSet

if TYPE_CHECKING:                                   # the controller imports this module
    from coord_nn_control.controller import ControllerState


def clock(state: ControllerState) -> float:
    """The clock at the last measurement (0 before it began; where it stood before a
    restarted source until the new one begins it)."""
    if state.clock_pending or state.t_last is None:
        return 0.0 if state.restart_clock is None else state.restart_clock
    return state.t_last - state.lag


def pose_within(err: np.ndarray, angles: tuple[int, ...], tolerance) -> bool:
    """Whether the pose difference ``err`` is within ``tolerance = (translation, rotation)``:
    the Euclidean norm of its position coordinates (those not in ``angles``) within the
    first, every angle coordinate's magnitude within the second."""
    tol_t, tol_r = tolerance
    angles = list(angles)
    return bool(math.hypot(*np.delete(err, angles)) <= tol_t
                and (np.abs(err[angles]) <= tol_r).all())


def measured_start(p: ParamSet, reference: ReferenceGenerator, t: float,
                   x: np.ndarray, angles: tuple[int, ...]) -> bool:
    """Whether the reference starts from the measured state at a first measurement at ``t``
    with the object at ``x`` (``reference_start``; a non-paper source always does; 'auto'
    does unless the object is at the paper's start at t = 0, within
    ``reference_start_tolerance``: :func:`pose_within`, ``angles`` the angle coordinates)."""
    mode = p.reference_start
    if reference.source != "paper" or mode == "measured":
        return True
    if mode == "stamp":
        return False
    err = np.asarray(x, dtype=float) - reference.paper(0.0).x
    return not (t == 0.0 and pose_within(err, angles, p.reference_start_tolerance))


def begin(state: ControllerState, p: ParamSet, reference: ReferenceGenerator, t: float,
          x: np.ndarray, angles: tuple[int, ...]) -> ControllerState:
    """At the first usable measurement (finite ``t``, object pose ``x``, its angle
    coordinates ``angles``): the clock starts by ``reference_start`` (measured: 0 now, and
    the reference starts from the measured state at the next tracking step); after a
    restarted source the reference carries on in the new clock (``reference`` shifted)."""
    measured = measured_start(p, reference, t, x, angles)
    if state.restart_clock is not None:
        reference.shift((0.0 if measured else t) - state.restart_clock)
    state = state.evolve(clock_pending=False, restart_clock=None)
    return state.evolve(lag=t, start_pending=True) if measured else state


def advanced(state: ControllerState, speed: float, elapsed: float) -> ControllerState:
    """After a step of ``elapsed`` s at rate ``speed`` (the lag grows by (1 - s) elapsed)."""
    lag = state.lag + (1.0 - speed) * elapsed if speed != 1.0 else state.lag
    return state.evolve(lag=lag, speed_prev=speed)


def restarted(state: ControllerState) -> ControllerState:
    """A new source whose time began again: the clock waits for its first usable
    measurement, keeping where it stood."""
    return state.evolve(restart_clock=clock(state) if not state.clock_pending else
                   state.restart_clock, t_last=None, lag=0.0, speed_prev=1.0,
                   clock_pending=True, tracked=False)
