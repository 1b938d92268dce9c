<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>coord_nn_control</name>
  <version>0.1.0</version>
  <description>Adaptive neural-network control of coordinated manipulators: a closed-chain
    simulator of m planar arms holding one object, the RBF adaptive controller of the seed paper,
    and their ROS 2 nodes.</description>
  <maintainer email="dev@coord-nn-control.invalid">coord_nn_control developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <!-- the launcher's MCAP recorder; rosdep resolves these through pip -->
  <exec_depend>python3-mcap-pip</exec_depend>
  <exec_depend>python3-mcap-ros2-support-pip</exec_depend>
  <!-- launch/graph.launch.py -->
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
