"""mock_champ_node (SPEC 7 topics, motion, fault injection, start from a task, bag replay) and
sim_payload_node against a real roscore."""

import math
import time

import numpy as np
import pytest
import rospy
import yaml
from geometry_msgs.msg import PoseWithCovarianceStamped, Twist
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Float64

from cqtd.io.task_file import Task, save_tasks
from cqtd.terrain.elevation_map import ElevationMap
from ros_harness import Recorder, wait_for
from repo_paths import ROOT

CONFIG = ROOT / "catkin_ws" / "src" / "go1_champ_bridge" / "config"


def start(ros_master, script, yaml_name, ns, name, **overrides):
    """A node with config/<yaml_name> (plus overrides) as its private params."""
    params = yaml.safe_load((CONFIG / yaml_name).read_text())
    params.update(overrides)
    rospy.set_param(ns.rstrip("/") + "/" + name, params)
    return ros_master.start_node("go1_champ_bridge", script, name, ns)


def start_mock(ros_master, ns, **overrides):
    return start(ros_master, "mock_champ_node", "mock.yaml", ns, "mock_champ_node", **overrides)


def yaw_of(q):
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def robot_recorders(ns):
    return {"odom/raw": Recorder(ns + "/odom/raw", Odometry),
            "imu/data": Recorder(ns + "/imu/data", Imu),
            "joint_states": Recorder(ns + "/joint_states", JointState),
            "pose": Recorder(ns + "/pose", PoseWithCovarianceStamped),
            "ground_truth": Recorder(ns + "/ground_truth", Odometry)}


def test_publishes_spec7_topics_and_moves_when_commanded(ros_master):
    ns = "/t_mock_topics/go1_a"
    rec = robot_recorders(ns)
    node = start_mock(ros_master, ns, start_x=1.0, start_y=2.0, start_yaw=0.5)
    try:
        wait_for(lambda: all(r.last is not None for r in rec.values()), 15.0, "all SPEC 7 topics")
        odom, imu, joints, pose, truth = (rec[k].last for k in ("odom/raw", "imu/data",
                                                                "joint_states", "pose",
                                                                "ground_truth"))
        assert odom.header.frame_id == "t_mock_topics/go1_a/odom"
        assert odom.child_frame_id == "t_mock_topics/go1_a/base_footprint"
        assert imu.header.frame_id == "t_mock_topics/go1_a/base_footprint"
        assert pose.header.frame_id == "map" and truth.header.frame_id == "map"
        assert truth.child_frame_id == odom.child_frame_id
        assert len(joints.name) == 12 and "FL_hip_joint" in joints.name
        assert len(joints.position) == 12 and all(math.isfinite(p) for p in joints.position)
        assert pose.pose.covariance[0] == pytest.approx(0.02 ** 2)
        assert pose.pose.covariance[35] == pytest.approx(0.01 ** 2)
        assert abs(pose.pose.pose.position.x - 1.0) < 0.15
        p = truth.pose.pose
        assert p.position.x == pytest.approx(1.0, abs=1e-6)
        assert p.position.y == pytest.approx(2.0, abs=1e-6)
        assert yaw_of(p.orientation) == pytest.approx(0.5, abs=1e-6)
        assert odom.pose.pose.position.x == pytest.approx(0.0, abs=1e-6)   # odom starts at 0
        # rates: odom/raw at 50 Hz, pose at 10 Hz, joint_states at 20 Hz
        t0 = time.monotonic()
        time.sleep(1.0)
        n = {k: len(r.since(t0)) for k, r in rec.items()}
        assert n["odom/raw"] > n["joint_states"] > n["pose"] > 3

        cmd = rospy.Publisher(ns + "/cmd_vel", Twist, queue_size=1)
        wait_for(lambda: cmd.get_num_connections() > 0, 5.0, "cmd_vel connection")
        tw = Twist()
        tw.linear.x = 0.4
        cmd.publish(tw)      # CHAMP keeps walking on the last command

        def advanced():
            q = rec["ground_truth"].last.pose.pose.position
            return math.hypot(q.x - 1.0, q.y - 2.0) > 0.3
        wait_for(advanced, 5.0, "ground_truth advancing")
        q = rec["ground_truth"].last.pose.pose.position
        heading = math.atan2(q.y - 2.0, q.x - 1.0)
        assert heading == pytest.approx(0.5, abs=0.1)                   # along its yaw
        assert rec["odom/raw"].last.twist.twist.linear.x == pytest.approx(0.4, abs=0.02)
        assert rec["odom/raw"].last.pose.pose.position.x > 0.25
    finally:
        ros_master.stop_node(node)


def test_silent_after_stops_odom_and_imu(ros_master):
    ns = "/t_mock_silent/go1_a"
    rec = robot_recorders(ns)
    node = start_mock(ros_master, ns, silent_after=1.0, pose_dropout_after=1.0)
    try:
        wait_for(lambda: rec["odom/raw"].last is not None, 15.0, "odom/raw")
        wait_for(lambda: rec["odom/raw"].msgs[-1][0] < time.monotonic() - 0.5, 5.0,
                 "odom/raw falling silent")
        t = time.monotonic()
        time.sleep(0.5)
        assert not rec["odom/raw"].since(t) and not rec["imu/data"].since(t)
        assert not rec["pose"].since(t)
        assert len(rec["ground_truth"].since(t)) > 5         # the simulation runs on
        assert len(rec["joint_states"].since(t)) > 2
    finally:
        ros_master.stop_node(node)


def test_start_from_task_with_heights(ros_master, tmp_path, geom):
    # a slope z = 0.05 x; payload at (3, 2), yaw 0: robot 2 sits at x = 3 + span / 2
    xs = np.arange(60) * 0.1
    emap = ElevationMap(np.tile(0.05 * xs, (40, 1)), 0.1, (0.0, 0.0))
    path = str(tmp_path / "task.npz")
    save_tasks(path, emap, [Task(start=(3.0, 2.0, 0.0), goal=(4.0, 2.0, float("nan")),
                                 start_headings=(1.0, 1.2), index=0)])
    ns = "/t_mock_task/go1_b"
    truth = Recorder(ns + "/ground_truth", Odometry)
    node = start_mock(ros_master, ns, start_from_task=path, task_index=0, robot_index=1)
    try:
        wait_for(lambda: truth.last is not None, 15.0, "ground_truth")
        p = truth.last.pose.pose
        assert 3.55 < p.position.x < 3.6 and p.position.y == pytest.approx(2.0, abs=1e-6)
        assert p.position.z == pytest.approx(0.05 * p.position.x, abs=1e-4)
        assert yaw_of(p.orientation) == pytest.approx(1.2, abs=1e-6)
    finally:
        ros_master.stop_node(node)


def test_replay_republishes_a_bag(ros_master, tmp_path):
    import rosbag
    path = str(tmp_path / "robot.bag")
    t0 = rospy.Time(1000.0)
    with rosbag.Bag(path, "w") as bag:
        for i in range(10):
            stamp = t0 + rospy.Duration(0.05 * i)
            o = Odometry()
            o.header.stamp = stamp
            o.header.frame_id = "go1_a/odom"
            o.pose.pose.position.x = float(i)
            bag.write("/field/go1_a/odom/raw", o, stamp)
            m = Imu()
            m.header.stamp = stamp
            m.angular_velocity.z = 0.1 * i
            bag.write("/field/go1_a/imu/data", m, stamp)
            o2 = Odometry()
            o2.header.stamp = stamp
            bag.write("/field/go1_b/odom/raw", o2, stamp)   # another robot: not replayed
        j = JointState()
        j.header.stamp = t0
        j.name = ["FL_hip_joint"]
        j.position = [0.1]
        bag.write("/field/go1_a/joint_states", j, t0)
    ns = "/t_mock_replay/go1_a"
    rec = robot_recorders(ns)
    node = start_mock(ros_master, ns, mode="replay", bag=path, replay_namespace="/field/go1_a")
    try:
        wait_for(lambda: len(rec["odom/raw"].msgs) >= 10 and len(rec["imu/data"].msgs) >= 10,
                 15.0, "the bag's odom/raw and imu/data")
        wait_for(lambda: rec["joint_states"].last is not None, 5.0, "the bag's joint_states")
        time.sleep(0.3)
        odoms = [m for _, m in rec["odom/raw"].msgs]
        assert len(odoms) == 10
        assert [m.pose.pose.position.x for m in odoms] == [float(i) for i in range(10)]
        assert odoms[0].header.frame_id == "go1_a/odom"
        stamps = np.array([m.header.stamp.to_sec() for m in odoms])
        np.testing.assert_allclose(np.diff(stamps), 0.05, atol=1e-6)    # spacing kept
        assert abs(stamps[-1] - rospy.get_time()) < 10.0                # re-stamped to now
        assert rec["imu/data"].msgs[-1][1].angular_velocity.z == pytest.approx(0.9)
        assert list(rec["joint_states"].last.position) == [0.1]
    finally:
        ros_master.stop_node(node)


def test_sim_payload_publishes_the_true_mount_distance(ros_master):
    root = "/t_sim_payload"
    dist = Recorder(root + "/sim/mount_distance", Float64)
    a = start_mock(ros_master, root + "/go1_a", start_x=0.0, start_y=0.0, start_yaw=1.57)
    b = start_mock(ros_master, root + "/go1_b", start_x=1.2, start_y=0.0, start_yaw=1.57)
    p = start(ros_master, "sim_payload_node", "sim_payload.yaml", root + "/team",
              "sim_payload_node")
    try:
        wait_for(lambda: dist.last is not None, 20.0, "/sim/mount_distance")
        assert dist.last.data == pytest.approx(1.2, abs=1e-6)
        ros_master.stop_node(b)
        t = time.monotonic()
        wait_for(lambda: dist.msgs[-1][0] < time.monotonic() - 0.3, 5.0,
                 "no output once a ground truth is stale")
        assert len(dist.since(t)) < 20
    finally:
        for n in (p, a, b):
            ros_master.stop_node(n)
