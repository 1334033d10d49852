# One node's liveness beat (cqtd_ros1.heartbeat.Heartbeat), sent from the node's own control loop
# on its private ~heartbeat topic at up to ~20 Hz. The payload monitor (/team) supervises every
# node of the command chain through these (cqtd.safety.liveness): a closed heartbeat connection
# (the process died), a beat older than its timeout, or a new instance of a node is a coupled
# STOP that names the node.
Header header          # stamp: when the beat was sent (the sender's clock)
string node            # the node's full name, e.g. /go1_a/champ_bridge
string instance        # changes when the process restarts (host, pid, start time)
