"""cqtd report on a trial written here with the graph's real message types, in two splits with a
logging gap (what a SIGKILLed and respawned logger leaves), read with rosbags (no ROS)."""

import glob
import json
import os

import rosbag
import rospy
from geometry_msgs.msg import Pose2D, Twist
from std_msgs.msg import Float64, String

from cqtd.calibration import DEFAULT_CALIBRATION_DIR
from cqtd.cli import main as cli_main
from cqtd.trial_report import load_trial, report_folder, report_trial, summarize
from cqtd_ros1.msg import (SafetyStatus, TeamPlan, TeamState, TransportActionGoal,
                           TransportActionResult)


def _calibration():
    return {os.path.basename(p): open(p).read()
            for p in glob.glob(os.path.join(DEFAULT_CALIBRATION_DIR, "*.yaml"))}


def write_trial(folder, active_second=False):
    """0-4 s in split 1, 6-10 s in split 2 (a 2 s gap). Goal at 1 s, a STOP at 3 s (mount
    error), OK at 3.5 s; true mount distance 1.2 + 0.05 at 7 s; go1_b commands 0.6 m/s once
    (over its 0.5 limit); go1_a in teleop 8-9 s; a replan at 6.5 s; SUCCEEDED at 9.5 s."""
    t0 = 1000.0
    splits = [(os.path.join(folder, "t.bag"), 0.0, 4.0),
              (os.path.join(folder, "t.split2.bag"), 6.0, 10.0)]
    for k, (path, a, b) in enumerate(splits):
        with rosbag.Bag(path, "w") as bag:
            steps = int(round((b - a) * 20))
            for i in range(steps + 1):
                t = a + i / 20.0
                st = rospy.Time.from_sec(t0 + t)
                bag.write("/sim/mount_distance", Float64(1.25 if abs(t - 7.0) < 1e-6 else 1.2),
                          st)
                state = TeamState()
                state.payload.x = t * 0.3
                bag.write("/team/state", state, st)
                level = SafetyStatus.STOP if 3.0 <= t < 3.5 else SafetyStatus.OK
                reasons = ["STOP: mount-distance error 0.2 m"] if level else []
                bag.write("/team/safety", SafetyStatus(level=level, reasons=reasons), st)
                for r in ("go1_a", "go1_b"):
                    cmd = Twist()
                    cmd.linear.x = 0.6 if (r == "go1_b" and abs(t - 2.0) < 1e-6) else 0.3
                    bag.write("/%s/cmd_vel" % r, cmd, st)
                    bag.write("/%s/tracker/error" % r, Float64(0.02 + 0.01 * (r == "go1_b")),
                              st)
                    mode = "teleop" if (r == "go1_a" and 8.0 <= t < 9.0) else "auto"
                    bag.write("/%s/mux/active" % r, String(mode), st)
                if abs(t - 1.0) < 1e-6:
                    bag.write("/team/transport/goal", TransportActionGoal(), st)
                if abs(t - 1.5) < 1e-6 or abs(t - 6.5) < 1e-6:
                    plan = TeamPlan(plan_id="p%d" % k, planner="cqtd", planning_time=0.8,
                                    times=[0.0, 1.0], robot1=[Pose2D(), Pose2D(x=1.0)],
                                    robot2=[Pose2D(y=1.2), Pose2D(x=1.0, y=1.2)],
                                    message="replan" if k else "")
                    bag.write("/team/plan", plan, st)
                if abs(t - 9.5) < 1e-6:
                    res = TransportActionResult()
                    res.status.status = 3
                    res.result.success, res.result.message = True, "goal reached"
                    res.result.duration = 8.5
                    bag.write("/team/transport/result", res, st)
    if active_second:
        os.replace(splits[1][0], splits[1][0] + ".active")
    meta = {"trial_id": "t", "started_utc": "20261217T000000Z", "revision": "test",
            "bag": splits[0][0], "calibration": _calibration(),
            "params": {"team": {"team_planner": {"map_file": ""}}},
            "splits": [{"index": 1, "bag": splits[0][0], "cause": "start",
                        "ended_by": "the trial logger restarted", "last_message_s": t0 + 4.0},
                       {"index": 2, "bag": splits[1][0], "cause": "the trial logger restarted",
                        "started_s": t0 + 6.0}],
            "gaps": [{"after_split": 1, "from_s": t0 + 4.0, "to_s": t0 + 6.0,
                      "duration_s": 2.0, "cause": "the trial logger restarted"}]}
    with open(os.path.join(folder, "t.json"), "w") as f:
        json.dump(meta, f)


def test_report_reads_both_splits_and_says_what_happened(tmp_path):
    write_trial(str(tmp_path))
    s = summarize(load_trial(str(tmp_path / "t.bag")))           # from the bag: finds the json
    assert len(s["bags"]) == 2 and s["notes"] == []
    assert s["outcome"]["state"] == "SUCCEEDED" and s["outcome"]["success"]
    assert abs(s["span_s"] - 10.0) < 1e-6
    assert abs(s["mount_error"]["max_m"] - 0.05) < 1e-9
    assert s["mount_error"]["source"].startswith("true")
    assert [e["level"] for e in s["safety_events"]] == ["OK", "STOP", "OK"]
    assert s["stops"] == 1 and s["stops_during_goal"] == 1
    b, a = s["robots"]["go1_b"], s["robots"]["go1_a"]
    assert b["over_limit"] and abs(b["cmd_peak"]["vx"] - 0.6) < 1e-9 and not a["over_limit"]
    assert abs(b["tracking_error_max_m"] - 0.03) < 1e-9
    assert a["teleop_count"] == 1 and abs(a["teleop_takeovers"][0]["from_s"] - 8.0) < 1e-6
    assert len(s["plans"]) == 2 and s["replans"] == 1 and s["plans"][1]["note"] == "replan"
    assert s["splits"] == 2 and s["gaps"][0]["duration_s"] == 2.0
    assert abs(s["gaps"][0]["from_s"] - 4.0) < 1e-6
    assert 19.0 < b["cmd_vel"]["rate_hz"] < 21.0


def test_report_writes_a_self_contained_page_and_json(tmp_path):
    write_trial(str(tmp_path))
    assert cli_main(["report", str(tmp_path / "t.json"), "--out", str(tmp_path / "r")]) == 0
    page = (tmp_path / "r" / "t.report.html").read_text()
    assert page.count("data:image/png;base64,") == 4 and "<script" not in page
    assert "SUCCEEDED" in page and "OVER" in page and "the trial logger restarted" in page
    summary = json.loads((tmp_path / "r" / "t.report.json").read_text())
    assert summary["trial_id"] == "t" and summary["stops"] == 1


def test_a_split_left_active_is_named_and_the_rest_reports(tmp_path):
    write_trial(str(tmp_path), active_second=True)
    _, s = report_trial(str(tmp_path / "t.json"))
    assert len(s["bags"]) == 1 and "still active" in s["notes"][0]
    assert s["outcome"]["state"] == "no result in the bag"


def test_folder_index_lists_every_trial_and_a_broken_one(tmp_path):
    write_trial(str(tmp_path))
    (tmp_path / "broken.json").write_text("{not json")
    index, summaries = report_folder(str(tmp_path))
    text = open(index).read()
    assert len(summaries) == 1 and 't.report.html' in text
    assert "broken.json" in text and "not readable" in text


def test_no_trial_is_a_clear_error(tmp_path, capsys):
    assert cli_main(["report", str(tmp_path / "missing.json")]) == 2
    assert "no trial here" in capsys.readouterr().out
