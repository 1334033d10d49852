<launch>
  <!-- Preflight on one machine (cqtd_ros1.preflight): on each robot laptop with its robot
       (robots:=go1_a), on the base station with both and the e-stop exercised. It prints a
       PASS/FAIL list and ends the launch (required).
       roslaunch cqtd_ros1 preflight.launch robots:="go1_a go1_b" estop:=true -->
  <arg name="robots" default="go1_a go1_b"/>
  <arg name="estop" default="false"/>   <!-- true: /team/stop, then clear_stop (team standing) -->
  <arg name="window" default="3.0"/>
  <node if="$(arg estop)" pkg="cqtd_ros1" type="preflight_node" name="preflight" output="screen"
        required="true" args="--robots $(arg robots) --window $(arg window)"/>
  <node unless="$(arg estop)" pkg="cqtd_ros1" type="preflight_node" name="preflight"
        output="screen" required="true"
        args="--robots $(arg robots) --window $(arg window) --no-estop"/>
</launch>
