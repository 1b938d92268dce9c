"""Spatial cell (docs/spatial.md): seconds per controller step of the spatial case
(``AdaptiveController.step`` at n = 6 from ``spatial_loop.build_spatial_controller``, adaptive
from zero weights, 200 nodes per network: kinematics, the guards, the RBF estimates, (34), the
internal-force law, (32) and the weight update) and, in the same run with
the batches interleaved, per ``AdaptiveController.step`` of the planar Section 5 at 200 nodes,
with their ratio; seconds per 1 ms hold of the MuJoCo UR5 pair (``MujocoPlant.step``: 10 RK4
substeps and ``mj_forward``) and per wrench read-out (``MujocoPlant.wrenches``), at the
static-hold torque; and the real-time factor of the offline closed loop of the adaptive
case (``spatial_loop.run("adaptive")``, law and plant, 2 s, 0.5 s with ``--quick``; the loop's
own wall time, without building the controller and fitting its weights). The law
steps cycle through the measurements of the first 200 steps of the adaptive-zero loop (planar:
of the sampled Section 5 loop).
"""
from __future__ import annotations

import numpy as np

from benchmarks import Figure, build, figure, ratio, recorded_measurements, section5, \
    time_interleaved

NAME = "spatial"
DESCRIPTION = "UR5 pair: law step (and planar ratio), plant hold, wrench read-out, offline RTF"
NODES = 200


def spatial_measurements(cell, scenario, steps: int = 200) -> list[tuple]:
    """The measurements of the first ``steps`` steps of the adaptive-zero loop."""
    from coord_nn_control.controller import Measurement
    from coord_nn_control.spatial_loop import build_spatial_controller
    from coord_sim.spatial.mujoco_plant import MujocoPlant

    ctrl, info = build_spatial_controller("adaptive-zero", cell, scenario)
    plant = MujocoPlant(cell)
    plant.start(info["chain"])
    out = []
    for k in range(steps):
        meas = Measurement(k * plant.hold, plant.q, plant.dq, plant.wrenches())
        out.append(meas)
        plant.step(ctrl.step(meas).tau)
    return out


def run(quick: bool) -> list[Figure]:
    from coord_nn_control.spatial_loop import SpatialScenario, build_spatial_controller
    from coord_nn_control.spatial_loop import run as run_loop
    from coord_sim.spatial.cell import ur5_pair
    from coord_sim.spatial.mujoco_plant import MujocoPlant
    from coord_sim.spatial.pinocchio_chain import PinocchioChain

    cell, scenario = ur5_pair(), SpatialScenario(nodes=NODES)
    chain = PinocchioChain(cell)
    plant = MujocoPlant(cell)
    tau = chain.static_torque(np.array(cell.x_o0), plant.start(chain))
    spatial_meas = spatial_measurements(cell, scenario)
    law = build_spatial_controller("adaptive-zero", cell, scenario, chain)[0]
    sim, overrides = section5()
    planar_meas = [mz for mz, _ in recorded_measurements(sim, overrides)[0]]
    planar, _ = build(sim, overrides, nodes_D=NODES, nodes_C=NODES, nodes_G=NODES)
    reps, number = (7, 50) if quick else (25, 200)
    r = time_interleaved({
        "spatial_step": (lambda i: law.step(spatial_meas[i % len(spatial_meas)]), reps,
                         number),
        "planar_step": (lambda i: planar.step(planar_meas[i % len(planar_meas)]), reps,
                        number),
        "hold": (lambda i: plant.step(tau), reps, number),
        "wrenches": (lambda i: plant.wrenches(), reps, number)})
    duration = 0.5 if quick else 2.0
    rtf = []
    for _ in range(1 if quick else 3):
        rtf.append(duration / float(run_loop("adaptive", duration, cell, scenario)["seconds"]))
    nodes = [f.n_nodes for f in law.estimator.families]
    spatial = figure(f"{NAME}.law_step.n{NODES}",
                     f"AdaptiveController.step at n = 6, 3 networks of {NODES} nodes",
                     "us", r["spatial_step"], 1e6, nodes_D_C_G=nodes)
    planar_fig = figure(f"{NAME}.planar_step.n{NODES}",
                        f"  AdaptiveController.step, planar Section 5, {NODES} nodes", "us",
                        r["planar_step"], 1e6,
                        nodes_D_C_G=[f.n_nodes for f in planar.estimator.families])
    return [spatial, planar_fig,
            ratio(f"{NAME}.law_step_ratio.n{NODES}", "  spatial / planar step", spatial,
                  planar_fig),
            figure(f"{NAME}.plant_hold", "MujocoPlant.step (1 ms hold, 10 RK4 substeps)", "us",
                   r["hold"], 1e6),
            figure(f"{NAME}.wrenches", "  MujocoPlant.wrenches (weld rows of efc_force)", "us",
                   r["wrenches"], 1e6),
            figure(f"{NAME}.loop_real_time_factor", "spatial_loop adaptive, law + plant", "x",
                   rtf)]
