"""MJCF of a :class:`ClosedChain` of planar :class:`PhysicalArm` arms, for the MuJoCo cross-check.

Each arm is a chain of bodies on hinge joints about z in the x-y plane with explicit inertials;
the object sits on planar joints (slide x, slide y, hinge z). Every arm tip is welded to its
grasp point by a site-based weld. There are no contacts, no damping and no armature, so the only
difference to :mod:`coord_sim` is the weld's (very stiff) constraint softness.

``mujoco`` is imported lazily so that collecting this module (``--doctest-modules``) does not
need it.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from coord_sim.arm import PhysicalArm
from coord_sim.closed_chain import ClosedChain

if TYPE_CHECKING:
    import mujoco

#: Stiff weld: impedance at MuJoCo's maximum (0.9999), critically damped time constant 1 ms.
WELD_SOLREF = (1e-3, 1.0)
WELD_SOLIMP = (0.9999, 0.9999, 0.001, 0.5, 2.0)
TIMESTEP = 1e-4


def _f(*values: float) -> str:
    return " ".join(repr(float(v)) for v in values)


def _arm_xml(i: int, arm: PhysicalArm) -> str:
    """Nested link bodies of arm ``i`` (1-based names); the tip site ends the last link."""
    open_tags, pos = [], (float(arm.base[0]), float(arm.base[1]))
    for j, link in enumerate(arm.links, start=1):
        # diaginertia "I I I": izz is the link inertia; equal diagonals satisfy MuJoCo's
        # triangle inequality and the out-of-plane entries play no role on hinges about z.
        # MuJoCo needs a positive inertia; a zero one becomes a negligible 1e-12 kg m^2.
        inertia = max(link.inertia, 1e-12)
        open_tags.append(
            f'<body name="arm{i}_link{j}" pos="{_f(*pos, 0.0)}">'
            f'<joint name="arm{i}_q{j}" type="hinge" axis="0 0 1"/>'
            f'<inertial pos="{_f(link.com, 0.0, 0.0)}" mass="{_f(link.mass)}" '
            f'diaginertia="{_f(inertia, inertia, inertia)}"/>'
            f'<geom type="capsule" fromto="{_f(0, 0, 0, link.length, 0, 0)}" size="0.02"/>')
        pos = (float(link.length), 0.0)
    tip = f'<site name="arm{i}_tip" pos="{_f(*pos, 0.0)}"/>'
    return "".join(open_tags) + tip + "</body>" * len(arm.links)


def chain_mjcf(chain: ClosedChain, timestep: float = TIMESTEP,
               solref: tuple[float, float] = WELD_SOLREF,
               solimp: tuple[float, ...] = WELD_SOLIMP) -> str:
    """MJCF text of ``chain`` (PhysicalArm arms only) with motors of gear 1 on every joint."""
    if not all(isinstance(arm, PhysicalArm) for arm in chain.arms):
        raise TypeError("the MuJoCo model needs PhysicalArm arms (link masses and inertias)")
    obj = chain.obj
    g = obj.gravity
    arms = "".join(_arm_xml(i, arm) for i, arm in enumerate(chain.arms, start=1))
    grasps = "".join(
        f'<site name="grasp{i}" pos="{_f(px, py, 0.0)}" euler="{_f(0.0, 0.0, alpha)}"/>'
        for i, ((px, py), alpha) in enumerate(zip(obj.points, obj.angles), start=1))
    welds = "".join(
        f'<weld site1="arm{i}_tip" site2="grasp{i}" solref="{_f(*solref)}" '
        f'solimp="{_f(*solimp)}"/>' for i in range(1, chain.m + 1))
    motors = "".join(
        f'<motor name="arm{i}_motor{j}" joint="arm{i}_q{j}" gear="1" ctrllimited="false"/>'
        for i in range(1, chain.m + 1) for j in range(1, chain.n + 1))
    return f"""<mujoco model="closed_chain">
  <compiler angle="radian" inertiafromgeom="false"/>
  <option timestep="{_f(timestep)}" integrator="RK4" gravity="{_f(0.0, -g, 0.0)}">
    <flag contact="disable"/>
  </option>
  <default>
    <joint damping="0" armature="0" frictionloss="0"/>
    <geom contype="0" conaffinity="0" mass="0"/>
  </default>
  <worldbody>
    {arms}
    <body name="object">
      <joint name="object_x" type="slide" axis="1 0 0"/>
      <joint name="object_y" type="slide" axis="0 1 0"/>
      <joint name="object_theta" type="hinge" axis="0 0 1"/>
      <inertial pos="0 0 0" mass="{_f(obj.mass)}"
                diaginertia="{_f(obj.inertia, obj.inertia, obj.inertia)}"/>
      <geom type="box" size="{_f(0.25, 0.03, 0.01)}"/>
      {grasps}
    </body>
  </worldbody>
  <equality>{welds}</equality>
  <actuator>{motors}</actuator>
</mujoco>
"""


class MujocoChain:
    """A compiled MuJoCo model of a closed chain with the dof maps the cross-check needs."""

    def __init__(self, chain: ClosedChain, **mjcf_options) -> None:
        import mujoco

        self.mujoco = mujoco
        self.chain = chain
        self.model: mujoco.MjModel = mujoco.MjModel.from_xml_string(
            chain_mjcf(chain, **mjcf_options))
        self.data: mujoco.MjData = mujoco.MjData(self.model)
        m, n = chain.m, chain.n

        def dof(name: str) -> int:
            return int(self.model.jnt_dofadr[self.model.joint(name).id])

        def qadr(name: str) -> int:
            return int(self.model.jnt_qposadr[self.model.joint(name).id])

        self.arm_dofs = np.array([[dof(f"arm{i}_q{j}") for j in range(1, n + 1)]
                                  for i in range(1, m + 1)])
        self.arm_qpos = np.array([[qadr(f"arm{i}_q{j}") for j in range(1, n + 1)]
                                  for i in range(1, m + 1)])
        self.object_qpos = np.array([qadr(f"object_{k}") for k in ("x", "y", "theta")])
        self.object_dofs = np.array([dof(f"object_{k}") for k in ("x", "y", "theta")])
        self.tip_sites = [self.model.site(f"arm{i}_tip").id for i in range(1, m + 1)]
        self.grasp_sites = [self.model.site(f"grasp{i}").id for i in range(1, m + 1)]
        self.actuators = np.array([[self.model.actuator(f"arm{i}_motor{j}").id
                                    for j in range(1, n + 1)] for i in range(1, m + 1)])

    def reset(self, x_o, dx_o=(0.0, 0.0, 0.0)) -> None:
        """Put the object at ``x_o`` and the arms at our IK solution, welds exactly satisfied."""
        s = self.chain.state(x_o, dx_o)
        d = self.data
        self.mujoco.mj_resetData(self.model, d)
        d.qpos[self.object_qpos] = s.x_o
        d.qvel[self.object_dofs] = s.dx_o
        d.qpos[self.arm_qpos] = s.q
        d.qvel[self.arm_dofs] = s.dq
        self.mujoco.mj_forward(self.model, d)

    def step(self, tau: np.ndarray, substeps: int = 1) -> None:
        """Hold joint torques ``tau`` (m, n) for ``substeps`` steps, then recompute the forces
        (``mj_forward``) at the end state under the same torques."""
        self.data.ctrl[self.actuators] = tau
        for _ in range(substeps):
            self.mujoco.mj_step(self.model, self.data)
        self.mujoco.mj_forward(self.model, self.data)

    @property
    def x_o(self) -> np.ndarray:
        """Object pose ``[x, y, theta]``."""
        return self.data.qpos[self.object_qpos].copy()

    @property
    def q(self) -> np.ndarray:
        """Joint angles (m, n)."""
        return self.data.qpos[self.arm_qpos].copy()

    def joint_space_terms(self, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """MuJoCo's inertia matrix and bias force ``C(q, q') q' + G(q)`` on each arm's dofs,
        (m, n, n) and (m, n), at joint state ``q, dq`` (m, n); the object is left at rest."""
        d = self.data
        self.mujoco.mj_resetData(self.model, d)
        d.qpos[self.arm_qpos], d.qvel[self.arm_dofs] = q, dq
        self.mujoco.mj_forward(self.model, d)
        # M column by column with mj_mulM: the same call in MuJoCo 3.x and 4.x
        nv = self.model.nv
        M, column = np.zeros((nv, nv)), np.zeros(nv)
        for j, unit in enumerate(np.eye(nv)):
            self.mujoco.mj_mulM(self.model, d, column, unit)
            M[:, j] = column
        return (np.array([M[np.ix_(dofs, dofs)] for dofs in self.arm_dofs]),
                d.qfrc_bias[self.arm_dofs].copy())

    def tip_forces(self) -> np.ndarray:
        """``F_e`` (m, 3): force/torque (fx, fy, mz, world frame) each tip exerts on the object.

        Taken from MuJoCo's own constraint forces on each arm's dofs,
        ``qfrc_constraint[arm] = -J_tip^T F_e``, with ``J_tip`` from ``mj_jacSite``
        (rows x, y of the translational and z of the rotational Jacobian).
        """
        nv = self.model.nv
        jacp, jacr = np.zeros((3, nv)), np.zeros((3, nv))
        forces = []
        for site, dofs in zip(self.tip_sites, self.arm_dofs):
            self.mujoco.mj_jacSite(self.model, self.data, jacp, jacr, site)
            J = np.vstack([jacp[:2, dofs], jacr[2:3, dofs]])
            forces.append(-np.linalg.solve(J.T, self.data.qfrc_constraint[dofs]))
        return np.array(forces)

    def weld_violation(self) -> float:
        """Largest distance between a tip site and its grasp site (m)."""
        xpos = self.data.site_xpos
        return max(float(np.linalg.norm(xpos[t] - xpos[g]))
                   for t, g in zip(self.tip_sites, self.grasp_sites))
