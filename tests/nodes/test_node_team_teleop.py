"""team_teleop_node against a real roscore: the payload twist becomes both robots' rigid commands
and deadman heartbeats while the operator's heartbeat lives; zero and release on timeout and
on shutdown."""

import math
import threading
import time

import rospy
import yaml
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from std_msgs.msg import Bool

from cqtd_ros1.conversions import make_twist, quaternion_from_yaw, twist_tuple
from ros_harness import Recorder, set_private_params, wait_for
from repo_paths import ROOT

TELEOP_YAML = ROOT / "catkin_ws" / "src" / "cqtd_ros1" / "config" / "teleop.yaml"
ROBOTS = ("go1_a", "go1_b")
ZERO = (0.0, 0.0, 0.0)




class Operator:
    """Both robots' fused poses (side-by-side, payload yaw 0) and the operator's input, 20 Hz."""

    def __init__(self, root):
        self.twist = None
        self.enable = None
        self.poses = [(0.0, 0.0, 0.5 * math.pi), (1.2, 0.0, 0.5 * math.pi)]
        self.odom = [rospy.Publisher("%s/%s/odometry/filtered" % (root, r), Odometry,
                                     queue_size=5) for r in ROBOTS]
        self.cmd = rospy.Publisher(root + "/team/teleop/cmd_vel", Twist, queue_size=5)
        self.en = rospy.Publisher(root + "/team/teleop/enable", Bool, queue_size=5)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.is_set():
            for pub, p in zip(self.odom, self.poses):
                o = Odometry()
                o.header.stamp = rospy.Time.now()
                o.header.frame_id = "map"
                o.pose.pose.position.x, o.pose.pose.position.y = p[:2]
                o.pose.pose.orientation = quaternion_from_yaw(p[2])
                pub.publish(o)
            if self.twist is not None:
                self.cmd.publish(make_twist(self.twist))
            if self.enable is not None:
                self.en.publish(Bool(self.enable))
            time.sleep(0.05)

    def close(self):
        self._stop.set()
        self._thread.join(2.0)


def close_to(msg, v, tol=1e-9):
    return msg is not None and all(abs(a - b) < tol for a, b in zip(twist_tuple(msg), v))


def test_team_teleop_drives_both_robots_rigidly(ros_master):
    root = "/t_team_teleop"
    node_ns = root + "/team"
    set_private_params(node_ns + "/team_teleop_node",
                       yaml.safe_load(TELEOP_YAML.read_text())["team_teleop"])
    cmds = [Recorder("%s/%s/cmd_vel/teleop" % (root, r), Twist) for r in ROBOTS]
    enables = [Recorder("%s/%s/teleop/enable" % (root, r), Bool) for r in ROBOTS]
    op = Operator(root)
    proc = ros_master.start_node("cqtd_ros1", "team_teleop_node", "team_teleop_node", node_ns)
    try:
        # commands without the heartbeat: nothing is sent
        op.twist = (0.2, 0.0, 0.0)
        wait_for(lambda: cmds[0].sub.get_num_connections() > 0, 15.0, "the node's publishers")
        t0 = time.monotonic()
        wait_for(lambda: time.monotonic() - t0 > 0.5, 1.0, "half a second")
        assert not cmds[0].msgs and not enables[0].msgs

        op.enable = True
        for c in cmds:   # side-by-side facing the normal: forward along the normal is forward
            wait_for(lambda: close_to(c.last, (0.2, 0.0, 0.0)), 3.0, "forward for both")
        # the heartbeats travel on their own topics: await them rather than assume their order
        wait_for(lambda: all(e.last is not None and e.last.data for e in enables), 3.0,
                 "both robots' enable heartbeats")
        # turning about the centre: robot 1 backs up, robot 2 walks forward, both turn
        op.twist = (0.0, 0.0, 0.2)
        wait_for(lambda: close_to(cmds[0].last, (-0.12, 0.0, 0.2)), 2.0, "robot 1 turning")
        wait_for(lambda: close_to(cmds[1].last, (0.12, 0.0, 0.2)), 2.0, "robot 2 turning")
        # over the limits: one common factor (v_x 0.5 binds robot 2), still rigid
        op.twist = (0.5, 0.0, 0.5)
        k = 0.5 / (0.5 + 0.5 * 0.6)
        wait_for(lambda: close_to(cmds[1].last, (0.5, 0.0, 0.5 * k)), 2.0, "scaled for robot 2")
        wait_for(lambda: close_to(cmds[0].last, (k * (0.5 - 0.3), 0.0, 0.5 * k), 1e-6), 2.0,
                 "the same factor for robot 1")

        # the operator's heartbeat stops: zero and release, then silence
        op.enable = None
        for c, e in zip(cmds, enables):
            wait_for(lambda: e.last is not None and not e.last.data, 2.0, "deadman released")
            wait_for(lambda: twist_tuple(c.last) == ZERO, 1.0, "zero with the release")
        t1 = time.monotonic()
        wait_for(lambda: time.monotonic() - t1 > 0.4, 1.0, "0.4 s")
        assert len(cmds[0].since(t1 + 0.1)) == 0

        # held again, then the node shuts down: zero and release
        op.enable = True
        wait_for(lambda: enables[0].last.data and not close_to(cmds[0].last, ZERO), 2.0,
                 "driving again")
        ros_master.stop_node(proc)
        for c, e in zip(cmds, enables):
            wait_for(lambda: twist_tuple(c.last) == ZERO and not e.last.data, 2.0,
                     "zero and release on shutdown")
    finally:
        ros_master.stop_node(proc)
        op.close()
