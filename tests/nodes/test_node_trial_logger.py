"""trial_logger_node against a real roscore and rosbag's real recorder: SIGKILLed mid-trial, its
recorder does not outlive it, the bag reads back, and the next logger of the trial (what
roslaunch's respawn runs) records a new split and the gap; a recorder killed on its own leaves
an active bag that is reindexed, and the trial goes on in the next split."""

import json
import os
import signal
import time

import pytest
import rospy
from diagnostic_msgs.msg import DiagnosticArray
from rosbags.highlevel import AnyReader
from std_msgs.msg import Int32

from cqtd_ros1.trial_log import processes_with, wait_gone
from ros_harness import wait_for

NS, NAME, TOPIC = "/tl", "trial_logger", "/tl_test/counter"


def read_counts(path):
    with AnyReader([__import__("pathlib").Path(path)]) as reader:
        conns = [c for c in reader.connections if c.topic == TOPIC]
        return [reader.deserialize(raw, c.msgtype).data
                for c, _, raw in reader.messages(connections=conns)]


def meta(folder):
    with open(os.path.join(folder, "t.json")) as f:
        return json.load(f)


@pytest.fixture
def publisher():
    pub = rospy.Publisher(TOPIC, Int32, queue_size=50)
    state = {"n": 0}

    def tick(_evt):
        state["n"] += 1
        pub.publish(Int32(state["n"]))

    timer = rospy.Timer(rospy.Duration(0.02), tick)
    yield state
    timer.shutdown()
    pub.unregister()


def test_sigkilled_logger_leaves_no_recorder_and_the_trial_goes_on_in_a_new_split(
        ros_master, tmp_path, publisher):
    folder = str(tmp_path)
    params = {"log_dir": folder, "trial_id": "t", "topics": "[%s]" % TOPIC,
              "chunk_kb": 1}                   # a killed recorder loses at most ~1 s here
    diags = []
    sub = rospy.Subscriber("/diagnostics", DiagnosticArray,
                           lambda m: diags.extend(s for s in m.status
                                                  if s.name == "trial_logger"))
    first_bag = os.path.join(folder, "t.bag")
    logger = ros_master.start_node("cqtd_ros1", "trial_logger_node", NAME, NS, params)
    try:
        wait_for(lambda: os.path.exists(first_bag + ".active")
                 and os.path.getsize(first_bag + ".active") > 4000, 30.0,
                 "split 1 recording")
        recorders = processes_with(first_bag)
        assert len(recorders) == 2, recorders          # the supervisor and rosbag's record
        wait_for(lambda: any(s.message == "recording" for s in diags), 10.0, "OK diagnostic")
        time.sleep(2.0)                                 # ~100 messages at 50 Hz

        # SIGKILL: the logger's shutdown hook never runs
        os.kill(logger.pid, signal.SIGKILL)
        logger.wait(5.0)
        t_kill = rospy.get_time()
        assert wait_gone(recorders, 15.0) == [], "the recorder outlived its logger"
        assert os.path.exists(first_bag) and not os.path.exists(first_bag + ".active")
        counts = read_counts(first_bag)
        assert len(counts) > 50 and counts == sorted(counts)

        # the respawn: the same node again, its ~runtime/ state still on the master
        time.sleep(1.0)
        second_bag = os.path.join(folder, "t.split2.bag")
        logger = ros_master.start_node("cqtd_ros1", "trial_logger_node", NAME, NS, params)
        # > 5000 bytes: past the bag's 4096-byte header, chunks of messages written (a
        # recorder killed before its first chunk leaves a bag with none)
        wait_for(lambda: os.path.exists(second_bag + ".active")
                 and os.path.getsize(second_bag + ".active") > 5000, 30.0, "split 2 recording")
        m = meta(folder)
        assert [s["index"] for s in m["splits"]] == [1, 2]
        first = m["splits"][0]
        assert "restarted" in first["ended_by"] and first["last_message_s"] <= t_kill + 0.5
        (gap,) = m["gaps"]
        assert gap["from_s"] == pytest.approx(first["last_message_s"])
        assert gap["to_s"] > t_kill and gap["duration_s"] > 1.0
        assert "restarted" in gap["cause"]
        wait_for(lambda: any(s.level == 1 and "split 2" in s.message and "gap" in s.message
                             for s in diags), 10.0, "WARN diagnostic naming the gap")

        # the recorder itself SIGKILLed: its bag is left active, reindexed, split 3 goes on
        (record_pid,) = [p for p in processes_with(second_bag)
                         if "trial_log" not in " ".join(open("/proc/%d/cmdline" % p).read()
                                                        .split("\0"))]
        os.kill(record_pid, signal.SIGKILL)
        third_bag = os.path.join(folder, "t.split3.bag")
        wait_for(lambda: os.path.exists(third_bag + ".active"), 30.0, "split 3 recording")
        wait_for(lambda: os.path.exists(second_bag), 10.0, "split 2 reindexed")
        assert not os.path.exists(second_bag + ".active")
        later = read_counts(second_bag)
        assert later and later[0] > counts[-1]
        m = meta(folder)
        assert "recorder exited" in m["gaps"][1]["cause"]
        assert "reindexed" in m["splits"][1]["ended_by"]
        time.sleep(2.0)                                 # split 3 subscribes and records
    finally:
        ros_master.stop_node(logger)
        sub.unregister()
    # a clean stop: the last split is closed and its end written
    last = meta(folder)["splits"][-1]
    assert last["ended_utc"] and "shutdown" in last["ended_by"]
    assert os.path.exists(last["bag"]) and read_counts(last["bag"])
    assert processes_with(last["bag"]) == []
    # `cqtd report` reads the killed trial: every split, both gaps
    from cqtd.trial_report import report_trial

    page, summary = report_trial(os.path.join(folder, "t.json"))
    assert len(summary["bags"]) == 3 and len(summary["gaps"]) == 2 and os.path.exists(page)


def test_a_bad_param_stops_the_logger_at_start_up_naming_it(ros_master, tmp_path):
    """Its params go through TrialLoggerConfig like every node's: a chunk of 0 KiB is refused
    at start-up with the key's name, before anything is recorded."""
    folder = str(tmp_path / "trials")
    proc = ros_master.start_node("cqtd_ros1", "trial_logger_node", "bad_logger", NS,
                                 {"log_dir": folder, "trial_id": "t", "chunk_kb": 0})
    code = proc.wait(timeout=60)
    with open(os.path.join(ros_master.log_dir, "tlbad_logger.log")) as f:
        out = f.read()
    assert code != 0 and "chunk_kb" in out, out[-2000:]
    assert not os.path.exists(os.path.join(folder, "t.json"))
