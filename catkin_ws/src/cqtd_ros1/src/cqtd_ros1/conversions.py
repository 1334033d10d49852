"""Messages <-> core values. The only place that knows both the message layouts and the core's.

Everything here is SI, map frame unless named otherwise; yaw is REP 103 (counter-clockwise).
"""

import math
from typing import Tuple

import numpy as np
from geometry_msgs.msg import Pose2D, Quaternion, Twist

from cqtd.planning.base import Plan
from cqtd_ros1.msg import TeamPlan


def yaw_from_quaternion(q) -> float:
    """Yaw (rad) of a geometry_msgs/Quaternion (any roll/pitch ignored)."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def quaternion_from_yaw(yaw: float) -> Quaternion:
    return Quaternion(0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw))


def pose2d_of_odometry(msg) -> Tuple[float, float, float]:
    """(x, y, yaw) of a nav_msgs/Odometry's pose."""
    p = msg.pose.pose
    return (p.position.x, p.position.y, yaw_from_quaternion(p.orientation))


def twist_tuple(t: Twist) -> Tuple[float, float, float]:
    """(v_x, v_y, omega) of a Twist (the three components CHAMP uses)."""
    return (t.linear.x, t.linear.y, t.angular.z)


def make_twist(v) -> Twist:
    """A Twist from (v_x, v_y, omega) (m/s, m/s, rad/s)."""
    t = Twist()
    t.linear.x, t.linear.y, t.angular.z = float(v[0]), float(v[1]), float(v[2])
    return t


def finite_twist(t: Twist) -> bool:
    """All six components finite (NaN or inf commands are rejected, never forwarded)."""
    return all(math.isfinite(v) for v in (t.linear.x, t.linear.y, t.linear.z,
                                         t.angular.x, t.angular.y, t.angular.z))


def plan_to_msg(plan: Plan, plan_id: str, planner: str, planning_time: float,
                stamp, message: str = "") -> TeamPlan:
    msg = TeamPlan()
    msg.header.stamp = stamp
    msg.header.frame_id = "map"
    msg.plan_id = plan_id
    msg.planner = planner
    msg.planning_time = float(planning_time)
    msg.times = [float(t) for t in plan.times]
    msg.robot1 = [Pose2D(float(x), float(y), float(h)) for (x, y), h
                  in zip(plan.robots_xy[:, 0], plan.robot_yaw[:, 0])]
    msg.robot2 = [Pose2D(float(x), float(y), float(h)) for (x, y), h
                  in zip(plan.robots_xy[:, 1], plan.robot_yaw[:, 1])]
    msg.message = message
    return msg


def msg_to_plan(msg: TeamPlan) -> Plan:
    """The core Plan of a TeamPlan message (ValueError if its arrays disagree or hold NaN)."""
    n = len(msg.times)
    if len(msg.robot1) != n or len(msg.robot2) != n or n == 0:
        raise ValueError("TeamPlan %r: %d times, %d and %d poses" % (msg.plan_id, n,
                                                                     len(msg.robot1),
                                                                     len(msg.robot2)))
    xy = np.array([[[a.x, a.y], [b.x, b.y]] for a, b in zip(msg.robot1, msg.robot2)])
    yaw = np.array([[a.theta, b.theta] for a, b in zip(msg.robot1, msg.robot2)])
    times = np.asarray(msg.times, dtype=np.float64)
    if not (np.isfinite(xy).all() and np.isfinite(yaw).all() and np.isfinite(times).all()):
        raise ValueError("TeamPlan %r holds NaN or infinite values" % msg.plan_id)
    if n > 1 and not (np.diff(times) > 0).all():
        raise ValueError("TeamPlan %r: times are not strictly increasing" % msg.plan_id)
    return Plan(times, xy, yaw)
