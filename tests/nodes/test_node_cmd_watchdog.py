"""cmd_watchdog_node against a real roscore, beside champ_bridge_node and mock_champ_node in one
robot namespace: SIGKILL of the bridge (SPEC 9: CHAMP's input below 0.05 m/s within 0.8 s; the
simulated robot stops), silence while the bridge lives, zero before it, quiet when it returns."""

import math
import time

import rospy
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry

from cqtd_ros1.msg import Heartbeat
from ros_harness import Recorder, wait_for
from test_node_champ_bridge import RatePublisher, twist

from repo_paths import ROOT

CONFIG = ROOT / "catkin_ws" / "src" / "go1_champ_bridge" / "config"
SPEED = 0.5                         # m/s, go1_a's fastest forward speed: the slowest to stop


def start(ros_master, script, yaml_name, ns, name, **overrides):
    """A go1_champ_bridge node with config/<yaml_name> (plus overrides) as its private params."""
    params = yaml.safe_load((CONFIG / yaml_name).read_text())
    params.update(overrides)
    rospy.set_param(ns + "/" + name, params)
    return ros_master.start_node("go1_champ_bridge", script, name, ns)


class CmdVelBySender:
    """cmd_vel as CHAMP sees it, each message with its sender (rospy's connection header)."""

    def __init__(self, topic):
        self.rec = Recorder(topic, Twist)

    def of(self, sender, since=0.0):
        return [(t, m) for t, m in self.rec.msgs
                if t >= since and m._connection_header.get("callerid") == sender]

    def since(self, t):
        return [(rt, m) for rt, m in self.rec.msgs if rt >= t]


class Beats:
    """Heartbeats of some nodes, on the robot's <ns>/heartbeat or on each node's ~heartbeat
    (cqtd_ros1.heartbeat decides which)."""

    def __init__(self, ns, nodes):
        self.recs = [Recorder(topic, Heartbeat)
                     for topic in [ns + "/heartbeat"] + [n + "/heartbeat" for n in nodes]]

    def msgs(self):
        return [pair for rec in self.recs for pair in rec.msgs]


def speed(m):
    return math.hypot(m.linear.x, m.linear.y)


def statuses(diag, name):
    return [s for _, arr in diag.msgs for s in arr.status if s.name == name]


def test_bridge_sigkill_is_held_at_zero_and_a_live_bridge_is_never_fought(ros_master):
    ns = "/t_watchdog_kill/go1_a"
    bridge_name, watchdog_name = ns + "/champ_bridge", ns + "/cmd_watchdog"
    cmd = CmdVelBySender(ns + "/cmd_vel")
    truth = Recorder(ns + "/ground_truth", Odometry)
    beats = Beats(ns, (bridge_name, watchdog_name))
    diag = Recorder("/diagnostics", DiagnosticArray)
    nodes = [start(ros_master, "mock_champ_node", "mock.yaml", ns, "mock_champ"),
             start(ros_master, "cmd_watchdog_node", "watchdog.yaml", ns, "cmd_watchdog")]
    mux = None
    try:
        # no bridge yet: the watchdog holds CHAMP at zero
        wait_for(lambda: len(cmd.of(watchdog_name)) >= 5, 20.0, "the watchdog's zero cmd_vel")
        assert all(speed(m) == 0.0 and m.angular.z == 0.0 for _, m in cmd.of(watchdog_name))

        bridge = start(ros_master, "champ_bridge_node", "bridge.yaml", ns, "champ_bridge")
        nodes.append(bridge)
        mux = RatePublisher(ns + "/cmd_vel/mux", Twist, lambda: twist(SPEED, 0.0, 0.0))
        wait_for(lambda: any(abs(m.linear.x - SPEED) < 1e-9 for _, m in cmd.of(bridge_name)),
                 20.0, "the bridge driving at %.1f m/s" % SPEED)
        wait_for(lambda: truth.last.twist.twist.linear.x > 0.8 * SPEED, 5.0, "the robot walking")

        # the bridge alive: the watchdog publishes nothing, reports "bridge alive", beats
        t_alive = time.monotonic()
        wait_for(lambda: len(cmd.of(bridge_name, t_alive)) >= 75, 10.0, "75 bridge commands")
        wait_for(lambda: any(s.message == "bridge alive" for s in statuses(diag, watchdog_name)),
                 5.0, "the watchdog's 'bridge alive' diagnostics")
        assert cmd.of(watchdog_name, t_alive) == []
        wait_for(lambda: {m.node for _, m in beats.msgs()} >= {bridge_name, watchdog_name}, 5.0,
                 "heartbeats of the bridge and the watchdog")

        bridge.kill()                                          # SIGKILL: no shutdown hook
        t_kill = time.monotonic()
        bridge.wait()
        wait_for(lambda: any(speed(m) == 0.0 for _, m in cmd.of(watchdog_name, t_kill)), 5.0,
                 "the watchdog's zero after the bridge's death")
        after = cmd.since(t_kill)
        first = cmd.of(watchdog_name, t_kill)[0][1]
        assert first.linear.x > SPEED - 0.1                         # ramps from the last command
        below = next(t for t, m in after if speed(m) < 0.05)
        assert below - t_kill < 0.8                                 # SPEC 9
        assert all(speed(m) < 0.05 for t, m in after if t >= below)
        xs = [m.linear.x for _, m in cmd.of(watchdog_name, t_kill)]
        assert all(b <= a + 1e-12 for a, b in zip(xs, xs[1:]))      # only down, never a bounce

        # the simulated robot stops and stays stopped
        # (its legs follow the command with a lag; their speed noise fades out as they stop)
        wait_for(lambda: speed(truth.last.twist.twist) < 0.005, 5.0, "the robot at rest")
        t_rest = time.monotonic()
        wait_for(lambda: len(truth.since(t_rest)) >= 50, 5.0, "1 s of ground truth at rest")
        assert all(speed(m.twist.twist) < 0.01 for m in truth.since(t_rest))
        wait_for(lambda: any(s.message == "bridge silent: holding CHAMP at zero"
                             and s.level == s.ERROR for s in statuses(diag, watchdog_name)),
                 5.0, "the watchdog's 'bridge silent' diagnostics")
        t_dead = time.monotonic()
        wait_for(lambda: any(rt > t_dead and m.node == watchdog_name for rt, m in beats.msgs()),
                 5.0, "the watchdog's heartbeat after the bridge's death")

        # the bridge respawns: the watchdog goes quiet again at once
        t_back = time.monotonic()
        nodes.append(start(ros_master, "champ_bridge_node", "bridge.yaml", ns, "champ_bridge"))
        wait_for(lambda: len(cmd.of(bridge_name, t_back)) >= 30, 20.0, "the new bridge")
        back = cmd.of(bridge_name, t_back)
        assert cmd.of(watchdog_name, back[4][0]) == []
        wait_for(lambda: any(abs(m.linear.x - SPEED) < 1e-9
                             for _, m in cmd.of(bridge_name, t_back)),
                 5.0, "the new bridge driving again")
    finally:
        if mux is not None:
            mux.stop()
        for node in nodes:
            ros_master.stop_node(node)


def test_quiet_beside_a_live_publisher_and_zero_on_shutdown(ros_master):
    # a test publisher stands in for the bridge: the watchdog stays quiet, and its shutdown
    # sends zero (SIGINT, the way roslaunch stops it)
    ns = "/t_watchdog_shutdown/go1_a"
    watchdog_name = ns + "/cmd_watchdog"
    cmd = CmdVelBySender(ns + "/cmd_vel")
    diag = Recorder("/diagnostics", DiagnosticArray)
    fake_bridge = RatePublisher(ns + "/cmd_vel", Twist, lambda: twist(0.3, 0.0, 0.1))
    node = start(ros_master, "cmd_watchdog_node", "watchdog.yaml", ns, "cmd_watchdog")
    try:
        wait_for(lambda: any(s.message == "bridge alive" for s in statuses(diag, watchdog_name)),
                 20.0, "the watchdog hearing the stand-in")
        t0 = time.monotonic()
        wait_for(lambda: len(cmd.since(t0)) >= 50, 10.0, "50 commands from the stand-in")
        assert cmd.of(watchdog_name, t0) == []
    finally:
        t_stop = time.monotonic()
        ros_master.stop_node(node)
        fake_bridge.stop()
    assert node.returncode == 0
    wait_for(lambda: len(cmd.of(watchdog_name, t_stop)) > 0, 2.0, "the watchdog's zero")
    assert all(speed(m) == 0.0 and m.angular.z == 0.0 for _, m in cmd.of(watchdog_name, t_stop))


def test_bad_params_stop_the_node(ros_master):
    ns = "/t_watchdog_badparam/go1_a"
    node = start(ros_master, "cmd_watchdog_node", "watchdog.yaml", ns, "cmd_watchdog",
                 bridge_timeout=-1.0)
    try:
        node.wait(20.0)
        assert node.returncode != 0
    finally:
        ros_master.stop_node(node)
