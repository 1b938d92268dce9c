"""Scaling: the controller step against the nodes per network (2 arms; the ``controller_step``
figures, reused when that benchmark ran in the same invocation) and the controller step (200
nodes per network) and the plant step against the number of arms holding the one object:
2, 3, 4 (arm 3 from above at (0, 2.2), arm 4 from below at (0, -0.9); see
``benchmarks.EXTRA_ARMS``). The networks are object-space (n = 3), so their number (21) does
not change with m; the projector, the torque distribution and the plant's arm terms do.
"""
from __future__ import annotations

from benchmarks import Figure, figure
from benchmarks import controller_step, plant_step

NAME = "scaling"
DESCRIPTION = "controller step against nodes per network and arms; plant step against arms"
ARMS = (2, 3, 4)


def run(quick: bool) -> list[Figure]:
    sizes = controller_step.QUICK_SIZES if quick else controller_step.SIZES
    steps = controller_step.measure([(n, 2) for n in sizes] + [(200, m) for m in ARMS], quick,
                                    with_reference=False)
    out = []
    for nodes in sizes:
        r = steps[(nodes, 2)]
        out.append(figure(f"{NAME}.nodes.controller.n{nodes}",
                          f"controller step, {nodes} nodes per network, 2 arms", "us",
                          r["fast"], 1e6, nodes_D_C_G=r["actual_nodes"]))
    for m in ARMS:
        out.append(figure(f"{NAME}.arms.controller.m{m}",
                          f"controller step, 200 nodes per network, {m} arms", "us",
                          steps[(200, m)]["fast"], 1e6))
    plant = plant_step.measure(ARMS, quick, parts=False)
    for m in ARMS:
        out.append(figure(f"{NAME}.arms.plant.m{m}", f"plant step (zoh_step), {m} arms", "us",
                          plant[("zoh_step", m)], 1e6))
    return out
