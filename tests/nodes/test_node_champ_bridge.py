"""champ_bridge_node against a real roscore: forwards and ramps, watchdog, champ_ok, NaN, stamp
jumps, shutdown."""

import math
import re
import threading
import time

import pytest
import rospy
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Imu
from std_msgs.msg import Bool

from ros_harness import Recorder, wait_for
from repo_paths import ROOT

CONFIG = (ROOT / "catkin_ws" / "src" / "go1_champ_bridge"
          / "config" / "bridge.yaml")


def start_bridge(ros_master, ns, **overrides):
    """The node with config/bridge.yaml (plus overrides) as its private params."""
    params = yaml.safe_load(CONFIG.read_text())
    params.update(overrides)
    rospy.set_param(ns + "/champ_bridge_node", params)
    return ros_master.start_node("go1_champ_bridge", "champ_bridge_node", "champ_bridge_node", ns)


class RatePublisher:
    """Publishes ``make()`` on a topic at ``rate`` Hz in a thread until ``stop()``."""

    def __init__(self, topic, msg_type, make, rate=50.0):
        self.pub = rospy.Publisher(topic, msg_type, queue_size=10)
        self.make = make
        self.period = 1.0 / rate
        self.running = True
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while self.running:
            self.pub.publish(self.make())
            time.sleep(self.period)

    def stop(self):
        self.running = False
        self.thread.join()


def twist(vx=0.0, vy=0.0, wz=0.0):
    t = Twist()
    t.linear.x, t.linear.y, t.angular.z = vx, vy, wz
    return t


def stamped(msg_type, **fields):
    def make():
        m = msg_type()
        m.header.stamp = rospy.Time.now()
        for k, v in fields.items():
            setattr(m, k, v)
        return m
    return make


def test_forwards_ramps_and_zeroes_when_commands_stop(ros_master):
    ns = "/t_bridge_ramp/go1_a"
    rec = Recorder(ns + "/cmd_vel", Twist)
    node = start_bridge(ros_master, ns)
    try:
        wait_for(lambda: rec.last is not None, 15.0, "cmd_vel from the bridge")
        assert rec.last.linear.x == 0.0                      # no command: zero
        cmd = RatePublisher(ns + "/cmd_vel/mux", Twist, lambda: twist(0.4, 0.0, 0.2))
        wait_for(lambda: abs(rec.last.linear.x - 0.4) < 1e-9, 5.0, "cmd_vel reaching 0.4 m/s")
        moving = [(t, m.linear.x) for t, m in rec.msgs if m.linear.x > 0.0]
        t_first = moving[0][0]
        t_full = next(t for t, v in moving if abs(v - 0.4) < 1e-9)
        # a_x_max = 1 m/s^2: 0.4 m/s takes 0.4 s (no step straight to the command)
        assert t_full - t_first > 0.3
        assert any(0.1 < v < 0.3 for _, v in moving)
        assert abs(rec.last.angular.z - 0.2) < 1e-9
        cmd.stop()
        t_stop = time.monotonic()
        wait_for(lambda: rec.last.linear.x == 0.0 and rec.last.angular.z == 0.0, 3.0,
                 "zero cmd_vel after cmd_vel/mux stops")
        zero_at = next(t for t, m in rec.msgs if t > t_stop and m.linear.x == 0.0)
        assert zero_at - t_stop < 0.5 + 0.25             # 2 x command_timeout, plus margin
    finally:
        ros_master.stop_node(node)


def test_nan_commands_are_ignored(ros_master):
    ns = "/t_bridge_nan/go1_a"
    rec = Recorder(ns + "/cmd_vel", Twist)
    node = start_bridge(ros_master, ns)
    try:
        wait_for(lambda: rec.last is not None, 15.0, "cmd_vel from the bridge")
        good = RatePublisher(ns + "/cmd_vel/mux", Twist, lambda: twist(0.2))
        wait_for(lambda: abs(rec.last.linear.x - 0.2) < 1e-9, 5.0, "cmd_vel at 0.2 m/s")
        good.stop()
        bad = RatePublisher(ns + "/cmd_vel/mux", Twist, lambda: twist(float("nan"), 0.1))
        t_bad = time.monotonic()
        # NaN commands do not refresh the watchdog: the output goes to zero, never to NaN
        wait_for(lambda: rec.last.linear.x == 0.0, 3.0, "zero despite NaN commands")
        time.sleep(0.3)
        bad.stop()
        after = rec.since(t_bad)
        assert all(math.isfinite(m.linear.x) and math.isfinite(m.linear.y) for m in after)
        assert all(m.linear.y == 0.0 for m in after)
    finally:
        ros_master.stop_node(node)


def test_champ_ok_relays_and_goes_false_when_odom_stops(ros_master):
    ns = "/t_bridge_ok/go1_a"
    ok = Recorder(ns + "/champ_ok", Bool)
    relayed = Recorder(ns + "/sensors/odom", Odometry)
    relayed_imu = Recorder(ns + "/sensors/imu", Imu)
    node = start_bridge(ros_master, ns)
    try:
        wait_for(lambda: ok.last is not None, 15.0, "champ_ok")
        assert ok.last.data is False                         # nothing from CHAMP yet
        odom = RatePublisher(ns + "/odom/raw", Odometry, stamped(Odometry, child_frame_id="b"))
        imu = RatePublisher(ns + "/imu/data", Imu, stamped(Imu))
        wait_for(lambda: ok.last.data is True, 5.0, "champ_ok true")
        wait_for(lambda: relayed.last is not None and relayed_imu.last is not None, 5.0,
                 "relayed odometry and IMU")
        assert relayed.last.child_frame_id == "b"
        # a NaN message and an old stamp are dropped, not relayed
        pub = rospy.Publisher(ns + "/odom/raw", Odometry, queue_size=10)
        wait_for(lambda: pub.get_num_connections() > 0, 5.0, "connection")
        bad = Odometry()
        bad.header.stamp = rospy.Time.now()
        bad.pose.pose.position.x = float("nan")
        bad.child_frame_id = "nan"
        old = Odometry()
        old.header.stamp = rospy.Time.now() - rospy.Duration(5.0)
        old.child_frame_id = "old"
        pub.publish(bad)
        pub.publish(old)
        time.sleep(0.3)
        odom.stop()
        t_stop = time.monotonic()
        wait_for(lambda: ok.last.data is False, 3.0, "champ_ok false after odom/raw stops")
        false_at = next(t for t, m in ok.msgs if t > t_stop and m.data is False)
        assert 0.3 < false_at - t_stop < 0.5 + 0.3
        assert not any(m.child_frame_id in ("nan", "old") for _, m in relayed.msgs)
        imu.stop()
    finally:
        ros_master.stop_node(node)


def test_zero_on_shutdown(ros_master):
    ns = "/t_bridge_shutdown/go1_a"
    rec = Recorder(ns + "/cmd_vel", Twist)
    node = start_bridge(ros_master, ns)
    cmd = None
    try:
        wait_for(lambda: rec.last is not None, 15.0, "cmd_vel from the bridge")
        cmd = RatePublisher(ns + "/cmd_vel/mux", Twist, lambda: twist(0.3, 0.0, 0.0))
        wait_for(lambda: abs(rec.last.linear.x - 0.3) < 1e-9, 5.0, "cmd_vel at 0.3 m/s")
    finally:
        ros_master.stop_node(node)
        if cmd is not None:
            cmd.stop()
    time.sleep(0.2)
    assert rec.last.linear.x == 0.0 and rec.last.angular.z == 0.0


@pytest.mark.parametrize("bad", [{"command_timeout": -1.0}, {"no_such_key": 1}])
def test_bad_params_stop_the_node(ros_master, bad):
    ns = "/t_bridge_badparam_%s/go1_a" % list(bad)[0]
    node = start_bridge(ros_master, ns, **bad)
    try:
        node.wait(20.0)
        assert node.returncode != 0
    finally:
        ros_master.stop_node(node)


def test_one_stamp_jump_is_dropped_and_named_and_the_stream_keeps_flowing(ros_master):
    # SPEC 9, any clock may jump: one odom/raw message stamped 10 s ahead must cost that one
    # message, not the 10 s of real ones behind it (nor a false "CHAMP silent")
    ns = "/t_bridge_jump/go1_a"
    name = ns + "/champ_bridge_node"
    ok = Recorder(ns + "/champ_ok", Bool)
    relayed = Recorder(ns + "/sensors/odom", Odometry)
    diag = Recorder("/diagnostics", DiagnosticArray)
    node = start_bridge(ros_master, ns)
    count = [0]

    def numbered():
        m = stamped(Odometry)()
        m.child_frame_id = "real %d" % count[0]
        count[0] += 1
        return m

    odom = imu = None
    try:
        wait_for(lambda: ok.last is not None, 15.0, "champ_ok")
        odom = RatePublisher(ns + "/odom/raw", Odometry, numbered)
        imu = RatePublisher(ns + "/imu/data", Imu, stamped(Imu))
        wait_for(lambda: ok.last.data is True, 5.0, "champ_ok true")
        t_ok = time.monotonic()
        jumper = rospy.Publisher(ns + "/odom/raw", Odometry, queue_size=1)
        wait_for(lambda: jumper.get_num_connections() > 0, 5.0, "connection")
        n_before = count[0]
        jump = Odometry()
        jump.header.stamp = rospy.Time.now() + rospy.Duration(10.0)
        jump.child_frame_id = "jump"
        jumper.publish(jump)
        wait_for(lambda: count[0] >= n_before + 50, 5.0, "1 s more of odom/raw")
        n_after = count[0]
        wait_for(lambda: "real %d" % (n_after - 1) in
                 {m.child_frame_id for _, m in relayed.msgs}, 2.0, "the relay catching up")
        frames = [m.child_frame_id for _, m in relayed.msgs]
        assert "jump" not in frames
        # every real message around the jump was relayed: no gap
        assert {"real %d" % k for k in range(n_before, n_after)} <= set(frames)
        stamps = [m.header.stamp.to_sec() for _, m in relayed.msgs
                  if int(m.child_frame_id.split()[1]) >= n_before - 5]
        assert max(b - a for a, b in zip(stamps, stamps[1:])) < 0.1
        assert all(m.data for m in ok.since(t_ok))          # champ_ok never turned false

        def jump_status():
            for s in (s for _, arr in diag.msgs for s in arr.status if s.name == name):
                if any(kv.key == "count dropped odom/raw (stamp jump)" for kv in s.values):
                    return s
            return None

        wait_for(lambda: jump_status() is not None, 5.0, "diagnostics counting the stamp jump")
        s = jump_status()
        counts = {kv.key: kv.value for kv in s.values}
        assert counts["count dropped odom/raw (stamp jump)"] == "1"
        assert "count dropped odom/raw (out of order)" not in counts
        assert s.level == s.WARN
        assert re.fullmatch(r"odom/raw stamp (9\.99|10\.00) s ahead of the receive time: "
                            r"dropped \(clock jump\?\)", s.message), s.message
    finally:
        for pub in (odom, imu):
            if pub is not None:
                pub.stop()
        ros_master.stop_node(node)
