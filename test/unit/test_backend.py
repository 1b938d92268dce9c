"""The simulator's backends (coord_sim.backend) and the scenario parameters
(coord_sim.scenario), without ROS."""
import math

import numpy as np
import pytest

from coord_sim.backend import MujocoBackend, PlanarBackend, open_backend
from coord_sim.hold import hold_torque
from coord_sim.integrate import zoh_step
from coord_sim.params import build_chain, sim_params
from coord_sim.scenario import SCENARIO_PARAMS, joint_names, scenario_params, spatial_cell
from coord_sim.spatial.cell import ur5_pair
from coord_sim.spatial.mujoco_plant import MujocoPlant
from coord_sim.spatial.pinocchio_chain import PinocchioChain
from msg_config.node_params import SIMULATOR_NODE_PARAMS
from msg_config.schema import ParameterError, ParamSet


def settings(**values):
    return ParamSet(SIMULATOR_NODE_PARAMS, values)


def spatial(**values):
    return open_backend(sim_params(), scenario_params({"scenario": "ur5-pair", **values}),
                        settings(), "/")


def test_default_scenario_is_planar_and_its_cell_is_the_ur5_pair():
    p = scenario_params()
    assert p.scenario == "planar" and SCENARIO_PARAMS[0].choices == ("planar", "ur5-pair")
    cell, ref = spatial_cell(p), ur5_pair()
    for a, b in zip(cell.bases + cell.grasps, ref.bases + ref.grasps):
        assert np.array_equal(a, b)
    assert cell.box == ref.box and cell.x_o0 == ref.x_o0 and cell.q_guess == ref.q_guess
    assert (cell.urdf, cell.tip, cell.gravity) == (ref.urdf, ref.tip, ref.gravity)


@pytest.mark.parametrize("overrides, match", [
    ({"scenario": "spatial"}, "not one of"),
    ({"base_poses": [0.0] * 18}, "grasp_poses: 12 values, expected 6 per arm \\(3 arms\\)"),
    ({"base_poses": [0.0] * 7, "grasp_poses": [0.0] * 7}, "base_poses: 7 values"),
    ({"box_half_extents": [0.1, 0.1]}, "length 2"),
    ({"box_mass": 0.0}, "below the minimum"),
])
def test_scenario_parameters_are_validated(overrides, match):
    with pytest.raises(ParameterError, match=match):
        scenario_params(overrides)


def test_planar_backend_is_the_planar_run():
    p = sim_params()
    b = open_backend(p, scenario_params(), settings(actuator_rate_limit=[0.0]), "/")
    assert isinstance(b, PlanarBackend) and (b.m, b.n, b.joint_names) == (2, 3, None)
    chain = build_chain(p)
    s = chain.state(p.initial_pose, p.initial_velocity)
    assert np.array_equal(b.hold(10.0), hold_torque(chain, s, 10.0))
    tau = hold_torque(chain, s, 0.0) + 0.1
    applied, events = b.advance(tau, 0)
    out = zoh_step(chain, s.x_o, s.dx_o, tau, p.time_step)
    assert np.array_equal(applied, tau) and events == []
    assert np.array_equal(b.q, out.state.q) and np.array_equal(b.wrenches, out.dynamics.F_e)
    (x, y, z), quat = b.pose()
    theta = out.state.x_o[2]
    assert (x, y, z) == (out.state.x_o[0], out.state.x_o[1], 0.0)
    assert quat == (0.0, 0.0, math.sin(theta / 2), math.cos(theta / 2))
    assert np.array_equal(b.twist()[[0, 1, 5]], out.state.dx_o) and not b.twist()[2:5].any()
    assert np.array_equal(b.wrench()[:, [0, 1, 5]], out.dynamics.F_e)
    arms, grasps = b.markers()
    assert len(arms) == 2 and grasps.shape == (2, 2)


def test_planar_physics_failure_is_an_error_event():
    b = open_backend(sim_params(), scenario_params(), settings(actuator_torque_limit=[0.0],
                                                               actuator_rate_limit=[0.0]), "/")
    k, applied = 0, np.zeros((2, 3))
    while applied is not None:
        applied, events = b.advance(np.full((2, 3), 2e3), k)
        k += 1
    assert events[-1].name == "error" and "physics failed" in events[-1].text


def test_mujoco_backend_steps_as_the_offline_plant():
    b = spatial()
    assert isinstance(b, MujocoBackend) and (b.m, b.n, b.steps) == (2, 6, 10_000)
    assert b.joint_names[1][0] == "arm2_shoulder_pan_joint" and len(b.joint_names[0]) == 6
    assert joint_names(scenario_params({"scenario": "ur5-pair"})) == b.joint_names
    assert joint_names(scenario_params()) is None
    cell = ur5_pair()
    chain = PinocchioChain(cell)
    x0 = np.array(cell.x_o0)
    plant = MujocoPlant(cell)
    q0 = plant.start(chain)
    assert np.array_equal(b.q, plant.q) and np.array_equal(b.wrench(), plant.wrenches())
    np.testing.assert_allclose(b.x_o, x0, atol=1e-12)
    tau = chain.static_torque(x0, q0)
    for k in range(5):
        applied, events = b.advance(tau, k)
        plant.step(tau)
        assert np.array_equal(applied, tau) and events == []
    position, quat = b.pose()
    assert np.array_equal(position, plant.box_pose[:3, 3])
    assert np.isclose(np.linalg.norm(quat), 1.0) and quat[3] > 0.999
    assert np.array_equal(b.wrench(), plant.wrenches()) and b.wrench().shape == (2, 6)
    # statically held: each arm carries half the box, the hold brakes with zero force
    np.testing.assert_allclose(b.wrench()[:, 2], 3.0 * 9.81 / 2, rtol=1e-3)
    hold = b.hold(10.0)
    assert hold.shape == (2, 6) and np.isfinite(hold).all()
    arms, grasps = b.markers()
    assert [a.shape[1] for a in arms] == [3, 3] and grasps.shape == (2, 3)


def test_mujoco_backend_limits_and_physics_failure(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)                  # MuJoCo logs the warning to MUJOCO_LOG.TXT
    b = spatial()
    applied, (event,) = b.advance(np.full((2, 6), 1e3), 0)
    assert event.name == "torque_limited" and np.abs(applied).max() == 600.0
    b.plant.data.qvel[:] = np.nan
    applied, events = b.advance(np.zeros((2, 6)), 1)
    assert applied is None and events[-1].name == "error"


@pytest.mark.parametrize("overrides, match", [
    ({"tip_frame": "nowhere"}, "no valid cell.*nowhere"),
    ({"urdf": "/no/such.urdf"}, "no valid cell"),
])
def test_mujoco_backend_names_a_bad_cell(overrides, match):
    with pytest.raises(ParameterError, match=match):
        spatial(**overrides)
