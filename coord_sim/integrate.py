"""Time integration of the closed chain: fixed-step RK4, sampled-data steps, scipy reference runs.

The integrated state is ``y = [x_o, x_o']`` (2n); joint states follow from it exactly
(:meth:`ClosedChain.state`), so the closed chain never drifts off its constraints.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from coord_sim.closed_chain import ChainDynamics, ChainState, ClosedChain, ObjectSpaceModel
from coord_sim.errors import CoordSimError, InvalidInputError, finite_array, float_array

#: torque(t, chain_state) -> tau (m, n)
TorqueLaw = Callable[[float, ChainState], np.ndarray]


def derivative(chain: ClosedChain, y: np.ndarray, tau) -> np.ndarray:
    """``y' = [x_o', x_o'']`` under joint torques ``tau`` (m, n)."""
    return np.concatenate([y[3:], chain.sampled(np.asarray(y, dtype=float),
                                                np.asarray(tau, dtype=float))[1].ddx_o])


def rk4_step(chain: ClosedChain, y, tau, dt: float) -> np.ndarray:
    """One classical Runge-Kutta step of length ``dt`` with ``tau`` held constant."""
    return chain.rk4(np.asarray(y, dtype=float), np.asarray(tau, dtype=float), dt)


@dataclass(frozen=True)
class SampledStep:
    """State at the end of a zero-order-hold step and the dynamics there under the held torque:
    ``dynamics.F_e`` is what a wrist force/torque sensor reads just before the next command;
    ``model`` is D_M, C_M, G_M at that state."""

    state: ChainState
    dynamics: ChainDynamics
    model: ObjectSpaceModel | None = None


def zoh_step(chain: ClosedChain, x_o, dx_o, tau, dt: float) -> SampledStep:
    """Hold ``tau`` (m, n) over one step of ``dt`` (RK4); return the end state and its wrenches."""
    if not (math.isfinite(dt) and dt > 0):
        raise InvalidInputError(f"dt must be positive and finite, got {dt}")
    x_o, dx_o = float_array(x_o, (3,), "x_o"), float_array(dx_o, (3,), "dx_o")
    tau = float_array(tau, (chain.m, chain.n), "tau")
    try:
        state, dynamics, model = chain.zoh(np.concatenate([x_o, dx_o]), tau, dt)
    except CoordSimError:
        for value, name in ((x_o, "x_o"), (dx_o, "dx_o"), (tau, "tau")):
            finite_array(value, value.shape, name)     # a non-finite input is the cause
        raise
    return SampledStep(state, dynamics, model)


@dataclass(frozen=True)
class Trajectory:
    """Sampled run: times (N,), object states (N, 3) each, torques (N, m, n) and wrenches."""

    t: np.ndarray
    x_o: np.ndarray
    dx_o: np.ndarray
    tau: np.ndarray
    F_e: np.ndarray


def simulate_rk4(chain: ClosedChain, x0, dx0, torque: TorqueLaw, t_end: float,
                 dt: float) -> Trajectory:
    """Fixed-step RK4 run of ``t_end`` seconds; ``torque`` is sampled at the start of each step
    and held over it (zero-order hold)."""
    steps = int(round(t_end / dt))
    s = chain.state(x0, dx0)
    t, xs, dxs, taus, fes = [], [], [], [], []
    for k in range(steps + 1):
        tau = np.asarray(torque(k * dt, s), dtype=float)
        dyn = chain.forward_dynamics(s, tau)
        t.append(k * dt), xs.append(s.x_o), dxs.append(s.dx_o), taus.append(tau)
        fes.append(dyn.F_e)
        if k == steps:
            break
        y = rk4_step(chain, np.concatenate([s.x_o, s.dx_o]), tau, dt)
        s = chain.state(y[:3], y[3:])
    return Trajectory(np.array(t), np.array(xs), np.array(dxs), np.array(taus), np.array(fes))


def simulate_ivp(chain: ClosedChain, x0, dx0, torque: TorqueLaw, t_end: float, t_eval=None,
                 method: str = "DOP853", rtol: float = 1e-10, atol: float = 1e-12):
    """Adaptive-step reference run with scipy's ``solve_ivp``; ``torque`` is continuous in time.

    Returns scipy's OdeResult (``.t``, ``.y`` with rows ``[x_o, x_o']``).
    """
    from scipy.integrate import solve_ivp  # a second of import: only the reference runs

    def rhs(t, y):
        s = chain.state(y[:3], y[3:])
        return np.concatenate([y[3:], chain.forward_dynamics(s, torque(t, s)).ddx_o])

    y0 = np.concatenate([finite_array(x0, (3,), "x0"), finite_array(dx0, (3,), "dx0")])
    sol = solve_ivp(rhs, (0.0, t_end), y0, method=method, t_eval=t_eval, rtol=rtol, atol=atol)
    if not sol.success:
        raise InvalidInputError(f"solve_ivp failed: {sol.message}")
    return sol
