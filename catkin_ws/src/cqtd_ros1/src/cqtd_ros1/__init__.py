"""ROS adapters (nodes) over the ROS-free core `cqtd`."""
