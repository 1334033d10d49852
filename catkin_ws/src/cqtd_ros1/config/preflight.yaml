# cqtd_ros1.preflight: what a graph ready for a field trial looks like. Rates are the least
# accepted (Hz), about 70 % of what the nodes are configured to send, measured over the
# preflight's window on this machine's receive clock.

# Per robot, under its namespace: CHAMP's odometry and IMU, the EKF's fused pose, the bridge's
# command to CHAMP and its CHAMP health.
robot_topics:
  odom/raw: 35.0            # CHAMP (or the mock): 50 Hz
  imu/data: 35.0            # 50 Hz
  odometry/filtered: 35.0   # pose_ekf publish_rate 50 Hz
  cmd_vel: 35.0             # champ_bridge rate 50 Hz (zero while standing)
  champ_ok: 14.0            # champ_bridge champ_ok_rate 20 Hz

# The team's topics (base station).
team_topics:
  /team/safety: 14.0        # payload_monitor rate 20 Hz
  /team/progress: 14.0      # team_planner rate 20 Hz
  /team/state: 14.0         # 20 Hz

# Stamped topics whose stamps are compared with this machine's clock (s): a laptop whose clock
# is off by more shows as a lead or lag of all its stamps.
stamped_robot_topics: [odom/raw, imu/data, odometry/filtered]
stamped_team_topics: [/team/safety, /team/progress]
clock_tolerance_s: 0.1

# The e-stop check: /team/stop must bring both muxes to "stop" and CHAMP's inputs under
# zero_speed (m/s) within stop_within_s (SPEC 9: 0.8 s).
stop_within_s: 0.8
zero_speed: 0.05
