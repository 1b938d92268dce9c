"""The simulator's safe hold (coord_sim.hold) on the plant: at rest it keeps the object where
it is, a moving object it brakes."""
import numpy as np
import pytest

from coord_sim.hold import held_poses, hold_torque
from coord_sim.integrate import zoh_step
from coord_sim.params import build_chain, sim_params


def test_hold_keeps_the_object_at_rest_and_brakes_a_moving_one():
    """The hold's own sag from rest (5 s, the paper's model and time step) is zero to rounding;
    from 0.2 m/s it stops within v / d plus a discretisation remainder."""
    p = sim_params()
    chain = build_chain(p)
    rest = held_poses(chain, chain.state(p.initial_pose, np.zeros(3)), 10.0, p.time_step, 5000)
    assert np.abs(rest - rest[0]).max() < 1e-12
    moving = chain.state(p.initial_pose, np.array([0.2, 0.0, 0.0]))
    poses = held_poses(chain, moving, 10.0, p.time_step, 1000)
    travel = poses[:, 0] - poses[0, 0]
    assert 0.019 < travel[-1] < 0.0201 and np.all(np.diff(travel) >= -1e-12)
    out = zoh_step(chain, moving.x_o, moving.dx_o, hold_torque(chain, moving, 10.0), 1e-3)
    assert out.state.dx_o[0] == pytest.approx(0.2 * np.exp(-10.0 * 1e-3), rel=1e-3)
