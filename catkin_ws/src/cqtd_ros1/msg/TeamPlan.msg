# A time-parametrised team trajectory (SPEC 4) in the map frame.
Header header                      # frame_id: map; stamp: when the plan was made
string plan_id                     # unique per plan; trackers and progress refer to it
string planner                     # e.g. "astar"
float64 planning_time              # s
float64[] times                    # s from the plan's start, strictly increasing, times[0] = 0
geometry_msgs/Pose2D[] robot1      # robot 1's x, y (m), heading (rad) at each time
geometry_msgs/Pose2D[] robot2      # robot 2's
string message                     # notes: why it was made, what made it (e.g. "replan: team
                                   # strayed 0.6 m; made by: sample")
