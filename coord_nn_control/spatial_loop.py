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
NOMINAL_BOX, NOMINAL_LINKS = 0.8, 1.1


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
    """``x_od(t) = x_0 + a (1 - cos(w t)) / 2`` per coordinate: starts at rest at ``x_0``;
    the default moves the box 8 cm along x, 6 cm along z and tilts it 0.2 rad in pitch."""

    x0: tuple[float, ...]
    amplitude: tuple[float, ...] = (0.08, 0.0, 0.06, 0.0, 0.2, 0.0)
    omega: float = 2.0 * np.pi / 4.0

    def __call__(self, t: float) -> np.ndarray:
        """``(x_od, x_od', x_od'')`` (3, 6)."""
        a, w = np.array(self.amplitude), self.omega
        return np.array([np.array(self.x0) + a * (1.0 - np.cos(w * t)) / 2.0,
                         a * w * np.sin(w * t) / 2.0, a * w * w * np.cos(w * t) / 2.0])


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


def nominal_chain(cell: SpatialCell):
    """The nominal model: box mass times :data:`NOMINAL_BOX`, every link's mass and inertia
    times :data:`NOMINAL_LINKS`."""
    from coord_sim.spatial.pinocchio_chain import PinocchioChain

    box = Box(NOMINAL_BOX * cell.box.mass, cell.box.half)
    return PinocchioChain(replace(cell, box=box), link_scale=NOMINAL_LINKS)


def fitted_weights(fams: tuple[RBFFamily, ...], model, traj: "BoxTrajectory",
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


def run(case: str, duration: float = 6.0, cell: SpatialCell | None = None,
        gains: SpatialGains = SpatialGains()) -> dict[str, np.ndarray]:
    """Run one case of :data:`CASES`; returns the sampled log."""
    from coord_sim.spatial.mujoco_plant import MujocoPlant
    from coord_sim.spatial.pinocchio_chain import PinocchioChain

    if case not in CASES:
        raise ValueError(f"case must be one of {sorted(CASES)}, got {case!r}")
    cell = cell or ur5_pair()
    chain = PinocchioChain(cell)
    model = {"exact-model": chain}.get(case)
    if case in ("nominal-model", "pd-gravity", "adaptive", "non-adaptive"):
        model = nominal_chain(cell)
    arms, points = chain.arms, chain.points
    x0 = np.array(cell.x_o0)
    plant = MujocoPlant(cell)
    plant.reset(chain.joint_positions(x0), x0)
    traj = BoxTrajectory(tuple(x0))
    fam_D, fam_C, fam_G = families(x0)
    W = [fam.zeros() for fam in (fam_D, fam_C, fam_G)]
    fit_errors = [0.0, 0.0, 0.0]
    if case in ("adaptive", "non-adaptive"):
        (W, fit_errors), model = fitted_weights((fam_D, fam_C, fam_G), model, traj), None
    adapt = case in ("adaptive", "adaptive-zero")
    Lambda, K_D = np.array(gains.Lambda), np.array(gains.K_D)
    K_I = np.full(6 * cell.m, gains.K_I)
    xi = [np.empty(f.n_nodes) for f in (fam_D, fam_C, fam_G)]
    est = [np.empty((6, 6)), np.empty((6, 6)), np.empty(6)]
    sig, u_M, tau = np.empty((5, 6)), np.empty(6), np.empty((cell.m, 6))
    F_Ic, e_I, F_prev = np.empty(6 * cell.m), np.empty(6 * cell.m), np.zeros(6 * cell.m)
    steps = int(round(duration / plant.hold))
    log = {k: [] for k in ("t", "x_o", "x_od", "F_I", "F_Id", "tau")}
    start = time.perf_counter()
    for k in range(steps):
        t = k * plant.hold
        q, dq = plant.q, plant.dq
        J_e = np.array([arm.jacobian(qi) for arm, qi in zip(arms, q)])
        x = arms[0].object_pose(q[0])
        J_o = np.array([rigid_body.grasp_jacobian(x, r) for r in points])
        dx = np.linalg.solve(J_o[0], J_e[0] @ dq[0])
        pinv_T, P = grasp_maps(J_o.reshape(-1, 6))
        ref = traj(t)
        law.reference_signals(ref, x, dx, Lambda, sig)
        if model is None:
            for fam, z, w, a, o in zip((fam_D, fam_C, fam_G), (x, np.r_[x, dx], x), W, xi, est):
                law.rbf_activations(*fam.coefficients, z, a)
                (law.gl_matrix if o.ndim == 2 else law.matvec)(w, a, o)
        else:
            M = model.model(model.state(x, dx, q))
            est = [M.D_M, M.C_M, M.G_M]
            if case == "pd-gravity":
                est = [np.zeros((6, 6)), np.zeros((6, 6)), M.G_M]
        law.motion_force(est[0], est[1], est[2], sig, K_D, gains.k_s, gains.boundary_layer,
                         u_M)
        F_Id = squeeze_force(cell, x, gains.squeeze)
        F_I = P @ plant.wrenches().reshape(-1)
        law.internal_force_command(P, F_I, F_Id, K_I, F_prev, False, F_Ic, e_I)
        F_prev = F_Ic.copy()
        law.joint_torque(J_e, pinv_T, u_M, F_Ic.reshape(cell.m, 6), tau)
        if adapt:
            r = sig[law.R]
            for w, a, g, v in zip(W, xi, (gains.gamma_D, gains.gamma_C, gains.gamma_G),
                                  (sig[law.XR2], sig[law.XR1], None)):
                new = np.empty_like(w)
                ok = (law.weight_step_vector(w, plant.hold, g, r, a, new) if v is None
                      else law.weight_step_matrix(w, plant.hold, g, r, v, a, new))
                if not ok:
                    raise FloatingPointError(f"non-finite weights at t = {t:.3f} s")
                w[...] = new
        plant.step(tau)
        for key, value in (("t", t), ("x_o", x), ("x_od", ref[0]), ("F_I", F_I),
                           ("F_Id", P @ F_Id), ("tau", tau.copy())):
            log[key].append(value)
    out = {k: np.array(v) for k, v in log.items()}
    out["seconds"] = np.array(time.perf_counter() - start)
    out["fit_errors"] = np.array(fit_errors)
    return out


def summary(log: dict[str, np.ndarray], tail: float = 2.0) -> dict[str, float | list[float]]:
    """Tail (last ``tail`` s) and overall position and orientation errors, internal force
    error, largest torque, wall time and the networks' fit errors (0 when not fitted)."""
    e = log["x_od"] - log["x_o"]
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
        e = log["x_od"] - log["x_o"]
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
