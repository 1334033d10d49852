<?xml version="1.0"?>
<package format="3">
  <name>cqtd_ros1</name>
  <version>0.1.0</version>
  <description>
    ROS 1 nodes of CQTD (Collaborative Quadruped Transportation with Constrained Diffusion): thin
    adapters over the ROS-free core `cqtd`, which lives in src/cqtd and is installed by pip (pyproject.toml).
  </description>
  <maintainer email="cqtd@example.com">CQTD maintainers</maintainer>
  <license>Proprietary</license>

  <buildtool_depend>catkin</buildtool_depend>
  <depend>rospy</depend>  <!-- also find_package()-ed in CMakeLists.txt -->

  <!-- Messages and actions of this package (generated later; see CMakeLists.txt) -->
  <build_depend>message_generation</build_depend>
  <exec_depend>message_runtime</exec_depend>
  <depend>std_msgs</depend>
  <depend>geometry_msgs</depend>
  <depend>actionlib_msgs</depend>

  <!-- Used by the nodes at run time -->
  <exec_depend>actionlib</exec_depend>
  <exec_depend>rosgraph</exec_depend>  <!-- names: cqtd_ros1.node, payload_monitor_node -->
  <exec_depend>rosbag</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>tf2_ros</exec_depend>
  <exec_depend>std_srvs</exec_depend>

  <test_depend>rostest</test_depend>
</package>
