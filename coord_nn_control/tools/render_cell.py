"""A picture of the spatial cell: the two UR5s holding the box, rendered offscreen by MuJoCo.

    MUJOCO_GL=egl python -m coord_nn_control.tools.render_cell [--out docs/figures/ur5_pair.png]
        [--time S] [--width W --height H]

The arms are drawn with the URDF's collision meshes (``build_spec(meshes=True)``) at the
joints that hold the box on the spatial Section 5 trajectory at ``--time`` (default 2 s: the
box 8 cm along x, 6 cm up and pitched by 0.2 rad), solved by Pinocchio inverse kinematics.
MuJoCo needs an OpenGL context: ``MUJOCO_GL=egl`` (a GPU or Mesa's EGL) or ``osmesa``. The PNG
is written with a 256-colour palette to stay small.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

OUT = Path("docs/figures/ur5_pair.png")


def render(out: Path = OUT, t: float = 2.0, width: int = 800, height: int = 500) -> Path:
    """Render the cell at the trajectory's pose at time ``t`` to ``out`` (PNG)."""
    import mujoco
    from PIL import Image

    from coord_nn_control.spatial_loop import SpatialScenario
    from coord_sim.spatial import rigid_body
    from coord_sim.spatial.cell import ur5_pair
    from coord_sim.spatial.mujoco_plant import build_spec
    from coord_sim.spatial.pinocchio_chain import PinocchioChain

    cell = ur5_pair()
    x = SpatialScenario().trajectory(cell.x_o0)(t)[0]
    q = PinocchioChain(cell).joint_positions(x)
    spec = build_spec(cell, meshes=True)
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[3.0, 3.0, 0.05],
                            rgba=[0.86, 0.87, 0.89, 1.0])
    spec.add_texture(name="sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
                     builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT, rgb1=[0.97, 0.98, 1.0],
                     rgb2=[0.80, 0.84, 0.90], width=64, height=64)
    spec.worldbody.add_light(pos=[0.0, -1.0, 2.5], dir=[0.0, 0.4, -1.0], diffuse=[0.8] * 3)
    for geom in spec.geoms:
        if geom.type == mujoco.mjtGeom.mjGEOM_MESH:
            geom.rgba = [0.35, 0.55, 0.80, 1.0]
        elif geom.type == mujoco.mjtGeom.mjGEOM_BOX:
            geom.rgba = [0.93, 0.55, 0.20, 1.0]
    model = spec.compile()
    model.vis.global_.offwidth, model.vis.global_.offheight = width, height
    data = mujoco.MjData(model)
    for i in range(cell.m):
        joints = [j for j in range(model.njnt) if model.joint(j).name.startswith(f"arm{i + 1}_")]
        data.qpos[model.jnt_qposadr[joints]] = q[i]
    box = data.joint("box")
    box.qpos[:3] = x[:3]
    mujoco.mju_mat2Quat(box.qpos[3:], rigid_body.rotation(x[3:]).reshape(9))
    mujoco.mj_forward(model, data)
    camera = mujoco.MjvCamera()
    camera.lookat[:] = [0.0, 0.0, 0.30]
    camera.distance, camera.azimuth, camera.elevation = 1.95, 125.0, -20.0
    with mujoco.Renderer(model, height, width) as renderer:
        renderer.update_scene(data, camera)
        pixels = renderer.render()
    out.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.asarray(pixels)).quantize(256).save(out, optimize=True)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--time", type=float, default=2.0, help="trajectory time of the pose (s)")
    ap.add_argument("--width", type=int, default=800)
    ap.add_argument("--height", type=int, default=500)
    args = ap.parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        path = render(args.out, args.time, args.width, args.height)
    except Exception as exc:             # no OpenGL context: say so in one line
        print(f"render_cell: error: {type(exc).__name__}: {exc} (try MUJOCO_GL=egl or "
              "MUJOCO_GL=osmesa)", file=sys.stderr)
        return 1
    print(f"{path} ({path.stat().st_size // 1024} KB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
