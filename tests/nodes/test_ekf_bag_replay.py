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

import math
import os
import re
import signal
import subprocess
import time
from typing import Callable, Dict, List, NamedTuple, Optional, Tuple

import pytest
import rosgraph
import rospy
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry

from cqtd_ros1.conversions import yaw_from_quaternion
from cqtd_ros1.mission import stop_process_group
from cqtd_ros1.msg import SafetyStatus
from ekf_bags import T0, BagCase, final_error, write_bag
from ros_harness import REPO, Recorder, wait_for
from test_node_pose_ekf import diagnostics, set_params_from_yaml

NODE = "pose_ekf"
LAUNCH_DIR = os.path.join(REPO, "catkin_ws", "src", "cqtd_ros1", "launch")
LEVELS = {0: "OK", 1: "SLOW", 2: "STOP"}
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
    # the late IMU is inserted at its stamps and replayed; the swapped odometry messages
    # (20 ms apart) mostly arrive in one publish cycle, which applies them in stamp order
    assert int(d["imu replayed"]) > 500 and int(d["odom late"]) == 0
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
        "the IMU inserted at its stamps and replayed, the swapped odometry applied in stamp "
        "order (none dropped as late); final <= 1 %, 3 deg", _check_late),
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
                "standing; no absolute pose unless the case has one; the team cases walk two robots in "
                "line, 1.2 m apart, into both EKFs and the real payload_monitor_node, launched by "
                "roslaunch).\n\n"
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
    # a failure says what the filter saw (a CI run's logs are gone with its machine)
    seen = "; ".join("%s %s" % (k, v) for k, v in sorted(d.items()) if any(
        w in k for w in ("late", "future", "uninitialised", "replayed", "bias", "accepted",
                         "partial", "clock")))
    assert pos <= spec.position_tolerance * truth.distance, (pos, truth.distance, seen)
    assert yaw <= spec.yaw_tolerance, (yaw, seen)
    spec.check(d, statuses)
    if spec.detect is not None:
        assert min(stamps) - 100.0 - spec.detect[0] <= spec.detect[2]


# --- team cases: two robots' bags into two EKFs and the real payload monitor ---------------------
# The robots walk in line along x (robot 1, go1_a, 1.2 m ahead of go1_b: the mount distance), both
# EKFs placed at their start poses (ekf_start:=param, as robot.launch does a team without an
# absolute source); the monitor (config/safety.yaml) supervises the EKFs' heartbeats only (no
# tracker, mux, bridge or planner runs here). Launched through roslaunch, the EKFs respawned as in
# robot.launch (respawn_delay 1 s).
TEAM_STARTS = {"go1_a": (1.2, 0.0, 0.0), "go1_b": (0.0, 0.0, 0.0)}
EKF_YAML = os.path.join(LAUNCH_DIR, "..", "config", "ekf.yaml")
SAFETY_YAML = os.path.join(LAUNCH_DIR, "..", "config", "safety.yaml")


def _team_launch(path: str, ns: str) -> None:
    robots = "".join("""
    <group ns="{r}">
      <node pkg="cqtd_ros1" type="pose_ekf_node" name="pose_ekf" output="log" respawn="true"
            respawn_delay="1">
        <rosparam file="{ekf}" command="load"/>
        <param name="odom_frame" value="{r}/odom"/>
        <param name="base_frame" value="{r}/base_footprint"/>
        <param name="filter/initial_pose/source" value="param"/>
        <param name="filter/initial_pose/x" type="double" value="{x}"/>
        <param name="filter/initial_pose/y" type="double" value="{y}"/>
        <param name="filter/initial_pose/yaw" type="double" value="{yaw}"/>
        <remap from="sensors/odom" to="odom/raw"/>
        <remap from="sensors/imu" to="imu/data"/>
      </node>
    </group>""".format(r=r, ekf=EKF_YAML, x=p[0], y=p[1], yaw=p[2])
                     for r, p in sorted(TEAM_STARTS.items()))
    with open(path, "w") as f:
        f.write("""<launch>
  <param name="/use_sim_time" value="true"/>
  <group ns="{ns}">{robots}
    <group ns="team">
      <node pkg="cqtd_ros1" type="payload_monitor_node" name="payload_monitor" output="log">
        <rosparam file="{safety}" command="load"/>
        <rosparam param="liveness/robot_nodes">[pose_ekf]</rosparam>
        <rosparam param="liveness/team_nodes">[]</rosparam>
        <param name="markers" value="false"/>
      </node>
    </group>
  </group>
</launch>
""".format(ns=ns, robots=robots, safety=SAFETY_YAML))


class Team:
    """Both robots' bags written, the team graph launched, its outputs recorded."""

    def __init__(self, ros_master, tmp_path, name: str, cases: Dict[str, BagCase]):
        self.ros_master, self.ns = ros_master, "/t_team_%s" % name
        self.bags, self.truth = [], {}
        for r, case in sorted(cases.items()):
            bag = str(tmp_path / ("%s_%s.bag" % (name, r)))
            self.truth[r] = write_bag(bag, case, ns=r)
            self.bags.append(bag)
        self.gt = {r: Recorder("%s/%s/ground_truth" % (self.ns, r), Odometry) for r in cases}
        self.filtered = {r: Recorder("%s/%s/odometry/filtered" % (self.ns, r), Odometry)
                         for r in cases}
        self.safety = Recorder(self.ns + "/team/safety", SafetyStatus)
        launch = str(tmp_path / ("%s.launch" % name))
        _team_launch(launch, self.ns)
        self.log = open(str(tmp_path / ("%s_roslaunch.log" % name)), "w")
        self.launch = subprocess.Popen(["roslaunch", launch], env=ros_master.env,
                                       stdout=self.log, stderr=subprocess.STDOUT,
                                       start_new_session=True)
        self.play = None
        topics = ["%s/%s/%s" % (self.ns, r, t) for r in cases for t in ("odom/raw", "imu/data")]
        wait_for(lambda: _subscribed(topics + ["%s/%s/champ_ok" % (self.ns, r) for r in cases]),
                 40.0, "the team graph subscribed")

    def start_play(self) -> None:
        remaps = ["/%s/%s:=%s/%s/%s" % (r, t, self.ns, r, t) for r in self.truth
                  for t in ("odom/raw", "imu/data", "ground_truth", "champ_ok")]
        self.play = subprocess.Popen(["rosbag", "play", "--clock", "-d", "0.3", "-q"] + self.bags
                                     + remaps, env=self.ros_master.env,
                                     stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)

    def wait_play(self) -> None:
        duration = max(t.duration for t in self.truth.values())
        assert self.play.wait(duration * 3 + 30) == 0, "rosbag play failed"

    def close(self) -> None:
        if self.play is not None and self.play.poll() is None:
            self.play.kill()
            self.play.wait()
        stop_process_group(self.launch, 20.0)
        self.log.close()
        for rec in list(self.gt.values()) + list(self.filtered.values()) + [self.safety]:
            rec.sub.unregister()
        if rospy.has_param("/use_sim_time"):
            rospy.delete_param("/use_sim_time")

    def verdicts(self):
        """(sim stamp, level name, reasons) of every /team/safety message."""
        return [(m.header.stamp.to_sec(), LEVELS[m.level], list(m.reasons))
                for _, m in self.safety.msgs]

    def truth_at(self, robot: str, stamp: float):
        msgs = [m for _, m in self.gt[robot].msgs]
        m = min(msgs, key=lambda m: abs(m.header.stamp.to_sec() - stamp))
        p = m.pose.pose
        return (p.position.x, p.position.y, yaw_from_quaternion(p.orientation))


def _pose(m):
    p = m.pose.pose
    return (p.position.x, p.position.y, yaw_from_quaternion(p.orientation))


def _error(truth, pose):
    dyaw = math.atan2(math.sin(pose[2] - truth[2]), math.cos(pose[2] - truth[2]))
    return math.hypot(pose[0] - truth[0], pose[1] - truth[1]), abs(math.degrees(dyaw))


STALL_AT, STALL_BOUND = 7.0, 1.5        # s of bag time; STOP within the bound after it
IN_LINE = ((3.0, (0.0, 0.0, 0.0)), (8.0, (0.4, 0.0, 0.0)), (2.0, (0.0, 0.0, 0.0)))


def test_team_one_robot_stalls(ros_master, tmp_path):
    cases = {r: BagCase("stall_" + r, dict(QUIET_ODOM, seed=3 + i), commands=IN_LINE, start=p,
                        champ_ok=True, faults={"stall": STALL_AT} if r == "go1_b" else {})
             for i, (r, p) in enumerate(sorted(TEAM_STARTS.items()))}
    team = Team(ros_master, tmp_path, "stall", cases)
    try:
        team.start_play()
        team.wait_play()
    finally:
        team.close()
    v = team.verdicts()
    t_stall = T0 + STALL_AT
    before = [lv for t, lv, _ in v if T0 + 4.0 <= t < t_stall]       # walking together
    slow = [t for t, lv, rs in v if t >= t_stall and lv == "SLOW"
            and any("mount-distance error" in r for r in rs)]
    stop = [t for t, lv, rs in v if t >= t_stall and lv == "STOP"
            and any("mount-distance error" in r for r in rs)]
    measured = ("walking together: %s; SLOW (mount-distance error) %s s, STOP %s s after the "
                "stall; latched until clear_stop: %s" % (
                    "/".join(sorted(set(before))) or "no verdict",
                    "%.2f" % (slow[0] - t_stall) if slow else "never",
                    "%.2f" % (stop[0] - t_stall) if stop else "never",
                    v[-1][1] == "STOP" and any("latched" in r for r in v[-1][2])))
    print("team_stall: %s" % measured)
    ROWS.append(("team_stall", "go1_b stops at %.0f s of a 0.4 m/s in-line walk (its sensors say "
                 "so: the bag's robot stalls), go1_a walks on" % STALL_AT,
                 "the real payload_monitor_node on both EKFs' poses: OK while walking together, "
                 "SLOW then STOP (mount-distance error, the team's one verdict: both muxes stop) "
                 "within %.1f s of the stall, latched" % STALL_BOUND, measured))
    assert before and set(before) == {"OK"}, before
    assert slow and stop and slow[0] <= stop[0], (slow[:1], stop[:1])
    assert stop[0] - t_stall <= STALL_BOUND
    assert v[-1][1] == "STOP" and any("latched" in r for r in v[-1][2])


KILL_AT = 6.0                    # s of bag time
RESPAWN_BOUND = 8.0              # s (sim = wall under rosbag play) from the kill to a new estimate
RESUME_TOLERANCE = 0.05          # m, the respawned estimate's first error against the truth
LONG_LINE = ((3.0, (0.0, 0.0, 0.0)), (16.0, (0.3, 0.0, 0.0)), (2.0, (0.0, 0.0, 0.0)))


def _pid(node: str) -> Optional[int]:
    import rosnode
    import xmlrpc.client
    try:
        uri = rosnode.get_api_uri(rosgraph.Master("/test"), node, skip_cache=True)
        return int(xmlrpc.client.ServerProxy(uri).getPid("/test")[2]) if uri else None
    except Exception:
        return None


#: s from the SIGKILL to the respawned EKF's first estimate on an idle machine (measured 4.0 s);
#: the final error bound of the crash case scales with the time dead beyond it.
NOMINAL_DEAD_S = 4.0


def test_team_ekf_crash_and_respawn(ros_master, tmp_path):
    from std_srvs.srv import Trigger
    cases = {r: BagCase("crash_" + r, dict(QUIET_ODOM, seed=3 + i), commands=LONG_LINE, start=p,
                        champ_ok=True)
             for i, (r, p) in enumerate(sorted(TEAM_STARTS.items()))}
    team = Team(ros_master, tmp_path, "crash", cases)
    node = team.ns + "/go1_a/pose_ekf"
    cleared = None
    try:
        old = _pid(node)
        assert old is not None
        team.start_play()
        fa = team.filtered["go1_a"]
        wait_for(lambda: fa.last is not None and fa.last.header.stamp.to_sec() >= T0 + KILL_AT,
                 60.0, "bag time %.0f s" % KILL_AT)
        os.kill(old, signal.SIGKILL)
        t_kill = fa.last.header.stamp.to_sec()
        n_before = len(fa.msgs)
        wait_for(lambda: _pid(node) not in (None, old), 30.0, "the EKF respawned")
        wait_for(lambda: len(fa.msgs) > n_before + 75, 30.0, "the respawned EKF's estimate")
        rospy.wait_for_service(team.ns + "/team/clear_stop", 10.0)
        cleared = rospy.ServiceProxy(team.ns + "/team/clear_stop", Trigger)()
        team.wait_play()
    finally:
        team.close()
    after = [m for _, m in fa.msgs[n_before:]]
    first = after[0]
    t_first = first.header.stamp.to_sec()
    resume_err = _error(team.truth_at("go1_a", t_first), _pose(first))
    final_err = _error(team.truth["go1_a"].final_pose, _pose(fa.last))
    dist = team.truth["go1_a"].distance
    v = team.verdicts()
    named = [t for t, lv, rs in v if t >= t_kill and lv == "STOP"
             and any("go1_a/pose_ekf" in r for r in rs)]
    restarted = any("restarted" in r for t, lv, rs in v if t >= t_first for r in rs)
    ok_after = [t for t, lv, _ in v if cleared is not None and cleared.success and lv == "OK"
                and t > t_first]
    measured = ("STOP naming it %s s after the kill; a new estimate %.2f s after it, %.3f m / "
                "%.2f deg from the truth (resumed); final %.3f m (%.2f %% of %.1f m), yaw %.2f deg; "
                "restart latched STOP: %s; clear_stop: %s; OK again: %s" % (
                    "%.2f" % (named[0] - t_kill) if named else "never", t_first - t_kill,
                    resume_err[0], resume_err[1], final_err[0], 100 * final_err[0] / dist, dist,
                    final_err[1], restarted, cleared.message if cleared else "not called",
                    bool(ok_after)))
    print("team_crash: %s" % measured)
    ROWS.append(("team_ekf_crash_respawn", "go1_a's pose_ekf_node SIGKILLed at %.0f s of a "
                 "0.3 m/s in-line walk; roslaunch respawns it (respawn_delay 1 s)" % KILL_AT,
                 "monitor STOP naming it <= 0.5 s; a new estimate <= %.0f s, continuing the "
                 "crashed one (~runtime/resume) within %.2f m of the truth; the restart latches "
                 "the STOP, clear_stop releases it (OK again); final <= 2 %%, 3 deg, times the time dead "
                 "over %.0f s where longer (the seconds it was dead are the raw odometry's: its "
                 "heading drifts 0.005 rad/s)"
                 % (RESPAWN_BOUND, RESUME_TOLERANCE, NOMINAL_DEAD_S), measured))
    assert named and named[0] - t_kill <= 0.5
    assert t_first - t_kill <= RESPAWN_BOUND
    assert resume_err[0] <= RESUME_TOLERANCE and resume_err[1] <= 3.0
    assert restarted and cleared is not None and cleared.success, cleared
    assert ok_after
    # the seconds it was dead are the raw odometry's (its heading drifts): 2 % for the nominal
    # respawn (NOMINAL_DEAD_S), growing with a longer death (a loaded machine respawns slower)
    dead = max(1.0, (t_first - t_kill) / NOMINAL_DEAD_S)
    assert final_err[0] <= 0.02 * dist * dead and final_err[1] <= 3.0 * dead


# --- the two-instance setup (REP 105): map -> odom absorbs an absolute pose's jump ---------------
JUMP_AT, JUMP = 12.0, 1.0             # s of bag time, m in x: the source re-localised
ODOM_STEP_BOUND = 0.02                # m: odom -> base moves no more than 1 m/s x dt + this


def test_two_filter_map_to_odom_absorbs_an_absolute_jump(ros_master, tmp_path):
    from tf2_msgs.msg import TFMessage
    bag = str(tmp_path / "two_filter.bag")
    truth = write_bag(bag, BagCase("two_filter", QUIET_ODOM, commands=CURVE, pose=True,
                                   faults={"pose_jump": (JUMP_AT, JUMP)}))
    ns = "/t_bag_two_filter/go1_a"
    frames = dict(odom_frame="go1_a/odom", base_frame="go1_a/base_footprint")
    set_params_from_yaml(ns, "pose_ekf_odom", instance="odom", **frames)
    rospy.set_param(ns + "/pose_ekf_odom/filter/pose/fuse", [])
    set_params_from_yaml(ns, "pose_ekf", instance="map", **frames)
    rospy.set_param(ns + "/pose_ekf/filter/pose/reanchor_after", 1.0)
    tfs: List[Tuple[str, str, str, float, Tuple[float, float, float]]] = []

    def on_tf(msg):
        caller = msg._connection_header.get("callerid", "")
        for t in msg.transforms:
            tr = t.transform
            tfs.append((caller, t.header.frame_id, t.child_frame_id, t.header.stamp.to_sec(),
                        (tr.translation.x, tr.translation.y, yaw_from_quaternion(tr.rotation))))
    tf_sub = rospy.Subscriber("/tf", TFMessage, on_tf, queue_size=500)
    local = Recorder(ns + "/odometry/local", Odometry)
    filtered = Recorder(ns + "/odometry/filtered", Odometry)
    rospy.set_param("/use_sim_time", True)
    procs, play = [], None
    remaps = {"sensors/odom": "odom/raw", "sensors/imu": "imu/data"}
    try:
        procs.append(ros_master.start_node("cqtd_ros1", "pose_ekf_node", "pose_ekf_odom", ns,
                                           remaps=dict(remaps,
                                                       **{"odometry/filtered": "odometry/local"})))
        procs.append(ros_master.start_node("cqtd_ros1", "pose_ekf_node", "pose_ekf", ns,
                                           remaps=remaps))
        wait_for(lambda: _subscribed([ns + "/odom/raw", ns + "/imu/data", ns + "/pose"]), 20.0,
                 "both EKFs subscribed")
        play = subprocess.Popen(["rosbag", "play", "--clock", "-d", "0.3", "-q", bag]
                                + ["/go1_a/%s:=%s/%s" % (t, ns, t)
                                   for t in ("odom/raw", "imu/data", "pose", "ground_truth")],
                                env=ros_master.env, stdout=subprocess.DEVNULL,
                                stderr=subprocess.STDOUT)
        assert play.wait(truth.duration * 3 + 30) == 0, "rosbag play failed"
        wait_for(lambda: local.last is not None and filtered.last is not None, 5.0, "estimates")
    finally:
        if play is not None and play.poll() is None:
            play.kill()
            play.wait()
        for p in procs:
            ros_master.stop_node(p)
        rospy.delete_param("/use_sim_time")
        tf_sub.unregister()
        local.sub.unregister()
        filtered.sub.unregister()
    odom_base = sorted((t, p) for c, par, ch, t, p in tfs
                       if par == "go1_a/odom" and ch == "go1_a/base_footprint")
    callers = {(c.rsplit("/", 1)[-1], par) for c, par, ch, t, p in tfs}
    map_odom = sorted((t, p) for c, par, ch, t, p in tfs if par == "map" and ch == "go1_a/odom")
    assert callers == {("pose_ekf_odom", "go1_a/odom"), ("pose_ekf", "map")}, callers
    steps = [(math.hypot(b[1][0] - a[1][0], b[1][1] - a[1][1]), b[0] - a[0])
             for a, b in zip(odom_base, odom_base[1:])]
    excess = max(d - 1.0 * dt for d, dt in steps)
    largest = max(steps)
    t_jump = T0 + JUMP_AT

    def m2o_x(lo, hi):
        xs = [p[0] for t, p in map_odom if lo <= t < hi]
        assert xs, (lo, hi)
        return sum(xs) / len(xs)
    absorbed = m2o_x(t_jump + 3.0, t_jump + 4.0) - m2o_x(t_jump - 1.0, t_jump)
    moved = [t for t, p in map_odom if t >= t_jump
             and p[0] - m2o_x(t_jump - 1.0, t_jump) >= 0.5 * JUMP]
    local_err = final_error(truth, _pose(local.last))
    x, y, yaw = truth.final_pose
    map_err = _error((x + JUMP, y, yaw), _pose(filtered.last))
    measured = ("odom -> base (pose_ekf_odom's fused pose, %d transforms): largest step %.3f m "
                "(in %.3f s), %+.3f m beyond 1 m/s x dt; map -> odom (pose_ekf's only TF) moved %.3f m in x, half of it "
                "%s s after the jump; odometry/local final %.3f m (%.2f %% of %.1f m), yaw %.2f "
                "deg; odometry/filtered final %.3f m from the jumped source's frame" % (
                    len(odom_base), largest[0], largest[1], excess, absorbed,
                    "%.2f" % (moved[0] - t_jump) if moved else "never", local_err[0],
                    100 * local_err[0] / truth.distance, truth.distance, local_err[1],
                    map_err[0]))
    print("two_filter: %s" % measured)
    ROWS.append(("two_filter_absolute_jump", "robot.launch two_filter:=true (instance odom + "
                 "instance map, pose/reanchor_after 1 s); the absolute source jumps %.0f m in x at "
                 "%.0f s" % (JUMP, JUMP_AT),
                 "odom -> base continuous (no step > %.2f m beyond 1 m/s x dt), published by the "
                 "odom instance only; map -> odom absorbs the jump (%.0f m +- 0.1) within 3 s; "
                 "odometry/local final <= 1 %%, 3 deg" % (ODOM_STEP_BOUND, JUMP), measured))
    assert excess <= ODOM_STEP_BOUND
    assert abs(absorbed - JUMP) <= 0.1
    assert moved and moved[0] - t_jump <= 3.0
    assert local_err[0] <= 0.01 * truth.distance and local_err[1] <= 3.0
    assert map_err[0] <= 0.1
