"""cmd_mux_node against a real roscore: deadman-gated teleop over auto, hand-back, STOP and stale
/team/safety -> zero, SLOW scaling, NaN commands ignored, zero on shutdown."""

import math
import threading
import time

import rospy
import yaml
from geometry_msgs.msg import Twist
from std_msgs.msg import Bool, String

from cqtd_ros1.conversions import make_twist, twist_tuple
from cqtd_ros1.msg import SafetyStatus
from ros_harness import Recorder, set_private_params, wait_for
from repo_paths import ROOT

MUX_YAML = ROOT / "catkin_ws" / "src" / "cqtd_ros1" / "config" / "mux.yaml"
AUTO = (0.3, 0.05, 0.1)
TELEOP = (-0.2, 0.1, -0.05)
ZERO = (0.0, 0.0, 0.0)




class Inputs:
    """The mux's upstream at 20 Hz: safety verdict, auto and teleop commands, deadman heartbeat.

    Each is sent while its attribute is not None (``auto``/``teleop`` a twist tuple,
    ``enable`` a bool, ``safety`` a level)."""

    def __init__(self, root, ns):
        self.safety = SafetyStatus.OK
        self.auto = AUTO
        self.teleop = None
        self.enable = None
        self.pubs = {
            "safety": rospy.Publisher(root + "/team/safety", SafetyStatus, queue_size=5),
            "auto": rospy.Publisher(ns + "/cmd_vel/auto", Twist, queue_size=5),
            "teleop": rospy.Publisher(ns + "/cmd_vel/teleop", Twist, queue_size=5),
            "enable": rospy.Publisher(ns + "/teleop/enable", Bool, queue_size=5)}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.is_set():
            if self.safety is not None:
                s = SafetyStatus()
                s.header.stamp = rospy.Time.now()
                s.level = self.safety
                self.pubs["safety"].publish(s)
            for name in ("auto", "teleop"):
                v = getattr(self, name)
                if v is not None:
                    self.pubs[name].publish(make_twist(v))
            if self.enable is not None:
                self.pubs["enable"].publish(Bool(self.enable))
            time.sleep(0.05)

    def close(self):
        self._stop.set()
        self._thread.join(2.0)


class Mux:
    """One cmd_mux_node in its own namespace, with recorders on its outputs."""

    def __init__(self, ros_master, case):
        self.root = "/t_mux_" + case
        self.ns = self.root + "/go1_a"
        set_private_params(self.ns + "/cmd_mux_node", yaml.safe_load(MUX_YAML.read_text()))
        self.out = Recorder(self.ns + "/cmd_vel/mux", Twist)
        self.active = Recorder(self.ns + "/mux/active", String)
        self.inputs = Inputs(self.root, self.ns)
        self.master = ros_master
        self.proc = ros_master.start_node("cqtd_ros1", "cmd_mux_node", "cmd_mux_node", self.ns,
                                          remaps={"/team/safety": self.root + "/team/safety"})

    def output(self):
        return twist_tuple(self.out.last) if self.out.last is not None else None

    def wait_output(self, v, timeout, what):
        wait_for(lambda: self.output() is not None and all(
            abs(a - b) < 1e-9 for a, b in zip(self.output(), v)), timeout, what)

    def wait_active(self, source, timeout=2.0):
        wait_for(lambda: self.active.last is not None and self.active.last.data == source,
                 timeout, "mux/active == %r" % source)

    def close(self):
        self.master.stop_node(self.proc)
        self.inputs.close()


def test_deadman_gates_teleop_and_hands_back_to_auto(ros_master):
    mux = Mux(ros_master, "deadman")
    try:
        mux.wait_output(AUTO, 15.0, "auto forwarded")
        mux.wait_active("auto")
        # teleop without its deadman heartbeat is ignored
        mux.inputs.teleop = TELEOP
        t0 = time.monotonic()
        wait_for(lambda: time.monotonic() - t0 > 0.5, 1.0, "half a second")
        outs = [twist_tuple(m) for m in mux.out.since(t0)]
        assert AUTO in outs and TELEOP not in outs
        # with the deadman held, teleop overrides auto
        mux.inputs.enable = True
        mux.wait_output(TELEOP, 2.0, "teleop forwarded")
        mux.wait_active("teleop")
        # the operator lets go (no more heartbeat): back to auto
        mux.inputs.enable = None
        mux.wait_output(AUTO, 2.0, "auto again after the heartbeat stops")
        mux.wait_active("auto")
        # enable false releases at once too
        mux.inputs.enable = True
        mux.wait_active("teleop")
        mux.inputs.enable = False
        mux.wait_active("auto")
    finally:
        mux.close()


def test_stop_and_stale_safety_give_zero(ros_master):
    mux = Mux(ros_master, "safety")
    try:
        mux.wait_output(AUTO, 15.0, "auto forwarded")
        mux.inputs.safety = SafetyStatus.STOP
        t0 = time.monotonic()
        mux.wait_output(ZERO, 2.0, "zero on STOP")
        assert time.monotonic() - t0 < 0.3
        mux.wait_active("stop")
        mux.inputs.safety = SafetyStatus.OK
        mux.wait_output(AUTO, 2.0, "auto after OK")
        mux.inputs.safety = SafetyStatus.SLOW
        mux.wait_output(tuple(0.5 * v for v in AUTO), 2.0, "auto scaled by 0.5 under SLOW")
        mux.inputs.safety = None        # /team/safety goes silent
        t0 = time.monotonic()
        mux.wait_output(ZERO, 2.0, "zero on stale safety")
        assert time.monotonic() - t0 < 0.3 + 0.3
        mux.wait_active("stop")
    finally:
        mux.close()


def test_nan_commands_ignored_and_zero_on_shutdown(ros_master):
    mux = Mux(ros_master, "nan")
    try:
        mux.wait_output(AUTO, 15.0, "auto forwarded")
        mux.inputs.auto = (float("nan"), 0.0, 0.0)
        t0 = time.monotonic()
        mux.wait_output(ZERO, 2.0, "zero once the last good auto command is stale")
        mux.wait_active("idle")
        outs = [twist_tuple(m) for m in mux.out.since(t0)]
        assert outs and all(all(math.isfinite(v) for v in o) for o in outs)
        assert all(o in (AUTO, ZERO) for o in outs)
        mux.inputs.auto = AUTO
        mux.wait_output(AUTO, 2.0, "auto forwarded again")
        mux.master.stop_node(mux.proc)
        wait_for(lambda: twist_tuple(mux.out.last) == ZERO, 2.0, "zero as the last command")
        wait_for(lambda: mux.active.last.data == "stop", 2.0, "mux/active 'stop' on shutdown")
    finally:
        mux.close()
