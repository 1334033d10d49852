# pose_ekf_node: per-robot planar EKF fusing leg odometry, IMU yaw rate and absolute poses.
# Load into the node's private namespace (<node ns="go1_a" ...><rosparam file=".../ekf.yaml"/>).
# Parsed by cqtd.estimation.config.PoseEkfNodeConfig: unknown keys and out-of-range values stop
# the node at start-up. Every key may be left out (the default below applies).
# Units: SI (m, s, rad); variances are the squares ((m/s)^2 etc.).

# Frame of odometry/filtered and the TF root. string, default "map".
map_frame: map
# The robot's odometry frame (TF child of map_frame). string, default "" = "<ns>/odom", derived
# from the node's namespace (e.g. "go1_a/odom").
odom_frame: ""
# The robot's base frame (child_frame_id of odometry/filtered; TF child of odom_frame).
# string, default "" = "<ns>/base_footprint".
base_frame: ""
# Rate of odometry/filtered and the TF broadcast once initialised. Hz, default 50, range (0, 1000].
publish_rate: 50.0
# Diagnostics report ERROR when no absolute pose was accepted for longer than this (or none
# since start-up). s, default 1.0, range (0, 60].
pose_timeout: 1.0
# Diagnostics report WARN when no leg odometry was accepted for longer than this.
# s, default 0.5, range (0, 60].
odom_timeout: 0.5
# Variance written for z, roll and pitch (not estimated) in the published 6x6 pose and twist
# covariances. m^2 / rad^2, default 1000000.0 (1e6), > 0.
unestimated_variance: 1000000.0

filter:
  # Measurements are kept this long (behind the newest stamp) for replay: a late one inside the
  # window is inserted at its stamp and the later ones re-applied; an older one is dropped and
  # counted ("late"). s, default 1.0, range (0, 10].
  history_length: 1.0
  # Measurements stamped more than this after the node's clock are dropped ("future").
  # s, default 0.5, range [0, 10].
  future_tolerance: 0.5
  # Velocity variances at initialisation (the pose part comes from the first pose's covariance).
  # (m/s)^2, (m/s)^2, (rad/s)^2; defaults 0.25 each, range (0, 100].
  initial_velocity_variance: {vx: 0.25, vy: 0.25, wz: 0.25}
  # Process noise densities q of the constant-body-twist model: predicting dt seconds adds
  # diag(q) * dt to the covariance. x, y: m^2/s (slip), yaw: rad^2/s, vx, vy: (m/s)^2/s and
  # wz: (rad/s)^2/s (how fast the twist may change). Range [0, 100] each.
  # Defaults: x 0.01, y 0.01, yaw 0.005, vx 0.5, vy 0.5, wz 0.5.
  process_noise: {x: 0.01, y: 0.01, yaw: 0.005, vx: 0.5, vy: 0.5, wz: 0.5}
  # Leg odometry (sensors/odom, nav_msgs/Odometry): fuses twist.linear.x, twist.linear.y,
  # twist.angular.z (body frame) with the message's twist covariance (rows/cols 0, 1, 5).
  odom:
    # Chi-square probability of the Mahalanobis gate (3 dof); larger = more permissive, 1.0
    # disables gating. default 0.999, range (0, 1].
    gate_probability: 0.999
    # Lower bounds of the measurement variances (raised where the message's diagonal is smaller;
    # an all-zero covariance becomes this). (m/s)^2, (m/s)^2, (rad/s)^2; defaults 2.5e-3 each, > 0.
    variance_floor: {vx: 2.5e-3, vy: 2.5e-3, wz: 2.5e-3}
  # IMU (sensors/imu, sensor_msgs/Imu): fuses angular_velocity.z, and the orientation's yaw when
  # use_orientation is true (and orientation_covariance[0] != -1).
  imu:
    # Chi-square probability of the gate (1 or 2 dof). default 0.999, range (0, 1].
    gate_probability: 0.999
    # Fuse the orientation's yaw as absolute map yaw: only if the IMU's heading reference is the
    # map's (a calibrated magnetometer). A Go1's IMU yaw drifts: default false.
    use_orientation: false
    # Lower bound of the yaw-rate variance. (rad/s)^2, default 1.0e-4, > 0.
    yaw_rate_variance_floor: 1.0e-4
    # Lower bound of the orientation-yaw variance. rad^2, default 1.0e-3, > 0.
    yaw_variance_floor: 1.0e-3
  # Absolute pose (pose, geometry_msgs/PoseWithCovarianceStamped in map_frame): fuses x, y, yaw
  # with the message's covariance (rows/cols 0, 1, 5). The first one initialises the filter.
  pose:
    # Chi-square probability of the gate (3 dof). default 0.999, range (0, 1].
    gate_probability: 0.999
    # Lower bounds of the measurement variances. m^2, m^2, rad^2; defaults 1e-4, 1e-4, 3e-4, > 0.
    variance_floor: {x: 1.0e-4, y: 1.0e-4, yaw: 3.0e-4}
