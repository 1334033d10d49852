# champ_bridge_node (one per robot, in <ns>): the last stage before CHAMP.
# Loaded into the node's private namespace; parsed by cqtd.command.bridge.BridgeConfig
# (strict: an unknown key, a wrong type or an out-of-range value stops the node at start-up).
# Velocity and acceleration limits come from the robot's calibration file, not from here.

# Rate of cmd_vel to CHAMP (the ramp runs at this rate), Hz; default 50, range [5, 500].
rate: 50.0

# Rate of champ_ok (std_msgs/Bool), Hz; default 20, range [1, 200].
champ_ok_rate: 20.0

# Watchdog: a cmd_vel/mux command older than this ramps to zero (acceleration-limited); one older
# than twice this (or none at all) gives an exact zero. s; default 0.25, range (0, 5].
command_timeout: 0.25

# champ_ok turns false when odom/raw (and imu/data, see require_imu) is silent longer than this.
# s; default 0.5, range (0, 10].
champ_timeout: 0.5

# champ_ok also needs imu/data within champ_timeout; default true.
require_imu: true

# Time faults: an odom/raw or imu/data stamp farther than this from its receive time (ahead or
# behind: a clock jump, or a sensor clock not synchronised with this machine's) is dropped as a
# stamp jump and named in the diagnostics; the next good message passes. Stamps not newer than the
# newest accepted one are dropped as out of order (after a jump back of this machine's own clock
# the order check restarts). CHAMP's clock must agree with this machine's within it (chrony).
# s; default 0.25, range (0, 5], less than champ_timeout.
stamp_tolerance: 0.25

# Calibration folder holding <robot>.yaml (velocity and acceleration limits);
# '' (default) = the repository's calibration/.
calibration_dir: ""

# Calibration file name without .yaml; '' (default) = the last component of the node's
# namespace (go1_a, go1_b).
robot: ""
