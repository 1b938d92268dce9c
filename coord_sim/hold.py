"""The simulator's safe hold (no rclpy): the torques that brake the object and hold it against
gravity with zero internal force, whatever a controller commands.

    python -m coord_sim.hold [SECONDS] [DAMPING]    # how far the held object moves

prints how far the object of the Section 5 chain moves from its start pose under the hold
alone (the hold's own sag, from rest).
"""
from __future__ import annotations

import sys

import numpy as np

from coord_sim.closed_chain import ChainState, ClosedChain, distribute
from coord_sim.integrate import zoh_step


def hold_torque(chain: ClosedChain, s: ChainState, damping: float) -> np.ndarray:
    """Safe hold (m, n): the torques whose object force is ``u_M = G_M + C_M x_o' - d D_M
    x_o'`` (so ``x_o'' = -d x_o'``) with zero internal force, ``tau_i = J_ei^T F_i`` with
    ``F = (J_o^T)^+ u_M``."""
    model = chain.model(s)
    u = model.G_M + model.C_M @ s.dx_o - damping * (model.D_M @ s.dx_o)
    F = distribute(s.J_o_stacked, u).reshape(chain.m, chain.n)
    return (s.J_e.transpose(0, 2, 1) @ F[..., None])[..., 0]


def held_poses(chain: ClosedChain, s: ChainState, damping: float, dt: float,
               steps: int) -> np.ndarray:
    """Object poses (steps + 1, 3) of ``steps`` zero-order-hold steps of ``dt`` under
    :func:`hold_torque` alone, from ``s`` (what the simulator does while it holds)."""
    poses = [s.x_o]
    for _ in range(steps):
        s = zoh_step(chain, s.x_o, s.dx_o, hold_torque(chain, s, damping), dt).state
        poses.append(s.x_o)
    return np.array(poses)


def main(argv: list[str]) -> None:
    from coord_sim.params import build_chain, sim_params
    seconds = float(argv[0]) if argv else 5.0
    damping = float(argv[1]) if len(argv) > 1 else 10.0
    p = sim_params()
    chain = build_chain(p)
    poses = held_poses(chain, chain.state(p.initial_pose, p.initial_velocity), damping,
                       p.time_step, round(seconds / p.time_step))
    sag = np.abs(poses - poses[0]).max(axis=0)
    print(f"hold for {seconds} s (d = {damping} 1/s, time step {p.time_step} s): the object "
          f"moves at most {sag[0]:.3g} m in x, {sag[1]:.3g} m in y, {sag[2]:.3g} rad")


if __name__ == "__main__":
    main(sys.argv[1:])
