<launch>
  <!-- One robot laptop: CHAMP bridge, pose EKF, tracker and command mux for one Go1, in its
       namespace. CHAMP itself (or, with mock:=true, the simulated Go1) provides the robot side
       of SPEC 7. Multi-machine use: see docs/field.md. -->
  <!-- namespace and calibration/<robot>.yaml; robot 1 or 2 by its place in team.yaml -->
  <arg name="robot" default="go1_a"/>
  <arg name="calibration_dir" default="$(find cqtd_ros1)/../../../calibration"/>
  <arg name="mock" default="false"/>              <!-- true: run mock_champ_node as the robot -->
  <arg name="task_file" default=""/>              <!-- mock: SPEC 3 file (start pose and terrain) -->
  <arg name="task_index" default="0"/>
  <arg name="seed" default="0"/>                  <!-- mock: noise seed -->
  <arg name="silent_after" default="-1"/>         <!-- mock fault: CHAMP silent after s (-1 never) -->
  <arg name="pose_dropout_after" default="-1"/>   <!-- mock fault: no absolute pose after s -->
  <arg name="fault_clock" default="start"/>       <!-- mock faults count from: start | moving -->
  <!-- The pose EKF's start (config/ekf.yaml initial_pose): "odometry" (a Go1 in the field: the
       first odom/raw pose; map = that frame until an absolute pose anchors it), "param" (at
       initial_x/y/yaw in map: place both robots of a team at known poses without an absolute
       source), "absolute" (wait for the first pose; the default with the mock, which
       publishes one, so that no pose outside map is ever published). -->
  <arg name="ekf_start" default="$(eval 'absolute' if arg('mock') else 'odometry')"/>
  <arg name="initial_x" default="0.0"/>           <!-- m, map (ekf_start:=param) -->
  <arg name="initial_y" default="0.0"/>           <!-- m, map -->
  <arg name="initial_yaw" default="0.0"/>         <!-- rad, map -->
  <!-- true: robot_localization's two-instance setup (REP 105; docs/pose_ekf.md): pose_ekf_odom
       fuses odometry and IMU in the odometry frame and publishes odom -> base_footprint (fused,
       continuous) and odometry/local; pose_ekf (instance map) adds the absolute pose and
       publishes odometry/filtered and map -> odom only. false: one filter, odom -> base is the
       raw odometry pose. -->
  <arg name="two_filter" default="false"/>
  <!-- Niceness of this robot's command chain (and of the mock, which stands in for the robot):
       above a laptop's other work, so that a CPU-heavy process beside the stack cannot starve
       the loops the safety chain watches. A negative value needs CAP_SYS_NICE or a limits.conf
       "nice" entry for the user (docs/field.md); without it nice(1) says "cannot set niceness"
       in the node's log and the node runs at the normal priority. 0 = as launched. -->
  <arg name="chain_nice" default="-10"/>

  <!-- Every node of the command chain beats on <ns>/heartbeat (the payload monitor supervises
       them: a dead node is a coupled STOP naming it) and is respawned: a respawned node starts
       at zero, and the STOP its restart latched needs /team/clear_stop. -->
  <group ns="$(arg robot)">
    <node pkg="go1_champ_bridge" type="champ_bridge_node" name="champ_bridge" output="log"
          launch-prefix="nice -n $(arg chain_nice)"
          respawn="true" respawn_delay="1">
      <rosparam file="$(find go1_champ_bridge)/config/bridge.yaml" command="load"/>
      <param name="robot" value="$(arg robot)"/>
      <param name="calibration_dir" value="$(arg calibration_dir)"/>
    </node>
    <!-- The last hop: holds CHAMP at zero when the bridge's cmd_vel stops (runs beside CHAMP,
         independent of the bridge process). -->
    <node pkg="go1_champ_bridge" type="cmd_watchdog_node" name="cmd_watchdog" output="log"
          launch-prefix="nice -n $(arg chain_nice)"
          respawn="true" respawn_delay="1">
      <rosparam file="$(find go1_champ_bridge)/config/watchdog.yaml" command="load"/>
      <param name="robot" value="$(arg robot)"/>
      <param name="calibration_dir" value="$(arg calibration_dir)"/>
    </node>
    <node pkg="cqtd_ros1" type="pose_ekf_node" name="pose_ekf" output="log"
          launch-prefix="nice -n $(arg chain_nice)"
          respawn="true" respawn_delay="1">
      <rosparam file="$(find cqtd_ros1)/config/ekf.yaml" command="load"/>
      <param name="filter/initial_pose/source" value="$(arg ekf_start)"/>
      <param name="filter/initial_pose/x" type="double" value="$(arg initial_x)"/>
      <param name="filter/initial_pose/y" type="double" value="$(arg initial_y)"/>
      <param name="filter/initial_pose/yaw" type="double" value="$(arg initial_yaw)"/>
      <param name="instance" value="$(eval 'map' if arg('two_filter') else 'single')"/>
    </node>
    <node if="$(arg two_filter)" pkg="cqtd_ros1" type="pose_ekf_node" name="pose_ekf_odom"
          output="log" launch-prefix="nice -n $(arg chain_nice)" respawn="true" respawn_delay="1">
      <rosparam file="$(find cqtd_ros1)/config/ekf.yaml" command="load"/>
      <param name="instance" value="odom"/>
      <rosparam param="filter/pose/fuse">[]</rosparam>
      <remap from="odometry/filtered" to="odometry/local"/>
    </node>
    <node pkg="cqtd_ros1" type="tracker_node" name="tracker" output="log"
          launch-prefix="nice -n $(arg chain_nice)"
          respawn="true" respawn_delay="1">
      <rosparam file="$(find cqtd_ros1)/config/tracker.yaml" command="load"/>
      <param name="robot" value="$(arg robot)"/>
      <param name="calibration_dir" value="$(arg calibration_dir)"/>
    </node>
    <node pkg="cqtd_ros1" type="cmd_mux_node" name="cmd_mux" output="log"
          launch-prefix="nice -n $(arg chain_nice)"
          respawn="true" respawn_delay="1">
      <rosparam file="$(find cqtd_ros1)/config/mux.yaml" command="load"/>
    </node>
    <node if="$(arg mock)" pkg="go1_champ_bridge" type="mock_champ_node" name="mock_champ"
          output="log" launch-prefix="nice -n $(arg chain_nice)">
      <rosparam file="$(find go1_champ_bridge)/config/mock.yaml" command="load"/>
      <param name="robot" value="$(arg robot)"/>
      <param name="calibration_dir" value="$(arg calibration_dir)"/>
      <param name="start_from_task" value="$(arg task_file)"/>
      <param name="map_file" value="$(arg task_file)"/>
      <param name="task_index" value="$(arg task_index)"/>
      <param name="sim/seed" value="$(arg seed)"/>
      <param name="silent_after" value="$(arg silent_after)"/>
      <param name="pose_dropout_after" value="$(arg pose_dropout_after)"/>
      <param name="fault_clock" value="$(arg fault_clock)"/>
    </node>
  </group>
</launch>
