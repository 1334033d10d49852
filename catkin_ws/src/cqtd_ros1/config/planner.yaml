# team_planner_node (in /team): plans the transport and runs the team's shared progress clock.
# Loaded into the node's private namespace; every key optional (the defaults below), unknown keys
# are errors at start-up. SI units.

planner: cqtd             # planner name: cqtd, astar, rrtstar or dqn; default cqtd (the diffusion
                          # planner; a missing model -> astar, reported in diagnostics)
planner_settings: {}      # the planner's config fields to override, e.g. {candidates: 8} for cqtd
                          # (CQTDConfig, AStarConfig, ...; docs/planners.md "Planner settings"); a wrong
                          # field is a start-up error; default {} = the planner's defaults
time_budget: 10.0         # s per planning call when the goal gives none; default 10, range (0, 600]
replan_deviation: 0.5     # m: replan when a robot is this far from its reference; default 0.5, range (0, 5]
replan_cooldown: 3.0      # s: least time between replans; default 3, range [0, 60]
max_replans: 10           # replans per goal; default 10, range [0, 1000]
goal_tolerance: 0.2       # m: the payload centre this close to the goal ends the goal; default 0.2, range (0, 1]
goal_yaw_tolerance_deg: 15.0  # deg: and its yaw this close, when the goal has one; default 15, range (0, 180]

# The shared progress clock: max_rate while both robots lag less than lag_ok, held at lag_stop.
progress:
  max_rate: 0.7           # plan seconds per second on schedule; plans are timed at the velocity
                          # limits, so < 1 leaves the trackers' feedback room; default 0.7, range (0, 1]
  lag_ok: 0.04            # m; default 0.04, range (0, 2]
  lag_stop: 0.12          # m; default 0.12, range (0, 5], > lag_ok; below safety's tracking_error_slow
  goal_tolerance: 0.08    # m: each robot this close to its last planned pose ends the plan; default 0.08
  max_step: 0.2           # s: longest time step integrated at once (after a stall); default 0.2

robots: [go1_a, go1_b]    # robot 1, robot 2 namespaces; default [go1_a, go1_b]
calibration_dir: ""       # folder with team.yaml and <robot>.yaml; "" = the repository's calibration/
map_file: ""              # SPEC 3 .npz map for sims and tests; "" = subscribe to map_topic
map_topic: /elevation_map # grid_map_msgs/GridMap topic (decoded even without grid_map_msgs installed)
map_layer: elevation      # layer to plan on; default elevation
rate: 20.0                # Hz, progress clock and team state; default 20, range [5, 100]
pose_hold_s: 0.3          # s: older fused poses hold the clock; default 0.3, range (0, 5]
                          # (was pose_timeout: still read, with a warning)
safety_timeout: 0.3       # s: a /team/safety older than this counts as STOP; default 0.3
wait_for_inputs: 10.0     # s a new goal waits for a map, both robots' poses and a team not STOPped
                          # (start-up settling); default 10, range [0, 60]
# The planner runs in a worker process (cqtd.planning.worker): a segfault or an overrun costs one
# plan, never the node. Its niceness (0 = the node's priority, 19 = lowest: the control loops
# keep the CPU while it plans, the robots hold still meanwhile). 0 here: on a 2-core machine that
# also runs the whole sim graph, 10 starved the search (make demo's plan ran out of its budget
# after 19,712 expansions); on a 4+-core laptop that runs only the team nodes, 5-10 is safe.
# Default 0, range [0, 19].
worker_nice: 0
# s past a call's time budget before the worker is killed and the plan reported failed (a fresh
# worker loads the model in the background); default 1.0, range (0, 30].
kill_grace: 1.0
# Share of the map's cells that must be known (not NaN) for the diagnostics to say OK: a map
# mostly unknown is used (unknown cells are obstacles to every plan) but WARNs, with its share;
# default 0.5, range [0, 1].
map_min_known: 0.5
