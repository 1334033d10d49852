"""Bag replay into the real pose_ekf_node (issue 19), the way robot_localization's bag tests are
built: a small bag written by the test (``ekf_bags``: the mock's model -- odometry, a possibly
mounted IMU, optionally the absolute pose -- with faults written in), replayed with
``rosbag play --clock`` under ``use_sim_time`` into the node with the shipped config; the final
filtered pose must be within the case's tolerance of the bag's ground truth, and the node must
have responded as the case states (its diagnostics' counters and messages).

The odometry's scale is calibrated (``slip`` 0: a scale error is not observable without an
absolute pose); the gyro keeps the mock's bias (0.002 rad/s) and noise; the robot stands 1 s
first, then walks a 7 m S-curve in 14 s. Tolerances default to the issue's benchmark targets,
1 % of the distance and 3 degrees. With ``CQTD_EKF_BAG_TABLE=<file>`` the module writes the
fault -> expected -> measured table there (docs/ekf_bag_replay.md is one such run).
Measured with ``imu.bias_at_rest`` off: slip and rotated IMU both 1.7 %, 2.2 deg (the gyro bias,
integrated); with it (the default) see the table.
"""

import os
import re
import subprocess
import time
from typing import Callable, Dict, List, NamedTuple, Optional, Tuple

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


class Case(NamedTuple):
    bag: BagCase
    fault: str
    expected: str
    check: Callable[[Dict[str, str], List[Tuple[int, str]]], None]   # (last values, statuses)
    position_tolerance: float = 0.01       # fraction of the distance travelled
    yaw_tolerance: float = 3.0             # deg
    plays: int = 1                         # rosbag play runs, one after the other
    # (fault start, s of bag time; the diagnostics text that reports it; bound, s): the first
    # report at or after the start must come within the bound (diagnostics run at 1 Hz).
    detect: Optional[Tuple[float, str, float]] = None


def _said(statuses, level, text):
    """Some diagnostics status at ``level`` or above mentioned ``text``."""
    return any(lv >= level and text in msg for lv, msg in statuses)


def _check_slip(d, st):
    assert int(d["odom gated yaw_rate"]) >= 150 and d["odom gated vx"] == "0"
    assert _said(st, 1, "odom yaw_rate gated out")


def _check_rotated(d, st):
    assert d["imu frame"] == "go1_a/imu_link" and int(d["imu accepted"]) > 700
    assert int(d["imu no_transform"]) <= 5          # before the latched /tf_static arrived


def _check_dropout(d, st):
    assert _said(st, 1, "odom was stale: a gap of 1.0 s") or _said(st, 1, "odom stale")
    assert int(d["odom accepted"]) + int(d["odom partial"]) < 800    # 50 messages missing


def _check_spikes(d, st):
    assert int(d["imu gated yaw_rate"]) >= 6 and int(d["imu gated yaw_rate"]) <= 12


def _check_pose(d, st):
    assert d["absolute pose"] == "True" and int(d["pose accepted"]) > 80
    assert int(d["pose gated"]) >= 4


def _check_clock_jump(d, st):
    assert d["clock jumps back"] == "1" and _said(st, 1, "clock jumped back")
    assert d["initialised"] == "True"


def _check_late(d, st):
    assert int(d["imu replayed"]) > 500 and int(d["odom replayed"]) > 50
    # Only IMU messages stamped before the filter's start (the first odometry) may be late.
    assert int(d["imu late"]) <= 10 and d["odom late"] == "0"


CASES = {
    "slip": Case(
        BagCase("slip", dict(QUIET_ODOM, slip_episodes=[[4.0, 6.0], [11.0, 12.5]],
                             slip_episode_speed_loss=0.0, slip_episode_odom_yaw_rate=0.5),
                commands=CURVE),
        "two slip episodes (3.5 s): the leg odometry turns +0.5 rad/s, the robot and gyro do not",
        "odometry yaw rate gated through the episodes, its forward speed never; WARN gated out "
        "within 2 s; final <= 1 %, 3 deg", _check_slip,
        detect=(4.0, "odom yaw_rate gated out", 2.0)),
    "rotated_imu": Case(
        BagCase("rotated_imu", QUIET_ODOM, imu_frame="go1_a/imu_link",
                imu_rpy=(1.5707963, 0.0, 0.5), commands=CURVE),
        "IMU rolled 90 deg and turned 0.5 rad in its own frame (latched /tf_static)",
        "the IMU fused through its frame; final <= 1 %, 3 deg", _check_rotated),
    "odom_dropout": Case(
        BagCase("odom_dropout", QUIET_ODOM, commands=CURVE, faults={"odom_gap": (6.0, 7.0)}),
        "no odometry for 1 s mid-curve",
        "keeps publishing on the IMU and the last twist; WARN odom stale within 2 s; final <= 1 %, "
        "3 deg", _check_dropout, detect=(6.0, "stale", 2.0)),
    "imu_spikes_bias_jump": Case(
        BagCase("imu_spikes_bias_jump", dict(QUIET_ODOM, gyro_bias_jumps=[[9.0, 0.005]]),
                commands=CURVE, faults={"imu_spikes": (2.0, 3.0)}),
        "a +3 rad/s gyro spike every 2 s; the gyro bias jumps +0.005 rad/s at 9 s, walking",
        "spikes gated per axis; the jump is not learnt while walking (heading error <= 0.005 "
        "rad/s x 8 s = 2.3 deg); final <= 2 %, 3 deg", _check_spikes, position_tolerance=0.02),
    "pose_outliers_jump": Case(
        BagCase("pose_outliers_jump", QUIET_ODOM, commands=CURVE, pose=True,
                faults={"pose_outliers": (3.0, 5.0, 7.0, 9.0), "pose_jump": (12.0, 1.0)}),
        "absolute pose at 10 Hz with 4 outliers 3 m off, then the source jumps 1 m at 12 s",
        "outliers and the jumped source gated (the estimate stays on the truth); WARN gated out "
        "within 2 s of the jump; final <= 1 %, 3 deg", _check_pose,
        detect=(12.0, "pose x gated out", 2.0)),
    "delayed_out_of_order": Case(
        BagCase("delayed_out_of_order", QUIET_ODOM, commands=CURVE,
                faults={"imu_delay": 0.15, "odom_swap_every": 10}),
        "every IMU message 0.15 s late; every 10th odometry message after the next",
        "inserted at their stamps and replayed (none dropped as late); final <= 1 %, 3 deg",
        _check_late),
    "clock_jump": Case(
        BagCase("clock_jump", QUIET_ODOM, commands=CURVE),
        "the bag played twice: the clock jumps back 17 s",
        "the filter restarts (WARN clock jumped back), its timers live on; the second run's "
        "final <= 1 %, 3 deg", _check_clock_jump, plays=2),
}
ROWS: List[Tuple[str, str, str, str]] = []


@pytest.fixture(scope="module", autouse=True)
def table():
    """Writes the fault -> expected -> measured table to $CQTD_EKF_BAG_TABLE (if set)."""
    yield
    path = os.environ.get("CQTD_EKF_BAG_TABLE")
    if not path or not ROWS:
        return
    with open(path, "w") as f:
        f.write("# pose_ekf_node bag replay: fault -> expected -> measured\n\n"
                "Written by `CQTD_EKF_BAG_TABLE=%s pytest tests/nodes/test_ekf_bag_replay.py` (bags "
                "written by the test from the mock's model, `rosbag play --clock`, "
                "`use_sim_time`, the shipped config/ekf.yaml; a 7 m S-curve in 14 s after 1 s "
                "standing; no absolute pose unless the case has one).\n\n"
                "| case | fault | expected | measured |\n|---|---|---|---|\n" % path)
        for row in sorted(ROWS):
            f.write("| %s |\n" % " | ".join(row))


def _subscribed(topics):
    state = rosgraph.Master("/test").getSystemState()
    subs = {t: nodes for t, nodes in state[1]}
    return all(subs.get(t) for t in topics)


@pytest.mark.parametrize("case", sorted(CASES))
def test_bag_replay(ros_master, tmp_path, case):
    spec = CASES[case]
    bag = str(tmp_path / ("%s.bag" % case))
    truth = write_bag(bag, spec.bag)
    assert os.path.getsize(bag) < 2e6
    ns = "/t_bag_%s/go1_a" % case
    # The bag's frames are the robot's own ("go1_a/..."), whatever namespace the test runs in.
    set_params_from_yaml(ns, NODE, odom_frame="go1_a/odom", base_frame="go1_a/base_footprint")
    filtered = Recorder(ns + "/odometry/filtered", Odometry)
    diag = Recorder("/diagnostics", DiagnosticArray)
    topics = ["odom/raw", "imu/data"] + (["pose"] if spec.bag.pose else [])
    rospy.set_param("/use_sim_time", True)
    proc = play = None
    try:
        proc = ros_master.start_node("cqtd_ros1", "pose_ekf_node", NODE, ns,
                                     remaps={"sensors/odom": "odom/raw", "sensors/imu": "imu/data"})
        wait_for(lambda: _subscribed([ns + "/" + t for t in topics]), 15.0, "the EKF subscribed")
        for _ in range(spec.plays):
            started = time.monotonic()
            play = subprocess.Popen(["rosbag", "play", "--clock", "-d", "0.3", "-q", bag]
                                    + ["/go1_a/%s:=%s/%s" % (t, ns, t) for t in
                                       topics + ["ground_truth"]],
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
    # The last run was filtered from its start (after a clock jump too).
    assert any(m.header.stamp.to_sec() < 100.0 + 5.0 for m in filtered.since(started))
    assert 100.0 + truth.duration - 0.5 <= last.header.stamp.to_sec() \
        <= 100.0 + truth.duration + 1.0                                  # sim time, to the end
    p = last.pose.pose
    pos, yaw = final_error(truth, (p.position.x, p.position.y, yaw_from_quaternion(p.orientation)))
    d = diagnostics(diag, ns)
    name = "%s/%s: pose EKF" % (ns, NODE)
    statuses = [(st.level, st.message) for _, arr in diag.msgs for st in arr.status
                if st.name == name]
    latency = ""
    if spec.detect is not None:
        t_fault, text, bound = spec.detect
        stamps = [arr.header.stamp.to_sec() for _, arr in diag.msgs for st in arr.status
                  if st.name == name and st.level >= 1 and text in st.message
                  and arr.header.stamp.to_sec() >= 100.0 + t_fault]
        assert stamps, "no report of %r after %.1f s" % (text, t_fault)
        latency = "reported %.2f s after the fault; " % (min(stamps) - 100.0 - t_fault)
    measured = latency + ("final %.3f m (%.2f %% of %.1f m), yaw %.2f deg; odom gated yaw_rate %s, vx %s; "
                "imu gated %s, no_transform %s, replayed %s; pose accepted %s, gated %s; "
                "warnings: %s" % (
                    pos, 100 * pos / truth.distance, truth.distance, yaw,
                    d["odom gated yaw_rate"], d["odom gated vx"], d["imu gated"],
                    d["imu no_transform"], d["imu replayed"], d["pose accepted"], d["pose gated"],
                    "; ".join(sorted({re.sub(r"\b\d+(\.\d+)?\b", "#", r) for lv, m in statuses
                                      if lv > 0 for r in m.split("; ")})) or "none"))
    print("%s: %s" % (case, measured))
    ROWS.append((case, spec.fault, spec.expected, measured))
    assert pos <= spec.position_tolerance * truth.distance, (pos, truth.distance)
    assert yaw <= spec.yaw_tolerance
    spec.check(d, statuses)
    if spec.detect is not None:
        assert min(stamps) - 100.0 - spec.detect[0] <= spec.detect[2]
