"""The shared progress clock and the transport executive (cqtd.tracking.progress,
cqtd.planning.executive), and planner.yaml against its models."""

import math
import os

import numpy as np
import pytest
import yaml

from cqtd.planning.executive import ExecutiveConfig, TransportExecutive, payload_pose
from cqtd.planning.registry import make_planner
from cqtd.team.kinematics import mounts_from_payload
from cqtd.terrain.elevation_map import ElevationMap
from cqtd.tracking.progress import ProgressClock, ProgressConfig

from repo_paths import ROOT

REPO = str(ROOT)


def test_rate_law_and_integration():
    c = ProgressClock(ProgressConfig(lag_ok=0.1, lag_stop=0.3, max_step=1.0, max_rate=1.0))
    c.reset(0.0, 10.0)
    assert c.update(1.0, 0.0) == pytest.approx(1.0)          # on schedule: rate 1
    assert c.update(2.0, 0.2) == pytest.approx(1.5)          # half-way between ok and stop
    assert c.rate == pytest.approx(0.5)
    assert c.update(3.0, 0.5) == pytest.approx(1.5)          # lagging beyond lag_stop: held
    assert c.update(4.0, float("nan")) == pytest.approx(1.5)  # unknown lag holds too


def test_max_rate_scales_the_whole_rate_law():
    c = ProgressClock(ProgressConfig(lag_ok=0.1, lag_stop=0.3, max_step=1.0, max_rate=0.7))
    c.reset(0.0, 10.0)
    assert c.update(1.0, 0.0) == pytest.approx(0.7)          # on schedule: max_rate
    assert c.update(2.0, 0.2) == pytest.approx(1.05)         # half-way: half of max_rate
    assert c.rate == pytest.approx(0.35)
    with pytest.raises(ValueError):
        ProgressConfig(max_rate=0.0)
    with pytest.raises(ValueError):
        ProgressConfig(max_rate=1.2)


def test_clock_never_passes_the_end_and_needs_the_robots_there():
    c = ProgressClock(ProgressConfig(max_step=1.0))
    c.reset(0.0, 2.0)
    for now in (1.0, 2.0, 3.0):
        c.update(now, 0.0, final_errors_ok=False)
    assert c.t_ref == 2.0 and not c.done
    c.update(3.1, 0.0, final_errors_ok=True)
    assert c.done and c.rate == 0.0


def test_hold_and_a_long_stall_do_not_jump():
    c = ProgressClock(ProgressConfig(max_step=0.2, max_rate=1.0))
    c.reset(0.0, 100.0)
    c.hold(50.0)
    assert c.t_ref == 0.0
    c.update(60.0, 0.0)            # 10 s since the hold, but at most max_step is integrated
    assert c.t_ref == pytest.approx(0.2)


def test_config_rejects_unordered_lags():
    with pytest.raises(ValueError):
        ProgressConfig(lag_ok=0.3, lag_stop=0.2)


def test_planner_yaml_matches_the_models():
    with open(os.path.join(REPO, "catkin_ws", "src", "cqtd_ros1", "config", "planner.yaml")) as f:
        data = yaml.safe_load(f)
    assert ProgressConfig.model_validate(data["progress"]) == ProgressConfig()
    executive = {k: v for k, v in data.items() if k in ExecutiveConfig.model_fields}
    assert ExecutiveConfig.model_validate(executive) == ExecutiveConfig()


def test_planner_settings_are_checked_with_the_config():
    cfg = ExecutiveConfig(planner="astar", planner_settings={"heuristic_weight": 2.0})
    assert cfg.planner_settings == {"heuristic_weight": 2.0}
    with pytest.raises(ValueError, match="step_meters"):
        ExecutiveConfig(planner="astar", planner_settings={"step_meters": 0.2})
    with pytest.raises(ValueError, match="candidates"):
        ExecutiveConfig(planner="cqtd", planner_settings={"candidates": -1})


def test_executive_plans_from_the_team_pose_and_asks_to_replan_when_strayed(geom):
    emap = ElevationMap(np.zeros((80, 100), np.float32), 0.1, (0.05, 0.05))
    ex = TransportExecutive(ExecutiveConfig(replan_cooldown=0.0), geom,
                            make_planner("astar", geom))
    xy = mounts_from_payload(np.array([[2.0, 4.0]]), np.array([math.pi / 2]), 1.2)[0]
    yaw = np.array([math.pi, math.pi])
    res = ex.plan_from(0.0, emap, (6.0, 4.0, float("nan")), xy, yaw)
    assert res.success and ex.plan is not None
    assert payload_pose(ex.plan.robots_xy[0]) == pytest.approx((2.0, 4.0, math.pi / 2))
    on_track = ex.step(0.5, ex.plan.robots_xy[0])
    assert on_track.replan == "" and on_track.rate == pytest.approx(ProgressConfig().max_rate)
    strayed = ex.step(1.0, ex.plan.robots_xy[0] + np.array([0.0, 1.0]))
    assert "strayed" in strayed.replan and strayed.rate == 0.0
    assert not strayed.done
