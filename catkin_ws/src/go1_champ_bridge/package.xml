<?xml version="1.0"?>
<package format="3">
  <name>go1_champ_bridge</name>
  <version>0.1.0</version>
  <description>
    Bridge between the CQTD team nodes and CHAMP on a Unitree Go1, one per robot namespace: command
    watchdog (zero cmd_vel when commands go stale), odometry, IMU and pose relays; and
    cmd_watchdog_node, which holds CHAMP at zero when the bridge itself dies.
  </description>
  <maintainer email="cqtd@example.com">CQTD maintainers</maintainer>
  <license>Proprietary</license>

  <buildtool_depend>catkin</buildtool_depend>

  <depend>rospy</depend>  <!-- also find_package()-ed in CMakeLists.txt -->

  <!-- Used by the nodes at run time -->
  <exec_depend>cqtd_ros1</exec_depend>  <!-- core cqtd, messages (Heartbeat), conversions, params,
                                          node (diagnostics, zero on shutdown, names) -->
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>tf2_ros</exec_depend>
  <exec_depend>rosbag</exec_depend>  <!-- mock_champ_node's replay mode -->

  <test_depend>rostest</test_depend>
</package>
