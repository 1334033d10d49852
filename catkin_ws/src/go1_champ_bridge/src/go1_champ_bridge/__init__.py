"""ROS adapters bridging the CQTD team nodes to CHAMP on a Unitree Go1 (one per robot namespace)."""
