"""cqtd_ros1.graph_load's parts that need no graph: the CPU arithmetic and sampling, the
report (the processes are read by cqtd_ros1.procfs, tested in test_procfs.py). The whole
measurement is `python -m cqtd_ros1.graph_load` (results/graph_load.md), not a test: it
measures this machine."""

import os
import subprocess
import sys
import time

from cqtd_ros1.graph_load import TICK_HZ, cpu_shares, report, sample_cpu


def test_cpu_shares_are_percent_of_one_core_for_pids_seen_twice():
    before = {1: 0, 2: 10, 3: 5}
    after = {1: TICK_HZ, 2: 10 + TICK_HZ // 2, 4: 99}     # 3 exited, 4 started
    shares = cpu_shares(before, after, 2.0)
    assert shares == {1: 50.0, 2: 100.0 * (TICK_HZ // 2) / TICK_HZ / 2.0}


def test_a_busy_child_is_sampled_under_its_name():
    child = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        t0 = time.monotonic()
        cpu = sample_cpu([child.pid], 1.0)
        assert time.monotonic() - t0 >= 1.0
        assert list(cpu) == [os.path.basename(sys.executable)]
        # a spinning process on an otherwise shared machine: well above zero, at most a core
        assert 20.0 < sum(cpu.values()) <= 101.0, cpu
    finally:
        child.kill()
        child.wait()


def test_the_report_lists_every_process_and_phase_with_the_total():
    meta = {"command": "python -m cqtd_ros1.graph_load", "date": "d", "revision": "r",
            "machine": "m", "seconds": 15.0, "geometry": "in_line",
            "load_before": [0.5, 0.4, 0.3], "reference_ms": 210.0}
    ages = {"/go1_a/odom/raw": {"n": 3, "median_ms": 1.0, "p90_ms": 2.0, "p99_ms": 3.0,
                                "max_ms": 4.0}, "/go1_b/odom/raw": {"n": 0}}
    res = {"startup": {"ok_after_s": 12.5},
           "phases": {"standing": {"cpu": {"/go1_a/pose_ekf": 17.5, "rosbag record": 15.0},
                                   "total": 32.5, "measuring_process": 9.0, "ages": ages,
                                   "goal_ended_early": False},
                      "moving": {"cpu": {"/go1_a/pose_ekf": 16.0}, "total": 16.0,
                                 "measuring_process": 8.0, "ages": ages,
                                 "goal_ended_early": True}}}
    text = report(meta, res)
    assert "| /go1_a/pose_ekf | 17.5 | 16.0 |" in text
    assert "| rosbag record | 15.0 | 0.0 |" in text
    assert "**32**" in text and "**16**" in text
    assert "| standing | /go1_a/odom/raw | 3 |" in text and "/go1_b/odom/raw" not in text
    assert "load average 0.5, reference loop 210 ms" in text
    assert "ended before the end of: moving" in text and "12.5 s" in text
