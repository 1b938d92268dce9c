"""Offline closed loop of the spatial cell: the law of Section 4 on the MuJoCo UR5 pair.

One sampled step per 1 ms hold, composed of :mod:`coord_nn_control.law` only (the law written
once, here at n = 6, m = 2): the object state from arm 1's joints (Remark 4.1: forward
kinematics through its grasp and ``x_o' = J_o1^-1 J_e1 q_1'``), the reference signals
(25)-(28), the RBF estimates (29)-(31) with 6-D inputs for D and G and 12-D for C, the motion
law (34), the sampled-data internal-force law on the measured wrenches (``F_I = P F_e``,
eq 9), the torque (32) and one Euler step of (35)-(37). The plant is
:class:`coord_sim.spatial.mujoco_plant.MujocoPlant`; the controller sees only joint states,
wrist wrenches and kinematics.

    python -m coord_nn_control.spatial_loop --out DIR [--duration S] [--case CASE ...]

runs the cases of :data:`CASES`, writes ``DIR/summary.json`` and the figures
``DIR/spatial_error.png`` and ``DIR/spatial_internal_force.png``.
"""
from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from coord_nn_control import law
from coord_nn_control.rbf import RBFFamily
from coord_sim.closed_chain import grasp_maps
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
    adaptation gains of (35)-(37)."""

    Lambda: tuple[float, ...] = (8.0,) * 6
    K_D: tuple[float, ...] = (400.0, 400.0, 400.0, 20.0, 20.0, 20.0)
    k_s: float = 1.0
    boundary_layer: float = 0.01
    K_I: float = 20.0
    squeeze: float = 10.0
    gamma_D: float = 2.0
    gamma_C: float = 2.0
    gamma_G: float = 400.0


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


class SpatialLaw:
    """One sampled step of the law per hold for one case of :data:`CASES` on ``cell``:
    ``step(t, q, dq, F_e)`` returns the joint torques (m, 6) and keeps the step's signals
    (``x``, ``dx``, ``ref``, ``F_I``, ``F_Id``, ``est``) for the log."""

    def __init__(self, case: str, cell: SpatialCell, scenario: "SpatialScenario",
                 chain=None) -> None:
        from coord_sim.spatial.pinocchio_chain import PinocchioChain

        if case not in CASES:
            raise ValueError(f"case must be one of {sorted(CASES)}, got {case!r}")
        self.case, self.cell, self.gains = case, cell, scenario.gains
        self.chain = chain or PinocchioChain(cell)
        model = {"exact-model": self.chain}.get(case)
        if case in ("nominal-model", "pd-gravity", "adaptive", "non-adaptive"):
            model = nominal_chain(cell, scenario)
        self.arms, self.points = self.chain.arms, self.chain.points
        x0 = np.array(cell.x_o0)
        self.traj = scenario.trajectory(x0)
        self.families = families(x0, scenario.nodes)
        self.W = [fam.zeros() for fam in self.families]
        self.fit_errors = [0.0, 0.0, 0.0]
        if case in ("adaptive", "non-adaptive"):
            (self.W, self.fit_errors), model = fitted_weights(self.families, model,
                                                              self.traj), None
        self.model = model
        self.adapt = case in ("adaptive", "adaptive-zero")
        g, m = self.gains, cell.m
        self.Lambda, self.K_D = np.array(g.Lambda), np.array(g.K_D)
        self.K_I = np.full(6 * m, g.K_I)
        self.xi = [np.empty(f.n_nodes) for f in self.families]
        self.est = [np.empty((6, 6)), np.empty((6, 6)), np.empty(6)]
        self.sig, self.u_M, self.tau = np.empty((5, 6)), np.empty(6), np.empty((m, 6))
        self.F_Ic, self.e_I = np.empty(6 * m), np.empty(6 * m)
        self.F_prev = np.zeros(6 * m)

    def weight_norm(self) -> float:
        """Frobenius norm of the D, C, G weights together."""
        return float(np.sqrt(sum(float(np.vdot(w, w)) for w in self.W)))

    def step(self, t: float, q: np.ndarray, dq: np.ndarray, F_e: np.ndarray,
             hold: float) -> np.ndarray:
        """Torques (m, 6) of one step at time ``t`` from joint angles and rates (m, 6) and
        the measured wrenches ``F_e`` (m, 6); the weights take one Euler step of ``hold``."""
        g, sig = self.gains, self.sig
        J_e = np.array([arm.jacobian(qi) for arm, qi in zip(self.arms, q)])
        x = self.arms[0].object_pose(q[0])
        J_o = np.array([rigid_body.grasp_jacobian(x, r) for r in self.points])
        dx = np.linalg.solve(J_o[0], J_e[0] @ dq[0])
        pinv_T, P = grasp_maps(J_o.reshape(-1, 6))
        ref = self.traj(t)
        law.reference_signals(ref, x, dx, self.Lambda, sig)
        if self.model is None:
            for fam, z, w, a, o in zip(self.families, (x, np.r_[x, dx], x), self.W, self.xi,
                                       self.est):
                law.rbf_activations(*fam.coefficients, z, a)
                (law.gl_matrix if o.ndim == 2 else law.matvec)(w, a, o)
        else:
            M = self.model.model(self.model.state(x, dx, q))
            self.est = [M.D_M, M.C_M, M.G_M]
            if self.case == "pd-gravity":
                self.est = [np.zeros((6, 6)), np.zeros((6, 6)), M.G_M]
        law.motion_force(self.est[0], self.est[1], self.est[2], sig, self.K_D, g.k_s,
                         g.boundary_layer, self.u_M)
        F_Id = squeeze_force(self.cell, x, g.squeeze)
        F_I = P @ np.asarray(F_e).reshape(-1)
        law.internal_force_command(P, F_I, F_Id, self.K_I, self.F_prev, False, self.F_Ic,
                                   self.e_I)
        self.F_prev = self.F_Ic.copy()
        law.joint_torque(J_e, pinv_T, self.u_M, self.F_Ic.reshape(self.cell.m, 6), self.tau)
        if self.adapt:
            r = sig[law.R]
            for w, a, gamma, v in zip(self.W, self.xi, (g.gamma_D, g.gamma_C, g.gamma_G),
                                      (sig[law.XR2], sig[law.XR1], None)):
                new = np.empty_like(w)
                ok = (law.weight_step_vector(w, hold, gamma, r, a, new) if v is None
                      else law.weight_step_matrix(w, hold, gamma, r, v, a, new))
                if not ok:
                    raise FloatingPointError(f"non-finite weights at t = {t:.3f} s")
                w[...] = new
        self.x, self.dx, self.ref, self.F_I, self.F_Id = x, dx, ref, F_I, P @ F_Id
        return self.tau


def run(case: str, duration: float = 6.0, cell: SpatialCell | None = None,
        scenario: SpatialScenario | None = None, models: bool = False,
        progress=None) -> dict[str, np.ndarray]:
    """Run one case of :data:`CASES`; returns the sampled log (``models``: also the norms of
    the true and estimated D_M, C_M, G_M per step, ``norms``; ``progress(k, steps)`` is
    called every step). A non-finite weight or an interrupt ends the run early with
    ``error`` or ``interrupted`` in the log (the steps so far kept)."""
    from coord_sim.spatial.mujoco_plant import MujocoPlant

    cell = cell or ur5_pair()
    scenario = scenario or SpatialScenario()
    ctrl = SpatialLaw(case, cell, scenario)
    chain = ctrl.chain
    x0 = np.array(cell.x_o0)
    plant = MujocoPlant(cell)
    plant.reset(chain.joint_positions(x0), x0)
    limit = plant.model.jnt_actfrcrange[plant.model.actuator_trnid[plant.actuators, 0], 1]
    steps = int(round(duration / plant.hold))
    keys = ("t", "x_o", "dx_o", "x_d", "dx_d", "F_I", "F_Id", "tau", "weight_norm",
            "clamped", "norms")
    log: dict[str, list] = {k: [] for k in keys}
    error, interrupted = None, False
    start = time.perf_counter()
    try:
        for k in range(steps):
            t = k * plant.hold
            q, dq = plant.q, plant.dq
            used = ctrl.weight_norm()
            tau = ctrl.step(t, q, dq, plant.wrenches(), plant.hold)
            norms = np.zeros(6)
            if models:
                M = chain.model(chain.state(ctrl.x, ctrl.dx, q))
                norms = np.array([np.linalg.norm(v) for v in
                                  (M.D_M, ctrl.est[0], M.C_M, ctrl.est[1], M.G_M,
                                   ctrl.est[2])])
            plant.step(tau)
            for key, value in (("t", t), ("x_o", ctrl.x), ("dx_o", ctrl.dx),
                               ("x_d", ctrl.ref[0]), ("dx_d", ctrl.ref[1]), ("F_I", ctrl.F_I),
                               ("F_Id", ctrl.F_Id), ("tau", tau.copy()),
                               ("weight_norm", used),
                               ("clamped", int(np.count_nonzero(np.abs(tau) > limit))),
                               ("norms", norms)):
                log[key].append(value)
            if progress is not None:
                progress(k, steps)
    except FloatingPointError as exc:
        error = str(exc)
    except KeyboardInterrupt:
        interrupted = True
    out = {k: np.array(v, dtype=float) for k, v in log.items()}
    out["seconds"] = np.array(time.perf_counter() - start)
    out["fit_errors"] = np.array(ctrl.fit_errors)
    out["error"], out["interrupted"] = error, interrupted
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
