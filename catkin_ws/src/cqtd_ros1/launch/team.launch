<launch>
  <!-- Base station: team planner (transport action, shared progress clock), payload monitor,
       team teleop, and the field-trial logger. -->
  <arg name="calibration_dir" default="$(find cqtd_ros1)/../../../calibration"/>
  <arg name="map_file" default=""/>               <!-- SPEC 3 file; "" = the GridMap topic -->
  <arg name="map_topic" default="/elevation_map"/>
  <arg name="rviz" default="false"/>               <!-- true: RViz with config rviz/cqtd.rviz -->
  <arg name="planner" default="cqtd"/>
  <arg name="record" default="true"/>             <!-- log the trial: bag + metadata -->
  <arg name="log_dir" default="$(env HOME)/cqtd_trials"/>
  <arg name="trial_id" default=""/>               <!-- "" = trial_<UTC time> -->
  <!-- Niceness of the planner node (its progress clock; its worker adds worker_nice), the
       payload monitor and team teleop: as robot.launch's chain_nice. -->
  <arg name="chain_nice" default="-10"/>

  <group ns="team">
    <node pkg="cqtd_ros1" type="team_planner_node" name="team_planner" output="log"
          launch-prefix="nice -n $(arg chain_nice)"
          respawn="true" respawn_delay="1">
      <rosparam file="$(find cqtd_ros1)/config/planner.yaml" command="load"/>
      <param name="planner" value="$(arg planner)"/>
      <param name="map_file" value="$(arg map_file)"/>
      <param name="map_topic" value="$(arg map_topic)"/>
      <param name="calibration_dir" value="$(arg calibration_dir)"/>
    </node>
    <node pkg="cqtd_ros1" type="payload_monitor_node" name="payload_monitor" output="log"
          launch-prefix="nice -n $(arg chain_nice)"
          respawn="true" respawn_delay="1" clear_params="true">
      <rosparam file="$(find cqtd_ros1)/config/safety.yaml" command="load"/>
      <param name="map_file" value="$(arg map_file)"/>
      <param name="calibration_dir" value="$(arg calibration_dir)"/>
      <!-- the trial logger's loss is a WARN on the team (logging lost), not a STOP -->
      <rosparam if="$(arg record)" param="liveness/warn_nodes">[trial_logger]</rosparam>
    </node>
    <!-- teleop.yaml holds sections named after the nodes (team_teleop, teleop_keyboard): loaded
         here in /team they become those nodes' private params. -->
    <rosparam file="$(find cqtd_ros1)/config/teleop.yaml" command="load"/>
    <node pkg="cqtd_ros1" type="team_teleop_node" name="team_teleop" output="log"
          launch-prefix="nice -n $(arg chain_nice)"
          respawn="true" respawn_delay="1">
      <!-- teleop is limited by the same calibration as the rest of the team -->
      <param name="calibration_dir" value="$(arg calibration_dir)"/>
    </node>
    <!-- respawned, the logger goes on with the same trial in a new split (its ~runtime/ state;
         clear_params resets it on a fresh launch) -->
    <node if="$(arg record)" pkg="cqtd_ros1" type="trial_logger_node" name="trial_logger"
          output="log" respawn="true" respawn_delay="1" clear_params="true">
      <param name="log_dir" type="str" value="$(arg log_dir)"/>
      <param name="trial_id" type="str" value="$(arg trial_id)"/>
      <param name="calibration_dir" value="$(arg calibration_dir)"/>
    </node>
  </group>
  <!-- plan boxes, both robots, the map as a cloud, the safety state (monitor markers) -->
  <node if="$(arg rviz)" pkg="rviz" type="rviz" name="rviz"
        args="-d $(find cqtd_ros1)/rviz/cqtd.rviz"/>
</launch>
