"""Figures of merit, figures in the spirit of the paper's Figures 3-17, and comparison tables.

Used by the offline experiment runner and by the ROS launcher alike, from a run's arrays.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

AXES = ("x (m)", "y (m)", "theta (rad)")
VEL_AXES = ("x' (m/s)", "y' (m/s)", "theta' (rad/s)")
FORCE_AXES = ("f_x", "f_y", "m_z")


def _rms(v: np.ndarray) -> float:
    return float(np.sqrt(np.mean(v**2))) if v.size else float("nan")


#: What the summary's tracking metrics are (written into every summary beside them).
METRIC_DEFINITIONS = {
    "e_xy": "position error |(x_d - x_o, y_d - y_o)|, m",
    "e_theta": "angle error |theta_d - theta_o|, rad",
    "de_xy": "velocity error |(x_d' - x_o', y_d' - y_o')|, m/s",
    "de_theta": "angular velocity error |theta_d' - theta_o'|, rad/s",
    "e_o": "norm of (x, y, theta) errors: metres and radians added (kept for comparison "
           "with earlier results; use e_xy and e_theta)",
    "de_o": "norm of the (x', y', theta') errors: m/s and rad/s added",
    "e_I": "internal-force error |F_Id - F_I|, N and N m added",
    "tail": "the second half of the run (t >= duration / 2)",
}


def figures_of_merit(a: dict[str, np.ndarray]) -> dict[str, float]:
    """The summary numbers of a run: the errors (:data:`METRIC_DEFINITIONS`) over the run
    and its second half (rms and max), the torque and weight norms. A 6-D pose ``[p, phi]``
    gives ``e_xy`` and ``e_theta`` as the norms of the position and the angle errors."""
    t = a["t"]
    if not t.size:
        return {"duration_s": 0.0}
    err, derr = a["x_d"] - a["x_o"], a["dx_d"] - a["dx_o"]
    if err.shape[1] == 3:
        parts = {"e_xy": np.hypot(err[:, 0], err[:, 1]), "e_theta": np.abs(err[:, 2]),
                 "de_xy": np.hypot(derr[:, 0], derr[:, 1]), "de_theta": np.abs(derr[:, 2])}
    else:
        parts = {"e_xy": np.linalg.norm(err[:, :3], axis=1),
                 "e_theta": np.linalg.norm(err[:, 3:], axis=1),
                 "de_xy": np.linalg.norm(derr[:, :3], axis=1),
                 "de_theta": np.linalg.norm(derr[:, 3:], axis=1)}
    series = {"e_xy": parts["e_xy"], "e_theta": parts["e_theta"],
              "e_o": np.linalg.norm(err, axis=1),
              "de_xy": parts["de_xy"], "de_theta": parts["de_theta"],
              "de_o": np.linalg.norm(derr, axis=1),
              "e_I": np.linalg.norm(a["e_I"].reshape(len(t), -1), axis=1)}
    tail = t >= t[-1] / 2
    out: dict[str, float] = {"duration_s": float(t[-1])}
    for name, v in series.items():
        out[f"rms_{name}"] = _rms(v)
        out[f"max_{name}"] = float(v.max()) if v.size else float("nan")
        out[f"rms_{name}_tail"] = _rms(v[tail])
    out.update({
        "max_abs_tau": float(np.abs(a["tau"]).max()),
        "weight_norm_initial": float(a["weight_norm"][0]),
        "weight_norm_final": float(a["weight_norm"][-1]),
        "weight_norm_max": float(a["weight_norm"].max()),
    })
    return out


#: The values of a summary's ``status``, from the worst down.
STATUSES = ("interrupted", "diverged", "fault", "held", "ok")


def safety_summary(a: dict[str, np.ndarray], first_fault: dict | None = None) -> dict[str, Any]:
    """What the guards did over a run, from the per-step ``holding``, ``speed``, ``clamped``
    and ``rate_limited`` series: hold episodes and time, torque elements clamped, rate-limit
    hits, slowdown time (reference clock below full speed, not holding), the first fault."""
    t = a["t"]
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    holding = a.get("holding", np.zeros(t.size)) > 0
    speed = a.get("speed", np.ones(t.size))
    starts = int(np.count_nonzero(holding[1:] & ~holding[:-1]) + (holding[0] if t.size else 0))
    return {"holds": starts, "hold_time_s": float(np.count_nonzero(holding) * dt),
            "torque_clamps": int(a.get("clamped", np.zeros(0)).sum()),
            "rate_limit_hits": int(a.get("rate_limited", np.zeros(0)).sum()),
            "slowdown_time_s": float(np.count_nonzero((speed < 1.0) & ~holding) * dt),
            "first_fault": first_fault}


def run_status(safety: dict[str, Any], interrupted: bool = False, diverged: bool = False) -> str:
    """``interrupted`` (stopped by a signal), ``diverged`` (the run blew up or the simulation
    failed), ``fault`` (a guard reported a fault), ``held`` (the safe hold acted without a
    fault of the controller's) or ``ok``."""
    if interrupted:
        return "interrupted"
    if diverged:
        return "diverged"
    if safety.get("first_fault"):
        return "fault"
    return "held" if safety.get("holds") else "ok"


def status_line(summary: dict[str, Any]) -> str:
    """The console's words on a run that was not ``ok`` (empty for ``ok``)."""
    status = summary.get("status", "ok")
    if status == "ok":
        return ""
    fault = summary.get("first_fault")
    why = (f"; first fault {fault['kind']} at t = {fault['t']:.3f} s: {fault['message']}"
           if fault else "")
    more = (f"; {summary['holds']} hold(s), {summary['torque_clamps']} torque clamps, "
            f"{summary['rate_limit_hits']} rate-limit hits" if "holds" in summary else "")
    return f"status {status.upper()}" + why + more


def case_line(case: str, summary: dict[str, Any], *extras: str) -> str:
    """The console line of one finished case: its tail errors, ``extras`` (what the caller
    adds, e.g. the wall time) and the :func:`status_line` of a run that was not ``ok``."""
    parts = [f"rms_e_xy_tail={summary.get('rms_e_xy_tail', float('nan')):.3e} m",
             f"rms_e_theta_tail={summary.get('rms_e_theta_tail', float('nan')):.3e} rad",
             *extras]
    note = status_line(summary)
    return f"{case}: " + ", ".join(parts) + (f"; {note}" if note else "")


def _save(fig, path: Path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_run(a: dict[str, np.ndarray], out: Path, title: str, axes: tuple[str, ...] = AXES,
             vel_axes: tuple[str, ...] = VEL_AXES,
             force_axes: tuple[str, ...] = FORCE_AXES) -> list[str]:
    """Write the run's PNG figures into ``out``; returns their file names. ``axes``,
    ``vel_axes``, ``force_axes``: labels of the pose, rate and wrench components (more than
    three pose components are drawn in two columns)."""
    out.mkdir(parents=True, exist_ok=True)
    t, names = a["t"], []

    def tracking(key, desired, labels, name, what):
        cols = 1 if len(labels) <= 3 else 2
        rows = -(-len(labels) // cols)
        fig, grid = plt.subplots(rows, cols, figsize=(7 * cols, 6.5), sharex=True,
                                 squeeze=False)
        panels = grid.T.ravel()
        for k, ax in enumerate(panels):
            ax.plot(t, a[desired][:, k], "k--", lw=1.2, label="desired")
            ax.plot(t, a[key][:, k], lw=1.2, label="actual")
            ax.set_ylabel(labels[k])
            ax.grid(alpha=0.3)
        panels[0].legend(loc="upper right")
        panels[0].set_title(f"{title}: object {what}")
        for ax in grid[-1]:
            ax.set_xlabel("t (s)")
        _save(fig, out / name)
        names.append(name)

    tracking("x_o", "x_d", axes, "position.png", "position tracking (cf. Figs 3, 9)")
    tracking("dx_o", "dx_d", vel_axes, "velocity.png", "velocity tracking (cf. Figs 4, 10)")
    m = a["tau"].shape[1]
    for i in range(m):
        for key, unit, name, what in (("tau", "N m", f"torque_arm{i + 1}.png", "joint torques"),
                                      ("F_I", "N / N m", f"internal_force_arm{i + 1}.png",
                                       "internal force")):
            fig, ax = plt.subplots(figsize=(7, 3.6))
            for j in range(a[key].shape[2]):
                label = f"joint {j + 1}" if key == "tau" else force_axes[j]
                ax.plot(t, a[key][:, i, j], lw=1.0, label=label)
            ax.set_title(f"{title}: {what}, robot {i + 1}")
            ax.set_xlabel("t (s)")
            ax.set_ylabel(unit)
            ax.grid(alpha=0.3)
            ax.legend(loc="upper right", fontsize=8)
            _save(fig, out / name)
            names.append(name)
    fig, axes = plt.subplots(3, 1, figsize=(7, 6.5), sharex=True)
    for k, (ax, sym) in enumerate(zip(axes, ("D_M", "C_M", "G_M"))):
        ax.plot(t, a["norms"][:, 2 * k], "k--", lw=1.2, label=f"||{sym}||")
        ax.plot(t, a["norms"][:, 2 * k + 1], lw=1.2, label=f"||{sym}^||")
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
    axes[0].set_title(f"{title}: model norms (cf. Figs 15-17)")
    axes[-1].set_xlabel("t (s)")
    _save(fig, out / "model_norms.png")
    names.append("model_norms.png")
    return names


def write_json(path: Path, data: Any) -> None:
    """Write ``data`` as indented JSON (numpy values converted)."""
    def default(o):
        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, np.generic):
            return o.item()
        raise TypeError(f"not JSON serialisable: {type(o)}")
    path.write_text(json.dumps(data, indent=2, default=default) + "\n")


COLUMNS = ("rms_e_xy_tail", "max_e_xy", "rms_e_theta_tail", "max_e_theta", "rms_de_xy_tail",
           "rms_e_I", "max_e_I", "max_abs_tau", "weight_norm_final", "wall_time_s")


def comparison_table(summaries: dict[str, dict[str, Any]]) -> str:
    """Markdown table of the cases' status and figures of merit (e_xy in m, e_theta in rad;
    :data:`METRIC_DEFINITIONS`)."""
    rows = ["| case | status | " + " | ".join(COLUMNS) + " | note |",
            "|---|---|" + "---|" * (len(COLUMNS) + 1)]
    for name, s in summaries.items():
        cells = [f"{s[c]:.4g}" if isinstance(s.get(c), (int, float)) else "-" for c in COLUMNS]
        note = s.get("error") or (f"diverged at t={s['diverged_at']:.3f} s"
                                  if s.get("diverged_at") is not None else "")
        rows.append(f"| {name} | {s.get('status', '-')} | " + " | ".join(cells)
                    + f" | {note or status_line(s)} |")
    return "\n".join(rows) + "\n"


def write_case(out: Path, arrays: dict[str, np.ndarray], summary: dict[str, Any],
               title: str) -> None:
    """A case's figures and ``summary.json`` (with the figures' names) in ``out`` (no
    figures for a run interrupted before its second step)."""
    out.mkdir(parents=True, exist_ok=True)
    summary["figures"] = plot_run(arrays, out, title) if len(arrays["t"]) > 1 else []
    write_json(out / "summary.json", summary)


def write_comparison(out: Path, summaries: dict[str, dict[str, Any]]) -> str:
    """``summary.json`` over the cases and ``comparison.md``; returns the table."""
    write_json(out / "summary.json", summaries)
    table = comparison_table(summaries)
    (out / "comparison.md").write_text(table)
    return table


def plot_path(a: dict[str, np.ndarray], chain, path: Path, title: str, instants=None,
              marks=None) -> None:
    """The run in the plane: desired and actual object path, ``marks`` (k, 2) (waypoints,
    targets) and the arms and object drawn at ``instants`` (s; default five over the run)."""
    t, x, xd = a["t"], a["x_o"], a["x_d"]
    if instants is None:
        instants = np.linspace(t[0], t[-1], 5)
    fig, ax = plt.subplots(figsize=(7.5, 5.2))
    ax.plot(xd[:, 0], xd[:, 1], "k--", lw=1.2, label="desired")
    ax.plot(x[:, 0], x[:, 1], lw=1.4, label="actual")
    if marks is not None and len(marks):
        m = np.asarray(marks, dtype=float)
        ax.plot(m[:, 0], m[:, 1], "o", mfc="none", mec="C3", ms=8, label="waypoints / targets")
    colours = plt.cm.viridis(np.linspace(0.0, 0.85, len(instants)))
    lengths, bases = chain.lengths, chain.bases
    for ti, colour in zip(instants, colours):
        k = int(np.argmin(np.abs(t - ti)))
        q = chain.joint_positions(x[k])
        for i in range(chain.m):
            phi, pts = np.cumsum(q[i]), [bases[i]]
            for j in range(q.shape[1]):
                pts.append(pts[-1] + lengths[i, j] * np.array([np.cos(phi[j]), np.sin(phi[j])]))
            pts = np.array(pts)
            ax.plot(pts[:, 0], pts[:, 1], "-o", color=colour, lw=1.0, ms=2.5, alpha=0.8)
        grasps = chain.obj.grasp_poses(x[k])[:, :2]
        ax.plot(grasps[:, 0], grasps[:, 1], "-", color=colour, lw=4, solid_capstyle="butt",
                label=f"t = {t[k]:.2f} s")
    ax.plot(bases[:, 0], bases[:, 1], "ks", ms=7)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title)
    ax.legend(fontsize=7, loc="lower center", ncol=4)
    path.parent.mkdir(parents=True, exist_ok=True)
    _save(fig, path)
