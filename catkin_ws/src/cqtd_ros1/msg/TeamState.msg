# The team's configuration in the map frame (REP 105), derived from both robots' fused poses.
Header header                      # frame_id: map; stamp: time of the newer robot pose
geometry_msgs/Pose2D[2] robots     # robot 1, robot 2: x, y (m), theta = heading (rad)
float64[2] robot_z                 # m, terrain height under each robot (NaN if unknown)
geometry_msgs/Point payload        # m, payload centre (mid-point of the ball joints)
float64 payload_yaw                # rad, heading from robot 1's mount to robot 2's
float64 payload_pitch              # rad
float64 mount_distance_error       # m, |m_a - m_b| - D
