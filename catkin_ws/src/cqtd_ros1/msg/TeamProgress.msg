# The team's one shared progress clock along the current plan (the trackers follow it).
Header header
string plan_id                     # the plan this refers to; "" = no plan
float64 t_ref                      # s, the reference time along the plan both robots track
float64 rate                       # d t_ref / d t: 1 = on schedule, < 1 while a robot lags, 0 = hold
bool active                        # false: hold still (no plan, paused, done or stopped)
bool done                          # the goal is reached
