"""The launch files' parameters as roslaunch resolves them (``roslaunch --dump-params``, no
master): a calibration folder given to a launch reaches every node that reads calibration, and
the trial logger's loss is watched only when it is launched."""

import os
import subprocess

import pytest
import yaml

from ros_harness import REPO

pytestmark = pytest.mark.ros      # runs roslaunch

TASK = os.path.join(REPO, "tests", "data", "none.npz")   # a path is all --dump-params needs


def dump(launch, *args):
    out = subprocess.run(["roslaunch", "--dump-params", "cqtd_ros1", launch] + list(args),
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                         universal_newlines=True, timeout=120)
    assert out.returncode == 0, out.stdout
    return yaml.safe_load(out.stdout)


def test_team_launch_gives_every_node_its_calibration_folder():
    params = dump("team.launch", "calibration_dir:=/x/cal")
    for node in ("team_planner", "payload_monitor", "team_teleop", "trial_logger"):
        assert params["/team/%s/calibration_dir" % node] == "/x/cal", node
    assert params["/team/payload_monitor/liveness/warn_nodes"] == ["trial_logger"]


def test_without_recording_nothing_watches_a_logger():
    params = dump("team.launch", "record:=false")
    assert "/team/trial_logger/log_dir" not in params
    assert params["/team/payload_monitor/liveness/warn_nodes"] == []


def test_sim_launch_passes_the_folder_down_to_both_robots_and_the_team():
    params = dump("sim.launch", "task_file:=" + TASK, "calibration_dir:=/x/cal")
    cal = {k: v for k, v in params.items() if "calibration" in k}
    assert params["/team/team_teleop/calibration_dir"] == "/x/cal"
    for robot in ("go1_a", "go1_b"):
        mine = [v for k, v in cal.items() if k.startswith("/%s/" % robot)]
        assert mine and all(str(v).startswith("/x/cal") for v in mine), (robot, cal)


def test_scripts_rosrun_runs_this_workspaces_nodes_and_names_a_missing_one(ros_master,
                                                                         tmp_path):
    import rosgraph

    rosrun = os.path.join(REPO, "scripts", "rosrun")
    bad = subprocess.run([rosrun, "cqtd_ros1", "no_such_node"], stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, universal_newlines=True, timeout=30)
    assert bad.returncode == 2 and "no node no_such_node in package cqtd_ros1" in bad.stdout
    proc = subprocess.Popen([rosrun, "cqtd_ros1", "trial_logger_node", "__name:=rosrun_probe",
                             "_log_dir:=%s" % tmp_path, "_topics:=[/nothing]"],
                            env=ros_master.env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.STDOUT, start_new_session=True)
    try:
        master = rosgraph.Master("/probe")
        from ros_harness import wait_for

        wait_for(lambda: any(n == "/rosrun_probe" for _, nodes in master.getSystemState()[0]
                             for n in nodes), 30.0, "the node registered")
    finally:
        from cqtd_ros1.mission import stop_process_group

        stop_process_group(proc, 20.0)


def test_rviz_is_an_arg_and_its_config_shows_topics_the_graph_publishes():
    nodes = subprocess.run(["roslaunch", "--nodes", "cqtd_ros1", "sim.launch",
                            "task_file:=" + TASK, "rviz:=true"], stdout=subprocess.PIPE,
                           stderr=subprocess.STDOUT, universal_newlines=True, timeout=120)
    assert "/rviz" in nodes.stdout.split()
    plain = subprocess.run(["roslaunch", "--nodes", "cqtd_ros1", "sim.launch",
                            "task_file:=" + TASK], stdout=subprocess.PIPE,
                           stderr=subprocess.STDOUT, universal_newlines=True, timeout=120)
    assert "/rviz" not in plain.stdout.split()
    config = yaml.safe_load(open(os.path.join(REPO, "catkin_ws", "src", "cqtd_ros1", "rviz",
                                              "cqtd.rviz")))
    topics = [d.get("Topic") or d.get("Marker Topic")
              for d in config["Visualization Manager"]["Displays"]]
    topics = [t for t in topics if t]
    published = {"/team/map_cloud", "/team/markers", "/team/team_markers"} | {
        "/%s/%s" % (r, t) for r in ("go1_a", "go1_b")
        for t in ("odometry/filtered", "ground_truth")}
    assert topics and set(topics) <= published, set(topics) - published
