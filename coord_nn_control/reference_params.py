"""The reference generator of the controller parameters (docs/reference.md): built from
them, and changed by a change of them at run time."""
from __future__ import annotations

import copy

import numpy as np

from coord_nn_control.reference_generator import FeasibilityChecker, Limits, ReferenceGenerator
from coord_nn_control.trajectory import SinusoidTrajectory
from coord_sim.closed_chain import ClosedChain
from msg_config.schema import ParamSet


def paper_trajectory(p: ParamSet) -> SinusoidTrajectory:
    """The sinusoid of the ``trajectory_*`` parameters."""
    return SinusoidTrajectory(*(np.asarray(v, dtype=float) for v in (
        p.trajectory_offset, p.trajectory_amplitude, p.trajectory_omega, p.trajectory_phase)))


def reference_limits(p: ParamSet) -> Limits:
    """The reference's speed and acceleration limits of ``p``."""
    return Limits(tuple(p.reference_velocity_limit), tuple(p.reference_acceleration_limit))


def build_reference(p: ParamSet, kinematics: ClosedChain) -> ReferenceGenerator:
    """The reference generator of parameters ``p`` with its feasibility checker."""
    limits = reference_limits(p)
    checker = FeasibilityChecker.of_chain(kinematics, p.reach_margin, p.singular_slowdown,
                                          limits, (p.box_lower, p.box_upper), p.velocity_box)
    return ReferenceGenerator(paper_trajectory(p), limits, checker, p.reference_source)


def changed_reference(gen: ReferenceGenerator, p: ParamSet, changes: dict, clock: float,
                      started: bool) -> ReferenceGenerator:
    """The reference generator after ``changes`` to the parameters, now ``p``, at reference
    clock ``clock`` (a copy; ``gen`` untouched if the change is rejected): new limits, a new
    paper sinusoid (bumpless once ``started``: blended from the reference's state when paper
    is active, checked), a new source."""
    if not any(k.startswith(("trajectory_", "reference_")) for k in changes):
        return gen
    gen = copy.copy(gen)
    if "reference_velocity_limit" in changes or "reference_acceleration_limit" in changes:
        gen.limits = reference_limits(p)
        if gen.checker is not None:
            gen.checker = copy.copy(gen.checker)
            gen.checker.limits = gen.limits
    if any(k.startswith("trajectory_") for k in changes):
        if started:
            gen.use_paper(clock, paper_trajectory(p))
        else:
            gen.replace_paper(paper_trajectory(p))
    if "reference_source" in changes:
        gen._initial = (gen._initial[0], p.reference_source)
    if changes.get("reference_source") == "hold":
        gen.hold(clock)
    elif changes.get("reference_source") == "paper" and gen.source != "paper":
        gen.use_paper(clock)
    return gen
