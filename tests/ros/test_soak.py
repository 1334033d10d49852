"""The soak's report from its missions' rows (cqtd_ros1.soak; its processes are read by
cqtd_ros1.procfs, tested in test_procfs.py). (The soak itself launches whole graphs:
`make soak`, results/soak.md.)"""

import os

from cqtd_ros1.soak import write_report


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
