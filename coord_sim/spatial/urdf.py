"""URDF files of ``example-robot-data`` and the parts of them the engines need.

The UR5's URDF references meshes through ``package://`` URIs; the dynamics need none of them,
so :func:`without_geometry` strips visuals and collisions before MuJoCo parses the text;
:func:`with_collision_meshes` keeps the collision meshes (STL) for a picture.
"""
from __future__ import annotations

import re
import sysconfig
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

#: The UR5 of example-robot-data relative to its robots/ directory.
UR5 = "ur_description/urdf/ur5_robot.urdf"


def robots_dir() -> Path:
    """``share/example-robot-data/robots`` of the installed ``example-robot-data`` wheel."""
    base = Path(sysconfig.get_paths()["purelib"]) / "cmeel.prefix/share/example-robot-data/robots"
    if not base.is_dir():
        raise FileNotFoundError(f"example-robot-data is not installed ({base} missing); "
                                "pip install example-robot-data")
    return base


def urdf_path(relative: str = UR5) -> Path:
    """Absolute path of a URDF of example-robot-data."""
    return robots_dir() / relative


def without_geometry(text: str) -> str:
    """The URDF text with every ``<visual>`` and ``<collision>`` element removed."""
    text = re.sub(r"<visual>.*?</visual>", "", text, flags=re.S)
    return re.sub(r"<collision>.*?</collision>", "", text, flags=re.S)


def with_collision_meshes(text: str) -> str:
    """The URDF text without ``<visual>`` elements and with the collision meshes' ``package://
    example-robot-data/robots/`` URIs made absolute paths (for a rendering)."""
    text = re.sub(r"<visual>.*?</visual>", "", text, flags=re.S)
    return text.replace("package://example-robot-data/robots/", f"{robots_dir()}/")


def rpy_matrix(rpy) -> np.ndarray:
    """URDF's fixed-axis roll-pitch-yaw: ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def fixed_frame(text: str, child: str) -> tuple[str, np.ndarray]:
    """Parent link and pose (4 x 4) in it of the link ``child`` attached by a fixed joint."""
    for joint in ET.fromstring(text).iter("joint"):
        c = joint.find("child")
        if joint.get("type") == "fixed" and c is not None and c.get("link") == child:
            origin = joint.find("origin")
            T = np.eye(4)
            if origin is not None:
                T[:3, :3] = rpy_matrix(origin.get("rpy", "0 0 0").split())
                T[:3, 3] = [float(v) for v in origin.get("xyz", "0 0 0").split()]
            return joint.find("parent").get("link"), T
    raise ValueError(f"no fixed joint with child link {child!r}")


def movable_joints(text: str) -> list[str]:
    """The names of the URDF's joints that are not fixed, in document order."""
    return [j.get("name") for j in ET.fromstring(text).iter("joint")
            if j.get("type") not in ("fixed", None)]
