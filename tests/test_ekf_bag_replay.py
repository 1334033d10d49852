"""Bag replay into the real pose_ekf_node (issue 19), the way robot_localization's bag tests are
built: a small bag written by the test (``ekf_bags``: the mock's model, odometry and a mounted
IMU, no absolute pose), replayed with ``rosbag play --clock`` under ``use_sim_time``; the final
filtered pose must be within the case's tolerance of the bag's ground truth.

Cases (expected final pose: the truth's; tolerances below, measured values in the docstrings):
- ``slip``: a curve with two slip episodes (the leg odometry turns 0.5 rad/s that the robot and
  the gyro do not); the shipped config (odometry vx, vy, yaw_rate and the gyro, per-axis gates);
- ``rotated_imu``: the same curve without slip, the IMU rolled onto its side and turned 0.5 rad
  in its own frame (a latched /tf_static in the bag), the shipped config.
The odometry's scale is calibrated (``slip`` 0: a scale error is not observable without an
absolute pose); the gyro keeps the mock's bias (0.002 rad/s) and noise; the robot stands 1 s
first. Tolerances are the issue's benchmark targets, 1 % of the distance and 3 degrees.
Measured (7.0 m in 17 s): slip 0.25 %, 0.30 deg; rotated IMU 0.29 %, 0.34 deg; with
``imu.bias_at_rest`` off both were 1.7 %, 2.2 deg (the gyro bias, integrated).
"""

import os
import subprocess

import pytest
import rosgraph
import rospy
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry

from cqtd_ros1.conversions import yaw_from_quaternion
from ekf_bags import BagCase, final_error, write_bag
from ros_harness import Recorder, wait_for
from test_node_pose_ekf import diagnostics, set_params_from_yaml

NODE = "pose_ekf"
CURVE = ((1.0, (0.0, 0.0, 0.0)), (8.0, (0.5, 0.0, 0.15)), (6.0, (0.5, 0.0, -0.2)),
         (2.0, (0.0, 0.0, 0.0)))
QUIET_ODOM = {"slip": 0.0, "seed": 3}
CASES = {
    "slip": (BagCase("slip", dict(QUIET_ODOM, slip_episodes=[[4.0, 6.0], [11.0, 12.5]],
                                  slip_episode_speed_loss=0.0, slip_episode_odom_yaw_rate=0.5),
                     commands=CURVE),
             # (position tolerance, fraction of the distance; yaw tolerance, deg)
             (0.01, 3.0)),
    "rotated_imu": (BagCase("rotated_imu", QUIET_ODOM, imu_frame="go1_a/imu_link",
                            imu_rpy=(1.5707963, 0.0, 0.5), commands=CURVE),
                    (0.01, 3.0)),
}


def _subscribed(ros_master, topics):
    state = rosgraph.Master("/test").getSystemState()
    subs = {t: nodes for t, nodes in state[1]}
    return all(subs.get(t) for t in topics)


@pytest.mark.parametrize("case", sorted(CASES))
def test_bag_replay_final_pose(ros_master, tmp_path, case):
    spec, (pos_tol, yaw_tol) = CASES[case]
    bag = str(tmp_path / ("%s.bag" % case))
    truth = write_bag(bag, spec)
    assert os.path.getsize(bag) < 2e6
    root = "/t_bag_%s" % case
    ns = root + "/go1_a"
    # The bag's frames are the robot's own ("go1_a/..."), whatever namespace the test runs in.
    set_params_from_yaml(ns, NODE, odom_frame="go1_a/odom", base_frame="go1_a/base_footprint")
    filtered = Recorder(ns + "/odometry/filtered", Odometry)
    diag = Recorder("/diagnostics", DiagnosticArray)
    rospy.set_param("/use_sim_time", True)
    proc = play = None
    try:
        proc = ros_master.start_node("cqtd_ros1", "pose_ekf_node", NODE, ns,
                                     remaps={"sensors/odom": "odom/raw", "sensors/imu": "imu/data"})
        wait_for(lambda: _subscribed(ros_master, [ns + "/odom/raw", ns + "/imu/data"]), 15.0,
                 "the EKF subscribed")
        play = subprocess.Popen(["rosbag", "play", "--clock", "-d", "0.3", "-q", bag,
                                 "/go1_a/odom/raw:=%s/odom/raw" % ns,
                                 "/go1_a/imu/data:=%s/imu/data" % ns,
                                 "/go1_a/ground_truth:=%s/ground_truth" % ns],
                                env=ros_master.env, stdout=subprocess.DEVNULL,
                                stderr=subprocess.STDOUT)
        assert play.wait(truth.duration * 3 + 30) == 0, "rosbag play failed"
        wait_for(lambda: filtered.last is not None, 5.0, "odometry/filtered")
    finally:
        if play is not None and play.poll() is None:
            play.kill()
            play.wait()
        if proc is not None:
            ros_master.stop_node(proc)
        rospy.delete_param("/use_sim_time")
        filtered.sub.unregister()
        diag.sub.unregister()
    last = filtered.last
    assert last.header.stamp.to_sec() >= 100.0 + truth.duration - 0.5    # sim time, to the end
    p = last.pose.pose
    pos, yaw = final_error(truth, (p.position.x, p.position.y, yaw_from_quaternion(p.orientation)))
    d = diagnostics(diag, ns)
    print("%s: %.2f m in %.0f s, final error %.3f m (%.2f %%), yaw %.2f deg; odom gated "
          "yaw_rate %s vx %s; imu accepted %s no_transform %s"
          % (case, truth.distance, truth.duration, pos, 100 * pos / truth.distance, yaw,
             d["odom gated yaw_rate"], d["odom gated vx"], d["imu accepted"],
             d["imu no_transform"]))
    assert pos <= pos_tol * truth.distance, (pos, truth.distance)
    assert yaw <= yaw_tol
    assert d["odom gated vx"] == "0"
