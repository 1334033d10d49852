# The payload monitor's verdict for the whole team (both robots obey it together).
uint8 OK=0
uint8 SLOW=1
uint8 STOP=2
Header header
uint8 level                        # OK, SLOW or STOP
bool latched                       # STOP holds until an operator clears it (~clear_stop service)
string[] reasons                   # one line per active reason
float64 mount_distance_error       # m, |m_a - m_b| - D from the fused poses
float64 payload_pitch              # rad
float64[2] relative_yaw            # rad, each robot's heading relative to side-by-side, folded mod pi
float64[2] pose_age                # s, age of each robot's fused pose
float64[2] tracking_error          # m, each robot's distance from its plan reference
bool teleop                        # a person drives: the tracking checks are suspended
