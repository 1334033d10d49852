"""cqtd_ros1.node, the plumbing both packages' nodes share: /diagnostics, zero on shutdown,
namespace names, the repository root. Live: a real roscore, a real node process
(tests/fixtures/plumbing_node.py) stopped by SIGTERM, SIGINT or its own exit."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ros_harness import Recorder, wait_for

from repo_paths import FIXTURES, ROOT  # noqa: E402

FIXTURE = FIXTURES / "plumbing_node.py"


def _start(master, ns: str, name: str = "plumbing", exit_after: float = 0.0):
    args = [sys.executable, str(FIXTURE), "__name:=" + name, "__ns:=" + ns]
    if exit_after:
        args.append("_exit_after:=%s" % exit_after)
    log = open(os.path.join(master.log_dir, "%s_%s.log" % (ns.strip("/").replace("/", "_"),
                                                          name)), "w")
    proc = subprocess.Popen(args, env=master.env, stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True)
    master.nodes.append(proc)      # stopped at the session's end if a test fails early
    return proc


def _diag_of(rec, node: str):
    for _t, arr in reversed(rec.msgs):
        for st in arr.status:
            if st.name == node:
                return st
    return None


def _driving_then_zero(cmd, enable, t_signal):
    """After the signal: zero commands (the last message is zero) and the deadman false."""
    after = cmd.since(t_signal)
    assert after, "no cmd_vel after the signal"
    zeros = [m for m in after if m.linear.x == 0.0 and m.linear.y == 0.0 and m.angular.z == 0.0]
    assert len(zeros) >= 3, "expected 3 zero commands after the signal, got %d" % len(zeros)
    assert cmd.last.linear.x == 0.0
    assert enable.last is not None and enable.last.data is False
    assert sum(1 for m in enable.since(t_signal) if m.data is False) >= 3


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_zero_on_shutdown_reaches_a_subscriber_when_the_node_is_signalled(ros_master, sig):
    from geometry_msgs.msg import Twist
    from std_msgs.msg import Bool

    ns = "/zs_%s" % sig.name.lower()
    cmd = Recorder(ns + "/cmd_vel", Twist)
    enable = Recorder(ns + "/enable", Bool)
    proc = _start(ros_master, ns)
    wait_for(lambda: any(m.linear.x == 0.3 for _t, m in cmd.msgs), 20.0, "the node driving")
    wait_for(lambda: cmd.sub.get_num_connections() > 0 and enable.sub.get_num_connections() > 0,
             5.0, "connections")
    t_signal = time.monotonic()
    os.kill(proc.pid, sig)
    assert proc.wait(10.0) is not None
    time.sleep(0.2)           # the last messages in flight
    _driving_then_zero(cmd, enable, t_signal)
    # nothing but zero once the zeros began: the node's loop was stopped first
    after = cmd.since(t_signal)
    first_zero = next(i for i, m in enumerate(after) if m.linear.x == 0.0)
    assert all(m.linear.x == 0.0 for m in after[first_zero:])


def test_zero_on_shutdown_when_the_node_exits_on_its_own(ros_master):
    """No signal: main returns, the interpreter exits, rospy's atexit hook shuts the node down
    and ZeroOnShutdown runs."""
    from geometry_msgs.msg import Twist
    from std_msgs.msg import Bool

    ns = "/zs_exit"
    cmd = Recorder(ns + "/cmd_vel", Twist)
    enable = Recorder(ns + "/enable", Bool)
    proc = _start(ros_master, ns, exit_after=4.0)
    wait_for(lambda: any(m.linear.x == 0.3 for _t, m in cmd.msgs), 20.0, "the node driving")
    t_drive = time.monotonic()
    assert proc.wait(15.0) == 0
    time.sleep(0.2)
    assert any(m.linear.x == 0.3 for m in cmd.since(t_drive - 1.0))
    _driving_then_zero(cmd, enable, t_drive)


def test_diagnostics_and_names_from_a_pushed_down_namespace(ros_master):
    """A node in /t1/team: robots resolve beside it (/t1/go1_a), absolute names stay (without
    the trailing '/'), frames carry no leading '/'; one status named after the node, hardware_id
    its namespace, message rates and the report's values."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

    rec = Recorder("/diagnostics", DiagnosticArray)
    proc = _start(ros_master, "/t1/team")
    wait_for(lambda: _diag_of(rec, "/t1/team/plumbing") is not None, 20.0, "diagnostics")
    wait_for(lambda: len([1 for _t, a in rec.msgs for s in a.status
                          if s.name == "/t1/team/plumbing"]) >= 3, 10.0, "three reports")
    ros_master.stop_node(proc)
    st = _diag_of(rec, "/t1/team/plumbing")
    values = {kv.key: kv.value for kv in st.values}
    assert st.level == DiagnosticStatus.OK and st.message == "driving"
    assert st.hardware_id == "t1/team"
    assert values["robot_namespace go1_a"] == "/t1/go1_a"
    assert values["robot_namespace /abs/go1_b/"] == "/abs/go1_b"
    assert values["parent_namespace"] == "/t1/"
    assert values["namespace_robot"] == "team"
    assert values["namespace_frame odom"] == "t1/team/odom"
    assert values["namespace_frame configured"] == "map"
    assert Path(values["repo_root"]) == ROOT
    # the timer's 20 Hz ticks, as a rate over the 1 s period; the rate key comes first
    assert st.values[0].key == "rate cmd_vel (Hz)"
    assert 15.0 <= float(values["rate cmd_vel (Hz)"]) <= 25.0
    stamps = [a.header.stamp.to_sec() for _t, a in rec.msgs
              if any(s.name == "/t1/team/plumbing" for s in a.status)]
    gaps = [b - a for a, b in zip(stamps, stamps[1:])]
    assert all(0.8 <= g <= 1.3 for g in gaps), gaps           # 1 Hz


def test_diagnostics_report_forms(ros_master):
    """In this process: a node's own status (or a list) goes out as is, None skips the period,
    counts are running totals; anything else is a TypeError naming the forms."""
    import rospy
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

    from cqtd_ros1.node import Diagnostics

    rec = Recorder("/diagnostics", DiagnosticArray)
    own = DiagnosticStatus(name="own status", level=DiagnosticStatus.WARN, message="mine")
    reports = {"value": own}
    diag = Diagnostics(lambda: reports["value"], period=None)
    wait_for(lambda: diag._pub.get_num_connections() > 0, 5.0, "connection to /diagnostics")
    diag.publish()
    wait_for(lambda: _diag_of(rec, "own status") is not None, 5.0, "own status")
    assert _diag_of(rec, "own status").message == "mine"

    reports["value"] = [DiagnosticStatus(name="a"), DiagnosticStatus(name="b")]
    diag.publish()
    wait_for(lambda: _diag_of(rec, "b") is not None, 5.0, "a list")
    assert [s.name for s in rec.last.status] == ["a", "b"]

    n = len(rec.msgs)
    reports["value"] = None
    diag.publish()
    time.sleep(0.3)
    assert len(rec.msgs) == n

    diag.count("dropped x")
    diag.count("dropped x")
    reports["value"] = (DiagnosticStatus.ERROR, "broken", {"k": "v"})
    diag.publish()
    wait_for(lambda: rec.last.status[0].message == "broken", 5.0, "a tuple report")
    st = rec.last.status[0]
    assert st.name == rospy.get_name() and st.level == DiagnosticStatus.ERROR
    assert [(kv.key, kv.value) for kv in st.values] == [("count dropped x", "2"), ("k", "v")]

    reports["value"] = ["not a status"]
    with pytest.raises(TypeError, match="DiagnosticStatus"):
        diag.publish()
    with pytest.raises(ValueError, match="period"):
        Diagnostics(lambda: None, period=0.0)


def test_bad_arguments_are_clear_errors(ros_master):
    import rospy
    from geometry_msgs.msg import Twist

    from cqtd_ros1.node import ZeroOnShutdown, robot_namespace

    with pytest.raises(ValueError, match="empty"):
        robot_namespace("/")
    with pytest.raises(TypeError, match="rospy.Publisher"):
        ZeroOnShutdown(["cmd_vel"])
    pub = rospy.Publisher("/plumbing_test/cmd_vel", Twist, queue_size=1)
    with pytest.raises(ValueError, match="repeats"):
        ZeroOnShutdown([pub], repeats=0)


def test_a_node_given_a_deprecated_key_runs_and_logs_the_new_name(ros_master):
    """team_teleop_node with ``pose_timeout`` (renamed ``pose_stale_s``): it starts, reads the
    value and warns on /rosout naming the node and both keys."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rosgraph_msgs.msg import Log

    log = Recorder("/rosout", Log)
    diag = Recorder("/diagnostics", DiagnosticArray)
    proc = ros_master.start_node("cqtd_ros1", "team_teleop_node", "team_teleop", ns="/dk_team",
                                 params={"pose_timeout": 0.7})
    wait_for(lambda: _diag_of(diag, "/dk_team/team_teleop") is not None, 20.0,
             "team_teleop diagnostics")
    warned = [m for _t, m in log.msgs if m.name == "/dk_team/team_teleop"
              and m.level == Log.WARN and "pose_timeout" in m.msg]
    ros_master.stop_node(proc)
    assert warned, "no deprecation warning on /rosout"
    # the key was accepted (an unknown key stops the node at start-up) and named
    assert "renamed 'pose_stale_s'" in warned[0].msg and "/dk_team/team_teleop" in warned[0].msg


def test_an_action_servers_status_timer_ends_quietly_once_rospy_shuts_down(ros_master,
                                                                         monkeypatch):
    """actionlib's status timer publishing to a topic rospy has closed: quiet while rospy shuts
    down (quiet_action_server), an error otherwise; without the wrapper it raises then too."""
    import actionlib
    import rospy

    from cqtd_ros1.msg import TransportAction
    from cqtd_ros1.node import quiet_action_server

    quiet = quiet_action_server(actionlib.SimpleActionServer(
        "/t_plumbing_quiet/transport", TransportAction, auto_start=False))
    plain = actionlib.SimpleActionServer("/t_plumbing_plain/transport", TransportAction,
                                         auto_start=False)
    for server in (quiet, plain):
        server.start()
        server.action_server.status_timer.shutdown()    # the ticks are called here instead
        server.action_server.status_pub.impl.close()    # closed under it, as at shutdown
    with pytest.raises(rospy.ROSException, match="closed topic"):
        quiet.action_server.publish_status_async(None)  # not shutting down: a real error
    monkeypatch.setattr(rospy.core, "is_shutdown_requested", lambda: True)
    quiet.action_server.publish_status_async(None)      # shutting down: quiet
    with pytest.raises(rospy.ROSException, match="closed topic"):
        plain.action_server.publish_status_async(None)
    with pytest.raises(ValueError, match="before start"):
        quiet_action_server(plain)
