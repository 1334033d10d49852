"""tracker_node against a real roscore: it tracks the plan at the shared progress clock and sends
zero whenever it must not move (stale progress, stale or NaN pose, done, other plan, shutdown)."""

import threading
import time

import numpy as np
import rospy
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from std_msgs.msg import Float64

from cqtd.planning.base import Plan
from cqtd_ros1.conversions import plan_to_msg, quaternion_from_yaw
from cqtd_ros1.msg import TeamPlan, TeamProgress
from ros_harness import Recorder, set_private_params, wait_for
from repo_paths import ROOT

TRACKER_YAML = ROOT / "catkin_ws" / "src" / "cqtd_ros1" / "config" / "tracker.yaml"
LIMITS = (0.50, 0.25, 0.50)   # calibration/go1_a.yaml




def is_zero(t):
    return t is not None and (t.linear.x, t.linear.y, t.angular.z) == (0.0, 0.0, 0.0)


class Team:
    """A test's fake planner and estimator: latched plan, 20 Hz progress, 30 Hz odometry."""

    def __init__(self, root, ns, plan_id="p1"):
        self.plan = Plan(np.array([0.0, 10.0]),
                         np.array([[[0.0, 0.0], [0.0, 1.2]], [[3.0, 0.0], [3.0, 1.2]]]),
                         np.zeros((2, 2)))
        self.plan_id = plan_id
        self.progress_on = True
        self.odom_on = True
        self.pose = (-0.3, -0.1, 0.0)
        self.progress_plan_id = plan_id
        self.active, self.done = True, False
        self.plan_pub = rospy.Publisher(root + "/team/plan", TeamPlan, queue_size=1, latch=True)
        self.prog_pub = rospy.Publisher(root + "/team/progress", TeamProgress, queue_size=5)
        self.odom_pub = rospy.Publisher(ns + "/odometry/filtered", Odometry, queue_size=5)
        self.cmd = Recorder(ns + "/cmd_vel/auto", Twist)
        self.err = Recorder(ns + "/tracker/error", Float64)
        self.start = time.monotonic()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def publish_plan(self, plan_id=None, plan=None):
        self.plan_pub.publish(plan_to_msg(plan or self.plan, plan_id or self.plan_id, "test",
                                          0.0, rospy.Time.now()))

    def begin(self):
        self.publish_plan()
        self._thread.start()

    def _run(self):
        k = 0
        while not self._stop.is_set():
            if self.odom_on:
                o = Odometry()
                o.header.stamp = rospy.Time.now()
                o.header.frame_id = "map"
                o.pose.pose.position.x, o.pose.pose.position.y = self.pose[0], self.pose[1]
                o.pose.pose.orientation = quaternion_from_yaw(self.pose[2])
                self.odom_pub.publish(o)
            if self.progress_on and k % 3 == 0:   # 20 Hz
                p = TeamProgress()
                p.header.stamp = rospy.Time.now()
                p.plan_id = self.progress_plan_id
                p.t_ref = min(time.monotonic() - self.start, self.plan.duration)
                p.rate, p.active, p.done = 1.0, self.active, self.done
                self.prog_pub.publish(p)
            k += 1
            time.sleep(1.0 / 60.0)

    def stop(self):
        self._stop.set()
        self._thread.join(2.0)

    def moving(self):
        t = self.cmd.last
        return t is not None and t.linear.x > 0.05

    def zero_within(self, t0, limit=0.5, timeout=3.0):
        """The first zero command after t0 (monotonic s) came within ``limit`` s."""
        wait_for(lambda: any(is_zero(m) for m in self.cmd.since(t0)), timeout, "a zero command")
        first = next(rt for rt, m in self.cmd.msgs if rt >= t0 and is_zero(m))
        assert first - t0 < limit, "zero only after %.2f s" % (first - t0)
        # and it stays zero
        time.sleep(0.2)
        assert all(is_zero(m) for m in self.cmd.since(first + 0.05))


def start_tracker(ros_master, root, ns_leaf="go1_a", **overrides):
    """The tracker in <root>/<ns_leaf>: it is the robot its namespace names (robot 1 or 2 by
    team.yaml)."""
    ns = root + "/" + ns_leaf
    params = dict(yaml.safe_load(TRACKER_YAML.read_text()), **overrides)
    set_private_params(ns + "/tracker_node", params)
    proc = ros_master.start_node("cqtd_ros1", "tracker_node", "tracker_node", ns,
                                 remaps={"/team/plan": root + "/team/plan",
                                         "/team/progress": root + "/team/progress"})
    return ns, proc


def test_tracks_toward_the_reference_at_rate_and_stops_when_progress_stops(ros_master):
    ns, proc = start_tracker(ros_master, "/t_track_move")
    team = Team("/t_track_move", ns)
    diag = Recorder("/diagnostics", DiagnosticArray)

    def tracking_status():
        for _, msg in diag.msgs:
            for st in msg.status:
                if st.name == ns + "/tracker_node" and st.message == "tracking":
                    return st
        return None

    try:
        team.begin()
        wait_for(team.moving, 15.0, "a forward command toward the reference")
        t = team.cmd.last
        assert t.linear.y > 0.0                       # the reference is also to the left
        assert all(abs(v) <= lim + 1e-9 for v, lim in
                   zip((t.linear.x, t.linear.y, t.angular.z), LIMITS))
        t0 = time.monotonic()
        time.sleep(1.0)
        assert len(team.cmd.since(t0)) >= 20          # >= 20 Hz (nominal 30)
        wait_for(lambda: team.err.last is not None, 2.0, "tracker/error")
        assert team.err.last.data > 0.25              # 0.3+ m behind a moving reference
        wait_for(lambda: tracking_status() is not None, 3.0, "diagnostics saying 'tracking'")
        values = {kv.key: kv.value for kv in tracking_status().values}
        assert values["plan_id"] == "p1" and float(values["tracking_error_m"]) > 0.25
        team.progress_on = False
        team.zero_within(time.monotonic())
        assert proc.poll() is None
    finally:
        team.stop()
        ros_master.stop_node(proc)


def test_zero_when_the_pose_goes_stale_and_on_nan_odometry(ros_master):
    ns, proc = start_tracker(ros_master, "/t_track_pose")
    team = Team("/t_track_pose", ns)
    try:
        team.begin()
        wait_for(team.moving, 15.0, "a forward command")
        team.odom_on = False                          # the estimator goes silent
        team.zero_within(time.monotonic())
        team.odom_on = True
        wait_for(team.moving, 3.0, "moving again on fresh poses")
        team.pose = (float("nan"), -0.1, 0.0)         # a broken estimate
        team.zero_within(time.monotonic())
        assert proc.poll() is None                    # the node keeps running ...
        n = len(team.cmd.msgs)
        wait_for(lambda: len(team.cmd.msgs) > n + 10, 2.0, "zeros still published")
        team.pose = (-0.3, -0.1, 0.0)
        wait_for(team.moving, 3.0, "moving again after NaN")   # ... and recovers
    finally:
        team.stop()
        ros_master.stop_node(proc)


def test_zero_for_another_plan_when_done_and_for_a_bad_plan(ros_master):
    ns, proc = start_tracker(ros_master, "/t_track_gate")
    team = Team("/t_track_gate", ns)
    try:
        team.begin()
        wait_for(team.moving, 15.0, "a forward command")
        team.progress_plan_id = "other"
        team.zero_within(time.monotonic())
        team.progress_plan_id = "p1"
        wait_for(team.moving, 3.0, "moving again")
        team.done = True
        team.zero_within(time.monotonic())
        team.done = False
        wait_for(team.moving, 3.0, "moving again")
        bad = TeamPlan(plan_id="p1", times=[0.0, 1.0])    # no poses: rejected
        team.plan_pub.publish(bad)
        team.zero_within(time.monotonic())
        assert proc.poll() is None
    finally:
        team.stop()
        ros_master.stop_node(proc)


def test_zero_on_shutdown(ros_master):
    ns, proc = start_tracker(ros_master, "/t_track_stop")
    team = Team("/t_track_stop", ns)
    try:
        team.begin()
        wait_for(team.moving, 15.0, "a forward command")
        assert not is_zero(team.cmd.last)
        ros_master.stop_node(proc)                    # SIGINT: shutdown hook
        assert proc.returncode is not None
        wait_for(lambda: is_zero(team.cmd.last), 2.0, "a zero command on shutdown")
    finally:
        team.stop()
        ros_master.stop_node(proc)


def test_robot_two_tracks_its_own_part(ros_master):
    """The tracker in go1_b is robot 2 (team.yaml) and follows robot 2's reference (1.2 m to
    the left of robot 1's)."""
    ns, proc = start_tracker(ros_master, "/t_track_b", ns_leaf="go1_b")
    team = Team("/t_track_b", ns)
    team.pose = (0.0, 0.9, 0.0)                       # 0.3 m right of robot 2's start
    try:
        team.begin()
        wait_for(lambda: team.cmd.last is not None and team.cmd.last.linear.y > 0.1, 15.0,
                 "a leftward command toward robot 2's reference")
    finally:
        team.stop()
        ros_master.stop_node(proc)


def test_bad_parameters_stop_the_node_at_start_up(ros_master):
    ns, proc = start_tracker(ros_master, "/t_track_badparam", rate=10.0)   # below 20 Hz
    try:
        wait_for(lambda: proc.poll() is not None, 15.0, "the node to exit")
        assert proc.returncode != 0
    finally:
        ros_master.stop_node(proc)
