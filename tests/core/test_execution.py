"""Closed-loop execution (cqtd.execution, SPEC 6): plans run through the tracker, the progress
clock, the safety monitor, the muxes and bridges on two simulated Go1s, judged on the true poses.

Maps are 8 m x 8 m; the team starts side-by-side at (2, 4) (payload axis along -y, robots facing
+x) and goes 4 m along +x.
"""

import math

import numpy as np
import pytest

from cqtd.execution import ExecutionConfig, ExecutionResult, execute_plan, robot_seeds
from cqtd.planning.astar import AStarPlanner
from cqtd.planning.base import Plan
from cqtd.team.timing import parametrise
from cqtd.tracking.progress import ProgressConfig

from team_maps import build_map, straight_task

PSI = -0.5 * math.pi
ORIGIN = (0.05, 0.05)


def flat_map():
    return build_map((8.0, 8.0), 0.1, ORIGIN)


def wall_map():
    """A 1 m tall wall across the whole map at x = 4 (no gate)."""
    def terrain(x, y):
        h = np.zeros_like(x)
        h[np.abs(x - 4.0) <= 0.15] = 1.0
        return h
    return build_map((8.0, 8.0), 0.1, ORIGIN, terrain)


def task():
    return straight_task((2.0, 4.0), (6.0, 4.0), PSI)


def straight_plan(geom, end_x=6.0, states=9):
    """Both robots walk forward from x = 2 to ``end_x`` at minimum time (side-by-side)."""
    x = np.linspace(2.0, end_x, states)
    xy = np.stack([np.stack([x, np.full_like(x, 4.6)], axis=1),
                   np.stack([x, np.full_like(x, 3.4)], axis=1)], axis=1)
    yaw = np.zeros((states, 2))
    return Plan(parametrise(xy, yaw, geom.velocity_limits), xy, yaw)


@pytest.fixture(scope="module")
def astar_plan(geom):
    res = AStarPlanner(geom).plan(flat_map(), task(), 20.0)
    assert res.success, res.message
    return res.plan


def test_a_valid_astar_plan_executes_successfully(geom, astar_plan):
    r = execute_plan(flat_map(), geom, task(), astar_plan, seed=7)
    assert isinstance(r, ExecutionResult)
    assert r.success, r.message
    assert r.reached and r.finished and not r.collided and not r.stopped
    assert r.max_mount_error_m <= 0.05
    assert r.goal_error_m <= 0.20
    # The team finished in about the plan's time at the clock's rate on schedule (not held
    # up by the clock or SLOW).
    scheduled = astar_plan.duration / ProgressConfig().max_rate
    assert scheduled <= r.duration_s <= scheduled + 3.0
    assert r.message == ""


def test_a_plan_through_a_wall_collides(geom):
    r = execute_plan(wall_map(), geom, task(), straight_plan(geom), seed=7)
    assert r.collided
    assert not r.success
    assert "collision" in r.message and "terrain" in r.message


def test_the_verdict_does_not_depend_on_the_judging_chunks(geom, monkeypatch):
    import cqtd.execution

    whole = execute_plan(wall_map(), geom, task(), straight_plan(geom), seed=7)
    monkeypatch.setattr(cqtd.execution, "JUDGE_CHUNK", 37)
    assert execute_plan(wall_map(), geom, task(), straight_plan(geom), seed=7) == whole


def test_the_same_plan_on_flat_ground_succeeds(geom):
    """The wall test's plan is fine without the wall: the wall made the difference."""
    r = execute_plan(flat_map(), geom, task(), straight_plan(geom), seed=7)
    assert not r.collided
    assert r.max_mount_error_m <= 0.05


def test_a_plan_that_stops_short_does_not_reach_the_goal(geom):
    """The team follows the plan to its end but the executive never sees the goal: the run
    ends at the time limit."""
    cfg = ExecutionConfig(time_limit_extra_s=2.0)
    r = execute_plan(flat_map(), geom, task(), straight_plan(geom, end_x=5.0), seed=3,
                     config=cfg)
    assert not r.collided and r.max_mount_error_m <= 0.05
    assert not r.reached and not r.finished and not r.success
    assert r.goal_error_m > 0.8
    assert "from the goal" in r.message and "not finished" in r.message


def test_stretching_the_payload_fires_stop_on_both_robots(geom):
    """Robot 2 walks off sideways while robot 1 stands: the monitor's STOP (fused mount error
    > 0.15 m) halts the team; the true mount error breaks the 0.05 m limit."""
    xy = np.array([[[2.0, 4.6], [2.0, 3.4]], [[2.0, 4.6], [2.0, 2.4]]])
    plan = Plan(np.array([0.0, 8.0]), xy, np.zeros((2, 2)))
    r = execute_plan(flat_map(), geom, task(), plan, seed=1)
    assert r.stopped
    assert not r.success and not r.finished
    assert r.max_mount_error_m > 0.05
    assert 0.1 <= r.max_mount_error_m <= 0.5      # both robots stopped soon after
    assert r.duration_s < 8.0                     # the run ended after the STOP
    assert "STOP" in r.message


def corner_plan(geom):
    """2 m forward along +x, then (a 90 deg corner of the path, headings kept) 1.5 m to the left."""
    forward = np.stack([np.linspace(2.0, 4.0, 9), np.full(9, 4.0)], axis=1)
    left = np.stack([np.full(6, 4.0), np.linspace(4.25, 5.5, 6)], axis=1)
    centre = np.concatenate([forward, left])
    xy = np.stack([centre + [0.0, 0.6], centre - [0.0, 0.6]], axis=1)
    yaw = np.zeros((len(xy), 2))
    return Plan(parametrise(xy, yaw, geom.velocity_limits), xy, yaw)


def path_deviation(truth_xy, plan):
    """The largest distance (m) of either robot's true position from its planned polyline."""
    worst = 0.0
    for i in range(2):
        a, b = plan.robots_xy[:-1, i], plan.robots_xy[1:, i]
        ab = b - a
        p = truth_xy[:, i][:, None, :]
        u = np.clip(((p - a) * ab).sum(-1) / np.maximum((ab ** 2).sum(-1), 1e-12), 0.0, 1.0)
        d = np.linalg.norm(p - (a + u[..., None] * ab), axis=-1).min(axis=1)
        worst = max(worst, float(d.max()))
    return worst


def test_the_previewed_feed_forward_rounds_a_corner_closer(geom, monkeypatch):
    """The legs lag the command: without preview the robots overshoot the corner on its
    outside (~12 cm here); the default preview begins the turn early and keeps them nearer
    the path (~6 cm)."""
    import cqtd.execution
    truth = []
    judge = cqtd.execution._judge

    def capture(emap, geom_, task_, cfg, tol, xy, yaw, *rest):
        truth.append(xy)
        return judge(emap, geom_, task_, cfg, tol, xy, yaw, *rest)

    monkeypatch.setattr(cqtd.execution, "_judge", capture)
    plan = corner_plan(geom)
    corner = straight_task((2.0, 4.0), (4.0, 5.5), PSI)
    quiet = {"slip": 0.0, "velocity_noise_xy": 0.0, "velocity_noise_yaw": 0.0,
             "pose_noise_xy": 0.0, "pose_noise_yaw": 0.0}
    deviation = {}
    for preview in (0.0, None):
        cfg = ExecutionConfig.model_validate({"sim": quiet} if preview is None else
                                             {"sim": quiet,
                                              "gains": {"feed_forward_preview": preview}})
        r = execute_plan(flat_map(), geom, corner, plan, seed=5, config=cfg)
        assert r.success, r.message
        deviation[preview] = path_deviation(truth[-1], plan)
    assert ExecutionConfig().gains.feed_forward_preview > 0.0
    assert deviation[None] < 0.6 * deviation[0.0], deviation
    assert deviation[None] < 0.08, deviation      # a square corner at full speed


def test_execution_is_deterministic_per_seed(geom, astar_plan):
    a = execute_plan(flat_map(), geom, task(), astar_plan, seed=11)
    b = execute_plan(flat_map(), geom, task(), astar_plan, seed=11)
    c = execute_plan(flat_map(), geom, task(), astar_plan, seed=12)
    assert a == b
    assert a.max_mount_error_m != c.max_mount_error_m
    s = robot_seeds(11)
    assert s == robot_seeds(11) and s[0] != s[1] and s != robot_seeds(12)


def test_the_ekf_estimator_also_executes(geom, astar_plan):
    r = execute_plan(flat_map(), geom, task(), astar_plan, seed=7,
                     config=ExecutionConfig(estimator="ekf"))
    assert r.success, r.message


def test_a_tight_time_limit_fails_the_run(geom, astar_plan):
    cfg = ExecutionConfig(time_limit_factor=1.0, time_limit_extra_s=0.0)
    r = execute_plan(flat_map(), geom, task(), astar_plan, seed=7, config=cfg)
    assert not r.success
    assert "not finished" in r.message


def test_an_empty_plan_is_an_error(geom):
    empty = Plan(np.zeros(0), np.zeros((0, 2, 2)), np.zeros((0, 2)))
    with pytest.raises(ValueError, match="no states"):
        execute_plan(flat_map(), geom, task(), empty, seed=0)
