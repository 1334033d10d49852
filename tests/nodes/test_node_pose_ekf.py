"""pose_ekf_node against a real roscore: it fuses poses, odometry and IMU streamed by the test at
realistic rates (100 Hz IMU, 50 Hz odometry, 10 Hz poses) for a robot on a known arc, and must
converge, ignore outliers and late or non-finite input, and publish TF map -> odom -> base."""

import math
import os
import threading
import time

import numpy as np
import pytest
import rospy
import tf2_ros
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Imu

from cqtd.angles import angle_diff
from cqtd.estimation import planar
from cqtd_ros1.conversions import quaternion_from_yaw, yaw_from_quaternion
from ros_harness import Recorder, wait_for
from repo_paths import ROOT

CONFIG = os.path.join(ROOT, "catkin_ws", "src", "cqtd_ros1", "config",
                      "ekf.yaml")
NODE = "pose_ekf"
TWIST = (0.3, 0.05, 0.2)           # the robot's body twist (m/s, m/s, rad/s)
START = (1.0, 2.0, 0.3)            # its map pose at the stream's start
ODOM_IN_MAP = (0.5, -0.3, 0.2)     # where the raw odometry frame sits in map
POSE_STD = 0.01                    # m and rad, noise of the absolute poses


def set_params_from_yaml(ns: str, name: str, **overrides) -> None:
    """Load config/ekf.yaml (with overrides) into the node's private namespace."""
    with open(CONFIG) as f:
        params = yaml.safe_load(f)
    params.update(overrides)
    for key, value in params.items():
        rospy.set_param("%s/%s/%s" % (ns, name, key), value)


def arc(t: float, start=START, v=TWIST):
    """Exact planar pose after t seconds of constant body twist ``v`` from ``start``."""
    vx, vy, w = v
    th = start[2] + w * t
    s = (math.sin(th) - math.sin(start[2])) / w
    c = (math.cos(start[2]) - math.cos(th)) / w
    return (start[0] + vx * s - vy * c, start[1] + vx * c + vy * s, th)


class Streamer:
    """Publishes the robot's sensors from a thread, stamped with the current time."""

    def __init__(self, ns: str):
        self.ns = ns
        self.pose_pub = rospy.Publisher(ns + "/pose", PoseWithCovarianceStamped, queue_size=20)
        self.odom_pub = rospy.Publisher(ns + "/sensors/odom", Odometry, queue_size=20)
        self.imu_pub = rospy.Publisher(ns + "/sensors/imu", Imu, queue_size=20)
        self.rng = np.random.default_rng(7)
        self.stop = threading.Event()
        self.t0 = None
        self.thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> "Streamer":
        for pub in (self.pose_pub, self.odom_pub, self.imu_pub):
            wait_for(lambda: pub.get_num_connections() > 0, 10.0, "node subscribed to %s"
                     % pub.resolved_name)
        self.t0 = rospy.get_time()
        self.thread.start()
        return self

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2.0)
        for pub in (self.pose_pub, self.odom_pub, self.imu_pub):
            pub.unregister()

    def truth(self, stamp: float):
        return arc(stamp - self.t0)

    def pose_msg(self, stamp: float, x: float, y: float, yaw: float, std: float = POSE_STD):
        msg = PoseWithCovarianceStamped()
        msg.header.stamp = rospy.Time.from_sec(stamp)
        msg.header.frame_id = "map"
        msg.pose.pose.position.x, msg.pose.pose.position.y = x, y
        msg.pose.pose.orientation = quaternion_from_yaw(yaw)
        msg.pose.covariance = planar.embed_planar(np.eye(3) * std ** 2, 1e6).tolist()
        return msg

    def odom_msg(self, stamp: float, twist):
        msg = Odometry()
        msg.header.stamp = rospy.Time.from_sec(stamp)
        msg.header.frame_id = self.ns.strip("/") + "/odom"
        raw = planar.compose(planar.inverse(ODOM_IN_MAP), self.truth(stamp))
        msg.pose.pose.position.x, msg.pose.pose.position.y = raw[0], raw[1]
        msg.pose.pose.orientation = quaternion_from_yaw(raw[2])
        msg.twist.twist.linear.x, msg.twist.twist.linear.y = twist[0], twist[1]
        msg.twist.twist.angular.z = twist[2]       # covariance left zero: the floor applies
        return msg

    def imu_msg(self, stamp: float, wz: float):
        msg = Imu()
        msg.header.stamp = rospy.Time.from_sec(stamp)
        msg.orientation_covariance[0] = -1.0      # no orientation
        msg.angular_velocity.z = wz
        msg.angular_velocity_covariance[8] = 1e-4
        return msg

    def _run(self) -> None:
        k = 0
        while not self.stop.is_set() and not rospy.is_shutdown():
            now = rospy.get_time()
            self.imu_pub.publish(self.imu_msg(now, TWIST[2] + self.rng.normal(0, 0.01)))
            if k % 2 == 0:
                self.odom_pub.publish(self.odom_msg(now, np.add(TWIST, self.rng.normal(0, 0.02, 3))))
            if k % 10 == 0:
                x, y, yaw = self.truth(now)
                n = self.rng.normal(0, POSE_STD, 3)
                self.pose_pub.publish(self.pose_msg(now, x + n[0], y + n[1], yaw + n[2]))
            k += 1
            time.sleep(max(0.0, 0.01 - (rospy.get_time() - now)))


def error(streamer: Streamer, msg: Odometry):
    """(position error m, |yaw error| rad) of a filtered message against the truth at its stamp."""
    x, y, yaw = streamer.truth(msg.header.stamp.to_sec())
    p = msg.pose.pose
    return (math.hypot(p.position.x - x, p.position.y - y),
            abs(float(angle_diff(yaw_from_quaternion(p.orientation), yaw))))


def diagnostics(rec: Recorder, ns: str):
    """The node's latest diagnostic values as a dict, plus "level"; None before the first."""
    name = "%s/%s: pose EKF" % (ns, NODE)
    for _, arr in reversed(rec.msgs):
        for st in arr.status:
            if st.name == name:
                d = {kv.key: kv.value for kv in st.values}
                d["level"] = st.level
                return d
    return None


@pytest.fixture
def robot(ros_master, request):
    """The node running in a namespace of its own, sensors streaming, recorders attached."""
    ns = "/t_ekf_%s/go1_a" % request.node.name.replace("test_", "")[:24]
    set_params_from_yaml(ns, NODE)
    filtered = Recorder(ns + "/odometry/filtered", Odometry)
    diag = Recorder("/diagnostics", DiagnosticArray)
    proc = ros_master.start_node("cqtd_ros1", "pose_ekf_node", NODE, ns)
    streamer = Streamer(ns).start()
    wait_for(lambda: filtered.last is not None, 10.0, "odometry/filtered")
    wait_for(lambda: error(streamer, filtered.last)[0] < 0.05, 5.0, "convergence")
    yield ns, proc, streamer, filtered, diag
    streamer.close()
    ros_master.stop_node(proc)
    filtered.sub.unregister()
    diag.sub.unregister()


def _wait_diag(diag, ns, cond, what, timeout=5.0):
    wait_for(lambda: diagnostics(diag, ns) is not None and cond(diagnostics(diag, ns)), timeout,
             what)
    return diagnostics(diag, ns)


def test_converges_to_the_true_pose_and_publishes_tf(robot, ros_master):
    ns, proc, streamer, filtered, diag = robot
    buf = tf2_ros.Buffer()
    tf2_ros.TransformListener(buf)
    t = time.monotonic()
    wait_for(lambda: len(filtered.since(t)) >= 50, 5.0, "a second of odometry/filtered")
    recent = filtered.since(t)
    errors = np.array([error(streamer, m) for m in recent])
    assert errors[:, 0].max() < 0.05 and errors[:, 1].max() < 0.03, errors.max(axis=0)
    last = recent[-1]
    frame = ns.strip("/")
    assert last.header.frame_id == "map" and last.child_frame_id == frame + "/base_footprint"
    cov = np.array(last.pose.covariance).reshape(6, 6)
    assert 0.0 < cov[0, 0] < 0.01 and 0.0 < cov[5, 5] < 0.01
    assert last.twist.twist.linear.x == pytest.approx(TWIST[0], abs=0.1)
    assert last.twist.twist.angular.z == pytest.approx(TWIST[2], abs=0.1)
    # Publishing rate: about 50 Hz (generous bounds).
    n = len(filtered.since(time.monotonic() - 1.0))
    assert 25 <= n <= 75, n

    base = frame + "/base_footprint"
    wait_for(lambda: buf.can_transform("map", base, rospy.Time(0)), 5.0, "TF map -> base")
    tf_mb = buf.lookup_transform("map", base, rospy.Time(0))
    truth = streamer.truth(tf_mb.header.stamp.to_sec())
    tr = tf_mb.transform.translation
    assert math.hypot(tr.x - truth[0], tr.y - truth[1]) < 0.05
    assert abs(float(angle_diff(yaw_from_quaternion(tf_mb.transform.rotation), truth[2]))) < 0.03
    tf_mo = buf.lookup_transform("map", frame + "/odom", rospy.Time(0))
    assert tf_mo.transform.translation.x == pytest.approx(ODOM_IN_MAP[0], abs=0.05)
    assert tf_mo.transform.translation.y == pytest.approx(ODOM_IN_MAP[1], abs=0.05)
    assert yaw_from_quaternion(tf_mo.transform.rotation) == pytest.approx(ODOM_IN_MAP[2], abs=0.03)

    d = _wait_diag(diag, ns, lambda d: int(d["pose accepted"]) > 5, "pose diagnostics")
    assert d["level"] == 0 and d["initialised"] == "True"
    assert float(d["odom staleness [s]"]) < 0.5


def test_an_outlier_pose_5_m_away_is_ignored(robot):
    ns, proc, streamer, filtered, diag = robot
    now = rospy.get_time()
    x, y, yaw = streamer.truth(now)
    streamer.pose_pub.publish(streamer.pose_msg(now, x + 5.0, y, yaw))
    t = time.monotonic()
    d = _wait_diag(diag, ns, lambda d: int(d["pose gated"]) >= 1, "the outlier counted as gated")
    wait_for(lambda: len(filtered.since(t)) >= 25, 5.0, "odometry/filtered after the outlier")
    worst = max(error(streamer, m)[0] for m in filtered.since(t))
    assert worst < 0.05, worst
    assert d["level"] == 0


def test_late_poses_are_dropped_or_replayed_never_applied_out_of_order(robot):
    ns, proc, streamer, filtered, diag = robot
    # 1.5 s old (history 1 s) but after the initialisation: dropped -- even though it is a
    # plausible pose for "now".
    wait_for(lambda: rospy.get_time() - streamer.t0 > 2.6, 5.0, "2.6 s of streaming")
    now = rospy.get_time()
    x, y, yaw = streamer.truth(now)
    streamer.pose_pub.publish(streamer.pose_msg(now - 1.5, x, y, yaw))
    d = _wait_diag(diag, ns, lambda d: int(d["pose late"]) >= 1, "the old pose counted as late")
    assert d["pose gated"] == "0"
    # 0.3 s old, the true pose of then: inserted at its stamp (replayed) and accepted.
    before = int(d["pose accepted"])
    then = rospy.get_time() - 0.3
    streamer.pose_pub.publish(streamer.pose_msg(then, *streamer.truth(then)))
    d = _wait_diag(diag, ns, lambda d: int(d["pose replayed"]) >= 1, "the late pose replayed")
    assert int(d["pose accepted"]) > before
    t = time.monotonic()
    wait_for(lambda: len(filtered.since(t)) >= 25, 5.0, "odometry/filtered after the late poses")
    assert max(error(streamer, m)[0] for m in filtered.since(t)) < 0.05


def test_non_finite_input_is_dropped_and_the_node_keeps_publishing(robot):
    ns, proc, streamer, filtered, diag = robot
    now = rospy.get_time()
    bad_pose = streamer.pose_msg(now, math.nan, 0.0, 0.0)
    inf_cov = streamer.pose_msg(now, *streamer.truth(now))
    inf_cov.pose.covariance = [math.inf] * 36
    bad_odom = streamer.odom_msg(now, (math.nan, 0.0, math.inf))
    bad_imu = streamer.imu_msg(now, math.nan)
    # spaced: the node keeps input_queue (5) messages per topic while busy, and the streamer's
    # own poses share that queue; a burst on a loaded machine would be cut, not counted
    for _ in range(3):
        streamer.pose_pub.publish(bad_pose)
        streamer.pose_pub.publish(inf_cov)
        streamer.odom_pub.publish(bad_odom)
        streamer.imu_pub.publish(bad_imu)
        time.sleep(0.1)
    d = _wait_diag(diag, ns, lambda d: int(d["pose invalid"]) >= 6 and int(d["odom invalid"]) >= 3
                   and int(d["imu invalid"]) >= 3, "the non-finite messages counted as invalid")
    assert proc.poll() is None, "the node died"
    t = time.monotonic()
    wait_for(lambda: len(filtered.since(t)) >= 25, 5.0, "odometry/filtered after the NaNs")
    for m in filtered.since(t):
        assert all(math.isfinite(v) for v in m.pose.covariance)
        assert error(streamer, m)[0] < 0.05
    assert d["level"] == 0
