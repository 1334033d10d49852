# Team teleoperation. Keyed by node name: load this file into /team (rosparam load teleop.yaml
# /team) so each section lands in that node's private namespace (/team/team_teleop/...,
# /team/teleop_keyboard/...). Parsed by cqtd.command.teleop.TeamTeleopConfig and KeyboardConfig
# (unknown keys and out-of-range values are start-up errors). SI units.

team_teleop:
  # Robot 1 and robot 2 namespaces, relative to the parent of this node's namespace (/team ->
  # /go1_a) or absolute. Default [go1_a, go1_b]; exactly two.
  robots: [go1_a, go1_b]
  # Hz, rate of each robot's cmd_vel/teleop and teleop/enable while the operator's heartbeat is
  # alive. Default 20, range [5, 200].
  rate: 20.0
  # s, lifetime of /team/teleop/enable and of /team/teleop/cmd_vel. Default 0.3, range (0, 10].
  input_timeout: 0.3
  # s, a robot's odometry/filtered older than this is too old to drive on: zero commands.
  # Default 0.5, range (0, 10]. Was pose_timeout (still read, with a warning).
  pose_stale_s: 0.5
  # Folder holding team.yaml and the robots' calibration (velocity limits); "" = the repository's
  # calibration/. Default "".
  calibration_dir: ""

teleop_keyboard:
  # m/s, payload speed along its travel normal for w/s. Default 0.2, range (0, 3].
  speed_normal: 0.2
  # m/s, payload speed along its axis (robot 1 -> robot 2) for d/a. Default 0.1, range (0, 3].
  speed_axis: 0.1
  # rad/s, payload yaw rate for q (counter-clockwise) / e. Default 0.2, range (0, 6].
  yaw_rate: 0.2
  # s, a key counts as held this long after it arrives (covers the terminal's auto-repeat delay).
  # Default 0.6, range (0, 5].
  key_timeout: 0.6
  # Hz, rate of /team/teleop/cmd_vel and the heartbeat while a key is held. Default 10, range [5, 100].
  rate: 10.0
