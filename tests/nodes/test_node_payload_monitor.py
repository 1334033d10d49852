"""payload_monitor_node against a real roscore: STOP when one robot's odometry stops, latched until
/team/clear_stop succeeds (refused while the cause persists); a supervised node whose heartbeat
stops is a STOP naming it; a monitor restarted while the team ran starts latched."""

import math
import threading
import time

import rospy
import yaml
from nav_msgs.msg import Odometry
from std_msgs.msg import Bool
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from cqtd_ros1.conversions import quaternion_from_yaw
from cqtd_ros1.msg import Heartbeat, SafetyStatus
from ros_harness import Recorder, set_private_params, wait_for
from repo_paths import ROOT

SAFETY_YAML = ROOT / "catkin_ws" / "src" / "cqtd_ros1" / "config" / "safety.yaml"




def monitor_params():
    """config/safety.yaml with input timeouts of 1 s: the test's publisher thread may stall on
    a loaded machine, and a spurious stale-input STOP would latch."""
    params = yaml.safe_load(SAFETY_YAML.read_text())
    params["thresholds"].update(pose_age_stop_s=1.0, champ_timeout=1.0, mount_error_slow=0.03,
                                mount_error_stop=0.05, ready_settle=0.5)
    # Supervise one node per robot and the planner (their beats come from Robots below), with a
    # timeout of 1 s for the same reason.
    params["liveness"] = dict(timeout=1.0, robot_nodes=["tracker"], team_nodes=["team_planner"])
    return params


#: The nodes Robots beats for, relative to the test's root namespace.
BEATING = ("go1_a/tracker", "go1_b/tracker", "team/team_planner")


class Robots:
    """Both robots' estimators and CHAMP bridges: odometry/filtered at 30 Hz, champ_ok at 15 Hz."""

    def __init__(self, root):
        self.odom_on = [True, True]
        self.champ_ok = [True, True]
        self.poses = [(0.0, 0.0, 0.5 * math.pi), (1.2, 0.0, 0.5 * math.pi)]
        self.odom = [rospy.Publisher("%s/%s/odometry/filtered" % (root, r), Odometry,
                                     queue_size=5) for r in ("go1_a", "go1_b")]
        # each supervised node's heartbeat: [full name, instance, beating]
        self.beats = [["%s/%s" % (root, n), "first", True] for n in BEATING]
        self.beat_pubs = {node: rospy.Publisher(node + "/heartbeat", Heartbeat, queue_size=5)
                          for node, _, _ in self.beats}
        self.champ = [rospy.Publisher("%s/%s/champ_ok" % (root, r), Bool, queue_size=5)
                      for r in ("go1_a", "go1_b")]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        k = 0
        while not self._stop.is_set():
            for i in range(2):
                if self.odom_on[i]:
                    o = Odometry()
                    o.header.stamp = rospy.Time.now()
                    o.header.frame_id = "map"
                    o.pose.pose.position.x, o.pose.pose.position.y = self.poses[i][:2]
                    o.pose.pose.orientation = quaternion_from_yaw(self.poses[i][2])
                    self.odom[i].publish(o)
                if k % 2 == 0:
                    self.champ[i].publish(Bool(self.champ_ok[i]))
            for node, instance, beating in list(self.beats):
                if beating:
                    self.beat_pubs[node].publish(Heartbeat(node=node, instance=instance))
            k += 1
            time.sleep(1.0 / 30.0)

    def close(self):
        self._stop.set()
        self._thread.join(2.0)


def test_stop_on_silent_odometry_latches_and_clears(ros_master):
    root = "/t_monitor_latch"
    node_ns = root + "/team"
    set_private_params(node_ns + "/payload_monitor_node", monitor_params())
    status = Recorder(node_ns + "/safety", SafetyStatus)
    markers = Recorder(node_ns + "/markers", MarkerArray)
    robots = Robots(root)
    proc = ros_master.start_node("cqtd_ros1", "payload_monitor_node", "payload_monitor_node",
                                 node_ns)
    try:
        wait_for(lambda: status.last is not None and status.last.level == SafetyStatus.OK, 15.0,
                 "an OK verdict with both robots fresh")
        assert abs(status.last.mount_distance_error) < 1e-6
        assert min(status.last.pose_age) >= -0.05 and max(status.last.pose_age) < 1.0
        wait_for(lambda: any(m.markers and m.markers[0].ns == "safety" for _, m in markers.msgs),
                 5.0, "the safety marker")

        robots.odom_on[1] = False
        t_off = time.monotonic()
        wait_for(lambda: status.last.level == SafetyStatus.STOP, 3.0, "STOP after go1_b goes quiet")
        assert 0.5 < time.monotonic() - t_off < 2.0   # pose_age_stop_s 1 s
        assert status.last.latched
        assert any("go1_b" in r for r in status.last.reasons)

        clear = rospy.ServiceProxy(node_ns + "/clear_stop", Trigger)
        clear.wait_for_service(5.0)
        res = clear()
        assert not res.success and "go1_b" in res.message

        robots.odom_on[1] = True
        wait_for(lambda: max(status.last.pose_age) < 0.2, 2.0, "go1_b's odometry back")
        t_back = time.monotonic()
        wait_for(lambda: time.monotonic() - t_back > 0.5, 1.0, "half a second")
        after = status.since(t_back)
        assert after and all(m.level == SafetyStatus.STOP and m.latched for m in after)

        res = clear()
        assert res.success, res.message
        wait_for(lambda: status.last.level == SafetyStatus.OK and not status.last.latched, 2.0,
                 "OK after clear_stop")
    finally:
        ros_master.stop_node(proc)
        robots.close()


def test_champ_not_ok_stops(ros_master):
    root = "/t_monitor_champ"
    node_ns = root + "/team"
    set_private_params(node_ns + "/payload_monitor_node", monitor_params())
    status = Recorder(node_ns + "/safety", SafetyStatus)
    robots = Robots(root)
    proc = ros_master.start_node("cqtd_ros1", "payload_monitor_node", "payload_monitor_node",
                                 node_ns)
    try:
        wait_for(lambda: status.last is not None and status.last.level == SafetyStatus.OK, 15.0,
                 "an OK verdict")
        # a stretched formation: 1.2 m -> 1.24 m (SLOW), then CHAMP reports a fault (STOP)
        robots.poses[1] = (1.24, 0.0, 0.5 * math.pi)
        wait_for(lambda: status.last.level == SafetyStatus.SLOW, 2.0, "SLOW on 4 cm error")
        assert abs(status.last.mount_distance_error - 0.04) < 1e-6
        robots.champ_ok[0] = False
        wait_for(lambda: status.last.level == SafetyStatus.STOP, 2.0, "STOP on champ_ok false")
        assert any("CHAMP" in r for r in status.last.reasons)
    finally:
        ros_master.stop_node(proc)
        robots.close()


def test_a_silent_node_stops_the_team_and_is_named_then_its_restart_latches(ros_master):
    root = "/t_monitor_liveness"
    node_ns = root + "/team"
    set_private_params(node_ns + "/payload_monitor_node", monitor_params())
    status = Recorder(node_ns + "/safety", SafetyStatus)
    robots = Robots(root)
    proc = ros_master.start_node("cqtd_ros1", "payload_monitor_node", "payload_monitor_node",
                                 node_ns)
    try:
        wait_for(lambda: status.last is not None and status.last.level == SafetyStatus.OK, 15.0,
                 "an OK verdict with every node beating")
        robots.beats[1][2] = False                       # go1_b's tracker dies
        t_off = time.monotonic()
        wait_for(lambda: status.last.level == SafetyStatus.STOP, 3.0, "STOP on a silent node")
        assert 0.9 < time.monotonic() - t_off < 2.0       # liveness timeout 1 s here
        assert status.last.latched
        assert any(root + "/go1_b/tracker" in r and "silent" in r for r in status.last.reasons)
        robots.beats[1][1:] = ["second", True]           # respawned: a new instance beats
        wait_for(lambda: any("restarted" in r for r in status.last.reasons), 3.0,
                 "the restart named")
        clear = rospy.ServiceProxy(node_ns + "/clear_stop", Trigger)
        clear.wait_for_service(5.0)
        wait_for(lambda: clear().success, 3.0, "clear_stop once the node beats again")
        wait_for(lambda: status.last.level == SafetyStatus.OK, 2.0, "OK after clear_stop")
    finally:
        ros_master.stop_node(proc)
        robots.close()


def test_a_restarted_monitor_starts_latched(ros_master):
    root = "/t_monitor_respawn"
    node_ns = root + "/team"
    set_private_params(node_ns + "/payload_monitor_node", monitor_params())
    status = Recorder(node_ns + "/safety", SafetyStatus)
    robots = Robots(root)
    proc = ros_master.start_node("cqtd_ros1", "payload_monitor_node", "payload_monitor_node",
                                 node_ns)
    try:
        wait_for(lambda: status.last is not None and status.last.level == SafetyStatus.OK, 15.0,
                 "an OK verdict")
        proc.kill()                                      # SIGKILL: no shutdown hook runs
        proc.wait()
        t_dead = time.monotonic()
        proc = ros_master.start_node("cqtd_ros1", "payload_monitor_node",
                                     "payload_monitor_node", node_ns)
        wait_for(lambda: status.since(t_dead), 15.0, "a verdict from the new monitor")
        first = status.since(t_dead)[0]
        assert first.level == SafetyStatus.STOP and first.latched
        assert any("payload_monitor restarted" in r for r in first.reasons), first.reasons
        clear = rospy.ServiceProxy(node_ns + "/clear_stop", Trigger)
        clear.wait_for_service(5.0)
        wait_for(lambda: clear().success, 5.0, "clear_stop on the new monitor")
        wait_for(lambda: status.last.level == SafetyStatus.OK, 2.0, "OK after clear_stop")
    finally:
        ros_master.stop_node(proc)
        robots.close()
