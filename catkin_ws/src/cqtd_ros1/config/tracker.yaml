# tracker_node: one robot's plan tracker (the lower level of CQTD, paper Eqs. 5-6).
# Loaded into the node's private namespace (<ns>/tracker_node/...) by the launch file and parsed
# by cqtd.tracking.controller.TrackerNodeConfig: an unknown key, a wrong type or an out-of-range
# value stops the node at start-up with the key's name. Units are SI (m, s, rad).
#
# Which part of the plan the robot tracks (robot 1 or 2) is its place in team.yaml's robots
# list; its velocity limits come from its calibration file. Both are found the one way every
# node finds them (cqtd.calibration.team_robot): <calibration_dir>/<robot>.yaml.

# The robot's name; "" = the last component of the node's namespace. Default "".
robot: ""
# Calibration folder (team.yaml and <robot>.yaml); "" = the repository's calibration/. The
# launch files set it. Default "".
calibration_dir: ""

# Command rate of cmd_vel/auto, Hz. Default 30.0, range [20, 200].
rate: 30.0

# /team/progress older than this (s, by receive time) is stale: the robot is held at zero.
# Between messages t_ref is extrapolated by rate * elapsed. Default 0.3, range (0, 2].
progress_timeout: 0.3

# odometry/filtered older than this (s, by receive time) is too old to track: zero command.
# Default 0.3, range (0, 2]. Was pose_timeout (still read, with a warning).
pose_stale_s: 0.3

# The tracking law: u = u_ff + K_p e + k_i I + k_d (u_ff - v_measured), in the robot's body
# frame, then scaled into the limits keeping its direction (see cqtd/tracking/controller.py).
gains:
  kp_x: 1.0               # 1/s, forward position error -> v_x; default 1.0, range [0, 20]
  kp_y: 1.0               # 1/s, lateral position error -> v_y; default 1.0, range [0, 20]
  kp_yaw: 1.0             # 1/s, heading error -> omega; default 1.0, range [0, 20]
  ki: 0.1                 # 1/s^2, integral gain, all three axes; default 0.1, range [0, 10]
  kd: 0.0                 # dimensionless, gain on the velocity error (reference velocity minus
                          # the differenced pose; derivative on measurement); default 0.0, range [0, 5]
  integral_limit: 0.2     # m s (rad s for yaw), clamp on |integral of error| per axis;
                          # default 0.2, range (0, 10]
  feed_forward: true      # add the plan's segment velocity (scaled by the progress rate);
                          # default true
  feed_forward_preview: 0.15 # s, the feed-forward is the plan's velocity this far ahead (times
                          # the progress rate), so a corner is begun before the legs' lag
                          # (~0.15 s) would overshoot it; default 0.15, range [0, 2]
  goal_tolerance_xy: 0.03 # m, zero command when this close to a reference that holds still;
                          # default 0.03, range [0, 0.5]
  goal_tolerance_yaw: 0.03 # rad, the same for the heading; default 0.03, range [0, 0.5]
  max_dt: 0.2             # s, a longer gap between control steps restarts the I and D terms;
                          # default 0.2, range (0, 2]
