<launch>
  <!-- Everything on one machine: the team graph plus two robots on mock CHAMP, started on a
       SPEC 3 task file (its terrain and start pose), and the simulated payload coupling. -->
  <arg name="task_file"/>                          <!-- required -->
  <arg name="task_index" default="0"/>
  <arg name="calibration_dir" default="$(find cqtd_ros1)/../../../calibration"/>
  <arg name="rviz" default="false"/>               <!-- true: RViz with config rviz/cqtd.rviz -->
  <arg name="planner" default="cqtd"/>
  <arg name="record" default="true"/>
  <arg name="log_dir" default="$(env HOME)/cqtd_trials"/>
  <arg name="trial_id" default=""/>
  <!-- Fault injection (-1 = never): a robot's CHAMP falls silent s after fault_clock's origin
       (start: the mock's first step; moving: its first nonzero command). -->
  <arg name="silent_after_a" default="-1"/>
  <arg name="silent_after_b" default="-1"/>
  <arg name="fault_clock" default="start"/>
  <!-- The team planner's map: false = the task file's (the default), true = the GridMap topic
       map_topic, as on the robots (a sim tool then publishes the map; the payload monitor and
       the simulated robots keep the task file's terrain). -->
  <arg name="map_from_topic" default="false"/>
  <arg name="map_topic" default="/elevation_map"/>

  <include file="$(find cqtd_ros1)/launch/team.launch">
    <arg name="rviz" value="$(arg rviz)"/>
    <arg name="calibration_dir" value="$(arg calibration_dir)"/>
    <arg name="map_file" value="$(arg task_file)"/>
    <arg name="planner" value="$(arg planner)"/>
    <arg name="record" value="$(arg record)"/>
    <arg name="log_dir" value="$(arg log_dir)"/>
    <arg name="trial_id" value="$(arg trial_id)"/>
    <arg name="map_topic" value="$(arg map_topic)"/>
  </include>
  <!-- map_from_topic: overrides team.launch's map_file for the planner alone. -->
  <param if="$(arg map_from_topic)" name="team/team_planner/map_file" value=""/>
  <include file="$(find cqtd_ros1)/launch/robot.launch">
    <arg name="robot" value="go1_a"/>
    <arg name="calibration_dir" value="$(arg calibration_dir)"/>
    <arg name="mock" value="true"/>
    <arg name="task_file" value="$(arg task_file)"/>
    <arg name="task_index" value="$(arg task_index)"/>
    <arg name="seed" value="1"/>
    <arg name="silent_after" value="$(arg silent_after_a)"/>
    <arg name="fault_clock" value="$(arg fault_clock)"/>
  </include>
  <include file="$(find cqtd_ros1)/launch/robot.launch">
    <arg name="robot" value="go1_b"/>
    <arg name="calibration_dir" value="$(arg calibration_dir)"/>
    <arg name="mock" value="true"/>
    <arg name="task_file" value="$(arg task_file)"/>
    <arg name="task_index" value="$(arg task_index)"/>
    <arg name="seed" value="2"/>
    <arg name="silent_after" value="$(arg silent_after_b)"/>
    <arg name="fault_clock" value="$(arg fault_clock)"/>
  </include>
  <node pkg="go1_champ_bridge" type="sim_payload_node" name="sim_payload" ns="team" output="log">
    <rosparam file="$(find go1_champ_bridge)/config/sim_payload.yaml" command="load"/>
    <param name="map_file" value="$(arg task_file)"/>
    <param name="calibration_dir" value="$(arg calibration_dir)"/>
  </node>
</launch>
