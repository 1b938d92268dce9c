"""Benchmark suite: ``python -m benchmarks [--quick] [--out FILE] [--only NAME ...]``.

Every benchmark is a module of this package with ``NAME``, ``DESCRIPTION`` and
``run(quick: bool) -> list[Figure]``. Times come from ``time.perf_counter`` (the ROS graph
benchmarks also use the middleware's receive timestamps); each figure is the median over
repeated runs with its interquartile range (q1..q3) and the number of repeats n. Nothing
here asserts on a time: the suite measures, ``make bench`` runs it, ``make test`` does not.

Helpers shared by the modules: :class:`Figure`, :func:`figure`, :func:`time_calls` and
:func:`time_interleaved`, the Section 5 set-up (:func:`section5`, :func:`multi_arm`,
:func:`recorded_measurements`) and a cache of controller-step results (:data:`STEP_CACHE`)
that ``scaling`` reuses from ``controller_step`` when both run in one invocation.
"""
from __future__ import annotations

import gc
import math
import os
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

#: The benchmarks in the order they run.
MODULES = ("controller_step", "plant_step", "offline", "graph_lockstep", "graph_realtime",
           "scaling", "rclpy_overhead", "spatial")

#: (nodes per network, arms) -> dict with the controller-step figures' samples.
STEP_CACHE: dict[tuple[int, int], dict[str, Any]] = {}


@dataclass
class Figure:
    """One measured figure: median of ``samples`` with its q1..q3 and p10..p90."""

    name: str
    figure: str
    unit: str
    median: float
    q1: float
    q3: float
    p10: float
    p90: float
    n: int
    samples: list = field(default_factory=list)
    extra: dict = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "figure": self.figure, "unit": self.unit,
                "median": self.median, "q1": self.q1, "q3": self.q3, "p10": self.p10,
                "p90": self.p90, "n": self.n, "samples": self.samples, **self.extra}


def figure(name: str, what: str, unit: str, samples, scale: float = 1.0, **extra) -> Figure:
    """A Figure from raw samples (multiplied by ``scale``, e.g. 1e6 for s -> us)."""
    x = np.asarray(samples, dtype=float) * scale
    x = x[np.isfinite(x)]
    if x.size == 0:
        nan = math.nan
        return Figure(name, what, unit, nan, nan, nan, nan, nan, 0, [], extra)
    p10, q1, med, q3, p90 = np.percentile(x, [10, 25, 50, 75, 90])
    return Figure(name, what, unit, float(med), float(q1), float(q3), float(p10), float(p90),
                  int(x.size), [float(v) for v in x], extra)


def ratio(name: str, what: str, num: Figure, den: Figure, **extra) -> Figure:
    """``num / den`` of two time figures: the ratio of the medians, spread from the
    quartiles (num q1 / den q3 .. num q3 / den q1), n the smaller repeat count."""
    f = Figure(name, what, "x", num.median / den.median, num.q1 / den.q3, num.q3 / den.q1,
               num.p10 / den.p90, num.p90 / den.p10, min(num.n, den.n), [], extra)
    return f


def time_calls(fn: Callable[[int], Any], repeats: int, number: int,
               warmup: int = 3) -> list[float]:
    """Seconds per call of ``fn(i)`` (i = call index): ``repeats`` batches of ``number`` calls
    each, one sample per batch (batch time / number). The garbage collector stays on (as in
    a real loop); one collection runs before the batches."""
    for i in range(warmup):
        fn(i)
    gc.collect()
    samples, i = [], warmup
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(number):
            fn(i)
            i += 1
        samples.append((time.perf_counter() - start) / number)
    return samples


def time_interleaved(jobs: dict, warmup: int = 3) -> dict[Any, list[float]]:
    """:func:`time_calls` for several functions at once, their batches interleaved (round r
    times batch r of every job that has one), so that a slow spell of the machine hits them
    all alike. ``jobs``: key -> (fn, repeats, number)."""
    for fn, _, _ in jobs.values():
        for i in range(warmup):
            fn(i)
    gc.collect()
    samples: dict[Any, list[float]] = {key: [] for key in jobs}
    index = {key: warmup for key in jobs}
    for r in range(max(rep for _, rep, _ in jobs.values())):
        for key, (fn, repeats, number) in jobs.items():
            if r >= repeats:
                continue
            i = index[key]
            start = time.perf_counter()
            for j in range(i, i + number):
                fn(j)
            samples[key].append((time.perf_counter() - start) / number)
            index[key] = i + number
    return samples


# --- the systems ----------------------------------------------------------------------------
def section5():
    """Simulator parameters and controller overrides of the Section 5 parameter file."""
    from coord_nn_control.experiment import load_parameters
    return load_parameters()


#: Extra arms for the scaling benchmark: base, grasp point, grasp angle, elbow. Arm 3 reaches
#: down from above, arm 4 up from below; along the Section 5 trajectory the smallest singular
#: values of J_e are 0.49, 0.56, 0.52, 0.49 (arms 1-4).
EXTRA_ARMS = (((0.0, 2.2), (0.0, 0.15), -math.pi / 2, 1.0),
              ((0.0, -0.9), (0.0, -0.15), math.pi / 2, -1.0))


def multi_arm(m: int):
    """Simulator parameters and controller overrides of the Section 5 system with ``m`` arms
    (2 to 4) holding the one object (arms 3 and 4 from EXTRA_ARMS)."""
    sim, ctrl = section5()
    if m == 2:
        return sim, ctrl
    if not 2 <= m <= 2 + len(EXTRA_ARMS):
        raise ValueError(f"m must be 2..{2 + len(EXTRA_ARMS)}, got {m}")
    extra = EXTRA_ARMS[:m - 2]
    shared = {"arm_bases": list(sim.arm_bases) + [v for a in extra for v in a[0]],
              "grasp_points": list(sim.grasp_points) + [v for a in extra for v in a[1]],
              "grasp_angles": list(sim.grasp_angles) + [a[2] for a in extra],
              "elbows": list(sim.elbows) + [a[3] for a in extra]}
    sim = sim.replace(**shared)
    ctrl = {**ctrl, **shared, "desired_internal_force": [0.0] * (3 * m)}
    return sim, ctrl


def build(sim, ctrl_overrides: dict, **extra):
    """The controller (AdaptiveController) of the overrides plus ``extra``, and its chain."""
    from coord_nn_control.controller import build_controller
    from coord_nn_control.params import controller_params
    from coord_sim.params import build_chain
    ctrl, _ = build_controller(controller_params({**ctrl_overrides, **extra}), sim)
    return ctrl, build_chain(sim)


def recorded_measurements(sim, ctrl_overrides: dict, steps: int = 200):
    """Measurements (and the torques answering them) of the first ``steps`` steps of the
    sampled Section 5 loop with a 27/20/27-node controller: realistic inputs to time the
    controller and the plant on, independent of the network size under test."""
    from coord_nn_control.controller import Measurement
    from coord_sim.integrate import zoh_step
    ctrl, chain = build(sim, ctrl_overrides, nodes_D=27, nodes_C=20, nodes_G=27)
    s = chain.state(sim.initial_pose, sim.initial_velocity)
    F_e = chain.forward_dynamics(s, np.zeros((chain.m, chain.n))).F_e
    out = []
    for k in range(steps):
        meas = Measurement(k * ctrl.dt, s.q, s.dq, F_e, s.x_o, s.dx_o)
        tau = ctrl.step(meas).tau
        out.append((meas, tau))
        step = zoh_step(chain, s.x_o, s.dx_o, tau, ctrl.dt)
        s, F_e = step.state, step.dynamics.F_e
    return out, chain


def domain_id() -> int:
    """The ROS domain id of this benchmark process: ROS_DOMAIN_ID if set, else one apart from
    the test suite's (91, 93, 100-199, 200-229)."""
    return int(os.environ.get("ROS_DOMAIN_ID") or 40 + os.getpid() % 40)


def ros_environment() -> dict[str, str]:
    """Set (and return) the environment of the ROS benchmarks: a unique ROS_DOMAIN_ID,
    discovery on this host only."""
    os.environ["ROS_DOMAIN_ID"] = str(domain_id())
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return {"ROS_DOMAIN_ID": os.environ["ROS_DOMAIN_ID"],
            "ROS_AUTOMATIC_DISCOVERY_RANGE": os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"]}
