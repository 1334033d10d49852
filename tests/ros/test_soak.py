"""The soak's measurement pieces (cqtd_ros1.soak): processes found by ancestry and named as
nodes, their memory, leftovers; the report from a mission's row. (The soak itself launches
whole graphs: `make soak`, results/soak.md.)"""

import os
import subprocess
import sys
import time

from cqtd_ros1.soak import alive, descendants, process_name, rss_mb, write_report


def test_descendants_are_found_and_named_like_nodes():
    code = ("import subprocess, sys, time; subprocess.Popen([sys.executable, '-c', "
            "'import time; time.sleep(30)', '__name:=tracker']); time.sleep(30)")
    env = dict(os.environ, ROS_NAMESPACE="/go1_b")
    parent = subprocess.Popen([sys.executable, "-c", code], env=env)
    try:
        deadline = time.time() + 10
        kids = []
        while time.time() < deadline and not kids:
            kids = descendants(parent.pid)
            time.sleep(0.1)
        assert len(kids) == 1 and process_name(kids[0]) == "/go1_b/tracker"
        assert rss_mb(kids[0]) > 1.0 and alive(kids[0])
    finally:
        for pid in descendants(parent.pid) + [parent.pid]:
            os.kill(pid, 9)
        parent.wait()
    time.sleep(0.2)
    assert not alive(kids[0])


def test_the_report_names_failures_and_leftovers(tmp_path):
    rows = [{"mission": 1, "seed": 3000000, "scenario": "alley", "processes": 20,
             "mission_result": {"success": True, "duration_s": 64.8,
                                "max_mount_error_true_m": 0.039},
             "peak_rss_mb": {"/team/team_planner": 117.0, "/team/team_planner (worker)": 466.0},
             "left_running": [], "stops_during_goal": 0,
             "plans": [{"planner": "cqtd", "planning_time_s": 0.88, "note": ""}],
             "loop": [{"topic": "/go1_a/cmd_vel/auto", "rate_hz": 30.0, "p99_ms": 36.3,
                       "max_ms": 40.0}]},
            {"mission": 2, "seed": 3000001, "scenario": "straddle", "processes": 20,
             "mission_result": {"success": False, "message": "team STOP: ..."},
             "peak_rss_mb": {}, "left_running": ["record"]}]
    out = str(tmp_path / "soak.md")
    write_report(out, rows, {"command": "x", "machine": "m", "date": "d", "revision": "r",
                             "duration_s": 120.0, "budget": 60.0})
    text = open(out).read()
    assert "1 of 2 missions reached the goal; 1 of 2 left nothing running" in text
    assert "FAIL: team STOP" in text and "| record |" in text
    assert "/team/team_planner (worker) (466)" in text and os.path.exists(out[:-3] + ".json")
