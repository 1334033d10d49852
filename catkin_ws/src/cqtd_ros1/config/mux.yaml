# cmd_mux_node (one per robot namespace <ns>): which command reaches cmd_vel/mux.
# Loaded into the node's private namespace; parsed by cqtd.command.mux.MuxConfig (unknown keys and
# out-of-range values are start-up errors). SI units.
# Precedence: STOP (or a stale /team/safety) > inputs by priority. SLOW scales the chosen command.

# Command inputs, each subscribed as <ns>/cmd_vel/<name> (geometry_msgs/Twist). Per input:
#   priority: int, higher wins; range [0, 1000]; priorities must differ.
#   timeout:  s, a command older than this is stale (dropped); default 0.3, range (0, 10].
#   deadman:  bool, the input counts only while <ns>/teleop/enable is alive (true and fresh); while
#             it is alive the input owns the robot (a stale command gives zero); default false.
# Default: teleop (priority 20, 0.3 s, deadman) over auto (priority 10, 0.3 s).
inputs:
  teleop: {priority: 20, timeout: 0.3, deadman: true}
  auto: {priority: 10, timeout: 0.3, deadman: false}
# s, lifetime of one teleop/enable heartbeat (>= 5 Hz keeps it alive). Default 0.3, range (0, 10].
deadman_timeout: 0.3
# s, a /team/safety older than this counts as STOP. Default 0.3, range (0, 10].
safety_timeout: 0.3
# factor applied to the command while /team/safety is SLOW. Default 0.5, range (0, 1].
slow_scale: 0.5
# Hz, cmd_vel/mux publish rate (always, zero when nothing is valid). Default 30, range [20, 200].
rate: 30.0
