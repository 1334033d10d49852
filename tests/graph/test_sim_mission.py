"""The whole graph in simulation (sim.launch: two mock CHAMP Go1s, bridges, EKFs, trackers,
muxes, planner, monitor, trial logger): a transport goal through the action reaches the goal
with both robots, the true payload is never stretched, and the trial is logged."""

import json
import math
import os
import subprocess
import sys

import numpy as np

from cqtd.io.task_file import Task, default_start_headings, save_tasks
from cqtd.terrain.elevation_map import ElevationMap
from ros_harness import REPO


def _mission(tmp_path, task, *launch_args, timeout=120.0):
    h = np.zeros((80, 100), np.float32)
    task_file = str(tmp_path / "tasks.npz")
    save_tasks(task_file, ElevationMap(h, 0.1, (0.05, 0.05)), [task])
    out = str(tmp_path / "out")
    report = str(tmp_path / "report.json")
    env = dict(os.environ)
    env.pop("ROS_MASTER_URI", None)
    proc = subprocess.run([sys.executable, "-m", "cqtd_ros1.mission", task_file, "--out", out,
                           "--timeout", str(timeout), "--json", report]
                          + ["--launch-arg=" + a for a in launch_args],
                          env=env, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                          universal_newlines=True, timeout=timeout + 240)  # + SERVER_START_S
    assert os.path.isfile(report), proc.stdout[-3000:]
    with open(report) as f:
        return json.load(f), out


def _stretch(rep, out):
    """What the graph was doing when the payload was stretched most (the failure message)."""
    from cqtd_ros1.trial_analysis import worst_stretch

    bag = os.path.join(out, "demo_trial.bag")
    worst = worst_stretch(bag) if os.path.isfile(bag) else None
    return "report %s; worst stretch %s" % (
        {k: v for k, v in rep.items() if k != "driven_xy"}, worst)


def test_transport_reaches_the_goal_in_sim(tmp_path):
    task = Task((2.0, 4.0, math.pi / 2), (6.0, 4.0, float("nan")),
                default_start_headings(math.pi / 2))
    rep, out = _mission(tmp_path, task)
    assert rep["success"], rep["message"]
    assert rep["path_length_m"] > 3.5
    # SPEC 6 execution limit (ground truth); the message is only built when it fails
    assert rep["max_mount_error_true_m"] <= 0.05, _stretch(rep, out)
    assert rep["driven_points"] > 100
    # The trial is logged: a closed bag and its metadata beside it.
    assert os.path.getsize(os.path.join(out, "demo_trial.bag")) > 10000
    with open(os.path.join(out, "demo_trial.json")) as f:
        meta = json.load(f)
    assert "go1_a.yaml" in meta["calibration"] and meta["revision"]
    # The trial's analysis finds the worst stretch the mission saw (the bag also holds the
    # seconds after the result), with the graph's state at that moment.
    from cqtd_ros1.trial_analysis import worst_stretch

    worst = worst_stretch(os.path.join(out, "demo_trial.bag"))
    assert worst["source"] == "true"
    assert abs(worst["error"]) >= rep["max_mount_error_true_m"] - 1e-6
    assert worst["go1_a"]["mux"] in ("auto", "stop") and worst["progress"] is not None


def test_one_robot_silent_stops_both_within_0_3_s(tmp_path):
    """CHAMP on robot 1 falls silent mid-transport: the monitor's STOP zeroes BOTH robots'
    commands within 0.3 s (judged from the logged trial bag)."""
    from cqtd_ros1.trial_analysis import stop_reactions

    task = Task((2.0, 4.0, math.pi / 2), (8.0, 4.0, float("nan")),
                default_start_headings(math.pi / 2))
    # 3 s after the robots first move, however long the graph took to start (fault_clock)
    rep, out = _mission(tmp_path, task, "silent_after_a:=3", "fault_clock:=moving", timeout=45.0)
    assert not rep["success"]
    # the STOP ends the goal, and the client is told why
    assert "team STOP" in rep["message"] and "go1_a" in rep["message"], rep["message"]
    # an aborted goal still reports how long it ran and how far the team walked (3 s of it)
    assert rep["duration_s"] > 3.0 and rep["path_length_m"] > 0.3, rep
    reactions = stop_reactions(os.path.join(out, "demo_trial.bag"))
    assert reactions, "no STOP was logged"
    first = reactions[0]
    assert "go1_a" in first["reason"], first
    assert first["both_zero_after_s"] <= 0.3, first
    assert rep["max_mount_error_true_m"] <= 0.05, _stretch(rep, out)
