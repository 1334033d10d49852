"""What only the go1_champ_bridge nodes share: their robot's calibration and finiteness checks of
CHAMP's messages. Diagnostics, zero-on-shutdown and namespace names are in cqtd_ros1.node (both
packages' nodes use it)."""

import math
from typing import Iterable, Tuple

from cqtd.calibration import RobotCalibration
from cqtd_ros1.params import this_robot


def robot_calibration(calibration_dir: str, robot: str) -> RobotCalibration:
    """``<calibration_dir>/<robot>.yaml`` of a robot team.yaml lists; '' = the shipped folder /
    the namespace's last part (cqtd_ros1.params.this_robot)."""
    return this_robot(calibration_dir, robot).calibration


def all_finite(values: Iterable[float]) -> bool:
    return all(math.isfinite(v) for v in values)


def _vec(v) -> Tuple[float, float, float]:
    return (v.x, v.y, v.z)


def _quat(q) -> Tuple[float, float, float, float]:
    return (q.x, q.y, q.z, q.w)


def finite_odometry(msg) -> bool:
    """nav_msgs/Odometry: pose, twist and their covariances all finite."""
    p, t = msg.pose, msg.twist
    return (all_finite(_vec(p.pose.position)) and all_finite(_quat(p.pose.orientation))
            and all_finite(_vec(t.twist.linear)) and all_finite(_vec(t.twist.angular))
            and all_finite(p.covariance) and all_finite(t.covariance))


def finite_imu(msg) -> bool:
    """sensor_msgs/Imu: every value and covariance finite."""
    return (all_finite(_quat(msg.orientation)) and all_finite(_vec(msg.angular_velocity))
            and all_finite(_vec(msg.linear_acceleration))
            and all_finite(msg.orientation_covariance)
            and all_finite(msg.angular_velocity_covariance)
            and all_finite(msg.linear_acceleration_covariance))
