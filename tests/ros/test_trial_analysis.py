"""trial_analysis on a bag written here with the graph's real message types."""

import math

import rosbag
import rospy
from geometry_msgs.msg import Twist
from std_msgs.msg import Float64, String

from cqtd_ros1.msg import SafetyStatus, TeamProgress, TeamState
from cqtd_ros1.trial_analysis import worst_stretch


def _write(path, with_truth):
    """10 s at 10 Hz: the fused error peaks at t = 4 s (0.07 m), the true one at t = 6 s
    (-0.04 m); robot go1_b's commands pause between 5.5 s and 6.5 s."""
    with rosbag.Bag(path, "w") as bag:
        t0 = 100.0
        for i in range(100):
            t = i / 10.0
            stamp = rospy.Time.from_sec(t0 + t)
            state = TeamState()
            state.mount_distance_error = 0.07 * math.exp(-(t - 4.0) ** 2)
            bag.write("/team/state", state, stamp)
            if with_truth:
                bag.write("/sim/mount_distance",
                          Float64(1.2 - 0.04 * math.exp(-(t - 6.0) ** 2)), stamp)
            progress = TeamProgress(plan_id="p", t_ref=0.5 * t, rate=0.5, active=True)
            bag.write("/team/progress", progress, stamp)
            bag.write("/team/safety", SafetyStatus(level=SafetyStatus.OK), stamp)
            for r in ("go1_a", "go1_b"):
                if i == 0:
                    bag.write("/%s/mux/active" % r, String("auto"), stamp)
                if r == "go1_b" and 5.5 < t < 6.5:
                    continue
                cmd = Twist()
                cmd.linear.x = 0.3
                bag.write("/%s/cmd_vel/mux" % r, cmd, stamp)
                bag.write("/%s/tracker/error" % r, Float64(0.01), stamp)


def test_worst_stretch_prefers_the_true_distance_and_shows_the_stalled_stream(tmp_path):
    path = str(tmp_path / "trial.bag")
    _write(path, with_truth=True)
    worst = worst_stretch(path, mount_distance=1.2)
    assert worst["source"] == "true"
    assert abs(worst["t"] - 6.0) < 1e-6 and abs(worst["error"] + 0.04) < 1e-9
    assert worst["progress"] == (3.0, 0.5, True) and worst["safety"] == (0, [])
    assert worst["go1_a"]["mux"] == "auto" and worst["go1_a"]["cmd"] == (0.3, 0.0, 0.0)
    assert abs(worst["go1_a"]["gaps"]["cmd_vel/mux"] - 0.1) < 1e-6
    assert abs(worst["go1_b"]["gaps"]["cmd_vel/mux"] - 1.0) < 1e-6   # the pause shows
    assert worst["go1_b"]["gaps"]["ground_truth"] == float("inf")     # not in this bag


def test_worst_stretch_falls_back_to_the_fused_distance(tmp_path):
    path = str(tmp_path / "trial.bag")
    _write(path, with_truth=False)
    worst = worst_stretch(path, mount_distance=1.2)
    assert worst["source"] == "fused"
    assert abs(worst["t"] - 4.0) < 1e-6 and abs(worst["error"] - 0.07) < 1e-9
