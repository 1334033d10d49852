# Calibration of one Unitree Go1 under CHAMP (robot 1: psi points from its mount to go1_b's).
# Every key is required; an unknown key, a wrong type or an out-of-range value is an error at start-up.
# Units are SI (m, s, rad) unless the key says otherwise.

# The robot's namespace and the name team.yaml lists it under.
name: go1_a

# Body-frame speed limits (SPEC 2, paper Eqs. 6 and 12). Planners and the tracker never
# command more. CHAMP's Go1 gait config allows 0.5 / 0.25 / 1.0; its smoother caps the yaw rate.
velocity_limits:
  v_x_max: 0.50     # m/s, |forward/backward speed|; default 0.50, range (0, 3]; must exceed v_y_max
  v_y_max: 0.25     # m/s, |lateral speed|; default 0.25, range (0, 3)
  omega_max: 0.50   # rad/s, |yaw rate|; default 0.50, range (0, 6]

# How fast the robot's velocity can change (CHAMP's velocity smoother); used by the
# tracker, the bridge's command ramp and the simulated robot.
acceleration_limits:
  a_x_max: 1.0      # m/s^2, forward; default 1.0, range (0, 20]
  a_y_max: 1.0      # m/s^2, lateral; default 1.0, range (0, 20]
  alpha_max: 2.0    # rad/s^2, yaw; default 2.0, range (0, 40]

# The robot's collision box, centred on base_footprint, long side along its heading.
footprint:
  length: 0.65      # m; default 0.65, range (0, 2]
  width: 0.30       # m; default 0.30, range (0, 2]

mount_height: 0.42  # m, the ball joint above base_footprint (h_m); default 0.42, range (0, 2]
step_height: 0.12   # m, largest |terrain - robot height| under the footprint (h_step); default 0.12, range (0, 1]
