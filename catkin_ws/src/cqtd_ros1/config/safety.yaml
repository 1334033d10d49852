# payload_monitor_node (namespace /team): the team's safety verdict on /team/safety.
# Loaded into the node's private namespace; parsed by cqtd.safety.monitor.PayloadMonitorNodeConfig
# (unknown keys and out-of-range values are start-up errors). SI units; angles in degrees here.
# A figure above its *_slow threshold gives SLOW (both muxes scale their commands), above *_stop
# gives STOP (both muxes send zero). STOP latches until /team/clear_stop succeeds.

# Robot 1 and robot 2 namespaces, relative to the parent of this node's namespace (/team -> /go1_a)
# or absolute ("/go1_a"). Default [go1_a, go1_b]; exactly two.
robots: [go1_a, go1_b]
# Hz, publish rate of /team/safety (and how often node liveness is checked). Default 20,
# range (0, 200].
rate: 20.0
# Folder holding team.yaml and the robots' calibration files; "" = the repository's calibration/.
# Default "".
calibration_dir: ""
# SPEC 3 task file (.npz) whose map gives the mounts' heights (3-D mount distance, payload pitch);
# "" = no map: planar mount distance, pitch not monitored. Default "".
map_file: ""
# s, a tracker/error older than this counts as absent (tracking error not checked). Default 0.5,
# range (0, 10].
tracking_timeout: 0.5
# Publish a text marker (namespace "safety") with the level on /team/markers. Default true.
markers: true

thresholds:
  # Mount distance | |m_a - m_b| - D | from the two FUSED poses: the thresholds include both
  # estimators' noise (a few cm each); a rigid payload cannot stretch, so more means a robot
  # slipped or an estimate failed. (SPEC 6's 0.05 m execution limit is judged on ground truth.)
  # m, slows the team. Default 0.08, range (0, 0.5], <= mount_error_stop.
  mount_error_slow: 0.08
  # m, stops the team. Default 0.15, range (0, 0.5].
  mount_error_stop: 0.15
  # deg, |payload pitch| that slows the team (needs map_file). Default 20, range (0, 90).
  pitch_slow_deg: 20.0
  # deg, |payload pitch| that stops the team (needs map_file). Default 25 (SPEC 2), range (0, 90).
  pitch_stop_deg: 25.0
  # deg, optional ball-joint limit on each robot's heading relative to side-by-side (mod 180).
  # Absent = not monitored (the default: the ball joints leave the heading free). Range (0, 90].
  # relative_yaw_slow_deg: 60.0
  # relative_yaw_stop_deg: 80.0
  # s, a fused pose (odometry/filtered) older than this is STOP (and clear_stop needs a verdict
  # no older than this). Default 0.3, range (0, 10]. Was pose_timeout (still read, with a warning).
  pose_age_stop_s: 0.3
  # s, a champ_ok older than this is STOP (champ_ok false is STOP too). Default 0.3, range (0, 10].
  champ_timeout: 0.3
  # m, a robot's tracking error (tracker/error) that slows the team. Default 0.15, range (0, 10].
  tracking_error_slow: 0.15
  # m, a robot's tracking error that stops the team. Default 0.4, range (0, 10].
  tracking_error_stop: 0.4
  # fraction: SLOW clears once every figure is below (1 - hysteresis) x its SLOW threshold ...
  # Default 0.1, range [0, 1).
  hysteresis: 0.1
  # s, ... for this long. Default 0.5, range [0, 60].
  clear_delay: 0.5
  # Latch a STOP caused by missing inputs before every input has been seen once (start-up).
  # false: the team is STOP (unlatched) until all inputs arrive. Default false.
  latch_before_ready: false
  # s, after start-up every input and supervised node must be present and free of STOP causes
  # this long before the team is ready (OK) and STOPs latch; start-up's own gaps (nodes still
  # loading) then never latch. Default 2.0, range [0, 60].
  ready_settle: 2.0

# Liveness of the command chain (cqtd.safety.liveness): each node named here sends
# cqtd_ros1/Heartbeat on <node>/heartbeat from its own control loop (~20 Hz). A node never heard
# from holds start-up (STOP, unlatched). A node whose heartbeat connection closes (its process
# died: seen within milliseconds), that stays silent longer than `timeout` (hung, starved, its
# machine gone) or that comes back as a new process (respawned) is a STOP naming it, latched
# until /team/clear_stop.
liveness:
  # s, the oldest heartbeat a live node may have (catches hung nodes; deaths are seen at once
  # by the connection). Default 0.5 (10 beats), range (0, 10].
  timeout: 0.5
  # Node names supervised in each robot's namespace (/go1_a/champ_bridge, ...). Default
  # [champ_bridge, cmd_watchdog, pose_ekf, tracker, cmd_mux]; [] = none.
  robot_nodes: [champ_bridge, cmd_watchdog, pose_ekf, tracker, cmd_mux]
  # Node names supervised beside this node (/team/team_planner). Default [team_planner].
  team_nodes: [team_planner]
  # Node names beside this node whose loss is a WARN diagnostic (the monitor's "trial logging"
  # status), not a STOP: the trial logger. team.launch sets [trial_logger] when record:=true.
  # Default [].
  warn_nodes: []
