"""The simulator node's plant behind one interface (no rclpy), chosen by the ``scenario``
parameter (:mod:`coord_sim.scenario`): :class:`PlanarBackend` (the planar closed chain,
:func:`coord_sim.run.setup_run` and :func:`coord_sim.run.physics_step`) or
:class:`MujocoBackend` (the spatial cell in MuJoCo, :class:`coord_sim.spatial.mujoco_plant.
MujocoPlant`, one zero-order hold of ``time_step`` per step).

Both give what the node publishes in the messages' own form: the object pose as a position
and a unit quaternion ``(x, y, z, w)``, its twist ``[v, omega]`` and each arm's wrench ``[f,
n]`` on the object, in world axes. The planar pose ``(x, y, theta)`` is ``z = 0`` and a yaw
rotation. The spatial pose is the box frame (centre of mass, principal axes); the pose
coordinates the spatial controller uses are its position and roll-pitch-yaw angles
(:func:`coord_sim.spatial.rigid_body.pose_coordinates`; :mod:`coord_nn_control.spatial_loop`
derives the same coordinates from arm 1's joints through its grasp, Remark 4.1); the spatial
wrench acts at the arm's tip-frame origin (:meth:`MujocoPlant.wrenches`, from MuJoCo's weld
constraint forces).

Attributes: ``m``, ``n``, ``joint_names`` (the default names, (m, n); None: the interface's),
``chain`` (the model, with ``m``), ``authority``, ``limits``, ``steps`` (run length) and
``state`` (a ChainState).
"""
from __future__ import annotations

import math

import numpy as np

from coord_sim.errors import CoordSimError
from coord_sim.hold import hold_torque
from coord_sim.run import Event, command_setup, marker_points, physics_step, setup_run
from msg_config.schema import ParameterError, ParamSet


class PlanarBackend:
    """The planar chain of the simulator parameters (today's simulator)."""

    scenario = "planar"

    def __init__(self, params: ParamSet, settings: ParamSet, namespace: str):
        run = self.run = setup_run(params, settings, namespace)
        self.chain, self.state, self.wrenches = run.chain, run.state, run.wrenches
        self.m, self.n, self.steps = run.chain.m, run.chain.n, run.steps
        self.authority, self.limits, self.dt = run.authority, run.limits, params.time_step
        self.joint_names = None

    q = property(lambda self: self.state.q)
    dq = property(lambda self: self.state.dq)

    def hold(self, damping: float) -> np.ndarray:
        """The safe hold (:func:`coord_sim.hold.hold_torque`)."""
        return hold_torque(self.chain, self.state, damping)

    def advance(self, tau: np.ndarray, step: int) -> tuple[np.ndarray | None, list[Event]]:
        """The step from state ``step`` under ``tau``: the torque applied (None when the
        physics failed; ``error`` is among the events) and the events."""
        out, tau, events = physics_step(self.run, self.state, tau, step, self.dt)
        if out is None:
            return None, events
        self.state, self.wrenches = out.state, out.dynamics.F_e
        return tau, events

    def pose(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        x, y, theta = (float(v) for v in self.state.x_o)
        return (x, y, 0.0), (0.0, 0.0, math.sin(theta / 2), math.cos(theta / 2))

    def twist(self) -> np.ndarray:
        dx = self.state.dx_o
        return np.array([dx[0], dx[1], 0.0, 0.0, 0.0, dx[2]])

    def wrench(self) -> np.ndarray:
        """(m, 6)."""
        F = np.asarray(self.wrenches)
        z = np.zeros(self.m)
        return np.column_stack([F[:, 0], F[:, 1], z, z, z, F[:, 2]])

    def markers(self):
        """Arm polylines and the object's grasp points (see :func:`coord_sim.run.marker_points`)."""
        return marker_points(self.chain, self.state)


class MujocoBackend:
    """The spatial cell of the scenario parameters in MuJoCo: the box at
    ``box_initial_pose``, at rest, the joints from Newton inverse kinematics of the Pinocchio
    model (as :func:`coord_nn_control.spatial_loop.run` starts); gravity from the simulator
    parameters, the hold ``time_step`` (a multiple of the MuJoCo time step)."""

    scenario = "ur5-pair"

    def __init__(self, params: ParamSet, scenario: ParamSet, settings: ParamSet,
                 namespace: str):
        import mujoco

        from coord_sim.scenario import spatial_cell
        from coord_sim.spatial.mujoco_plant import MujocoPlant
        from coord_sim.spatial.pinocchio_chain import PinocchioChain

        self.mujoco = mujoco
        try:
            self.cell = cell = spatial_cell(scenario, params.gravity)
            self.chain = PinocchioChain(cell)
            self.plant = plant = MujocoPlant(cell, hold=params.time_step)
            plant.start(self.chain)
        except (OSError, ValueError, RuntimeError) as exc:
            raise ParameterError(f"the scenario parameters give no valid cell: {exc}") from None
        self.m, self.n, self.dt = cell.m, self.chain.n, params.time_step
        self.steps = round(params.duration / params.time_step)
        self.joint_names = tuple(tuple(f"arm{i}_{name}" for name in arm)
                                 for i, arm in enumerate(plant.joint_names, 1))
        self.authority, self.limits = command_setup(settings, namespace, self.m, self.n,
                                                    params.time_step)
        self.wrenches = plant.wrenches()
        m = plant.model
        self._bodies = [[b for b in range(m.nbody) if m.body(b).name.startswith(f"arm{i}_")]
                        for i in range(1, self.m + 1)]

    q = property(lambda self: self.plant.q)
    dq = property(lambda self: self.plant.dq)

    @property
    def x_o(self) -> np.ndarray:
        """The box's pose coordinates ``[p, roll, pitch, yaw]``."""
        from coord_sim.spatial.rigid_body import pose_coordinates
        return pose_coordinates(self.plant.box_pose)

    @property
    def state(self):
        """The Pinocchio ChainState at the measured box pose, its rate and the joints."""
        from coord_sim.spatial.rigid_body import euler_rates
        x = self.x_o
        w = self.twist()
        dx = np.concatenate([w[:3], np.linalg.solve(euler_rates(x[3:]), w[3:])])
        return self.chain.state(x, dx, self.q)

    def hold(self, damping: float) -> np.ndarray:
        """The safe hold of the Pinocchio model at the measured state."""
        return hold_torque(self.chain, self.state, damping)

    def advance(self, tau: np.ndarray, step: int) -> tuple[np.ndarray | None, list[Event]]:
        """As :meth:`PlanarBackend.advance`; the physics fails when MuJoCo warns of a
        non-finite position, velocity or acceleration (it then resets the state)."""
        tau, limited = self.limits.apply(tau)
        events = [Event("torque_limited", f"{limited} torque elements limited to the actuator "
                        f"limits in the step from state {step}", "warning", True)] \
            if limited else []
        d, w = self.plant.data, self.mujoco.mjtWarning
        bad = [w.mjWARN_BADQPOS, w.mjWARN_BADQVEL, w.mjWARN_BADQACC]
        before = [int(d.warning[k].number) for k in bad]
        try:
            self.plant.step(tau)
            if [int(d.warning[k].number) for k in bad] != before \
                    or not np.isfinite(d.qpos).all():
                raise CoordSimError("MuJoCo's state is not finite (the step was unstable)")
        except CoordSimError as exc:
            return None, [*events, Event("error", f"physics failed in the step from t = "
                                                  f"{step * self.dt:.6g} s: {exc}", "error")]
        self.wrenches = self.plant.wrenches()
        return tau, events

    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        d = self.plant.data
        w, x, y, z = d.xquat[self.plant.box_body]
        return d.xpos[self.plant.box_body].copy(), np.array([x, y, z, w])

    def twist(self) -> np.ndarray:
        """``[v, omega]`` of the box's centre in world axes (MuJoCo's free joint has omega in
        the body frame)."""
        p, d = self.plant, self.plant.data
        v = d.qvel[p.box_dofs:p.box_dofs + 6]
        R = d.xmat[p.box_body].reshape(3, 3)
        return np.concatenate([v[:3], R @ v[3:]])

    def wrench(self) -> np.ndarray:
        """(m, 6)."""
        return self.wrenches

    def markers(self):
        """Each arm's polyline through its body origins (3-D) and the box's grasp points."""
        d = self.plant.data
        return ([d.xpos[b].copy() for b in self._bodies],
                d.site_xpos[self.plant.grasp_sites].copy())


def open_backend(params: ParamSet, scenario: ParamSet, settings: ParamSet, namespace: str):
    """The backend of ``scenario.scenario`` for SIM_PARAMS ``params`` and
    SIMULATOR_NODE_PARAMS ``settings``; ParameterError when the parameters give no run."""
    if scenario.scenario == "planar":
        return PlanarBackend(params, settings, namespace)
    return MujocoBackend(params, scenario, settings, namespace)
