"""MuJoCo as the plant of a :class:`SpatialCell`: the arms from their URDF, the box on a free
joint, every tip frame welded to its grasp on the box.

Model: each arm is MuJoCo's own parse of the URDF (visual and collision elements stripped),
attached at its base pose with the prefix ``arm{i}_``; the URDF's joint limits become joint
ranges and its effort limits ``actuatorfrcrange`` (the UR5's damping and friction are 0, so
there is none); one motor of gear 1 per joint takes the joint torque. The tip frame is a site
on the URDF parent link of the tip link at the fixed joint's origin (``urdf.fixed_frame``),
welded by a site-based weld equality to the grasp site on the box. The box is a free body with
an explicit inertial (mass, principal moments of :class:`Box`). Gravity along -z, no contacts.

Stepping is zero-order hold: :meth:`MujocoPlant.step` holds the torques for ``hold`` seconds
in ``substeps`` MuJoCo steps and then evaluates the end state (``mj_forward``) under the same
torques, so :meth:`MujocoPlant.wrenches` is what a wrist force/torque sensor reads just before
the next command.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from coord_sim.spatial import rigid_body
from coord_sim.spatial.cell import SpatialCell
from coord_sim.spatial.urdf import (fixed_frame, urdf_path, with_collision_meshes,
                                    without_geometry)


@dataclass(frozen=True)
class Solver:
    """MuJoCo settings: ``timestep`` (s) and ``integrator``; the welds' ``solref`` (time
    constant s, damping ratio) and ``solimp``; the constraint solver's ``tolerance``."""

    timestep: float = 1e-4
    integrator: str = "RK4"
    solref: tuple[float, float] = (1e-3, 1.0)
    solimp: tuple[float, ...] = (0.9999, 0.9999, 0.001, 0.5, 2.0)
    tolerance: float = 1e-12


def _quat(R: np.ndarray) -> np.ndarray:
    """MuJoCo quaternion (w, x, y, z) of a rotation matrix."""
    import mujoco

    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=float).reshape(9))
    return q


def build_spec(cell: SpatialCell, solver: Solver = Solver(), meshes: bool = False):
    """The ``mujoco.MjSpec`` of the cell (compile it with ``.compile()``); ``meshes`` keeps
    the URDF's collision meshes as geoms (for a rendering; contacts stay disabled)."""
    import mujoco

    text = urdf_path(cell.urdf).read_text()
    text = with_collision_meshes(text) if meshes else without_geometry(text)
    parent, tip_in_parent = fixed_frame(text, cell.tip)
    spec = mujoco.MjSpec()
    spec.modelname = "spatial_cell"
    opt = spec.option
    opt.timestep = solver.timestep
    opt.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{solver.integrator.upper()}")
    opt.gravity = [0.0, 0.0, -cell.gravity]
    opt.tolerance = solver.tolerance
    opt.jacobian = mujoco.mjtJacobian.mjJAC_DENSE
    opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    for i, base in enumerate(cell.bases, start=1):
        arm = mujoco.MjSpec.from_string(text)
        arm.body(parent).add_site(name="tool", pos=tip_in_parent[:3, 3],
                                  quat=_quat(tip_in_parent[:3, :3]))
        frame = spec.worldbody.add_frame(pos=base[:3, 3], quat=_quat(base[:3, :3]))
        spec.attach(arm, prefix=f"arm{i}_", frame=frame)
    box = spec.worldbody.add_body(name="box", pos=cell.x_o0[:3],
                                  quat=_quat(rigid_body.rotation(cell.x_o0[3:])))
    box.add_freejoint(name="box")
    box.explicitinertial = True
    box.mass = cell.box.mass
    box.ipos, box.iquat = [0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]
    box.inertia = cell.box.inertia
    box.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=cell.box.half, mass=0.0,
                 contype=0, conaffinity=0)
    for i, grasp in enumerate(cell.grasps, start=1):
        box.add_site(name=f"grasp{i}", pos=grasp[:3, 3], quat=_quat(grasp[:3, :3]))
        spec.add_equality(type=mujoco.mjtEq.mjEQ_WELD, objtype=mujoco.mjtObj.mjOBJ_SITE,
                          name1=f"arm{i}_tool", name2=f"grasp{i}", solref=solver.solref,
                          solimp=solver.solimp)
    for joint in list(spec.joints):
        if joint.name.startswith("arm"):
            spec.add_actuator(name=f"{joint.name}_motor", target=joint.name,
                              trntype=mujoco.mjtTrn.mjTRN_JOINT, gear=[1, 0, 0, 0, 0, 0])
    return spec


class MujocoPlant:
    """The compiled cell, stepped with joint torques held over ``hold`` seconds."""

    def __init__(self, cell: SpatialCell, solver: Solver = Solver(), hold: float = 1e-3):
        import mujoco

        self.mujoco, self.cell, self.solver = mujoco, cell, solver
        self.model = build_spec(cell, solver).compile()
        self.data = mujoco.MjData(self.model)
        self.substeps = int(round(hold / solver.timestep))
        if self.substeps < 1 or abs(self.substeps * solver.timestep - hold) > 1e-12:
            raise ValueError(f"hold {hold} s is not a multiple of the timestep {solver.timestep}")
        self.hold = hold
        m = self.model
        arm_joints = [[j for j in range(m.njnt) if m.joint(j).name.startswith(f"arm{i}_")]
                      for i in range(1, cell.m + 1)]
        #: joint names without the arm prefix (the URDF's), per arm
        self.joint_names = [[m.joint(j).name.split("_", 1)[1] for j in js] for js in arm_joints]
        self.arm_qpos = np.array([[m.jnt_qposadr[j] for j in js] for js in arm_joints])
        self.arm_dofs = np.array([[m.jnt_dofadr[j] for j in js] for js in arm_joints])
        self.actuators = np.array([[m.actuator(f"{m.joint(j).name}_motor").id for j in js]
                                   for js in arm_joints])
        box = m.joint("box")
        self.box_qpos, self.box_dofs = int(box.qposadr[0]), int(box.dofadr[0])
        self.box_body = m.body("box").id
        self.tool_sites = [m.site(f"arm{i}_tool").id for i in range(1, cell.m + 1)]
        self.grasp_sites = [m.site(f"grasp{i}").id for i in range(1, cell.m + 1)]
        self.welds = [m.equality(i).id for i in range(m.neq)]

    def reset(self, q, x_o) -> None:
        """Arms at joint angles ``q`` (m, n) and the box at pose coordinates ``x_o``, at rest
        (``q`` should satisfy the welds: the plant does not solve inverse kinematics)."""
        d = self.data
        self.mujoco.mj_resetData(self.model, d)
        d.qpos[self.arm_qpos] = q
        d.qpos[self.box_qpos:self.box_qpos + 3] = x_o[:3]
        d.qpos[self.box_qpos + 3:self.box_qpos + 7] = _quat(rigid_body.rotation(x_o[3:]))
        self.mujoco.mj_forward(self.model, d)

    def start(self, chain) -> np.ndarray:
        """:meth:`reset` to the cell's initial box pose ``x_o0`` with the arms at ``chain``'s
        inverse kinematics of it (a :class:`~coord_sim.spatial.pinocchio_chain.PinocchioChain`
        of the cell); returns those joint angles (m, n)."""
        x0 = np.array(self.cell.x_o0)
        q0 = chain.joint_positions(x0)
        self.reset(q0, x0)
        return q0

    def step(self, tau) -> None:
        """Hold joint torques ``tau`` (m, n) for one hold period, then evaluate the end state."""
        self.data.ctrl[self.actuators] = tau
        for _ in range(self.substeps):
            self.mujoco.mj_step(self.model, self.data)
        self.mujoco.mj_forward(self.model, self.data)

    @property
    def time(self) -> float:
        return float(self.data.time)

    @property
    def q(self) -> np.ndarray:
        """Joint angles (m, n)."""
        return self.data.qpos[self.arm_qpos].copy()

    @property
    def dq(self) -> np.ndarray:
        """Joint rates (m, n)."""
        return self.data.qvel[self.arm_dofs].copy()

    @property
    def box_pose(self) -> np.ndarray:
        """Box frame in the world (4 x 4)."""
        T = np.eye(4)
        T[:3, :3] = self.data.xmat[self.box_body].reshape(3, 3)
        T[:3, 3] = self.data.xpos[self.box_body]
        return T

    def wrenches(self) -> np.ndarray:
        """``F_e`` (m, 6): the wrench ``[f, n]`` each tip exerts on the box, at the tip-frame
        origin in world axes.

        From the weld rows of MuJoCo's constraint force: their generalised force on arm i's
        joints, ``efc_J[rows]^T efc_force[rows]``, equals ``J_tool^T`` times the wrench the box
        exerts on the tip (``mj_jacSite``: point velocity and angular velocity of the site), so
        ``F_e = -J_tool^-T (efc_J^T efc_force)[arm dofs]``.
        """
        mj, d = self.mujoco, self.data
        nv = self.model.nv
        J = d.efc_J.reshape(-1, nv) if d.efc_J.size else np.zeros((0, nv))
        rows = d.efc_type[:d.nefc] == mj.mjtConstraint.mjCNSTR_EQUALITY
        jacp, jacr = np.zeros((3, nv)), np.zeros((3, nv))
        out = []
        for weld, site, dofs in zip(self.welds, self.tool_sites, self.arm_dofs):
            sel = rows & (d.efc_id[:d.nefc] == weld)
            qfrc = J[:d.nefc][sel].T @ d.efc_force[:d.nefc][sel]
            mj.mj_jacSite(self.model, d, jacp, jacr, site)
            J_tool = np.vstack([jacp[:, dofs], jacr[:, dofs]])
            out.append(-np.linalg.solve(J_tool.T, qfrc[dofs]))
        return np.array(out)

    def wrist_wrenches(self) -> np.ndarray:
        """:meth:`wrenches` in each tip frame's own axes (what a wrist sensor reports), (m, 6)."""
        out = []
        for F, site in zip(self.wrenches(), self.tool_sites):
            R = self.data.site_xmat[site].reshape(3, 3)
            out.append(np.concatenate([R.T @ F[:3], R.T @ F[3:]]))
        return np.array(out)

    def weld_violation(self) -> float:
        """Largest distance between a tool site and its grasp site (m)."""
        xpos = self.data.site_xpos
        return max(float(np.linalg.norm(xpos[t] - xpos[g]))
                   for t, g in zip(self.tool_sites, self.grasp_sites))
