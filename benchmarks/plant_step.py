"""Plant step: seconds per ``coord_sim.integrate.zoh_step`` (one RK4 step of 1 ms with the torque
held, the end state and its wrist wrenches) on the Section 5 chain, at the states and torques
of the first 200 steps of the sampled Section 5 loop; beside it ``rk4_step`` (the integration
alone), one ``derivative`` (x_o' and x_o'' once) and the public ``ClosedChain.state`` and
``ClosedChain.forward_dynamics`` (which the offline run log and the safe hold call). The
batches of all of them are interleaved.
"""
from __future__ import annotations

import numpy as np

from benchmarks import Figure, figure, multi_arm, recorded_measurements, time_interleaved

NAME = "plant_step"
DESCRIPTION = "coord_sim.integrate.zoh_step per call (and its parts)"


def measure(arms, quick: bool, parts: bool = True) -> dict[tuple[str, int], list[float]]:
    """Samples keyed (what, m) for every number of arms m in ``arms``."""
    from coord_sim.integrate import derivative, rk4_step, zoh_step
    reps, number = (7, 100) if quick else (25, 200)
    jobs = {}
    for m in arms:
        sim, overrides = multi_arm(m)
        inputs, chain = recorded_measurements(sim, overrides)
        dt = sim.time_step
        xs = [(meas.x_o, meas.dx_o, tau) for meas, tau in inputs]
        ys = [np.concatenate([x, dx]) for x, dx, _ in xs]
        states = [chain.state(x, dx) for x, dx, _ in xs]
        k = len(xs)
        jobs[("zoh_step", m)] = (lambda i, c=chain, xs=xs, dt=dt: zoh_step(c, *xs[i % k], dt),
                                 reps, number)
        if parts:
            jobs[("rk4_step", m)] = (
                lambda i, c=chain, xs=xs, ys=ys, dt=dt: rk4_step(c, ys[i % k], xs[i % k][2], dt),
                reps, number)
            jobs[("derivative", m)] = (
                lambda i, c=chain, xs=xs, ys=ys: derivative(c, ys[i % k], xs[i % k][2]),
                reps, number)
            jobs[("state", m)] = (lambda i, c=chain, xs=xs: c.state(xs[i % k][0], xs[i % k][1]),
                                  reps, number)
            jobs[("forward_dynamics", m)] = (
                lambda i, c=chain, xs=xs, st=states: c.forward_dynamics(st[i % k], xs[i % k][2]),
                reps, number)
    return time_interleaved(jobs)


def run(quick: bool) -> list[Figure]:
    r = measure([2], quick)
    return [figure(f"{NAME}.zoh_step", "zoh_step (RK4, dt = 1 ms), 2 arms", "us",
                   r[("zoh_step", 2)], 1e6),
            figure(f"{NAME}.rk4_step", "  rk4_step (the integration alone)", "us",
                   r[("rk4_step", 2)], 1e6),
            figure(f"{NAME}.derivative", "  derivative (x_o'' once)", "us",
                   r[("derivative", 2)], 1e6),
            figure(f"{NAME}.state", "  ClosedChain.state (public API: IK, Jacobians)", "us",
                   r[("state", 2)], 1e6),
            figure(f"{NAME}.forward_dynamics", "  ClosedChain.forward_dynamics (public API)",
                   "us", r[("forward_dynamics", 2)], 1e6)]
