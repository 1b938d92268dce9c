"""The adaptive neural-network coordinated controller of Section 4, one measurement at a time.

Per control step (period dt, torque held over the step):

1. object state ``x_o, x_o'``: measured, or from one arm's joints (Remark 4.1);
2. reference signals (25)-(28): ``e_o = x_od - x_o``, ``x_or' = x_od' + Lambda e_o``,
   ``r_o = x_or' - x_o'``, ``x_or'' = x_od'' + Lambda e_o'``;
3. motion law (34): ``u_M = D^_M x_or'' + C^_M x_or' + G^_M + K_D r_o + k_s sgn(r_o)``;
4. internal force (33): ``F_Ic = F_Id + K_I e_I``, ``e_I = F_Id - F_I`` with the measured
   ``F_I = (I - (J_o^T)^+ J_o^T) F_e`` (9), or the sampled-data ``filtered`` law;
5. torque (32): ``tau = J_e^T ((J_o^T)^+ u_M + F_Ic)``;
6. adaptation (35)-(37), one Euler step of length dt (optionally with a remedy against drift,
   ``adaptation_robustness``, see :mod:`coord_nn_control.estimators`).

The desired motion x_od, x_od', x_od'' comes from the reference generator
(:mod:`coord_nn_control.reference_generator`, docs/reference.md) at the reference clock; the
controller's ``set_trajectory``, ``set_target``, ``hold_reference``, ``use_paper`` and
``reference_status`` are its API for a node.

Safety guards (:mod:`coord_nn_control.safety`, docs/safety.md): ``step`` never
raises for bad numbers. A non-finite measurement field, gain, trajectory parameter, reference
or weight, a non-finite result, a singular arm (condition number of J_e past
``singular_hold``, or its smallest singular value below ``min_singular_value``) make it return
the safe hold in the same cycle and report a :class:`~coord_nn_control.safety.Fault`
(``fault_status``), latched until :meth:`AdaptiveController.clear_faults` (with
``latch_faults``). Near a singularity the reference slows down first. Every command, hold or
not, passes the torque limit and the torque-rate limit. Wrong shapes or types are programming
errors and still raise ControllerInputError.
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field, replace

import numpy as np

from coord_nn_control import kernels, law, reference_clock, step_buffer
from coord_nn_control.estimators import (Estimate, ModelEstimator, NetworkEstimator, Robustness,
                                         Weights, build_families, fit_summary, fit_to_model,
                                         input_boxes)
from coord_nn_control.hold import HoldTarget, MeasuredState, safe_hold
from coord_nn_control.params import CONTROLLER_PARAMS, JOINTS, SHARED_NAMES, arm_count
from coord_nn_control.safety import (Fault, FaultKind, FaultMonitor, FaultStatus, SafetyReport,
                                     Supervisor, TorqueLimiter, condition_numbers,
                                     per_joint, time_scale)
from coord_nn_control.reference_generator import (FeasibilityReport,
                                                   ReferenceRejected,  # noqa: F401 (for callers)
                                                   ReferenceStatus, sample_times)
from coord_nn_control.reference_params import build_reference, changed_reference
from coord_nn_control.step_buffer import (Lazy, Layout, StepEstimate, StepHold, StepReference,
                                          StepSafety, StepWeights, arm_field, flat_weights,
                                          lazy, vector_field)
from coord_nn_control.trajectory import Reference
from coord_sim.closed_chain import ClosedChain
from coord_sim.spatial.arm_kinematics import ChainKinematics
from coord_sim.errors import CoordSimError, SingularConfigurationError
from coord_sim.params import build_chain, sim_params
from msg_config.schema import ParamSet, runtime_names

#: Gains and switches that may change while the controller runs: the table's entries not
#: marked read_only.
RUNTIME_GAINS = runtime_names(CONTROLLER_PARAMS)

#: Runtime parameters that set how the reference clock starts, not the law: a controller
#: built with explicit gains takes them too (:meth:`AdaptiveController.set_params`).
CLOCK_SETTINGS = frozenset({"reference_start"})


#: The reference's look-ahead condition number (:meth:`AdaptiveController._reference_condition`)
#: is computed once the measured one reaches this fraction of ``singular_slowdown`` (it costs
#: an inverse kinematics per step; far from singularities both are small).
LOOKAHEAD = 0.5

#: The compiled step leaves a singular value within this relative margin of
#: ``min_singular_value``, or a condition number within it of the look-ahead or slowdown
#: threshold, to the checked path (its singular values differ from LAPACK's by rounding), so
#: every guard decides exactly as the numpy code does.
MARGIN = 1e-9


class ControllerInputError(CoordSimError, ValueError):
    """A measurement is malformed (wrong shape or type, object state missing): a programming
    error, raised before any state changes. Non-finite values are not errors but faults:
    ``step`` returns the safe hold."""


@dataclass(frozen=True)
class Measurement:
    """What the controller sees at one instant: joint states (m, n) of every arm, the wrist
    wrenches F_e (m, n) measured under the torque held over the last step, and optionally
    the object state (n,)."""

    t: float
    q: np.ndarray
    dq: np.ndarray
    F_e: np.ndarray
    x_o: np.ndarray | None = None
    dx_o: np.ndarray | None = None


@dataclass(frozen=True)
class ControlOutput:
    """Torque command (m, n) and everything a user monitors at that step."""

    tau: np.ndarray
    u_M: np.ndarray
    F_Ic: np.ndarray
    x_o: np.ndarray
    dx_o: np.ndarray
    ref: Reference
    e_o: np.ndarray
    de_o: np.ndarray
    r_o: np.ndarray
    F_I: np.ndarray
    e_I: np.ndarray
    estimate: Estimate
    safety: SafetyReport = SafetyReport()


class CompiledOutput(ControlOutput):
    """The :class:`ControlOutput` of a compiled step: its fields are views of the step's
    result array, made at their first read (:mod:`coord_nn_control.step_buffer`)."""

    tau, F_Ic, F_I, e_I = arm_field(0), arm_field(1), arm_field(2), arm_field(3)
    u_M, e_o, de_o, r_o = vector_field(0), vector_field(5), vector_field(6), vector_field(7)
    x_o = Lazy(lambda s: s.x)
    dx_o = Lazy(lambda s: s.dx)
    ref = Lazy(lambda s: lazy(StepReference, s))
    estimate = Lazy(lambda s: lazy(StepEstimate, s))
    safety = Lazy(lambda s: lazy(StepSafety, s))


#: The measurement arrays the compiled step takes as they are.
_F64 = np.dtype(float)


@dataclass(frozen=True)
class Gains:
    """Diagonal gains as arrays; ``K_I`` has one entry per internal-force component (mn)."""

    K_D: np.ndarray
    Lambda: np.ndarray
    k_s: float
    boundary_layer: float
    K_I: np.ndarray
    law: str
    gammas: tuple[float, float, float]
    adapt: bool
    F_Id: np.ndarray
    measured_object: bool
    hold_K_p: np.ndarray = field(default_factory=lambda: np.zeros(3))
    hold_K_d: np.ndarray = field(default_factory=lambda: np.zeros(3))
    hold_K_q: float = 0.0
    hold_initial: bool = True          # the hold's G^_M from the initial weights
    robustness: Robustness = Robustness()

    def finite(self) -> bool:
        """Every number of the law is finite (set_params guarantees it; a corrupted array
        in memory does not); the trajectory's are the reference generator's
        (:meth:`ReferenceGenerator.finite`)."""
        arrays = (self.K_D, self.Lambda, self.K_I, self.F_Id, self.hold_K_p, self.hold_K_d,
                  np.asarray([self.k_s, self.boundary_layer, self.hold_K_q, *self.gammas],
                             dtype=float))
        return _finite(*arrays) and self.robustness.finite()

    @classmethod
    def from_params(cls, p: ParamSet) -> "Gains":
        """The gains of the controller parameters ``p`` (their sizes are the table's rules:
        :data:`~coord_nn_control.params.CONTROLLER_RULES`)."""
        m, n = arm_count(p), JOINTS
        # the arrays as views of one (step_buffer.gain_pack), which the compiled step reads
        _, (K_D, Lambda, K_I, F_Id, hold_K_p, hold_K_d) = step_buffer.gain_pack((
            p.K_D, p.Lambda, np.broadcast_to(np.asarray(p.K_I, dtype=float), (m * n,)),
            np.asarray(p.desired_internal_force, dtype=float).reshape(m, n), p.hold_K_p,
            p.hold_K_d))
        return cls(
            K_D=K_D, Lambda=Lambda, k_s=p.k_s, boundary_layer=p.boundary_layer, K_I=K_I,
            law=p.internal_force_law, gammas=(p.gamma_D, p.gamma_C, p.gamma_G), adapt=p.adapt,
            F_Id=F_Id, measured_object=p.object_state_source == "measured",
            hold_K_p=hold_K_p, hold_K_d=hold_K_d, hold_K_q=p.hold_joint_damping,
            hold_initial=p.hold_gravity == "initial",
            robustness=Robustness(p.adaptation_robustness, p.sigma, p.e_modification_gain,
                                  tuple(np.broadcast_to(np.asarray(p.weight_bound, dtype=float),
                                                        (3,)).tolist()), p.dead_zone))


@dataclass(frozen=True)
class SafetyConfig:
    """The read-only guards: torque and rate limits (m, n, inf = off), the condition numbers
    of the singularity guard and whether faults latch the hold."""

    torque_limit: np.ndarray
    torque_rate_limit: np.ndarray
    singular_slowdown: float
    singular_hold: float
    latch: bool

    @classmethod
    def from_params(cls, p: ParamSet) -> "SafetyConfig":
        """The guards of the controller parameters ``p`` (the slowdown below the hold is the
        table's rule)."""
        m, n = arm_count(p), JOINTS
        return cls(torque_limit=per_joint(p.torque_limit, m, n, "torque_limit"),
                   torque_rate_limit=per_joint(p.torque_rate_limit, m, n, "torque_rate_limit"),
                   singular_slowdown=p.singular_slowdown, singular_hold=p.singular_hold,
                   latch=p.latch_faults)


@dataclass(frozen=True)
class ControllerState:
    """What the controller carries from one step to the next (besides the reference
    generator and the fault monitor), immutable: every step builds the next one
    (:meth:`AdaptiveController.advance`). The weights, the last limited torque command
    ``tau_prev`` (the rate limit's memory; None before the first), the
    internal-force filter's F_Ic(k-1), the reference clock (``lag`` = t minus the clock, the
    clock's rate ``speed_prev`` in the last step, whether it waits for its first measurement
    or a restart), the last usable measured state, the last tracking step's pose (and G^_M)
    and the hold target (fixed while a hold lasts). :meth:`initial` is a fresh start."""

    weights: Weights | None
    F_Ic_prev: np.ndarray
    t_last: float | None = None             # time of the last measurement with finite t
    lag: float = 0.0
    speed_prev: float = 1.0
    last_state: MeasuredState | None = None
    last_good: HoldTarget | None = None
    hold_target: HoldTarget | None = None
    clock_pending: bool = True              # the first usable measurement sets the clock
    start_pending: bool = False             # the next tracking step starts from measured
    restart_clock: float | None = None      # the clock before a restarted source
    tracked: bool = False                   # a tracking step since the clock began
    x_tracked: np.ndarray | None = None     # pose of the last tracking step
    tau_prev: np.ndarray | None = None      # the last limited command (rate limit)

    def evolve(self, **changes) -> "ControllerState":
        """A copy with ``changes``: :func:`dataclasses.replace` without re-running
        ``__init__`` (called several times per control step)."""
        if not changes.keys() <= self.__dict__.keys():
            raise TypeError(f"ControllerState has no fields "
                            f"{sorted(changes.keys() - self.__dict__.keys())}")
        new = object.__new__(ControllerState)
        new.__dict__.update(self.__dict__, **changes)
        return new

    @classmethod
    def initial(cls, estimator, m: int, n: int) -> "ControllerState":
        """The state before the first step: the estimator's initial weights, nothing
        commanded yet, the clock waiting for the first usable measurement."""
        return cls(estimator.initial, np.zeros((m, n)))


def _gain_arrays(g: Gains) -> tuple[np.ndarray, ...]:
    """The gain arrays the compiled step reads (:func:`kernels.unpack`), in its order."""
    return g.K_D, g.Lambda, g.K_I, g.F_Id, g.hold_K_p, g.hold_K_d


def _finite(*arrays) -> bool:
    """Every element of every array is finite."""
    if len(arrays) == 1:
        return bool(np.isfinite(arrays[0]).all())
    return bool(np.isfinite(np.concatenate([a.ravel() for a in arrays])).all())


class AdaptiveController:
    """The controller of Section 4 around an estimator of D_M, C_M, G_M, for m arms of n
    joints and an object of n coordinates.

    ``kinematics`` is what the controller knows of the chain (Assumption 3.3): a planar
    :class:`~coord_sim.closed_chain.ClosedChain` (its dynamics is not used) or any
    :class:`~coord_sim.spatial.arm_kinematics.ChainKinematics` (arms through the
    ``ArmKinematics`` protocol, grasp Jacobians from the object pose); m and n come from it.
    ``dt`` is the control period. ``gains`` and ``safety`` replace the ones built from ``p``
    (whose table sizes are the planar n = 3), ``reference`` the reference generator built
    from ``p`` (any object with its ``__call__``, ``at``, ``start``, ``finite``, ``reset``,
    ``shift`` and ``status``); with explicit ``gains`` :meth:`set_params` refuses changes
    but :data:`CLOCK_SETTINGS`.

    The checked path (numpy and :mod:`coord_nn_control.law`) serves every dimension. The
    compiled path (:mod:`coord_nn_control.kernels`) is specialised to the planar chain of
    3-joint arms with network estimators; any other controller takes the checked path.

    ``compiled`` (default True) lets a step take the compiled path when it applies
    (:meth:`kernel_law`); False keeps every step on the checked numpy path.
    ``compiled_steps`` counts the steps the compiled path took.
    """

    def __init__(self, p: ParamSet, estimator, kinematics: ClosedChain | ChainKinematics,
                 dt: float, *, gains: Gains | None = None, safety: SafetyConfig | None = None,
                 reference=None):
        self.params = p
        self.estimator = estimator
        self.kin = kinematics
        self.kinematics = ChainKinematics.planar(kinematics) \
            if isinstance(kinematics, ClosedChain) else kinematics
        self.dt = float(dt)
        self._table_gains = gains is None
        self.gains = Gains.from_params(p) if gains is None else gains
        self.ref_arm = p.reference_arm - 1
        if not 0 <= self.ref_arm < kinematics.m:
            raise ValueError(f"reference_arm {p.reference_arm} is not one of the "
                             f"{kinematics.m} arms")
        self.state = ControllerState.initial(estimator, kinematics.m, kinematics.n)
        self.safety = SafetyConfig.from_params(p) if safety is None else safety
        self.limiter = TorqueLimiter(self.safety.torque_limit, self.safety.torque_rate_limit,
                                     self.dt)
        self.faults = FaultMonitor()
        self.supervisor = Supervisor(self.faults, self.safety.latch,
                                     self.kinematics.min_singular_value,
                                     self.safety.singular_hold)
        self.compiled = True
        self.compiled_steps = 0
        self._kernel_args = self._kernel_constants()
        # (Gains, LawGains, constants, the array the gains are views of or None)
        self._kernel_gains: tuple = (None, None, None, None)
        self.reference = build_reference(p, kinematics) if reference is None else reference

    def _kernel_constants(self) -> tuple[kernels.Chain, kernels.Network, kernels.Guard] | None:
        """What :func:`kernels.control_step` needs that never changes (None: the compiled
        step does not apply, e.g. the model estimators or a subclassed estimator)."""
        est, cfg, kin = self.estimator, self.safety, self.kin
        if type(est) is not NetworkEstimator or not isinstance(kin, ClosedChain):
            return None
        fam_D, fam_C, fam_G = est.families
        self._layout = Layout(kin.m, kin.n, fam_D.n_nodes, fam_C.n_nodes,
                              0 if est.shared_xi else fam_G.n_nodes, fam_G.n_nodes)
        self._shapes = ((kin.m, kin.n), (kin.n,))
        self._flat = (None, None, 0)        # (Weights, their packed copy, its offset)
        chain = kernels.Chain(kin.lengths, kin.bases, kin.elbows, kin.obj.points,
                              kin.obj.angles)
        net = kernels.Network(*fam_D.coefficients, *fam_C.coefficients, *fam_G.coefficients,
                              est.shared_xi, est.joint_inputs, self.ref_arm)
        guard = kernels.Guard(*kernels.guard_thresholds(
            kin.min_singular_value, cfg.singular_slowdown, cfg.singular_hold, LOOKAHEAD, MARGIN),
            self.limiter.rate_step, self.limiter.limit)
        return chain, net, guard

    @property
    def weights(self) -> Weights | None:
        """The current weights (``state.weights``)."""
        return self.state.weights

    @weights.setter
    def weights(self, weights: Weights | None) -> None:
        self.state = self.state.evolve(weights=weights)

    # --- runtime changes ------------------------------------------------------------------
    def warm_up(self) -> None:
        """Compile (or load from numba's cache) the compiled step now rather than in the
        first control cycle (0.2 s with a warm cache, seconds with a cold one); changes no
        state (at t = nan the kernel returns at once)."""
        if self._kernel_args is not None:
            zeros, zero = np.zeros((self.kin.m, self.kin.n)), np.zeros(self.kin.n)
            # the clock and start wait for real input; the state built is dropped
            self._fast_step(Measurement(math.nan, zeros, zeros, zeros, zero, zero),
                            self.state.evolve(clock_pending=False, start_pending=False))

    def set_params(self, **changes) -> None:
        """Change runtime gains (names in RUNTIME_GAINS); validated before anything changes.
        A controller with explicit gains takes only :data:`CLOCK_SETTINGS`."""
        bad = sorted(set(changes) - set(RUNTIME_GAINS))
        if bad:
            raise ValueError(f"{bad} cannot change while the controller runs")
        if not (self._table_gains or changes.keys() <= CLOCK_SETTINGS):
            raise ValueError("this controller's gains were given explicitly, not by its "
                             "parameters: they cannot change while it runs")
        p = self.params.replace(**changes)
        gains = Gains.from_params(p) if self._table_gains else self.gains
        reference = changed_reference(self.reference, p, changes, self.clock,
                                      not self.state.clock_pending
                                      or self.state.restart_clock is not None)
        self.gains, self.params, self.reference = gains, p, reference

    def reset(self) -> None:
        """Weights back to their initial values; the internal-force filter, the torque-rate
        memory and the reference clock cleared (a fresh start). Latched faults stay until
        :meth:`clear_faults`."""
        st = self.state
        self.state = ControllerState.initial(self.estimator, self.kin.m, self.kin.n).evolve(
            last_state=st.last_state, last_good=st.last_good, hold_target=st.hold_target)
        self.reference.reset()

    def clear_faults(self) -> None:
        """Acknowledge the faults: the latch opens and the next clean step tracks again. The
        reference clock resumes where it stopped and the reference re-enters from the measured
        state (:meth:`ReferenceGenerator.start`: the measured pose and velocity, blended into
        the source within the limits), as after every hold."""
        self.faults.clear()
        self.state = self.state.evolve(hold_target=None)

    def new_source(self, restarted: bool) -> None:
        """The measurements come from a new source (the old one was lost, e.g. a restarted
        plant): the hold re-captures at the next measured pose instead of pulling towards a
        pose of the old source; with ``restarted`` (its time began again) the reference
        clock starts again, as after :meth:`reset`: the first usable measurement sets it by
        ``reference_start`` and a trajectory, target or hold carries on in the new clock;
        the reference re-enters from the measured state unless the paper starts by its stamp.
        Latched faults stay."""
        state = self.state.evolve(last_state=None, last_good=None, hold_target=None)
        self.state = reference_clock.restarted(state) if restarted else state

    # --- the reference (coord_nn_control.reference_generator, docs/reference.md) -----------
    @property
    def clock(self) -> float:
        """The reference clock at the last measurement (0 before the clock began;
        :func:`coord_nn_control.reference_clock.clock`)."""
        return reference_clock.clock(self.state)

    def _begin_clock(self, st: ControllerState, t: float, x: np.ndarray) -> ControllerState:
        return reference_clock.begin(st, self.params, self.reference, t, x,
                                     self.kinematics.angles)

    def set_trajectory(self, times, poses, vels=None, accs=None) -> FeasibilityReport | None:
        """Follow waypoints: ``times`` in s from now (increasing, > 0), ``poses`` (k, 3), optional
        ``vels`` / ``accs`` (k entries, each None or 3 numbers), from the reference's current
        state, C2. Checked first: ReferenceRejected (with the first time, pose and arm that
        fail) leaves the reference untouched. Returns the checker's report (warnings)."""
        self.reference.set_trajectory(self.clock, times, poses, vels, accs)
        return self.reference.last_report

    def set_target(self, pose) -> FeasibilityReport | None:
        """Reach ``pose`` (3,) from the reference's current state within the limits; checked
        first (ReferenceRejected); re-plans from the current state while moving."""
        self.reference.set_target(self.clock, pose)
        return self.reference.last_report

    def hold_reference(self) -> None:
        """Stop the reference where it is, within the limits (never refused)."""
        self.reference.hold(self.clock)

    def use_paper(self) -> FeasibilityReport | None:
        """Back to the paper sinusoid, blended from the reference's state; checked first."""
        self.reference.use_paper(self.clock)
        return self.reference.last_report

    def reference_status(self) -> ReferenceStatus:
        """The active source and its state at the current clock: ``started`` (a tracking step
        since the clock began), ``done`` (trajectory ended / target or hold reached by the
        reference) and ``target_reached`` (the target source done and the measured object
        within ``target_tolerance`` of it at the last tracking step: :meth:`within_tolerance`)."""
        st = self.reference.status(self.clock)
        reached = False
        if st.source == "target" and st.done and st.target is not None \
                and self.state.x_tracked is not None:
            reached = self.within_tolerance(self.state.x_tracked, st.target)
        return replace(st, started=self.state.tracked, target_reached=reached)

    def within_tolerance(self, x, target) -> bool:
        """Whether pose ``x`` is within ``target_tolerance = (translation, rotation)`` of
        ``target``, in any dimension: the Euclidean norm of the position coordinates (those
        not in ``kinematics.angles``) within the first, every angle coordinate's wrapped
        difference within the second."""
        err = self.kinematics.wrap(np.asarray(x, dtype=float) - np.asarray(target, dtype=float))
        return reference_clock.pose_within(err, self.kinematics.angles,
                                           self.params.target_tolerance)

    def check_run(self, x0, dx0, duration: float, schedule=(),
                  start: bool = True) -> FeasibilityReport | None:
        """Check the whole desired path of a run from ``x0, dx0`` at t = 0 over ``duration``
        (the start as ``reference_start`` decides, then the ``schedule``'s items, see
        :class:`~coord_nn_control.reference_generator.ReferenceItem`, applied when the offline
        loop applies them) on a copy of the reference: ReferenceRejected with the first time,
        pose and arm that fail, else the report (warnings). The controller is unchanged.
        ``start`` False: the source as it is, without the start (the continuous loop, which
        evaluates the law at the clock t directly)."""
        gen = copy.copy(self.reference)
        x0, dx0 = np.asarray(x0, dtype=float), np.asarray(dx0, dtype=float)
        if start and reference_clock.measured_start(self.params, gen, 0.0, x0,
                                                    self.kinematics.angles):
            gen.start(0.0, x0, dx0)
        for item in sorted(schedule, key=lambda i: i.at):
            item.apply(gen, max(math.ceil(item.at / self.dt - 1e-9) - 1, 0) * self.dt)
        taus = sample_times(0.0, duration)
        return gen.checker.check(taus, gen.sample(taus), "reference") if gen.checker else None

    @property
    def fault_status(self) -> FaultStatus:
        """Latched flag, first and last fault and counts per kind, for a node to report."""
        return self.faults.status()

    def set_weights(self, weights: Weights) -> None:
        """Replace the weights (e.g. from a checkpoint): same shapes as the initial weights and
        finite, else ValueError and nothing changes."""
        init = self.estimator.initial
        if init is None:
            raise ValueError("this estimator has no weights")
        for name in "DCG":
            w, w0 = getattr(weights, name), getattr(init, name)
            if np.shape(w) != w0.shape:
                raise ValueError(f"weights {name}: shape {np.shape(w)}, expected {w0.shape}")
            if not np.isfinite(w).all():
                raise ValueError(f"weights {name}: non-finite values")
        self.state = self.state.evolve(weights=Weights(
            *(np.array(getattr(weights, k), dtype=float) for k in "DCG")))

    # --- the law --------------------------------------------------------------------------
    def _parse(self, meas: Measurement) -> dict[str, np.ndarray]:
        """The measurement's fields as float arrays of the right shapes (finite or not);
        ControllerInputError on a wrong shape or type or a missing object state."""
        m, n = self.kin.m, self.kin.n
        shapes = (("t", ()), ("q", (m, n)), ("dq", (m, n)), ("F_e", (m, n)))
        if self.gains.measured_object:
            if meas.x_o is None or meas.dx_o is None:
                raise ControllerInputError("object_state_source is 'measured' but the "
                                           "measurement has no object state")
            shapes += (("x_o", (n,)), ("dx_o", (n,)))
        out = {}
        for name, shape in shapes:
            try:
                arr = np.asarray(getattr(meas, name), dtype=float)
            except (TypeError, ValueError) as exc:
                raise ControllerInputError(f"{name}: not a numeric array ({exc})") from None
            if arr.shape != shape:
                raise ControllerInputError(f"{name}: expected shape {shape}, got {arr.shape}")
            out[name] = arr
        return out

    def kernel_law(self, state: ControllerState | None = None) -> tuple | None:
        """The arguments (Chain, Network, Guard, LawGains) of :func:`kernels.control_step`
        when the compiled step applies at ``state`` (default: the controller's), else None:
        no kernel or ``compiled`` off, the kinematic object-state source, the reference
        clock slowed down, a latched hold or a non-finite drift remedy. The fused offline
        loop (:mod:`coord_nn_control.fused_loop`) uses it too."""
        g, st = self.gains, self.state if state is None else state
        if self._kernel_args is None or not self.compiled or not g.measured_object \
                or 0.0 < st.speed_prev < 1.0 \
                or self.supervisor.blocked:
            return None                 # (the clock's rate does not change after a hold: s 0)
        if self._kernel_gains[0] is not g:    # Gains are frozen: their scalars checked once
            update = g.adapt and g.robustness.kind == "none"
            gains = kernels.LawGains(
                g.K_D, g.Lambda, g.K_I, g.F_Id, g.hold_K_p, g.hold_K_d,
                np.array([g.k_s, g.boundary_layer, g.hold_K_q, *g.gammas], dtype=float),
                g.law == "paper", update, self.dt) if g.robustness.finite() else None
            self._kernel_gains = (g, gains, None if gains is None else
                                  step_buffer.pack_constants(self._layout, *self._kernel_args,
                                                             gains),
                                  step_buffer.packed_gains(_gain_arrays(g)))
        gains = self._kernel_gains[1]
        return None if gains is None else (*self._kernel_args, gains)

    def commit_compiled(self, st: ControllerState, q, dq, x, dx, F_Ic, G,
                        weights: Weights | None, t: float, tau, rate_limited: int,
                        clamped: int) -> ControllerState:
        """The state after a compiled tracking step from ``st`` at ``t`` with the measured
        ``q, q', x_o, x_o'``: the filter state ``F_Ic``, the hold's pose and ``G`` (G^_M),
        the new ``weights`` (None: unchanged), the clock and the limited command ``tau``; the
        limiter counts its changed elements."""
        state = MeasuredState(q, dq, x, dx)
        st = self._commit_tracking(st.evolve(last_state=state, t_last=t,
                                           tau_prev=np.array(tau, dtype=float)), state, F_Ic, G)
        if weights is not None:
            st = st.evolve(weights=weights)
        self.limiter.count(rate_limited, clamped)
        return st

    def _fast_step(self, meas: Measurement, st: ControllerState
                   ) -> tuple[ControlOutput, ControllerState] | None:
        """The tracking step in one compiled call (:func:`kernels.control_step`): the same
        output and next state as :meth:`_step`, or None when the kernel does not apply
        (:meth:`kernel_law`), the measurement is not float arrays of the right shapes (the
        checked path parses it) or the kernel leaves the step to the checked path (a bad
        number or a guard threshold in sight). The output and the new weights and hold
        target are views of one result array (:class:`CompiledOutput`)."""
        if self.kernel_law(st) is None:
            return None
        gains, K, packed = self._kernel_gains[1:]
        q, dq, F_e, x, dx = meas.q, meas.dq, meas.F_e, meas.x_o, meas.dx_o
        try:
            t = float(meas.t)
            if not (_F64 is q.dtype is dq.dtype is F_e.dtype is x.dtype is dx.dtype
                    and q.shape == dq.shape == F_e.shape == self._shapes[0]
                    and x.shape == dx.shape == self._shapes[1]):
                return None
        except (AttributeError, TypeError, ValueError):
            return None
        if st.clock_pending or st.start_pending:
            if not (math.isfinite(t) and _finite(q, dq, x, dx)):
                return None
            if st.clock_pending:
                st = self._begin_clock(st, t, x)
            if st.start_pending:
                self.reference.start(t - st.lag - self._elapsed(st, t), x, dx)
        w, prev, layout = st.weights, st.tau_prev, self._layout
        if self._flat[0] is not w:
            self._flat = (w, *flat_weights(w))
        buf = np.empty(layout.size)
        if packed is None:        # gains not built by Gains.from_params: a copy each step
            packed = step_buffer.gain_pack(_gain_arrays(self.gains))[0]
        status = kernels.control_step(K, packed, t - st.lag, self.reference.at(t - st.lag),
                                      q, dq,
                                      F_e, x, dx, st.F_Ic_prev,
                                      st.F_Ic_prev if prev is None else prev,
                                      prev is not None, self._flat[1], self._flat[2], buf)
        if status[0] != kernels.OK:
            return None
        step = step_buffer.Step(layout, buf, x, dx, status, self.faults.latched, "on", False,
                                ())
        arms, measured = layout.view(buf, "arms"), object.__new__(MeasuredState)
        measured.__dict__.update(q=q, dq=dq, x=x, dx=dx)    # frozen records without __init__
        new = object.__new__(ControllerState)            # st.evolve(...) with known fields
        new.__dict__.update(st.__dict__)
        new.__dict__.update(last_state=measured, t_last=t, tau_prev=layout.view(buf, "tau_prev"),
                            F_Ic_prev=arms[1], last_good=lazy(StepHold, step), hold_target=None,
                            start_pending=False, tracked=True, x_tracked=x)
        if gains.update:
            new.__dict__["weights"] = lazy(StepWeights, step)
        st = new
        self.limiter.count(status[3], status[4])
        out = lazy(CompiledOutput, step)
        if not gains.update:
            faults: list[Fault] = []
            est, (r, xr1, xr2) = out.estimate, layout.view(buf, "vectors")[7:10]
            step.adaptation, step.projected, st = self._adapt(
                st, self._rates(est, r, xr1, xr2, w), t, faults)
            step.faults = tuple(faults)
            self.supervisor.report(faults)
        return out, st

    def motion(self, t: float, x, dx, q, dq, weights: Weights | None, speed: float = 1.0,
               dspeed: float = 0.0):
        """Reference signals (25)-(28), estimate (29)-(31) and motion law (34); with the
        weight rates (35)-(37) when adaptation is on (else None; None also inside the dead
        zone). ``t`` is the reference's clock; ``speed`` its rate s (the singularity guard),
        which scales x_od' by s and x_od'' by s^2."""
        g = self.gains
        ref = self.reference(t)
        if speed != 1.0 or dspeed != 0.0:
            ref = Reference(ref.x, speed * ref.dx, speed * speed * ref.ddx + dspeed * ref.dx)
        signals = np.empty((5, x.shape[0]))
        law.reference_signals(np.stack((ref.x, ref.dx, ref.ddx)), x, dx, g.Lambda, signals)
        e, de, r, xr1, xr2 = signals
        est = self.estimator.estimate(x, dx, q[self.ref_arm], dq[self.ref_arm], weights)
        u_M = np.empty(x.shape[0])
        law.motion_force(est.D, est.C, est.G, signals, g.K_D, g.k_s, g.boundary_layer, u_M)
        return ref, e, de, r, u_M, est, self._rates(est, r, xr1, xr2, weights)

    def _rates(self, est: Estimate, r, xr1, xr2, weights: Weights | None) -> Weights | None:
        """Weight rates (35)-(37) with the chosen remedy against drift; None when adaptation
        is off or inside the dead zone."""
        g = self.gains
        if not (g.adapt and self.estimator.adaptive):
            return None
        rates = self.estimator.rates(est, r, xr1, xr2, g.gammas)
        if g.robustness.kind != "none":
            rates = self.estimator.robust_rates(rates, r, weights, g.robustness)
        return rates

    def _adapt(self, st: ControllerState, rates: Weights | None, t_f: float,
               faults: list) -> tuple[str, bool, ControllerState]:
        """One Euler step of the weights along ``rates`` after a tracking step: the
        adaptation state reported, whether the projection acted and the state with the new
        weights; non-finite new weights are not applied (a fault)."""
        g = self.gains
        if not (g.adapt and self.estimator.adaptive):
            return "off", False, st
        if rates is None:
            return "dead_zone", False, st
        new, projected = self.estimator.advance(st.weights, self.dt, rates, g.robustness)
        if not _finite(new.D, new.C, new.G):               # keep the last finite weights
            faults.append(Fault(FaultKind.NON_FINITE_WEIGHTS, t_f,
                                "the weight update gave non-finite weights; not applied"))
            return "frozen", projected, st
        return "on", projected, st.evolve(weights=new)

    @staticmethod
    def _commit_tracking(st: ControllerState, state: MeasuredState, F_Ic: np.ndarray,
                         G: np.ndarray) -> ControllerState:
        """``st`` after a tracking step: the internal-force filter state and the pose (with
        G^_M) a later hold holds at."""
        return st.evolve(F_Ic_prev=F_Ic,
                       last_good=HoldTarget(state.q.copy(), state.x.copy(), G.copy()),
                       hold_target=None, start_pending=False, tracked=True, x_tracked=state.x)

    def grasp_maps(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(J_o^T)^+`` and ``P`` (9) at object pose ``x``
        (:meth:`ChainKinematics.grasp_maps`)."""
        return self.kinematics.grasp_maps(x)

    def torque(self, q: np.ndarray, pinv_T: np.ndarray, u_M, F_Ic: np.ndarray) -> np.ndarray:
        """Torque (32): ``tau = J_e^T ((J_o^T)^+ u_M + F_Ic)``; raises
        SingularConfigurationError near a singular arm (the continuous loop's check; ``step``
        holds instead)."""
        J_e = self.kinematics.tip_jacobians(q)
        self.kinematics.check_singular(J_e)
        return self.joint_torque(J_e, pinv_T, u_M, F_Ic)

    @staticmethod
    def joint_torque(J_e: np.ndarray, pinv_T: np.ndarray, u_M, F_Ic: np.ndarray) -> np.ndarray:
        """Torque (32) at tip Jacobians ``J_e`` (:func:`coord_nn_control.law.joint_torque`)."""
        tau = np.empty(F_Ic.shape)
        law.joint_torque(J_e, pinv_T, u_M, np.ascontiguousarray(F_Ic), tau)
        return tau

    def internal_force_command(self, P: np.ndarray, F_I: np.ndarray,
                               F_Ic_prev: np.ndarray | None = None):
        """``(F_Ic, e_I)`` from the measured internal force F_I (m, n): (33) or the filtered
        law (:func:`coord_nn_control.law.internal_force_command`) from F_Ic(k-1) =
        ``F_Ic_prev`` (default: the state's), with ``e_I = F_Id - F_I`` (F_Id projected onto
        the internal forces)."""
        g = self.gains
        prev = self.state.F_Ic_prev if F_Ic_prev is None else np.asarray(F_Ic_prev, float)
        F_Ic, e_I = np.empty(F_I.size), np.empty(F_I.size)
        law.internal_force_command(P, np.ascontiguousarray(F_I).ravel(), g.F_Id.ravel(), g.K_I,
                                   np.ascontiguousarray(prev).ravel(),
                                   g.law == "paper", F_Ic, e_I)
        return F_Ic.reshape(F_I.shape), e_I.reshape(F_I.shape)

    def step(self, meas: Measurement) -> ControlOutput:
        """One sampled-data control step: the torque to hold over the next period, then the
        weights advance one Euler step.

        Never raises for bad numbers and never returns a non-finite torque or one beyond the
        limits: a fault (non-finite measurement field, gain, trajectory parameter, reference,
        weight or result; singular arm; invalid state) gives the safe hold in this same step,
        reported in ``out.safety`` and :attr:`fault_status`. Raises ControllerInputError only
        for a wrong shape or type or a missing object state (programming errors)."""
        out, self.state = self.advance(self.state, meas)
        return out

    def advance(self, state: ControllerState, meas: Measurement
                ) -> tuple[ControlOutput, ControllerState]:
        """:meth:`step` from ``state``: the output and the next state, ``state`` unchanged.
        The fault monitor, the torque limiter's counts and the reference generator are not
        part of the state: they advance as in :meth:`step`."""
        done = self._fast_step(meas, state)
        if done is not None:
            self.compiled_steps += 1
            return done
        fields = self._parse(meas)
        with np.errstate(all="ignore"):
            return self._step(fields, state)

    def safe_hold(self, t: float | None = None, kind: FaultKind = FaultKind.STALE,
                  message: str = "no fresh measurement", latch: bool = True) -> ControlOutput:
        """The safe hold without a new measurement (for a node whose inputs are stale or
        missing): reports ``kind`` (latching it only with ``latch``) and holds at the last
        good pose, computed from the last usable measured state."""
        out, self.state = self.advance_hold(self.state, t, kind, message, latch)
        return out

    def advance_hold(self, state: ControllerState, t: float | None = None,
                     kind: FaultKind = FaultKind.STALE, message: str = "no fresh measurement",
                     latch: bool = True) -> tuple[ControlOutput, ControllerState]:
        """:meth:`safe_hold` from ``state``: the output and the next state."""
        st = state
        t_f = t if t is not None and math.isfinite(t) else self._fault_time(st)
        with np.errstate(all="ignore"):
            elapsed = self._elapsed(st, t_f)
            faults = [Fault(kind, t_f, message)]
            parts, st = self._hold(st, None, None, faults, t_f)
            self.supervisor.report(faults, latch)
            if math.isfinite(t_f):
                st = st.evolve(t_last=t_f)
            return self._finish(st, parts, t_f, elapsed, 0.0, math.nan, tuple(faults), True,
                                "frozen", False)

    # --- step internals -------------------------------------------------------------------
    @staticmethod
    def _fault_time(st: ControllerState) -> float:
        return st.t_last if st.t_last is not None else math.nan

    def _elapsed(self, st: ControllerState, t: float) -> float:
        """Time since the last measurement (0 for the first; one period if t is unknown)."""
        if not math.isfinite(t):
            return self.dt
        return max(t - st.t_last, 0.0) if st.t_last is not None else 0.0

    def _step(self, f: dict[str, np.ndarray], st: ControllerState
              ) -> tuple[ControlOutput, ControllerState]:
        g, kin, cfg = self.gains, self.kin, self.safety
        t = float(f["t"])
        t_f = t if math.isfinite(t) else self._fault_time(st)
        elapsed = self._elapsed(st, t)
        faults: list[Fault] = []
        bad = [] if _finite(*f.values()) else \
            [name for name, v in f.items() if not np.isfinite(v).all()]
        if bad:
            faults.append(Fault(FaultKind.NON_FINITE_INPUT, t_f,
                                f"non-finite measurement field(s) {', '.join(bad)}"))
        # the measured state, if usable (q, q' and, when measured, x_o, x_o' finite)
        q, dq = f["q"], f["dq"]
        state = None
        if "q" not in bad and "dq" not in bad:
            if g.measured_object:
                if "x_o" not in bad and "dx_o" not in bad:
                    state = MeasuredState(q, dq, f["x_o"], f["dx_o"])
            else:
                try:
                    x, dx = self.kinematics.object_state_from_arm(
                        self.ref_arm, q[self.ref_arm], dq[self.ref_arm])
                    if _finite(x, dx):
                        state = MeasuredState(q, dq, x, dx)
                    else:
                        faults.append(Fault(FaultKind.INVALID_STATE, t_f, "the object state "
                                            "from the joints is non-finite"))
                except (CoordSimError, np.linalg.LinAlgError) as exc:
                    faults.append(Fault(FaultKind.INVALID_STATE, t_f, str(exc)))
        if state is not None:
            st = st.evolve(last_state=state)
            if st.clock_pending and math.isfinite(t):
                st = self._begin_clock(st, t, state.x)
        if not (g.finite() and self.reference.finite()):
            faults.append(Fault(FaultKind.NON_FINITE_PARAMETER, t_f,
                                "a gain or trajectory parameter is non-finite"))
        # singularity guard
        kappa, speed, J_e = math.nan, 1.0, None
        if "q" not in bad:
            J_e = self.kinematics.tip_jacobians(q)
            kappa, fault = self.supervisor.singular(J_e, t_f)
            if fault is not None:
                faults.append(fault)
            speed = time_scale(kappa, cfg.singular_slowdown, cfg.singular_hold)
        if st.start_pending and state is not None and math.isfinite(t) and not faults \
                and not self.supervisor.blocked:
            # the reference re-enters from the measured state where its clock stood
            self.reference.start(t - st.lag - elapsed, state.x, state.dx)
        kappa_ref = math.nan
        if cfg.singular_hold > 0 and not faults and kappa >= LOOKAHEAD * cfg.singular_slowdown:
            kappa_ref = self._reference_condition(t - st.lag)
            if math.isnan(kappa_ref):
                faults.append(Fault(FaultKind.NON_FINITE_REFERENCE, t_f,
                                    f"non-finite reference at clock {t - st.lag}"))
            else:
                speed = min(speed, time_scale(kappa_ref, cfg.singular_slowdown,
                                              cfg.singular_hold))
        holding = self.supervisor.holds(faults)
        adaptation, projected = "frozen", False
        parts = None
        if not holding:
            dspeed = (speed - st.speed_prev) / elapsed \
                if elapsed > 0 and st.speed_prev > 0 else 0.0
            parts, fault = self._track(st, t - (st.lag + (1.0 - speed) * elapsed), t_f, state,
                                       f["F_e"], J_e, speed, dspeed)
            if fault is not None:
                faults.append(fault)
                holding, parts = True, None
        if not holding:
            rates = parts.pop("rates")
            st = self._commit_tracking(st, state, parts["F_Ic"], parts["estimate"].G)
            adaptation, projected, st = self._adapt(st, rates, t_f, faults)
        if holding:
            parts, st = self._hold(st, state, f["F_e"] if "F_e" not in bad else None, faults,
                                   t_f)
        self.supervisor.report(faults)
        if math.isfinite(t):
            st = st.evolve(t_last=t)
        return self._finish(st, parts, t_f, elapsed, 0.0 if holding else speed, kappa,
                            tuple(faults), holding, adaptation, projected, kappa_ref)

    def _reference_condition(self, t_ref: float) -> float:
        """Largest condition number of J_e at the reference pose the clock would reach at full
        speed (inf if out of reach): the slowdown looks ahead, so the reference stops short
        of a singularity the object, lagging behind, has not reached yet."""
        x = self.reference.at(t_ref)[0]
        if not _finite(x):
            return math.nan                       # _step reports a reference fault
        try:
            q = self.kinematics.joint_positions(x)
        except CoordSimError:
            return math.inf
        return float(condition_numbers(self.kinematics.tip_jacobians(q))[0].max())

    def _track(self, st: ControllerState, t_ref: float, t_f: float, state: MeasuredState,
               F_e, J_e, speed: float, dspeed: float):
        """The control law at a usable state from ``st``: the output's parts (with the
        weight rates) or the fault that stops it."""
        try:
            ref, e, de, r, u_M, est, rates = self.motion(t_ref, state.x, state.dx, state.q,
                                                         state.dq, st.weights, speed, dspeed)
        except SingularConfigurationError as exc:
            return None, Fault(FaultKind.SINGULAR, t_f, str(exc))
        except (CoordSimError, np.linalg.LinAlgError) as exc:
            return None, Fault(FaultKind.INVALID_STATE, t_f, str(exc))
        pinv_T, P = self.grasp_maps(state.x)
        F_I = (P @ F_e.ravel()).reshape(F_e.shape)
        F_Ic, e_I = self.internal_force_command(P, F_I, st.F_Ic_prev)
        tau = self.joint_torque(J_e, pinv_T, u_M, F_Ic)
        if not _finite(tau, u_M, F_Ic, est.G, ref.x, ref.dx, ref.ddx):
            # one check on the fast path; the cause is looked for only when it fails (a
            # non-finite weight always shows here: every activation is positive)
            w = st.weights
            if w is not None and not _finite(w.D, w.C, w.G):
                return None, Fault(FaultKind.NON_FINITE_WEIGHTS, t_f,
                                   "non-finite network weights")
            if not _finite(ref.x, ref.dx, ref.ddx):
                return None, Fault(FaultKind.NON_FINITE_REFERENCE, t_f,
                                   f"non-finite reference at clock {t_ref}")
            return None, Fault(FaultKind.NON_FINITE_OUTPUT, t_f,
                               "the control law gave non-finite values from finite input")
        return dict(tau=tau, u_M=u_M, F_Ic=F_Ic, x=state.x, dx=state.dx, ref=ref, e=e, de=de,
                    r=r, F_I=F_I, e_I=e_I, estimate=est, rates=rates), None

    def _hold(self, st: ControllerState, state: MeasuredState | None, F_e, faults: list,
              t_f: float) -> tuple[dict, ControllerState]:
        """The safe hold's parts and the next state
        (:func:`coord_nn_control.hold.safe_hold`)."""
        return safe_hold(self, st, state, F_e, faults, t_f)

    def _finish(self, st: ControllerState, parts: dict, t_f: float, elapsed: float,
                speed: float, kappa: float, faults: tuple, holding: bool, adaptation: str,
                projected: bool, kappa_ref: float = math.nan
                ) -> tuple[ControlOutput, ControllerState]:
        """Torque limits on the command, the reference clock advanced, the output assembled."""
        tau = parts["tau"]
        if holding and not _finite(tau):             # cannot happen; the last line of defence
            tau = np.zeros_like(tau)
        tau, rate_limited, clamped = self.limiter.limited(tau, st.tau_prev)
        self.limiter.count(rate_limited, clamped)
        st = reference_clock.advanced(st, speed, elapsed).evolve(tau_prev=tau.copy())  # at s
        report = SafetyReport(holding, faults, self.faults.latched, speed, kappa, kappa_ref,
                              clamped, rate_limited, adaptation, projected)
        return ControlOutput(tau, parts["u_M"], parts["F_Ic"], parts["x"], parts["dx"],
                             parts["ref"], parts["e"], parts["de"], parts["r"], parts["F_I"],
                             parts["e_I"], parts["estimate"], report), st


def build_controller(p: ParamSet, sim: ParamSet | None = None, true_chain: ClosedChain | None = None):
    """The controller of parameters ``p``: kinematics from ``p``'s shared entries, a nominal
    chain with ``nominal_p, nominal_object_mass, nominal_object_inertia`` for the weight fit
    and the model estimators. Returns ``(controller, info)`` with the fit errors in ``info``.

    ``true_chain`` replaces the nominal chain of a ``model`` estimator (the exact-model
    baseline, offline only). The spatial cell's controller (n = 6) is
    :func:`coord_nn_control.spatial_loop.build_spatial_controller`.
    """
    shared = {k: p[k] for k in SHARED_NAMES}
    base = sim or sim_params()
    nominal = build_chain(base.replace(arm_model="paper", coriolis="christoffel",
                                       paper_p=p.nominal_p, object_mass=p.nominal_object_mass,
                                       object_inertia=p.nominal_object_inertia, **shared))
    info: dict = {}
    if p.estimator == "network":
        families = build_families(p, input_boxes(p, nominal))
        if p.initial_weights == "zero":
            initial = Weights(families[0].zeros(), families[1].zeros(), families[2].zeros())
        else:
            initial, reports = fit_to_model(families, nominal, p)
            info["fit"] = fit_summary(reports)
        estimator = NetworkEstimator(*families, initial, p.network_input == "joints")
    else:
        estimator = ModelEstimator(true_chain or nominal, p.estimator == "gravity")
    return AdaptiveController(p, estimator, nominal, p.time_step), info
