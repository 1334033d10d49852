# mock_champ_node (one per robot, in <ns>): a simulated Go1 under CHAMP, or a bag replay.
# Loaded into the node's private namespace; parsed by cqtd.sim.go1.MockChampConfig (strict: an
# unknown key, a wrong type or an out-of-range value stops the node at start-up).
# The acceleration limits of the simulated velocity smoother come from the robot's calibration.

# "sim" (simulate the robot) or "replay" (republish a bag, see bag); default "sim".
mode: sim

# Rate of odom/raw, imu/data and ground_truth (sim mode; the simulation step), Hz;
# default 50, range [5, 500].
rate: 50.0

# Rate of joint_states, Hz; default 20, range (0, 200].
joint_rate: 20.0

# True start pose in map (used unless start_from_task is set): m, m, rad; default 0, 0, 0.
start_x: 0.0
start_y: 0.0
start_yaw: 0.0

# A SPEC 3 task file: the robot starts where the closed chain puts robot robot_index under task
# task_index's start payload pose, with the task's start heading; '' (default) = start_x/y/yaw.
start_from_task: ""
# Task in start_from_task; default 0, range [0, number of tasks).
task_index: 0
# 0 = robot 1, 1 = robot 2 of that task; -1 (default) = the robot's place in team.yaml's
# robots list (robot 1 is the first), the one way every node knows which robot it is.
robot_index: -1

# A task file whose map gives the robot's height z (bilinear); '' (default) = the
# start_from_task file's map if set, else flat ground (z = 0).
map_file: ""

# Calibration folder holding <robot>.yaml; '' (default) = the repository's calibration/.
calibration_dir: ""
# Calibration file name without .yaml; '' (default) = the last component of the namespace.
robot: ""

# joint_states show a trot while the legs move (else the standing pose); default true.
gait: true

# Fault injection: stop publishing odom/raw and imu/data this many seconds after the start;
# s, default -1 (< 0 = never).
silent_after: -1.0
# Fault injection: stop publishing pose this many seconds after the start; s, default -1 (never).
pose_dropout_after: -1.0

# Replay mode: the bag to republish (odom/raw, imu/data, joint_states, pose, ground_truth of
# replay_namespace, re-stamped by now - the bag's first message time); default "".
bag: ""
# Replay mode: the robot namespace of the bag's topics (e.g. /go1_a); '' (default) = this node's.
replay_namespace: ""

frames:
  # The planning frame of pose and ground_truth; default "map".
  map_frame: map
  # Leg odometry frame of odom/raw; '' (default) = <ns>/odom.
  odom_frame: ""
  # The robot's body frame (child of odom/raw and ground_truth, frame of imu/data);
  # '' (default) = <ns>/base_footprint.
  base_frame: ""

# The IMU's mount (cqtd.sim.go1.ImuMount): imu/data is expressed in frame, published as a static
# TF base_frame -> frame at the pose below (as a robot's URDF gives it).
imu:
  # IMU frame; '' (default) = the base frame (then the mount must be zero).
  frame: ""
  # Its position in base: m, default 0 each, range [-2, 2].
  x: 0.0
  y: 0.0
  z: 0.0
  # Its rotation in base, R = Rz(yaw) Ry(pitch) Rx(roll): rad, default 0 each, range [-3.2, 3.2].
  roll: 0.0
  pitch: 0.0
  yaw: 0.0

# The simulated robot (cqtd.sim.go1.SimConfig).
sim:
  # First-order lag of the leg velocity toward the command, s; default 0.15, range (0, 5].
  time_constant: 0.15
  # Feet slip: the true velocity is (1 - slip) x the leg velocity (leg odometry over-reports);
  # fraction, default 0.03, range [0, 0.5].
  slip: 0.03
  # Std of the true body velocity's random error, drawn per step: m/s, default 0.01, range [0, 1].
  velocity_noise_xy: 0.01
  # Std of the true yaw rate's random error, per step: rad/s, default 0.01, range [0, 1].
  velocity_noise_yaw: 0.01
  # Leg speed (m/s or rad/s, the largest component) from which the velocity noise is full;
  # below it the noise fades out linearly (a standing robot does not drift); default 0.05,
  # range (0, 1].
  walk_speed: 0.05
  # Leg odometry's yaw-rate bias (its heading drifts): rad/s, default 0.005, range [-0.5, 0.5].
  odom_yaw_bias: 0.005
  # IMU yaw-rate noise std per sample: rad/s, default 0.005, range [0, 1].
  gyro_noise: 0.005
  # IMU yaw-rate bias (its orientation yaw drifts): rad/s, default 0.002, range [-0.5, 0.5].
  gyro_bias: 0.002
  # The yaw std the IMU reports in its orientation covariance: rad, default 0.05, range (0, 3.2].
  imu_yaw_std: 0.05
  # Absolute pose (motion capture / VIO) rate: Hz, default 10, range (0, 200].
  pose_rate: 10.0
  # Absolute pose noise std: x and y in m (default 0.02, range [0, 2]), yaw in rad
  # (default 0.01, range [0, 1]); also its reported covariance.
  pose_noise_xy: 0.02
  pose_noise_yaw: 0.01
  # Longest integration sub-step: s, default 0.01, range (0, 0.1].
  max_step: 0.01
  # Random seed: the run is deterministic from it; default 0, range >= 0 (use one per robot).
  seed: 0
  # What real robots add (all off by default):
  # Slip episodes, [start, end) in s after the first step: the truth loses
  # slip_episode_speed_loss more of the leg speed, and the leg odometry reports an extra yaw rate
  # slip_episode_odom_yaw_rate that the truth and the gyro do not have. default [] (none).
  slip_episodes: []
  # fraction, default 0.2, range [0, 0.5].
  slip_episode_speed_loss: 0.2
  # rad/s, default 0.5, range [-2, 2].
  slip_episode_odom_yaw_rate: 0.5
  # The gyro bias drifts as a random walk: rad/s per sqrt(s), default 0 (constant), range [0, 0.1].
  gyro_bias_walk: 0.0
  # Steps of the gyro bias: [[s after the first step, rad/s], ...]; default [] (none).
  gyro_bias_jumps: []
  # The odometry's reported twist variances are this times the true ones (< 1: overconfident,
  # as drivers often are); default 1.0, range (0, 1e4].
  odom_covariance_scale: 1.0
