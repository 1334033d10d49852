# cmd_watchdog_node (one per robot, in <ns>, on the machine that runs CHAMP): holds CHAMP at zero
# when champ_bridge_node dies. CHAMP walks on its last cmd_vel forever (SPEC 7); this node listens
# to the same cmd_vel, stays silent while the bridge's commands arrive, and when they stop ramps
# the bridge's last command to zero, then holds zero, until the bridge is heard again.
# Loaded into the node's private namespace; parsed by cqtd.command.watchdog.WatchdogConfig
# (strict: an unknown key, a wrong type or an out-of-range value stops the node at start-up).
# Velocity and acceleration limits (the ramp's slope) come from the robot's calibration file.
# From the bridge's death (its heartbeat connection closes) to CHAMP's input below 0.05 m/s, from
# 0.5 m/s at 1 m/s^2: 0.45 s + 2 / rate = 0.55 s; a hung bridge (connection up, no cmd_vel) adds
# bridge_timeout (SPEC 9 asks 0.8 s).

# Rate of cmd_vel while the bridge is silent (the ramp's step: 0.05 m/s at 1 m/s^2), and of the
# silence check, Hz; default 20 (it runs beside every loop of the robot: little CPU), range
# [5, 500].
rate: 20.0

# The bridge counts as silent when its last cmd_vel is older than this (the bridge publishes at
# its own `rate`, 50 Hz: keep several of its periods). Also the grace after this node's start
# before it holds zero with no bridge heard yet (its subscription connects meanwhile).
# s; default 0.2, range (0, 2].
bridge_timeout: 0.2

# Calibration folder holding <robot>.yaml (velocity and acceleration limits);
# '' (default) = the repository's calibration/.
calibration_dir: ""

# Calibration file name without .yaml; '' (default) = the last component of the node's
# namespace (go1_a, go1_b).
robot: ""

# The bridge's node name in this namespace: the watchdog subscribes to <bridge_node>/heartbeat
# and takes the connection's closing as the bridge's death (at once, no bridge_timeout wait).
# Default champ_bridge.
bridge_node: champ_bridge
