"""cqtd: the ROS-free core of the CQTD team-transport stack.

Everything algorithmic lives here -- terrain, team kinematics, collision checks,
time parametrisation, planners, the plan checker -- in plain Python that never
imports rospy, message types or tf (``tests/core/test_core_is_ros_free.py`` enforces it).
The ROS nodes in ``cqtd_ros1`` and ``go1_champ_bridge`` are thin adapters over it.
"""

__version__ = "0.1.0"
