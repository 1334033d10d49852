"""The mock's realism through the real pose_ekf_node (issue 19), against a real roscore: the mock
(no absolute pose used) walks a curve with its IMU mounted rotated in a frame of its own (static
TF from the mock), or through slip episodes where its leg odometry turns and the gyro does not;
the EKF, started from odometry alone, ends near the ground truth, with diagnostics saying what
happened.

Tolerances: the issue's benchmark targets are 1 % of the distance and 3 degrees. With no absolute
pose, the mock's gyro bias (0.002 rad/s by default) is what limits the heading: uncorrected, over
12 s at 0.4 m/s it turns it 1.4 degrees and moves the end ~0.4 * 0.002 * 12^2 / 2 = 5.8 cm
sideways (1.2 % of 4.8 m; measured 1.3 %, 1.7 degrees with ``imu.bias_at_rest`` off). The robot
stands STAND s first, as a Go1 does, and the filter learns the bias there. The tests assert 2 %
and 3 degrees (wall-clock timing varies from run to run); measured here, two runs each: rotated
IMU 0.48-0.73 %, 0.57-0.63 degrees; slip episodes 0.45-0.53 %, 0.22-0.55 degrees. Without the
IMU's frame the yaw error would be ~100 degrees; with whole-message gating the slip's forward
speed would be lost too.
"""

import copy
import math
import time
from pathlib import Path

import rospy
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry

from cqtd.angles import angle_diff
from cqtd_ros1.conversions import yaw_from_quaternion
from ros_harness import Recorder, wait_for
from test_node_pose_ekf import diagnostics

from repo_paths import ROOT

SRC = ROOT / "catkin_ws" / "src"
MOCK_YAML = SRC / "go1_champ_bridge" / "config" / "mock.yaml"
EKF_YAML = SRC / "cqtd_ros1" / "config" / "ekf.yaml"
CMD = (0.4, 0.0, 0.15)                 # m/s, m/s, rad/s
STAND = 1.5                            # s standing first (a Go1 stands up before it walks)
DURATION = 12.0                        # s of walking
POSITION_TOLERANCE = 0.02              # fraction of the distance travelled (see above)
YAW_TOLERANCE = 3.0                    # deg


def merged(path: Path, overrides: dict) -> dict:
    params = yaml.safe_load(path.read_text())

    def put(d, o):
        for k, v in o.items():
            if isinstance(v, dict) and isinstance(d.get(k), dict):
                put(d[k], v)
            else:
                d[k] = v
    out = copy.deepcopy(params)
    put(out, overrides)
    return out


def walk(ros_master, ns: str, mock: dict, ekf: dict):
    """Run the mock and the EKF (odom/raw, imu/data straight in): STAND s at rest, DURATION s
    of CMD:
    (last filtered, the ground truth nearest its stamp, distance travelled m, diag recorder)."""
    rospy.set_param(ns + "/mock_champ", merged(MOCK_YAML, dict(mock, sim=dict(
        {"slip": 0.0}, **mock.get("sim", {})))))
    rospy.set_param(ns + "/pose_ekf", merged(EKF_YAML, dict(ekf, filter=dict(
        {"pose": {"fuse": []}}, **ekf.get("filter", {})))))
    filtered = Recorder(ns + "/odometry/filtered", Odometry)
    truth = Recorder(ns + "/ground_truth", Odometry)
    diag = Recorder("/diagnostics", DiagnosticArray)
    cmd = rospy.Publisher(ns + "/cmd_vel", Twist, queue_size=1)
    nodes = [ros_master.start_node("go1_champ_bridge", "mock_champ_node", "mock_champ", ns),
             ros_master.start_node("cqtd_ros1", "pose_ekf_node", "pose_ekf", ns,
                                   remaps={"sensors/odom": "odom/raw",
                                           "sensors/imu": "imu/data"})]
    try:
        wait_for(lambda: filtered.last is not None and cmd.get_num_connections() > 0, 15.0,
                 "the EKF started from the mock's odometry")
        t = Twist()
        t0 = rospy.get_time()
        while rospy.get_time() - t0 < STAND:
            cmd.publish(t)
            time.sleep(0.05)
        t.linear.x, t.linear.y, t.angular.z = CMD
        t0 = rospy.get_time()
        while rospy.get_time() - t0 < DURATION:
            cmd.publish(t)
            time.sleep(0.05)
        cmd.publish(Twist())
        wait_for(lambda: abs(truth.last.twist.twist.linear.x) < 1e-3, 5.0, "the robot stopped")
        time.sleep(0.3)
        last = filtered.last
        stamp = last.header.stamp.to_sec()
        gt = min((m for _, m in truth.msgs), key=lambda m: abs(m.header.stamp.to_sec() - stamp))
        pts = [(m.pose.pose.position.x, m.pose.pose.position.y) for _, m in truth.msgs]
        dist = sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(pts, pts[1:]))
        return last, gt, dist, diag
    finally:
        for n in nodes:
            ros_master.stop_node(n)
        for r in (filtered, truth, diag):
            r.sub.unregister()
        cmd.unregister()


def errors(last: Odometry, gt: Odometry):
    p, q = last.pose.pose, gt.pose.pose
    return (math.hypot(p.position.x - q.position.x, p.position.y - q.position.y),
            abs(math.degrees(float(angle_diff(yaw_from_quaternion(p.orientation),
                                              yaw_from_quaternion(q.orientation))))))


def test_a_rotated_imu_in_the_mocks_mounted_frame(ros_master):
    ns = "/t_real_imu/go1_a"
    frame = ns.strip("/") + "/imu_link"
    # Rolled onto its side and turned: the gyro's z axis sees none of the yaw. The odometry
    # fuses no yaw rate here, so every bit of the heading comes through the IMU's frame.
    last, gt, dist, diag = walk(
        ros_master, ns, {"imu": {"frame": frame, "roll": math.pi / 2, "yaw": 0.5, "z": 0.1}},
        {"filter": {"odom": {"fuse": ["vx", "vy"]}}})
    pos, yaw = errors(last, gt)
    d = diagnostics(diag, ns)
    print(d["imu yaw-rate bias [rad/s]"], d["imu no_transform"], d["imu accepted"], d["imu gated"])
    print("rotated IMU: %.2f m travelled, final error %.3f m (%.2f %%), yaw %.2f deg"
          % (dist, pos, 100 * pos / dist, yaw))
    assert dist > 4.0
    assert pos <= POSITION_TOLERANCE * dist and yaw <= YAW_TOLERANCE
    d = diagnostics(diag, ns)
    assert d["imu frame"] == frame and int(d["imu accepted"]) > 500


def test_slip_episodes_with_a_drifting_gyro(ros_master):
    ns = "/t_real_slip/go1_a"
    last, gt, dist, diag = walk(
        ros_master, ns,
        {"sim": {"slip_episodes": [[3.0, 5.0], [8.0, 9.5]], "slip_episode_speed_loss": 0.0,
                 "slip_episode_odom_yaw_rate": 0.5, "gyro_bias_walk": 2e-4,
                 "odom_covariance_scale": 0.1}}, {})
    pos, yaw = errors(last, gt)
    d = diagnostics(diag, ns)
    print(d["imu yaw-rate bias [rad/s]"])
    print("slip: %.2f m travelled, final error %.3f m (%.2f %%), yaw %.2f deg; odom yaw_rate "
          "gated %s, vx gated %s" % (dist, pos, 100 * pos / dist, yaw, d["odom gated yaw_rate"],
                                     d["odom gated vx"]))
    assert dist > 4.0
    assert pos <= POSITION_TOLERANCE * dist and yaw <= YAW_TOLERANCE
    # 3.5 s of slip at 50 Hz: the odometry's yaw rate gated through (most of) them, its forward
    # speed never.
    assert int(d["odom gated yaw_rate"]) >= 120 and d["odom gated vx"] == "0"
