"""Offline closed loop of the spatial cell: the controller of Section 4 on the MuJoCo UR5 pair.

One sampled step per 1 ms hold of :class:`coord_nn_control.controller.AdaptiveController`,
the same controller as the planar case at n = 6 object coordinates and m = 2 arms
(:func:`build_spatial_controller`): the object state from arm 1's joints (Remark 4.1: forward
kinematics through its grasp and ``x_o' = J_o1^-1 J_e1 q_1'``), the reference signals
(25)-(28), the RBF estimates (29)-(31) with 6-D inputs for D and G and 12-D for C, the motion
law (34), the sampled-data internal-force law on the measured wrenches (``F_I = P F_e``,
eq 9), the torque (32) and one Euler step of (35)-(37), with the controller's guards (finite
checks, singularity slowdown and hold, torque limits at the URDF's effort limits, latch). The
plant is :class:`coord_sim.spatial.mujoco_plant.MujocoPlant`; the controller sees only joint
states, wrist wrenches and kinematics.

    python -m coord_nn_control.spatial_loop --out DIR [--duration S] [--case CASE ...]

runs the cases of :data:`CASES`, writes ``DIR/summary.json`` and the figures
``DIR/spatial_error.png`` and ``DIR/spatial_internal_force.png``.
"""
from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from coord_nn_control.estimators import ModelEstimator, NetworkEstimator, Weights
from coord_nn_control.late_commands import CommandLag, LateCommands
from coord_nn_control.rbf import RBFFamily
from coord_nn_control.reference_generator import ReferenceStatus
from coord_nn_control.trajectory import Reference
from coord_sim.spatial import rigid_body
from coord_sim.spatial.cell import Box, SpatialCell, ur5_pair


#: The cases of Section 5 (as in the planar experiment): how D^_M, C^_M, G^_M of (34) arise.
CASES = {
    "adaptive": "RBF networks fitted to the nominal model, adaptation (35)-(37) on",
    "non-adaptive": "the same networks with Gamma = 0",
    "exact-model": "the Pinocchio model of the cell (eqs 18-20) at the measured state",
    "nominal-model": "that model with the box 20 % light and the links 10 % heavy",
    "pd-gravity": "K_D r_o, the sliding term and the nominal G_M only",
    "adaptive-zero": "RBF networks from zero weights, adaptation on",
}


@dataclass(frozen=True)
class SpatialGains:
    """Gains of the law at n = 6: ``Lambda``, ``K_D`` per coordinate (translation, then
    roll-pitch-yaw), the sliding gain ``k_s`` with its boundary layer, ``K_I`` and the
    squeeze ``F_Id`` (N, along the box's x axis, each tool pushing into the box), and the
    adaptation gains of (35)-(37).

    Chosen to stand commands applied up to two ticks late (a real-time graph): in the
    lightest direction of D_M (roll, about the tools' common axis, mostly the wrists'
    inertia) the per-tick factors ``dt (K_D + k_s / boundary_layer) / D`` and
    ``dt^2 gamma_G |xi_G|^2 / D`` of (34) and (37) must stay small, and the sampled
    internal-force law's ``K_I / (1 + K_I)`` multiplies a delayed error; ``K_D`` of the
    translation is what leaves (37) the larger share of the gravity error at the
    trajectory's frequency (``gamma_G |xi_G|^2 / (K_D omega)``)."""

    Lambda: tuple[float, ...] = (16.0,) * 6
    K_D: tuple[float, ...] = (200.0, 200.0, 200.0, 20.0, 20.0, 20.0)
    k_s: float = 0.1
    boundary_layer: float = 0.01
    K_I: float = 1.0
    squeeze: float = 10.0
    gamma_D: float = 2.0
    gamma_C: float = 2.0
    gamma_G: float = 20.0


@dataclass(frozen=True)
class BoxTrajectory:
    """``x_od(t) = x_0 + a (1 - cos(w t)) / 2`` per coordinate: starts at rest at ``x_0``."""

    x0: tuple[float, ...]
    amplitude: tuple[float, ...] = (0.08, 0.0, 0.06, 0.0, 0.2, 0.0)
    omega: float = 2.0 * np.pi / 4.0

    def __call__(self, t: float) -> np.ndarray:
        """``(x_od, x_od', x_od'')`` (3, 6)."""
        a, w = np.array(self.amplitude), self.omega
        return np.array([np.array(self.x0) + a * (1.0 - np.cos(w * t)) / 2.0,
                         a * w * np.sin(w * t) / 2.0, a * w * w * np.cos(w * t) / 2.0])


@dataclass(frozen=True)
class SpatialScenario:
    """The settings of the spatial Section 5 in one place: the box trajectory (``amplitude``
    per pose coordinate, m and rad, and ``period``, s, of :class:`BoxTrajectory`: 8 cm along
    x, 6 cm along z, 0.2 rad of pitch over 4 s), the nominal model's errors (box mass times
    ``nominal_box``, every link's mass and inertia times ``nominal_links``), the gains with
    the squeeze ``F_Id``, the nodes per network and the run length (s)."""

    amplitude: tuple[float, ...] = BoxTrajectory.amplitude
    period: float = 4.0
    nominal_box: float = 0.8
    nominal_links: float = 1.1
    gains: SpatialGains = SpatialGains()
    nodes: int = 200
    duration: float = 6.0

    def trajectory(self, x0) -> BoxTrajectory:
        """The box trajectory from ``x0``."""
        return BoxTrajectory(tuple(float(v) for v in x0), tuple(self.amplitude),
                             2.0 * np.pi / self.period)


def families(x0, nodes: int = 200, variance: float = 1.0) -> tuple[RBFFamily, ...]:
    """D, C, G families with scrambled Sobol centres over a box around ``x0`` (x_o within
    +-0.2 m and +-0.4 rad, x_o' within +-0.3 m/s and +-0.6 rad/s)."""
    half = np.array([0.2, 0.2, 0.2, 0.4, 0.4, 0.4])
    rate = np.array([0.3, 0.3, 0.3, 0.6, 0.6, 0.6])
    lo, hi = np.asarray(x0) - half, np.asarray(x0) + half
    return (RBFFamily.from_box(lo, hi, nodes, (6, 6), layout="sobol", variance=variance),
            RBFFamily.from_box(np.r_[lo, -rate], np.r_[hi, rate], nodes, (6, 6),
                               layout="sobol", variance=variance, seed=1),
            RBFFamily.from_box(lo, hi, nodes, 6, layout="sobol", variance=variance, seed=2))


def nominal_chain(cell: SpatialCell, scenario: SpatialScenario = SpatialScenario()):
    """The nominal model: box mass times ``scenario.nominal_box``, every link's mass and
    inertia times ``scenario.nominal_links``."""
    from coord_sim.spatial.pinocchio_chain import PinocchioChain

    box = Box(scenario.nominal_box * cell.box.mass, cell.box.half)
    return PinocchioChain(replace(cell, box=box), link_scale=scenario.nominal_links)


def fitted_weights(fams: tuple[RBFFamily, ...], model, traj: BoxTrajectory,
                   samples: int = 400) -> tuple[list[np.ndarray], list[float]]:
    """Weights of the D, C, G families fitted (ridge least squares, ``rbf.fit_weights``) to
    ``model``'s D_M, C_M, G_M over a box around the trajectory: its range of x_o and x_o'
    widened by 5 cm / 0.1 rad and 5 cm/s / 0.1 rad/s; and each fit's relative RMS error on
    50 validation points."""
    from coord_nn_control.rbf import box_samples, fit_weights

    path = np.array([traj(t)[:2] for t in np.linspace(0.0, 2 * np.pi / traj.omega, 41)])
    margin = np.array([0.05] * 3 + [0.1] * 3)
    lo = np.r_[path[:, 0].min(axis=0) - margin, path[:, 1].min(axis=0) - margin]
    hi = np.r_[path[:, 0].max(axis=0) + margin, path[:, 1].max(axis=0) + margin]

    def terms(z: np.ndarray):
        x, dx = z[:6], (z[6:] if z.size == 12 else np.zeros(6))
        return model.model(model.state(x, dx, model.joint_positions(x)))

    targets = (lambda Z: np.array([terms(z).D_M for z in Z]),
               lambda Z: np.array([terms(z).C_M for z in Z]),
               lambda Z: np.array([terms(z).G_M for z in Z]))
    weights, errors = [], []
    for fam, target, seed in zip(fams, targets, (3, 4, 5)):
        d = fam.dim
        w, report = fit_weights(fam, target, box_samples(lo[:d], hi[:d], samples, seed),
                                validation=50)
        weights.append(w)
        errors.append(report.val_rel_rms)
    return weights, errors


def squeeze_force(cell: SpatialCell, x_o: np.ndarray, force: float) -> np.ndarray:
    """``F_Id`` (6m,): each tool pushes ``force`` into the box along its own z axis."""
    R = rigid_body.rotation(x_o[3:])
    out = np.zeros((cell.m, 6))
    for i, grasp in enumerate(cell.grasps):
        out[i, :3] = force * (R @ grasp[:3, 2])
    return out.reshape(-1)


#: The singularity guard of the spatial controller: condition numbers of the UR5's J_e
#: (metres and radians mixed, so the thresholds are the cell's, not the planar table's; the
#: scenario's path stays between 8 and 13).
SINGULAR_SLOWDOWN, SINGULAR_HOLD = 20.0, 40.0

#: UR5 effort limits per joint (N m, the URDF's), the controller's torque limit.
UR5_TORQUE_LIMIT = (150.0, 150.0, 150.0, 28.0, 28.0, 28.0)


class TrajectoryReference:
    """A :class:`BoxTrajectory` behind the reference-generator interface the controller
    uses: the desired motion at the reference clock, no re-planning.

    The measured start (``reference_start`` 'measured', or 'auto' away from the
    trajectory's start; :func:`coord_nn_control.reference_clock.measured_start`) is the
    first ``start(tau, x, dx)`` before the trajectory was read: the box trajectory begins
    then, at rest at the measured pose (``x_0 = x``, time origin ``tau``, the clock at the
    first tracking step; ``dx`` is not used, the trajectory starts at rest). Any later
    ``start`` (the re-entry after a hold) keeps the trajectory and its time stamps;
    ``shift`` moves its time origin, ``reset`` restores the trajectory it was built with.

    Public attributes: ``initial`` (the trajectory it was built with), ``traj`` and
    ``offset`` (the one followed and its time origin on the clock), ``read`` (whether the
    controller read it since the last reset)."""

    source = "paper"
    checker = None
    last_report = None

    def __init__(self, traj: BoxTrajectory) -> None:
        self.initial = traj
        self.reset()

    def __call__(self, t: float) -> Reference:
        x, dx, ddx = self.at(t)
        return Reference(x, dx, ddx)

    def at(self, t: float) -> np.ndarray:
        """``(x_od, x_od', x_od'')`` (3, n) at clock ``t``."""
        self.read = True
        return self.traj(t - self.offset)

    def paper(self, t: float) -> Reference:
        """The trajectory at clock ``t``, without marking it read (the 'auto' start's test)."""
        x, dx, ddx = self.traj(t - self.offset)
        return Reference(x, dx, ddx)

    def finite(self) -> bool:
        return all(math.isfinite(v) for v in (*self.traj.x0, *self.traj.amplitude,
                                              self.traj.omega, self.offset))

    def start(self, tau: float, x, dx) -> None:
        """The measured start at clock ``tau`` from pose ``x`` if the trajectory was not read
        yet, else nothing (it is followed by its time stamps)."""
        if not self.read:
            self.traj = replace(self.traj, x0=tuple(float(v) for v in x))
            self.offset = float(tau)

    def reset(self) -> None:
        self.traj, self.offset, self.read = self.initial, 0.0, False

    def shift(self, dt: float) -> None:
        self.offset += dt

    def status(self, clock: float) -> ReferenceStatus:
        return ReferenceStatus("paper", clock, False, False, math.inf)


def spatial_parameters(**overrides):
    """The controller parameters of the spatial cell besides its gains (explicit, n = 6):
    arm 1's joints give the object state (Remark 4.1), the reference starts 'auto' (by its
    stamps at t = 0 from the trajectory's start, else from the measured pose:
    :class:`TrajectoryReference`), 1 ms period, faults latch; ``overrides`` replace any."""
    from coord_nn_control.params import controller_params

    return controller_params({"object_state_source": "kinematics", "reference_arm": 1,
                              "reference_start": "auto", "time_step": 1e-3,
                              "latch_faults": True, **overrides})


def spatial_gains(cell: SpatialCell, scenario: "SpatialScenario", adapt: bool):
    """The controller's :class:`~coord_nn_control.controller.Gains` at n = 6 from the
    scenario's :class:`SpatialGains`: ``F_Id`` the squeeze at the initial pose (world axes),
    the filtered internal-force law, hold gains of the size of the pose."""
    from coord_nn_control.controller import Gains

    g, m = scenario.gains, cell.m
    K_D = np.array(g.K_D, dtype=float)
    return Gains(K_D=K_D, Lambda=np.array(g.Lambda, dtype=float), k_s=g.k_s,
                 boundary_layer=g.boundary_layer, K_I=np.full(6 * m, g.K_I), law="filtered",
                 gammas=(g.gamma_D, g.gamma_C, g.gamma_G), adapt=adapt,
                 F_Id=squeeze_force(cell, np.array(cell.x_o0), g.squeeze).reshape(m, 6),
                 measured_object=False, hold_K_p=5.0 * K_D, hold_K_d=0.5 * K_D,
                 hold_K_q=2.0, hold_initial=True)


def spatial_safety(cell: SpatialCell, torque_limit=UR5_TORQUE_LIMIT, latch: bool = True):
    """The controller's :class:`~coord_nn_control.controller.SafetyConfig` for ``cell``:
    the URDF's effort limits per joint, no rate limit, :data:`SINGULAR_SLOWDOWN` and
    :data:`SINGULAR_HOLD`."""
    from coord_nn_control.controller import SafetyConfig
    from coord_nn_control.safety import per_joint

    n = len(torque_limit)
    return SafetyConfig(torque_limit=per_joint(torque_limit, cell.m, n, "torque_limit"),
                        torque_rate_limit=per_joint(0.0, cell.m, n, "torque_rate_limit"),
                        singular_slowdown=SINGULAR_SLOWDOWN, singular_hold=SINGULAR_HOLD,
                        latch=latch)


def build_spatial_controller(case: str = "adaptive", cell: SpatialCell | None = None,
                             scenario: "SpatialScenario | None" = None, chain=None,
                             dt: float = 1e-3, torque_limit=UR5_TORQUE_LIMIT,
                             parameters: dict | None = None):
    """The spatial controller of one case of :data:`CASES` for ``cell`` (default
    :func:`~coord_sim.spatial.cell.ur5_pair`) and ``scenario`` (default
    :class:`SpatialScenario`): an :class:`~coord_nn_control.controller.AdaptiveController`
    on the cell's :class:`~coord_sim.spatial.arm_kinematics.ChainKinematics` (``chain``: a
    :class:`~coord_sim.spatial.pinocchio_chain.PinocchioChain` of the cell, built if None),
    period ``dt``, joint torques limited to ``torque_limit`` (per joint, N m), controller
    parameters :func:`spatial_parameters` with ``parameters`` (e.g. the node's
    ``reference_start``).

    Returns ``(controller, info)``; ``info`` has ``chain`` (the true Pinocchio chain),
    ``fit_errors`` (relative validation RMS of the D, C, G fits; 0 when not fitted) and
    ``trajectory`` (the :class:`BoxTrajectory`). Feed ``controller.step`` with
    ``Measurement(t, q, dq, F_e)``: joints (m, 6), wrist wrenches (m, 6) in world axes at
    the tool origins."""
    from coord_nn_control.controller import AdaptiveController
    from coord_sim.spatial.arm_kinematics import ChainKinematics
    from coord_sim.spatial.pinocchio_chain import PinocchioChain

    if case not in CASES:
        raise ValueError(f"case must be one of {sorted(CASES)}, got {case!r}")
    cell = cell or ur5_pair()
    scenario = scenario or SpatialScenario()
    chain = chain or PinocchioChain(cell)
    x0 = np.array(cell.x_o0)
    traj = scenario.trajectory(x0)
    fams = families(x0, scenario.nodes)
    fit_errors = [0.0, 0.0, 0.0]
    if case in ("adaptive", "non-adaptive"):
        W, fit_errors = fitted_weights(fams, nominal_chain(cell, scenario), traj)
        estimator = NetworkEstimator(*fams, Weights(*W))
    elif case == "adaptive-zero":
        estimator = NetworkEstimator(*fams, Weights(*(f.zeros() for f in fams)))
    else:
        model = chain if case == "exact-model" else nominal_chain(cell, scenario)
        estimator = ModelEstimator(model, case == "pd-gravity", model.warm_inverse_kinematics())
    p = spatial_parameters(**(parameters or {}), time_step=dt)
    ctrl = AdaptiveController(p, estimator, ChainKinematics.spatial(chain), dt,
                              gains=spatial_gains(cell, scenario,
                                                  case in ("adaptive", "adaptive-zero")),
                              safety=spatial_safety(cell, torque_limit, p.latch_faults),
                              reference=TrajectoryReference(traj))
    return ctrl, {"chain": chain, "fit_errors": fit_errors, "trajectory": traj}


def run(case: str, duration: float = 6.0, cell: SpatialCell | None = None,
        scenario: SpatialScenario | None = None, models: bool = False,
        progress=None, lag: CommandLag = CommandLag()) -> dict[str, np.ndarray]:
    """Run one case of :data:`CASES`; returns the sampled log (``models``: also the norms of
    the true and estimated D_M, C_M, G_M per step, ``norms``; ``progress(k, steps)`` is
    called every step). ``lag``: the commands reach the plant late as in a real-time graph
    (:class:`~coord_nn_control.late_commands.LateCommands`, the static hold torque before
    the first arrives; ``late_ticks`` in the log counts the ticks that applied an older
    answer). A fault (the controller holds: e.g. non-finite weights) or an interrupt ends
    the run early with ``error`` or ``interrupted`` in the log (the steps so far kept)."""
    from coord_nn_control.controller import Measurement
    from coord_sim.spatial.mujoco_plant import MujocoPlant

    cell = cell or ur5_pair()
    scenario = scenario or SpatialScenario()
    plant = MujocoPlant(cell)
    ctrl, info = build_spatial_controller(case, cell, scenario, dt=plant.hold)
    chain = info["chain"]
    q0 = plant.start(chain)
    late = None if lag.none else LateCommands(lag, chain.static_torque(np.array(cell.x_o0), q0))
    steps = int(round(duration / plant.hold))
    keys = ("t", "x_o", "dx_o", "x_d", "dx_d", "F_I", "F_Id", "tau", "weight_norm",
            "clamped", "norms")
    log: dict[str, list] = {k: [] for k in keys}
    error, interrupted = None, False
    hold_ns = round(plant.hold * 1e9)       # measurement times as the graph stamps them
    start = time.perf_counter()
    try:
        for k in range(steps):
            t = k * hold_ns / 1e9
            q, dq = plant.q, plant.dq
            used = ctrl.weights.norm() if ctrl.weights is not None else 0.0
            out = ctrl.step(Measurement(t, q, dq, plant.wrenches()))
            if out.safety.holding:
                fault = out.safety.faults[0] if out.safety.faults else None
                error = f"the controller holds at t = {t:.3f} s" + \
                    (f": {fault.kind.value}: {fault.message}" if fault else "")
                break
            tau = out.tau if late is None else late(out.tau)
            norms = np.zeros(6)
            if models:
                M = chain.model(chain.state(out.x_o, out.dx_o, q))
                est = out.estimate
                norms = np.array([np.linalg.norm(v) for v in
                                  (M.D_M, est.D, M.C_M, est.C, M.G_M, est.G)])
            plant.step(tau)
            F_I = out.F_I.reshape(-1)
            for key, value in (("t", t), ("x_o", out.x_o), ("dx_o", out.dx_o),
                               ("x_d", out.ref.x), ("dx_d", out.ref.dx), ("F_I", F_I),
                               ("F_Id", F_I + out.e_I.reshape(-1)), ("tau", tau.copy()),
                               ("weight_norm", used),
                               ("clamped", out.safety.clamped),
                               ("norms", norms)):
                log[key].append(value)
            if progress is not None:
                progress(k, steps)
    except KeyboardInterrupt:
        interrupted = True
    out = {k: np.array(v, dtype=float) for k, v in log.items()}
    out["seconds"] = np.array(time.perf_counter() - start)
    out["fit_errors"] = np.array(info["fit_errors"])
    out["error"], out["interrupted"] = error, interrupted
    out["late_ticks"] = np.array(0 if late is None else late.late_ticks)
    return out


def summary(log: dict[str, np.ndarray], tail: float = 2.0) -> dict[str, float | list[float]]:
    """Tail (last ``tail`` s) and overall position and orientation errors, internal force
    error, largest torque, wall time and the networks' fit errors (0 when not fitted)."""
    e = log["x_d"] - log["x_o"]
    late = log["t"] >= log["t"][-1] - tail
    eF = log["F_Id"] - log["F_I"]
    return {"tail_position_error_m": float(np.abs(e[late, :3]).max()),
            "tail_orientation_error_rad": float(np.abs(e[late, 3:]).max()),
            "max_position_error_m": float(np.abs(e[:, :3]).max()),
            "tail_internal_force_error_N": float(np.abs(eF[late]).max()),
            "max_torque_Nm": float(np.abs(log["tau"]).max()),
            "wall_seconds": float(log["seconds"]),
            "fit_validation_rel_rms_D_C_G": [float(v) for v in log["fit_errors"]],
            "duration_s": float(log["t"][-1] + 1e-3)}


def plot(logs: dict[str, dict[str, np.ndarray]], out: Path) -> None:
    """Position-error and internal-force figures of the cases run."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    for case, log in logs.items():
        e = log["x_d"] - log["x_o"]
        ax[0].semilogy(log["t"], np.linalg.norm(e[:, :3], axis=1) + 1e-12, label=case)
        ax[1].semilogy(log["t"], np.linalg.norm(e[:, 3:], axis=1) + 1e-12, label=case)
    ax[0].set_ylabel("|position error| (m)")
    ax[1].set_ylabel("|rpy error| (rad)")
    ax[1].set_xlabel("t (s)")
    ax[0].legend()
    fig.tight_layout()
    fig.savefig(out / "spatial_error.png", dpi=110)
    plt.close(fig)
    log = logs.get("adaptive", next(iter(logs.values())))
    fig, ax = plt.subplots(figsize=(7, 3))
    for j, name in enumerate("xyz"):
        ax.plot(log["t"], log["F_I"][:, j], label=f"F_I arm 1 f{name}")
        ax.plot(log["t"], log["F_Id"][:, j], "--", color=ax.lines[-1].get_color())
    ax.set_xlabel("t (s)")
    ax.set_ylabel("N")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "spatial_internal_force.png", dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, type=Path)
    parser.add_argument("--duration", type=float, default=6.0)
    parser.add_argument("--case", action="append", choices=sorted(CASES),
                        help="a case to run (repeatable; default: all)")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    logs = {case: run(case, args.duration) for case in (args.case or CASES)}
    result = {case: summary(log) for case, log in logs.items()}
    (args.out / "summary.json").write_text(json.dumps(result, indent=2) + "\n")
    plot(logs, args.out)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
