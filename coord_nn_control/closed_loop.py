"""Offline closed loops of the controller and the simulated chain.

* :func:`run_sampled`, the default and what the ROS graph does: at step k the controller sees
  the state and the wrist wrenches measured under the torque it sent at step k-1; its new
  torque is held for one step (zero-order hold, RK4).
* both check the whole desired path up front (:meth:`AdaptiveController.check_run`, the
  feasibility checker of :mod:`coord_nn_control.reference_generator`): a path that an arm
  cannot follow refuses the run with ReferenceRejected; the sampled loop also runs a reference
  sequence (``schedule``: :class:`~coord_nn_control.reference_generator.ReferenceItem` s, each
  applied before the first step at or after its time);
* :func:`run_continuous`, the paper's analysis: the control law is evaluated inside every RK4
  stage, the internal-force relation is solved exactly (``F_I = F_I0 + F_Ic``, with ``F_I0``
  the internal force of the motion torque alone) and the weights are integrated with the plant.
"""
from __future__ import annotations

import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from coord_nn_control import law
from coord_nn_control.controller import AdaptiveController, ControlOutput, Measurement
from coord_sim.closed_chain import ClosedChain, ObjectSpaceModel
from coord_sim.errors import CoordSimError
from coord_sim.integrate import zoh_step

#: |F_I| beyond which a run counts as diverged and stops (N).
DIVERGENCE_FORCE = 1e6


@dataclass
class RunLog:
    """Time series of one run (row k at time t[k]); ``models`` rows are
    (D_M, D^_M, C_M, C^_M, G_M, G^_M), whose Frobenius norms :meth:`arrays` gives as
    ``norms``; ``safety`` holds every step's :class:`~coord_nn_control.safety.SafetyReport`
    (the continuous loop has no guards: default reports). ``interrupted``: SIGINT or SIGTERM
    ended the run early (the log holds the part that ran). ``wall_time_s`` and
    ``cpu_time_s``: the loop's (the sampled loop's CPU time; 0 for the continuous one)."""

    t: list = field(default_factory=list)
    x_o: list = field(default_factory=list)
    dx_o: list = field(default_factory=list)
    x_d: list = field(default_factory=list)
    dx_d: list = field(default_factory=list)
    tau: list = field(default_factory=list)
    F_I: list = field(default_factory=list)
    e_I: list = field(default_factory=list)
    models: list = field(default_factory=list)
    weight_norm: list = field(default_factory=list)
    safety: list = field(default_factory=list)
    diverged_at: float | None = None
    error: str | None = None
    interrupted: bool = False
    wall_time_s: float = 0.0
    cpu_time_s: float = 0.0                # the loop's CPU time (this thread)
    warnings: tuple = ()                   # the feasibility checker's warnings

    def add(self, chain: ClosedChain, t: float, out, weight_norm: float,
            model: ObjectSpaceModel | None = None) -> None:
        """Record one step; ``model`` is the true model at ``out``'s state (evaluated here
        if not given)."""
        if model is None:
            model = chain.sampled(np.concatenate([out.x_o, out.dx_o]), out.tau)[2]
        est = out.estimate
        self.t.append(t)
        self.x_o.append(out.x_o), self.dx_o.append(out.dx_o)
        self.x_d.append(out.ref.x), self.dx_d.append(out.ref.dx)
        self.tau.append(out.tau), self.F_I.append(out.F_I), self.e_I.append(out.e_I)
        self.models.append((model.D_M, est.D, model.C_M, est.C, model.G_M, est.G))
        self.weight_norm.append(weight_norm)
        self.safety.append(out.safety)

    def first_fault(self) -> dict | None:
        """The first fault any step reported (kind, time, message), or None."""
        for report in self.safety:
            if report.faults:
                return report.faults[0].as_dict()
        return None

    def arrays(self) -> dict[str, np.ndarray]:
        """The series as arrays; the safety reports as ``holding``, ``speed``, ``clamped``
        and ``rate_limited`` per step."""
        names = ("t", "x_o", "dx_o", "x_d", "dx_d", "tau", "F_I", "e_I", "weight_norm")
        # an interrupt may have come in the middle of add(): the complete rows only
        k = min(len(self.models), len(self.safety), *(len(getattr(self, n)) for n in names))
        out = {n: np.asarray(getattr(self, n)[:k], dtype=float) for n in names}
        for key in ("holding", "speed", "clamped", "rate_limited"):
            out[key] = np.array([float(getattr(r, key)) for r in self.safety[:k]])
        out["norms"] = np.stack([np.linalg.norm(np.asarray([row[c] for row in self.models[:k]],
                                                           dtype=float).reshape(k, -1), axis=1)
                                 for c in range(6)], axis=1) if k else np.empty(0)
        return out


class _Progress:
    """Prints a run's progress to stderr every 10 %, for runs longer than a few seconds."""

    def __init__(self, label: str, steps: int, show: bool):
        self.label, self.steps, self.show, self.next = label, steps, show, 0.1

    def __call__(self, k: int) -> None:
        if self.show and k >= self.next * self.steps:
            print(f"  {self.label}: {int(round(100 * self.next))} %", file=sys.stderr, flush=True)
            self.next += 0.1


def _weight_norm(weights) -> float:
    return weights.norm() if weights is not None else 0.0


@contextmanager
def run_guard(log, dt: float, step):
    """The ending of a sampled run: a CoordSimError becomes ``log.error`` (with the time of
    the step ``step()`` names), a KeyboardInterrupt ``log.interrupted``; the wall and thread
    CPU time of the block go to ``log.wall_time_s`` and ``log.cpu_time_s``."""
    start, cpu = time.perf_counter(), time.thread_time()
    try:
        yield
    except CoordSimError as exc:
        log.error = f"{type(exc).__name__} at t={step() * dt:.3f}: {exc}"
    except KeyboardInterrupt:
        log.interrupted = True
    log.wall_time_s, log.cpu_time_s = time.perf_counter() - start, time.thread_time() - cpu


def run_sampled(chain: ClosedChain, ctrl: AdaptiveController, x0, dx0, duration: float,
                label: str = "run", progress: bool = False, schedule=(),
                check: bool = True) -> RunLog:
    """Sampled-data loop of ``duration`` seconds at the controller's period.

    The first measurement carries the wrenches under zero torque (nothing applied yet).
    ``schedule``: reference items applied before the first step at or after their time;
    ``check``: the whole desired path is checked first (ReferenceRejected refuses the run).
    A KeyboardInterrupt ends the run early with ``interrupted`` set (the steps so far
    kept)."""
    dt, steps = ctrl.dt, int(round(duration / ctrl.dt))
    pending = sorted(schedule, key=lambda i: i.at)
    log = RunLog()
    if check:
        report = ctrl.check_run(x0, dx0, steps * dt, pending)
        log.warnings = report.warnings if report is not None else ()
    tick = _Progress(label, steps, progress)
    s = chain.state(x0, dx0)
    F_e, model = chain.forward_dynamics(s, np.zeros((chain.m, chain.n))).F_e, None
    k = 0
    with run_guard(log, dt, lambda: k):
        for k in range(steps + 1):
            while pending and pending[0].at <= k * dt + 1e-9:
                pending.pop(0).apply(ctrl)
            used = ctrl.weights                      # the weights behind this step's torque
            out = ctrl.step(Measurement(k * dt, s.q, s.dq, F_e, s.x_o, s.dx_o))
            # the plant step's model is the model at out's state when the controller used the
            # measured object state (the same arrays)
            log.add(chain, k * dt, out, _weight_norm(used),
                    model if out.x_o is s.x_o and out.dx_o is s.dx_o else None)
            if np.abs(out.F_I).max() > DIVERGENCE_FORCE:
                log.diverged_at = k * dt
                break
            if k == steps:
                break
            step = zoh_step(chain, s.x_o, s.dx_o, out.tau, dt)
            s, F_e, model = step.state, step.dynamics.F_e, step.model
            tick(k)
    return log


def continuous_law(chain: ClosedChain, ctrl: AdaptiveController, t: float, y: np.ndarray,
                   weights):
    """Control law in continuous time at plant state ``y = [x_o, x_o']``: returns the torque,
    the monitored output and the weight rates. ``F_Ic`` solves (33), ``F_Ic = P (F_Id + K_I
    (F_Id - F_I))`` with ``F_I = F_I0 + F_Ic``, exactly
    (:func:`coord_nn_control.law.continuous_internal_force`; the relation behind the paper's
    (I + K_I)^-1 bound, ``e_I = -(I + K_I)_P^-1 F_I0``)."""
    s = chain.state(y[:3], y[3:])
    ref, e, de, r, u_M, est, rates = ctrl.motion(t, s.x_o, s.dx_o, s.q, s.dq, weights)
    zero = np.zeros((chain.m, chain.n))
    pinv_T, P = ctrl.grasp_maps(s.x_o)
    tau_u = ctrl.torque(s.q, pinv_T, u_M, zero)
    F_I0 = chain.forward_dynamics(s, tau_u).F_I.ravel()
    g = ctrl.gains
    F_Id = P @ g.F_Id.ravel()
    F_Ic = np.empty(F_I0.size)
    law.continuous_internal_force(P, g.F_Id.ravel(), g.K_I, F_I0, F_Ic)
    F_Ic = F_Ic.reshape(zero.shape)
    tau = tau_u + (s.J_e.transpose(0, 2, 1) @ F_Ic[..., None])[..., 0]
    F_I = F_I0.reshape(zero.shape) + F_Ic
    out = ControlOutput(tau, u_M, F_Ic, s.x_o, s.dx_o, ref, e, de, r, F_I,
                        F_Id.reshape(zero.shape) - F_I, est)
    return out, rates


def run_continuous(chain: ClosedChain, ctrl: AdaptiveController, x0, dx0, duration: float,
                   label: str = "run", progress: bool = False) -> RunLog:
    """Continuous-time loop: plant and weights integrated together by RK4 at the
    controller's period, the law evaluated at every stage at the reference clock t (the paper
    source; the desired path checked first); a KeyboardInterrupt ends it early, as
    :func:`run_sampled`."""
    dt, steps = ctrl.dt, int(round(duration / ctrl.dt))
    log = RunLog()
    report = ctrl.check_run(x0, dx0, steps * dt, start=False)
    if report is not None:
        log.warnings = report.warnings
    tick, start = _Progress(label, steps, progress), time.perf_counter()
    layout = ctrl.weights
    adaptive = layout is not None and ctrl.gains.adapt and ctrl.estimator.adaptive
    n_y = 2 * chain.n

    def weights_of(z):
        return layout.unflat(z[n_y:]) if layout is not None and adaptive else layout

    def rhs(t, z):
        out, rates = continuous_law(chain, ctrl, t, z[:n_y], weights_of(z))
        dy = np.concatenate([z[chain.n:n_y],
                             chain.forward_dynamics(chain.state(z[:3], z[3:n_y]), out.tau).ddx_o])
        return np.concatenate([dy, rates.flat()]) if adaptive else dy

    z = np.concatenate([x0, dx0] + ([layout.flat()] if adaptive else []))
    try:
        for k in range(steps + 1):
            t = k * dt
            out, _ = continuous_law(chain, ctrl, t, z[:n_y], weights_of(z))
            w = weights_of(z)
            log.add(chain, t, out, _weight_norm(w))
            if k == steps:
                break
            k1 = rhs(t, z)
            k2 = rhs(t + dt / 2, z + dt / 2 * k1)
            k3 = rhs(t + dt / 2, z + dt / 2 * k2)
            k4 = rhs(t + dt, z + dt * k3)
            z = z + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            tick(k)
    except CoordSimError as exc:
        log.error = f"{type(exc).__name__} at t={k * dt:.3f}: {exc}"
    except KeyboardInterrupt:
        log.interrupted = True
    if adaptive:
        ctrl.weights = weights_of(z)
    log.wall_time_s = time.perf_counter() - start
    return log
