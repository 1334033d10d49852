"""What the go1_champ_bridge nodes share: namespace-derived names, calibration, finiteness checks,
and a 1 Hz /diagnostics publisher with message rates and drop counters."""

import math
import os
import threading
from typing import Callable, Dict, Iterable, List, Optional, Tuple

import rosgraph.names
import rospy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from cqtd.calibration import RobotCalibration
from cqtd_ros1.params import this_robot


def namespace_frame(name: str, configured: str = "") -> str:
    """``configured`` if set, else ``<ns>/<name>`` (the node's namespace without the leading '/')."""
    if configured:
        return configured
    ns = rospy.get_namespace().strip("/")
    return "%s/%s" % (ns, name) if ns else name


def robot_calibration(calibration_dir: str, robot: str) -> RobotCalibration:
    """``<calibration_dir>/<robot>.yaml`` of a robot team.yaml lists; '' = the shipped folder /
    the namespace's last part (cqtd_ros1.params.this_robot)."""
    return this_robot(calibration_dir, robot).calibration


def parent_namespace() -> str:
    """The parent of the node's namespace ('/' for a node in /team), ending in '/'."""
    return rosgraph.names.namespace(rospy.get_namespace().rstrip("/") or "/")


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


class Diagnostics:
    """Publishes one DiagnosticStatus for this node on /diagnostics every ``period`` s.

    ``tick(name)`` counts a received/published message (reported as a rate, Hz); ``count(name)``
    a drop or error (reported as a running total). ``report`` returns (level, message, extra
    key/values) for the status.
    """

    def __init__(self, report: Callable[[], Tuple[int, str, Dict[str, str]]],
                 period: float = 1.0):
        self._report = report
        self._lock = threading.Lock()
        self._ticks: Dict[str, int] = {}
        self._counts: Dict[str, int] = {}
        self._last = rospy.get_time()
        self._pub = rospy.Publisher("/diagnostics", DiagnosticArray, queue_size=5)
        self._timer = rospy.Timer(rospy.Duration(period), self._publish)

    def tick(self, name: str) -> None:
        with self._lock:
            self._ticks[name] = self._ticks.get(name, 0) + 1

    def count(self, name: str) -> None:
        with self._lock:
            self._counts[name] = self._counts.get(name, 0) + 1

    def counts(self) -> Dict[str, int]:
        with self._lock:
            return dict(self._counts)

    def _publish(self, _event) -> None:
        now = rospy.get_time()
        with self._lock:
            span = max(now - self._last, 1e-6)
            rates = {k: v / span for k, v in self._ticks.items()}
            self._ticks = {k: 0 for k in self._ticks}
            counts = dict(self._counts)
            self._last = now
        level, message, extra = self._report()
        values: List[KeyValue] = [KeyValue("rate %s (Hz)" % k, "%.1f" % v)
                                  for k, v in sorted(rates.items())]
        values += [KeyValue("count %s" % k, str(v)) for k, v in sorted(counts.items())]
        values += [KeyValue(k, v) for k, v in extra.items()]
        status = DiagnosticStatus(level=level, name=rospy.get_name(), message=message,
                                  hardware_id=rospy.get_namespace().strip("/") or "/",
                                  values=values)
        arr = DiagnosticArray()
        arr.header.stamp = rospy.Time.now()
        arr.status = [status]
        self._pub.publish(arr)


def age_text(age: Optional[float]) -> str:
    return "never" if age is None or not math.isfinite(age) else "%.3f" % age
