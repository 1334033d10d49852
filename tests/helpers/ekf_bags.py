"""Small bags of a simulated Go1 for the EKF's bag-replay tests, written by the tests themselves.

A case runs ``cqtd.sim.go1.SimGo1`` (the mock's model, deterministic from its seed) on a command
profile and writes what mock_champ_node would publish -- ``<ns>/odom/raw``, ``<ns>/imu/data`` (in
the IMU's mounted frame, with ``/tf_static`` latched as robot_state_publisher would give it) and
``<ns>/ground_truth`` -- stamped and timed from ``T0``, and, if the case asks, ``<ns>/pose`` (the
mock's absolute pose at 10 Hz). Faults (``BagCase.faults``, all off by default) are written into
the bag: ``odom_gap`` [start, end) s without odometry; ``imu_spikes`` (every s, rad/s) one IMU
sample per period with that yaw rate added; ``pose_outliers`` (s, ...) poses 3 m off;
``pose_jump`` (s, m) the pose source shifted by that much in x from then on; ``imu_delay`` s the
IMU arrives late (bag time = stamp + delay); ``odom_swap_every`` n: every n-th odometry message
arrives after the next one; ``stall`` s: from then on the robot does not move whatever it is
commanded (a stalled robot of a team: its sensors say it stopped). ``BagCase.start`` is the true
start pose in map (the odometry starts at zero); ``champ_ok`` adds ``<ns>/champ_ok`` (True, 50 Hz)
for the payload monitor. A team's bags (one per robot, the same clock) play together in one
``rosbag play``. Deterministic from the case's ``sim.seed``.
"""

import math
from dataclasses import dataclass, field
from typing import Dict, List, Sequence, Tuple

from geometry_msgs.msg import PoseWithCovarianceStamped, TransformStamped
from std_msgs.msg import Bool
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Imu
from tf2_msgs.msg import TFMessage

import rospy
import rosbag
from cqtd.estimation.frames import rotation_from_quaternion
from cqtd.sim.go1 import SimConfig, SimGo1, imu_reading, quaternion_from_rpy
from cqtd_ros1.conversions import quaternion_from_yaw

T0 = 100.0          # s, bag time of the first message (sim time under --clock)
RATE = 50.0         # Hz, odometry, IMU and ground truth
AMAX = (1.0, 1.0, 2.0)


@dataclass(frozen=True)
class BagCase:
    """One bag: the simulated robot's config, its IMU mount (roll, pitch, yaw rad; frame '' =
    base) and command segments ((duration s, (v_x, v_y, omega)), ...)."""

    name: str
    sim: Dict[str, object]
    imu_frame: str = ""
    imu_rpy: Tuple[float, float, float] = (0.0, 0.0, 0.0)
    commands: Sequence[Tuple[float, Tuple[float, float, float]]] = field(default_factory=tuple)
    pose: bool = False
    faults: Dict[str, object] = field(default_factory=dict)
    start: Tuple[float, float, float] = (0.0, 0.0, 0.0)
    champ_ok: bool = False


@dataclass(frozen=True)
class BagTruth:
    final_pose: Tuple[float, float, float]     # true (x, y, yaw) at the end, map
    distance: float                            # m travelled
    duration: float                            # s of bag


def _odometry(stamp, frame: str, child: str, pose, twist, cov: List[float]) -> Odometry:
    msg = Odometry()
    msg.header.stamp, msg.header.frame_id, msg.child_frame_id = stamp, frame, child
    msg.pose.pose.position.x, msg.pose.pose.position.y = pose[0], pose[1]
    msg.pose.pose.orientation = quaternion_from_yaw(pose[2])
    msg.twist.twist.linear.x, msg.twist.twist.linear.y = twist[0], twist[1]
    msg.twist.twist.angular.z = twist[2]
    msg.twist.covariance = cov
    return msg


def write_bag(path: str, case: BagCase, ns: str = "go1_a") -> BagTruth:
    """Write ``case`` to ``path``; returns the truth the replay is judged against."""
    cfg = SimConfig.model_validate(case.sim)
    sim = SimGo1(cfg, AMAX, start=case.start)
    base, odom = ns + "/base_footprint", ns + "/odom"
    imu_frame = case.imu_frame or base
    mount = quaternion_from_rpy(*case.imu_rpy)
    r_sb = rotation_from_quaternion(mount).T      # base -> IMU axes
    odom_cov = [float(v) for v in sim.odom_twist_covariance()]
    orient_cov, rate_cov = ([float(v) for v in c] for c in sim.imu_covariances())
    steps: List[Tuple[float, Tuple[float, float, float]]] = []
    t = 0.0
    for duration, cmd in case.commands:
        n = int(round(duration * RATE))
        steps.extend((t + k / RATE, cmd) for k in range(n))
        t += n / RATE
    f = case.faults
    odom_gap = f.get("odom_gap", (math.inf, math.inf))
    spikes = f.get("imu_spikes")
    outliers = [float(t) for t in f.get("pose_outliers", ())]
    jump = f.get("pose_jump", (math.inf, 0.0))
    imu_delay = float(f.get("imu_delay", 0.0))
    swap_every = int(f.get("odom_swap_every", 0))
    stall = float(f.get("stall", math.inf))
    pose_cov = [float(v) for v in sim.pose_covariance()]
    dist, last = 0.0, None
    held = None                  # an odometry message held back to arrive after the next
    n_odom = 0
    next_spike = spikes[0] if spikes else math.inf
    with rosbag.Bag(path, "w") as bag:
        stamp0 = rospy.Time.from_sec(T0)
        if case.imu_frame:
            tf = TransformStamped()
            tf.header.stamp, tf.header.frame_id, tf.child_frame_id = stamp0, base, imu_frame
            tf.transform.translation.z = 0.1
            q = tf.transform.rotation
            q.x, q.y, q.z, q.w = mount
            bag.write("/tf_static", TFMessage([tf]), stamp0,
                      connection_header={"latching": "1", "callerid": "/robot_state_publisher",
                                         "topic": "/tf_static", "type": TFMessage._type,
                                         "md5sum": TFMessage._md5sum,
                                         "message_definition": TFMessage._full_text})
        for ts, cmd in steps:
            s = sim.step(ts, cmd if ts < stall else (0.0, 0.0, 0.0))
            stamp = rospy.Time.from_sec(T0 + ts)
            if not odom_gap[0] <= ts < odom_gap[1]:
                msg = _odometry(stamp, odom, base, s.odom_pose, s.odom_twist, odom_cov)
                n_odom += 1
                if swap_every and n_odom % swap_every == 0:
                    held = msg
                else:
                    bag.write("/%s/odom/raw" % ns, msg, stamp)
                    if held is not None:
                        bag.write("/%s/odom/raw" % ns, held, stamp)
                        held = None
            r = imu_reading(s, mount)
            w = r.angular_velocity
            if ts >= next_spike:              # a spike about the base's z axis, in IMU axes
                w = tuple(a + float(spikes[1]) * b for a, b in zip(w, r_sb[:, 2]))
                next_spike += float(spikes[0])
            imu = Imu()
            imu.header.stamp, imu.header.frame_id = stamp, imu_frame
            imu.orientation.x, imu.orientation.y, imu.orientation.z, imu.orientation.w = \
                r.orientation
            imu.orientation_covariance = orient_cov
            av, la = imu.angular_velocity, imu.linear_acceleration
            av.x, av.y, av.z = w
            la.x, la.y, la.z = r.linear_acceleration
            imu.angular_velocity_covariance = rate_cov
            imu.linear_acceleration_covariance = rate_cov
            bag.write("/%s/imu/data" % ns, imu, rospy.Time.from_sec(T0 + ts + imu_delay))
            if case.pose and s.pose_measurement is not None:
                x, y, yaw = s.pose_measurement
                if ts >= jump[0]:
                    x += float(jump[1])
                if outliers and ts >= outliers[0]:
                    x += 3.0
                    outliers.pop(0)
                pm = PoseWithCovarianceStamped()
                pm.header.stamp, pm.header.frame_id = stamp, "map"
                pm.pose.pose.position.x, pm.pose.pose.position.y = x, y
                pm.pose.pose.orientation = quaternion_from_yaw(yaw)
                pm.pose.covariance = pose_cov
                bag.write("/%s/pose" % ns, pm, stamp)
            if case.champ_ok:
                bag.write("/%s/champ_ok" % ns, Bool(True), stamp)
            bag.write("/%s/ground_truth" % ns, _odometry(stamp, "map", base, s.pose, s.twist,
                                                        [0.0] * 36), stamp)
            if last is not None:
                dist += math.hypot(s.pose[0] - last[0], s.pose[1] - last[1])
            last = s.pose
    assert last is not None
    return BagTruth((float(last[0]), float(last[1]), float(last[2])), dist, steps[-1][0])


def final_error(truth: BagTruth, pose: Sequence[float]) -> Tuple[float, float]:
    """(position error m, |yaw error| deg) of ``pose`` (x, y, yaw) against the truth's end."""
    x, y, yaw = truth.final_pose
    dyaw = math.atan2(math.sin(pose[2] - yaw), math.cos(pose[2] - yaw))
    return math.hypot(pose[0] - x, pose[1] - y), abs(math.degrees(dyaw))

