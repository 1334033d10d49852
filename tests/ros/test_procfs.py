"""cqtd_ros1.procfs: the process tree under a process, names as ROS nodes, CPU time, memory,
liveness, read from /proc (the soak, graph_load and the trial logger's supervisor use it)."""

import os
import subprocess
import sys
import time

from cqtd_ros1 import procfs
from cqtd_ros1.procfs import TICK_HZ, name_of


def test_names_come_from_roslaunchs_arguments_and_namespace():
    node = ["/usr/bin/python3", "/ws/devel/lib/cqtd_ros1/pose_ekf_node", "__name:=pose_ekf",
            "__log:=/tmp/x.log"]
    assert name_of(node, {"ROS_NAMESPACE": "/go1_a"}) == "/go1_a/pose_ekf"
    assert name_of(node, {}) == "/pose_ekf"
    assert name_of(["/usr/lib/rosbag/record", "--lz4", "-O", "t.bag"], {}) == "rosbag record"
    assert name_of(["/usr/bin/python3", "/usr/bin/rosmaster", "--core"], {}) == "rosmaster"


def test_a_multiprocessing_helper_is_named_after_its_parent_else_the_program():
    worker = ["/venv/bin/python3", "-B", "-c", "from multiprocessing.spawn import spawn_main"]
    assert name_of(worker, {}, "/team/team_planner") == "/team/team_planner (worker)"
    tracker = ["/venv/bin/python3", "-B", "-c",
               "from multiprocessing.resource_tracker import main;main(5)"]
    assert name_of(tracker, {}, "cqtd.cli") == "cqtd.cli (resource tracker)"
    assert name_of(worker, {}) == "? (worker)"
    assert name_of(["/venv/bin/python3", "-u", "-m", "cqtd.cli", "dataset"], {}) == "cqtd.cli"
    assert name_of(["/usr/bin/python3", "-c", "while True: pass"], {}) == "python3"
    assert name_of(["/usr/bin/python3", "/opt/x/tool.py", "-v"], {}) == "tool.py"
    assert name_of(["/usr/bin/sleep", "30"], {}) == "sleep"
    assert name_of([], {}) == "?"


def test_descendants_are_found_and_named_like_nodes_and_seen_to_end():
    code = ("import subprocess, sys, time; subprocess.Popen([sys.executable, '-c', "
            "'import time; time.sleep(30)', '__name:=tracker']); time.sleep(30)")
    env = dict(os.environ, ROS_NAMESPACE="/go1_b")
    parent = subprocess.Popen([sys.executable, "-c", code], env=env)
    try:
        deadline = time.time() + 10
        kids = []
        while time.time() < deadline and not kids:
            kids = procfs.descendants([parent.pid])
            time.sleep(0.1)
        assert len(kids) == 1 and procfs.process_name(kids[0]) == "/go1_b/tracker"
        assert procfs.parent(kids[0]) == parent.pid
        assert procfs.descendants([parent.pid], include_roots=True) == sorted(
            [parent.pid, kids[0]])
        assert procfs.process_names([parent.pid, kids[0]]) == {
            parent.pid: os.path.basename(sys.executable), kids[0]: "/go1_b/tracker"}
        assert procfs.rss_mb(kids[0]) > 1.0 and procfs.alive(kids[0])
        assert "__name:=tracker" in procfs.cmdline(kids[0])
        assert procfs.environ(kids[0])["ROS_NAMESPACE"] == "/go1_b"
    finally:
        for pid in procfs.descendants([parent.pid]) + [parent.pid]:
            os.kill(pid, 9)
        parent.wait()
    time.sleep(0.2)
    assert not procfs.alive(kids[0])


def test_a_busy_process_is_charged_its_cpu_and_a_gone_one_answers_none():
    child = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        t0, ticks0 = time.monotonic(), procfs.cpu_ticks(child.pid)
        time.sleep(1.0)
        share = (procfs.cpu_ticks(child.pid) - ticks0) / TICK_HZ / (time.monotonic() - t0)
        # a spinning process on an otherwise shared machine: well above zero, at most a core
        assert 0.2 < share <= 1.01, share
    finally:
        child.kill()
        child.wait()
    gone = child.pid
    assert procfs.cpu_ticks(gone) is None and procfs.parent(gone) is None
    assert procfs.rss_mb(gone) is None and not procfs.alive(gone)
    assert procfs.cmdline(gone) == [] and procfs.environ(gone) == {}
    assert procfs.process_name(gone) == "" and procfs.process_names([gone]) == {}
