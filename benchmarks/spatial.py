"""Spatial cell (docs/spatial.md): seconds per 1 ms hold of the MuJoCo UR5 pair
(``MujocoPlant.step``: 10 RK4 substeps and ``mj_forward``) and per wrench read-out
(``MujocoPlant.wrenches``), at the static-hold torque; and the real-time factor of the offline
closed loop (``spatial_loop.run("adaptive-zero")``, law and plant, 2 s; 0.5 s with ``--quick``).
"""
from __future__ import annotations

import time

import numpy as np

from benchmarks import Figure, figure, time_interleaved

NAME = "spatial"
DESCRIPTION = "MuJoCo UR5 pair: plant hold, wrench read-out, offline closed-loop RTF"


def run(quick: bool) -> list[Figure]:
    from coord_nn_control.spatial_loop import run as run_loop
    from coord_sim.spatial.cell import ur5_pair
    from coord_sim.spatial.mujoco_plant import MujocoPlant
    from coord_sim.spatial.pinocchio_chain import PinocchioChain

    cell = ur5_pair()
    chain = PinocchioChain(cell)
    x0 = np.array(cell.x_o0)
    q0 = chain.joint_positions(x0)
    tau = chain.static_torque(x0, q0)
    plant = MujocoPlant(cell)
    plant.reset(q0, x0)
    reps, number = (7, 50) if quick else (25, 200)
    r = time_interleaved({"hold": (lambda i: plant.step(tau), reps, number),
                          "wrenches": (lambda i: plant.wrenches(), reps, number)})
    duration = 0.5 if quick else 2.0
    rtf = []
    for _ in range(1 if quick else 3):
        start = time.perf_counter()
        run_loop("adaptive-zero", duration)
        rtf.append(duration / (time.perf_counter() - start))
    return [figure(f"{NAME}.plant_hold", "MujocoPlant.step (1 ms hold, 10 RK4 substeps)", "us",
                   r["hold"], 1e6),
            figure(f"{NAME}.wrenches", "  MujocoPlant.wrenches (weld rows of efc_force)", "us",
                   r["wrenches"], 1e6),
            figure(f"{NAME}.loop_real_time_factor", "spatial_loop adaptive-zero, law + plant", "x",
                   rtf)]
