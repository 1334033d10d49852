# sim_payload_node (in /team, simulation only): the true 3-D mount distance of the team.
# Loaded into the node's private namespace; parsed by cqtd.sim.go1.SimPayloadConfig (strict).

# Robot 1 and robot 2 namespaces, relative to the parent of the node's namespace (/team -> /);
# their ground_truth topics are read. default [go1_a, go1_b]; exactly two.
robots: [go1_a, go1_b]

# Rate of /sim/mount_distance (std_msgs/Float64), Hz; default 20, range (0, 200].
rate: 20.0

# A ground truth older than this stops the output (nothing is published), s;
# default 0.5, range (0, 10].
timeout: 0.5

# A task file whose map gives the robots' heights (bilinear); '' (default) = the ground truths' z.
map_file: ""

# Calibration folder (team.yaml and the robot files: mount heights); '' (default) = the
# repository's calibration/.
calibration_dir: ""
