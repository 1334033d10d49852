"""pose_ekf_node as a Go1 in the field runs it (SPEC 7, issue 19), against a real roscore: leg
odometry and IMU only (no absolute pose) start the filter and the diagnostics say OK; an IMU
mounted on its side in its own frame (a static TF) gives the yaw; a frame with no transform is
a clear diagnostic and is not fused; a slip episode gates the odometry's yaw rate, not its
forward speed; a stale sensor is a WARN naming it."""

import math
import threading
import time

import numpy as np
import pytest
import rospy
import tf2_ros
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TransformStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Imu

from cqtd.angles import angle_diff
from cqtd.estimation.frames import rotation_from_quaternion
from cqtd_ros1.conversions import quaternion_from_yaw, yaw_from_quaternion
from ros_harness import Recorder, wait_for
from test_node_pose_ekf import NODE, arc, diagnostics, set_params_from_yaml

TWIST = (0.3, 0.0, 0.2)                      # m/s, m/s, rad/s
START = (0.0, 0.0, 0.0)                      # the odometry frame's origin: where the robot starts
#: The IMU rolled +90 deg about base x (its y axis is the base's z axis), 10 cm up.
IMU_MOUNT = (math.sin(math.pi / 4), 0.0, 0.0, math.cos(math.pi / 4))


class FieldStreamer:
    """Odometry (50 Hz) and IMU (100 Hz) of a robot on an arc, from a thread. ``imu_frame``:
    the IMU message's frame (its readings are expressed in it through ``imu_rotation``);
    ``slip(t)``: extra yaw rate the odometry reports at t (s since start)."""

    def __init__(self, ns: str, imu_frame: str = "", imu_rotation=None, slip=None,
                 odom_child: str = ""):
        self.ns = ns
        frame = ns.strip("/")
        self.odom_frame, self.odom_child = frame + "/odom", odom_child
        self.imu_frame = imu_frame
        self.r_sb = np.eye(3) if imu_rotation is None else imu_rotation.T   # base -> sensor
        self.slip = slip or (lambda t: 0.0)
        self.odom_pub = rospy.Publisher(ns + "/sensors/odom", Odometry, queue_size=20)
        self.imu_pub = rospy.Publisher(ns + "/sensors/imu", Imu, queue_size=20)
        self.rng = np.random.default_rng(11)
        self.stop = threading.Event()
        self.imu_on = threading.Event()
        self.imu_on.set()
        self.t0 = None
        self.thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> "FieldStreamer":
        for pub in (self.odom_pub, self.imu_pub):
            wait_for(lambda: pub.get_num_connections() > 0, 10.0, "node subscribed to %s"
                     % pub.resolved_name)
        self.t0 = rospy.get_time()
        self.thread.start()
        return self

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2.0)
        self.odom_pub.unregister()
        self.imu_pub.unregister()

    def truth(self, stamp: float):
        return arc(stamp - self.t0, START, TWIST)

    def _run(self) -> None:
        k = 0
        while not self.stop.is_set() and not rospy.is_shutdown():
            now = rospy.get_time()
            stamp = rospy.Time.from_sec(now)
            if self.imu_on.is_set():
                imu = Imu()
                imu.header.stamp, imu.header.frame_id = stamp, self.imu_frame
                imu.orientation_covariance[0] = -1.0                 # no orientation
                w = self.r_sb @ np.array([0.0, 0.0, TWIST[2] + self.rng.normal(0, 0.005)])
                imu.angular_velocity.x, imu.angular_velocity.y, imu.angular_velocity.z = w
                imu.angular_velocity_covariance = list(np.eye(3).reshape(-1) * 2.5e-5)
                a = self.r_sb @ np.array([0.0, TWIST[0] * TWIST[2], 9.80665])
                imu.linear_acceleration.x, imu.linear_acceleration.y = a[0], a[1]
                imu.linear_acceleration.z = a[2]
                self.imu_pub.publish(imu)
            if k % 2 == 0:
                odom = Odometry()
                odom.header.stamp, odom.header.frame_id = stamp, self.odom_frame
                odom.child_frame_id = self.odom_child
                x, y, yaw = self.truth(now)
                odom.pose.pose.position.x, odom.pose.pose.position.y = x, y
                odom.pose.pose.orientation = quaternion_from_yaw(yaw)
                n = self.rng.normal(0, 0.01, 3)
                odom.twist.twist.linear.x = TWIST[0] + n[0]
                odom.twist.twist.linear.y = TWIST[1] + n[1]
                odom.twist.twist.angular.z = TWIST[2] + n[2] + self.slip(now - self.t0)
                odom.twist.covariance = list(np.diag([1e-4, 1e-4, 1e6, 1e6, 1e6, 1e-4]).reshape(-1))
                self.odom_pub.publish(odom)
            k += 1
            time.sleep(max(0.0, 0.01 - (rospy.get_time() - now)))


def pose_error(streamer: FieldStreamer, msg: Odometry):
    x, y, yaw = streamer.truth(msg.header.stamp.to_sec())
    p = msg.pose.pose
    return (math.hypot(p.position.x - x, p.position.y - y),
            abs(float(angle_diff(yaw_from_quaternion(p.orientation), yaw))))


@pytest.fixture
def field(ros_master, request):
    """Start the node with the shipped config (plus ``request.param`` overrides) in its own
    namespace; yields (ns, start(streamer kwargs) -> streamer, filtered, diag)."""
    ns = "/t_ekf_field_%s/go1_a" % request.node.name.replace("test_", "")[:20]
    overrides = getattr(request, "param", {})
    set_params_from_yaml(ns, NODE)
    for key, value in overrides.items():
        rospy.set_param("%s/%s/%s" % (ns, NODE, key), value)
    filtered = Recorder(ns + "/odometry/filtered", Odometry)
    diag = Recorder("/diagnostics", DiagnosticArray)
    proc = ros_master.start_node("cqtd_ros1", "pose_ekf_node", NODE, ns)
    streamers = []

    def start(**kw):
        s = FieldStreamer(ns, **kw).start()
        streamers.append(s)
        return s

    yield ns, start, filtered, diag
    for s in streamers:
        s.close()
    ros_master.stop_node(proc)
    filtered.sub.unregister()
    diag.sub.unregister()


def _diag(diag, ns, cond, what, timeout=6.0):
    wait_for(lambda: diagnostics(diag, ns) is not None and cond(diagnostics(diag, ns)), timeout,
             what)
    return diagnostics(diag, ns)


def _static_tf(parent: str, child: str, q, xyz=(0.0, 0.0, 0.1)):
    t = TransformStamped()
    t.header.stamp = rospy.Time.now()
    t.header.frame_id, t.child_frame_id = parent, child
    t.transform.translation.x, t.transform.translation.y, t.transform.translation.z = xyz
    t.transform.rotation.x, t.transform.rotation.y = q[0], q[1]
    t.transform.rotation.z, t.transform.rotation.w = q[2], q[3]
    return t


def test_odometry_and_imu_alone_start_the_filter_and_diagnostics_are_ok(field):
    ns, start, filtered, diag = field
    streamer = start()
    wait_for(lambda: filtered.last is not None, 5.0, "odometry/filtered without a pose")
    t = time.monotonic()
    wait_for(lambda: len(filtered.since(t)) >= 100, 6.0, "2 s of odometry/filtered")
    errors = np.array([pose_error(streamer, m) for m in filtered.since(t)])
    assert errors[:, 0].max() < 0.05 and errors[:, 1].max() < 0.03, errors.max(axis=0)
    d = _diag(diag, ns, lambda d: d["level"] == 0 and int(d["imu accepted"]) > 50,
              "OK diagnostics while fusing odometry and IMU")
    assert d["absolute pose"] == "False" and d["pose accepted"] == "0"
    assert d["initial pose source"] == "odometry"
    # The IMU falls silent: a WARN naming it.
    streamer.imu_on.clear()
    d = _diag(diag, ns, lambda d: d["level"] == 1, "WARN on a stale IMU")
    name = "%s/%s: pose EKF" % (ns, NODE)
    msg = [st.message for _, arr in diag.msgs for st in arr.status if st.name == name][-1]
    assert "imu stale" in msg, msg


@pytest.mark.parametrize("field", [{"filter/odom/fuse": ["vx", "vy"]}], indirect=True)
def test_a_rotated_imu_in_its_own_frame_gives_the_yaw(field):
    ns, start, filtered, diag = field
    frame = ns.strip("/")
    # The odometry fuses no yaw rate: the yaw comes from the IMU alone, mounted on its side (its
    # own z axis sees none of the turn: read without its frame, the yaw would stay 0).
    broadcaster = tf2_ros.StaticTransformBroadcaster()
    broadcaster.sendTransform(_static_tf(frame + "/base_footprint", frame + "/imu_link",
                                         IMU_MOUNT))
    streamer = start(imu_frame=frame + "/imu_link",
                     imu_rotation=rotation_from_quaternion(IMU_MOUNT))
    wait_for(lambda: filtered.last is not None, 5.0, "odometry/filtered")
    d = _diag(diag, ns, lambda d: int(d["imu accepted"]) > 200 and d["level"] == 0,
              "the rotated IMU fused, diagnostics OK", timeout=8.0)
    assert d["imu frame"] == frame + "/imu_link"
    t = time.monotonic()
    wait_for(lambda: len(filtered.since(t)) >= 50, 5.0, "odometry/filtered")
    last = filtered.since(t)[-1]
    assert last.twist.twist.angular.z == pytest.approx(TWIST[2], abs=0.02)
    assert max(pose_error(streamer, m)[1] for m in filtered.since(t)) < 0.03


def test_an_imu_frame_without_a_transform_is_not_fused_and_named(field):
    ns, start, filtered, diag = field
    start(imu_frame="nowhere_link")
    d = _diag(diag, ns, lambda d: int(d["imu no_transform"]) > 50 and d["level"] == 1,
              "a WARN naming the IMU's unknown frame")
    assert d["imu accepted"] == "0"
    name = "%s/%s: pose EKF" % (ns, NODE)
    msg = [st.message for _, arr in diag.msgs for st in arr.status if st.name == name][-1]
    assert "no transform from frame 'nowhere_link'" in msg, msg
    assert filtered.last is not None            # odometry alone still carries the estimate


def test_an_odometry_child_frame_without_a_transform_is_an_error(field):
    ns, start, filtered, diag = field
    start(odom_child="base_footprint")          # CHAMP's un-namespaced frame: no such TF here
    d = _diag(diag, ns, lambda d: int(d["odom no_transform"]) > 20 and d["level"] == 2,
              "an ERROR naming the odometry's unknown frame")
    assert d["initialised"] == "False" and filtered.last is None


def test_a_slip_episode_gates_the_odometry_yaw_rate_not_its_forward_speed(field):
    ns, start, filtered, diag = field
    slip = (1.5, 4.5)
    streamer = start(slip=lambda t: 0.6 if slip[0] <= t < slip[1] else 0.0)
    d = _diag(diag, ns, lambda d: d["level"] == 1 and int(d["odom gated yaw_rate"]) > 20,
              "a WARN: the odometry's yaw rate gated out")
    name = "%s/%s: pose EKF" % (ns, NODE)
    msg = [st.message for _, arr in diag.msgs for st in arr.status if st.name == name][-1]
    assert "odom yaw_rate gated out" in msg, msg
    assert d["odom gated vx"] == "0" and int(d["odom partial"]) > 20
    wait_for(lambda: rospy.get_time() - streamer.t0 > slip[1] + 0.5, 8.0, "the slip's end")
    t = time.monotonic()
    wait_for(lambda: len(filtered.since(t)) >= 25, 5.0, "odometry/filtered after the slip")
    errors = np.array([pose_error(streamer, m) for m in filtered.since(t)])
    assert errors[:, 0].max() < 0.05 and errors[:, 1].max() < 0.03, errors.max(axis=0)
    _diag(diag, ns, lambda d: d["level"] == 0, "OK again after the slip")
