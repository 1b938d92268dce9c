"""The simulator and the controller from one parameter file, for a ROS 2 machine:

    ros2 launch coord_nn_control graph.launch.py [mode:=realtime] [params:=FILE] [namespace:=/cell]

The plain launcher (``ros2 run coord_nn_control launcher``) adds recording and the figures; this
file only starts the two nodes, as a robot cell would.
"""
from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = "coord_nn_control"


def generate_launch_description() -> LaunchDescription:
    default_params = str(Path(get_package_share_directory(PACKAGE)) / "params" / "section5.yaml")
    params, mode, namespace = (LaunchConfiguration(name) for name in
                               ("params", "mode", "namespace"))
    return LaunchDescription([
        DeclareLaunchArgument("params", default_value=default_params,
                              description="parameter file of both nodes"),
        DeclareLaunchArgument("mode", default_value="realtime",
                              description="simulator mode: realtime or lockstep"),
        DeclareLaunchArgument("namespace", default_value="",
                              description="namespace of the whole graph"),
        Node(package=PACKAGE, executable="controller", name="controller", namespace=namespace,
             parameters=[params, {"use_sim_time": True}], output="screen"),
        Node(package=PACKAGE, executable="simulator", name="simulator", namespace=namespace,
             parameters=[params, {"mode": mode}], output="screen"),
    ])
