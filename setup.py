"""ament_python package coord_nn_control: installs with ``colcon build`` and with ``pip install .``.

pip ignores setup.cfg's script directories, so the ROS executables under
``lib/coord_nn_control/`` are installed as data files.
"""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "coord_nn_control"

setup(
    name=PACKAGE,
    version="0.1.0",
    description="Adaptive neural-network control of coordinated manipulators (ROS 2 Jazzy)",
    license="Apache-2.0",
    python_requires=">=3.10",
    packages=find_packages(include=["coord_nn_control*", "coord_sim*", "msg_config*"]),
    package_data={"msg_config": ["params/*.yaml", "params/*.xml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/params", glob("msg_config/params/*.yaml")
         + glob("msg_config/params/*.xml")),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
        (f"lib/{PACKAGE}", glob("scripts/*")),
    ],
    install_requires=["numpy>=1.26,<3", "scipy>=1.11,<2", "matplotlib>=3.7,<4", "pyyaml>=6,<7",
                      "numba>=0.60,<1", "mcap>=1.1,<2", "mcap-ros2-support>=0.5,<1"],
    # The spatial cell (coord_sim.spatial): MuJoCo plant, Pinocchio arms, the UR5 URDF.
    extras_require={"spatial": ["mujoco>=3.1,<5", "pin>=4.1,<5", "example-robot-data>=6,<7",
                               "pillow>=10,<14"]},
    # colcon installs it to lib/coord_nn_control (setup.cfg), as scripts/composed for pip
    entry_points={"console_scripts": ["composed = coord_nn_control.composed:main"]},
    zip_safe=True,
)
