# pose_ekf_node: per-robot planar EKF fusing leg odometry, IMU and (optionally) absolute poses,
# per sensor and per axis. Load into the node's private namespace
# (<node ns="go1_a" ...><rosparam file=".../ekf.yaml"/>).
# Parsed by cqtd.estimation.config.PoseEkfNodeConfig: unknown keys and out-of-range values stop
# the node at start-up. Every key may be left out (the default below applies); a dict of
# per-axis values (variance_floor) must name every axis of its sensor when given.
# Units: SI (m, s, rad); variances are the squares ((m/s)^2 etc.).
# Axis names (fuse lists and per-axis keys): x, y (m, map), yaw (rad, map), vx, vy (m/s, base),
# yaw_rate (rad/s), ax (m/s^2, base forward).
# The defaults suit a Go1 under CHAMP without an absolute pose: odom/raw (relayed as
# sensors/odom) gives vx, vy, yaw_rate, imu/data (sensors/imu) the gyro's yaw rate.

# Frame of odometry/filtered and the TF root. string, default "map".
map_frame: map
# The robot's odometry frame (TF child of map_frame). string, default "" = "<ns>/odom", derived
# from the node's namespace (e.g. "go1_a/odom").
odom_frame: ""
# The robot's base frame (child_frame_id of odometry/filtered; TF child of odom_frame). Sensor
# frames (an IMU's frame_id, an odometry's child_frame_id) are looked up against it in TF; an
# empty frame_id means this frame. string, default "" = "<ns>/base_footprint".
base_frame: ""
# Rate of odometry/filtered and the TF broadcast once initialised. Hz, default 50, range (0, 1000].
publish_rate: 50.0
# Messages kept per input topic (sensors/odom, sensors/imu, pose) while the node is busy; older
# ones are dropped, so after a stall (a CPU-starved laptop, a paused process) the filter goes on
# from the newest instead of working through a backlog in which every message arrives late and
# replays the history after it. At 50 Hz, 5 is 0.1 s. int, default 5, range [1, 1000].
input_queue: 5
# Diagnostics WARN when no odometry was applied for longer than this (or none yet).
# s, default 0.5, range (0, 60].
odom_timeout: 0.5
# Diagnostics WARN when no IMU message was applied for longer than this (or none yet), if the
# IMU fuses any axis. s, default 0.5, range (0, 60].
imu_timeout: 0.5
# Diagnostics WARN when no absolute pose was applied for longer than this, once one was applied
# (an absolute source is optional: one that never spoke is no warning). s, default 1.0,
# range (0, 60]. Was pose_timeout (still read, with a warning).
absolute_pose_timeout: 1.0
# Diagnostics WARN when a fused axis had at least this fraction of its messages gated over the
# last diagnostics period (1 s). fraction, default 0.5, range (0, 1].
gated_warn_fraction: 0.5
# A sensor -> base transform found in TF is reused this long before it is looked up again.
# s, default 1.0, range (0, 60].
transform_refresh: 1.0
# The clock going back by more than this (a bag replayed again, a restarted simulation under
# use_sim_time) restarts the filter (as from start-up) and is a WARN; the timers survive it.
# s, default 1.0, range (0, 3600].
clock_jump_reset: 1.0
# Variance written for z, roll and pitch (not estimated) in the published 6x6 pose and twist
# covariances. m^2 / rad^2, default 1000000.0 (1e6), > 0.
unestimated_variance: 1000000.0
# "single" (default): one filter in map_frame; TF map -> odom (absorbs the absolute pose's
# corrections) and odom -> base (the raw odometry pose). The two-instance setup (REP 105, as
# robot_localization's; robot.launch two_filter:=true): "odom": the filter's frame is odom_frame,
# odometry/filtered in odom_frame and TF odom -> base are its fused, continuous pose (needs
# filter/pose/fuse: [] and initial_pose/source: odometry); "map": TF map -> odom only, computed
# against the odom instance's odom -> base from TF. string, default single.
instance: single
# A node that finds its previous instance's state on the parameter server (~runtime/resume:
# written at 1 Hz, deleted on a clean shutdown, so left only by a crash) no older than this, in
# the node's clock, at its first odometry message continues from it (map -> odometry, anchoring,
# gyro bias; a WARN says so) instead of starting as initial_pose says. s, default 10, range
# [0, 600]; 0 = never.
resume_window: 10.0

filter:
  # Measurements are kept this long (behind the newest stamp) for replay: a late one inside the
  # window is inserted at its stamp and the later ones re-applied; an older one is dropped and
  # counted ("late"). s, default 1.0, range (0, 10].
  history_length: 1.0
  # Measurements stamped more than this after the node's clock are dropped ("future").
  # s, default 0.5, range [0, 10].
  future_tolerance: 0.5
  # Where the filter starts. An absolute pose always starts a filter that has not started.
  initial_pose:
    # "odometry" (default): at the first odometry message's raw pose (map coincides with the
    # odometry frame until an absolute pose anchors it); "param": at x, y, yaw below, on the
    # first odometry message; "absolute": wait for the first absolute pose (nothing is published
    # before it).
    source: odometry
    # Start pose in map_frame for source "param": m, m, rad; defaults 0, 0, 0.
    x: 0.0
    y: 0.0
    yaw: 0.0
    # Initial pose variances (sources odometry and param): m^2, m^2, rad^2; defaults 1e-4 each.
    variance: {x: 1.0e-4, y: 1.0e-4, yaw: 1.0e-4}
  # Twist variances at initialisation. (m/s)^2, (m/s)^2, (rad/s)^2 (defaults 0.25, range
  # (0, 100]) and (m/s^2)^2 for ax (default 0, range [0, 100]).
  initial_velocity_variance: {vx: 0.25, vy: 0.25, yaw_rate: 0.25, ax: 0.0}
  # Process noise densities q of the constant-body-twist model: predicting dt seconds adds
  # diag(q) * dt to the covariance. x, y: m^2/s (slip), yaw: rad^2/s, vx, vy: (m/s)^2/s and
  # yaw_rate: (rad/s)^2/s (how fast the twist may change), ax: (m/s^2)^2/s. Range [0, 100] each
  # (ax [0, 1000]). Defaults: x 0.01, y 0.01, yaw 0.005, vx 0.5, vy 0.5, yaw_rate 0.5, ax 0
  # (a_x stays 0; set it > 0, e.g. 5.0, when the IMU fuses ax).
  process_noise: {x: 0.01, y: 0.01, yaw: 0.005, vx: 0.5, vy: 0.5, yaw_rate: 0.5, ax: 0.0}
  # Every sensor below has:
  #   fuse: the axes it fuses, a subset of those it measures ([] = not used, not subscribed).
  #   gating: "axis" = each fused axis passes its own chi-square(1) gate and the passing ones are
  #     fused (wheels slip: the odometry's yaw rate is gated, its forward speed kept); "message"
  #     = all fused axes pass or fail together (chi-square with dof = their number).
  #   gate_probability: chi-square probability of the gate; larger = more permissive, 1.0
  #     disables gating. Range (0, 1].
  #   variance_floor: per axis, the lowest variance used (raised where the message's diagonal is
  #     smaller; drivers' all-zero covariances become this). > 0 each; every measured axis named.
  #   variance_override: per axis, a variance that replaces the message's (and its
  #     correlations), for drivers whose covariances do not match the truth. > 0; default {}.
  # Leg odometry (sensors/odom, nav_msgs/Odometry): twist.linear.x/.y and twist.angular.z, in its
  # child_frame_id (moved into base_frame through TF), with the twist covariance; the raw pose
  # gives the odom -> base TF (and the start, for initial_pose.source odometry).
  odom:
    # Subset of [vx, vy, yaw_rate]; default all three.
    fuse: [vx, vy, yaw_rate]
    # default axis.
    gating: axis
    # default 0.999.
    gate_probability: 0.999
    # (m/s)^2, (m/s)^2, (rad/s)^2; defaults 2.5e-3 each.
    variance_floor: {vx: 2.5e-3, vy: 2.5e-3, yaw_rate: 2.5e-3}
    # default {} (the message's covariance).
    variance_override: {}
    # Differential (relative) mode: fuse the change of the odometry's pose between consecutive
    # messages, as the base's twist, instead of the message's twist (for drivers whose twist is
    # missing or wrong); the message's twist covariance (or the floor) still applies. The
    # drifting absolute odometry pose itself is never fused. bool, default false.
    differential: false
  # IMU (sensors/imu, sensor_msgs/Imu) in its frame_id (rotated into base_frame through TF):
  # yaw_rate = angular velocity about base z; yaw = the base's heading from the orientation
  # (skipped when orientation_covariance[0] == -1); ax = linear acceleration along base x.
  imu:
    # Subset of [yaw, yaw_rate, ax]; default [yaw_rate]. Fuse yaw only when the IMU's heading
    # reference is the map's (a calibrated magnetometer): a Go1's IMU yaw drifts.
    fuse: [yaw_rate]
    # default axis.
    gating: axis
    # default 0.999.
    gate_probability: 0.999
    # rad^2, (rad/s)^2, (m/s^2)^2; defaults 1e-3, 1e-4, 1e-2.
    variance_floor: {yaw: 1.0e-3, yaw_rate: 1.0e-4, ax: 1.0e-2}
    # default {}.
    variance_override: {}
    # Subtract gravity (9.80665 m/s^2, through the IMU's orientation when it has one, else for a
    # level base) from the acceleration before fusing ax. bool, default true.
    remove_gravity: true
    # Learn the gyro's yaw-rate bias while the leg odometry says the robot stands (its true yaw
    # rate is 0 then) and subtract it from every yaw rate (after 20 samples at rest). Without an
    # absolute pose this is what holds the heading: 0.002 rad/s uncorrected is 1.4 deg and
    # ~1 % of the distance after 12 s. bool, default true.
    bias_at_rest: true
    # At rest: odometry |vx|, |vy| below rest_speed (m/s, default 0.02, range (0, 1]) and |yaw
    # rate| below rest_yaw_rate (rad/s, default 0.02, range (0, 1]); gyro samples further than
    # rest_yaw_rate from the bias are not used.
    rest_speed: 0.02
    rest_yaw_rate: 0.02
    # The bias is the running mean of the samples at rest, forgetting over this time.
    # s, default 5.0, range (0, 600].
    bias_time_constant: 5.0
    # The learnt bias is clipped to +- this. rad/s, default 0.05, range (0, 1].
    max_bias: 0.05
  # Absolute pose (pose, geometry_msgs/PoseWithCovarianceStamped in map_frame; optional):
  # x, y, yaw with the pose covariance (rows/cols 0, 1, 5).
  pose:
    # Subset of [x, y, yaw]; default all three.
    fuse: [x, y, yaw]
    # default message (a wrong fix is wrong as a whole).
    gating: message
    # default 0.999.
    gate_probability: 0.999
    # m^2, m^2, rad^2; defaults 1e-4, 1e-4, 3e-4.
    variance_floor: {x: 1.0e-4, y: 1.0e-4, yaw: 3.0e-4}
    # default {}.
    variance_override: {}
    # A filter started without an absolute pose (initial_pose.source odometry or param) takes
    # its first valid absolute pose as its pose, ungated: map -> odom jumps once onto the
    # absolute frame, odom -> base does not. bool, default true.
    anchor: true
    # > 0: absolute poses gated for this long that agree with each other (a source that jumped,
    # e.g. a re-localised localiser, not outliers: each offset from the estimate within 3 sigma
    # of the run's mean) are taken as the pose, ungated, like anchor (a WARN says so).
    # 0 = never: a jumped source stays gated (diagnostics WARN "gated out", "absolute pose
    # lost"). s, default 0, range [0, 600].
    reanchor_after: 0.0
