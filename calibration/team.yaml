# The team: which robots carry the payload, and the payload's geometry and rules (SPEC 2).
# Every key is required unless marked optional; unknown keys are errors. SI units.

# Robot 1 and robot 2, in that order; each has calibration/<name>.yaml.
robots: [go1_a, go1_b]

payload:
  mount_distance: 1.20      # m, D: ball joint to ball joint; default 1.20, range (0, 10]
  overhang: 0.10            # m, box length past each mount (box = D + 2 overhang long); default 0.10, range [0, 2]
  width: 0.30               # m, box width; default 0.30, range (0, 3]
  thickness: 0.05           # m, box thickness (its bottom face is the mount-to-mount axis); default 0.05, range (0, 1]
  clearance: 0.03           # m, least gap between the terrain and the payload's bottom; default 0.03, range [0, 1]
  distance_tolerance: 0.03  # m, allowed | |m_a - m_b| - D | in a plan; default 0.03, range (0, 0.5]
  max_pitch_deg: 25.0       # deg, largest payload pitch; default 25, range (0, 90)
  max_relative_yaw_deg: null  # deg, optional ball-joint limit on |robot heading - payload axis| (mod 180); null = free
