"""Planners: the contract every registered planner keeps, and astar's own behaviour.

Maps are 8 m x 8 m; tasks run 4 m along +x through the map's middle row, the team starting
side-by-side (payload axis along -y, robots facing +x). The obstacles sit across the path at
the middle: a wall with a 1.6 m gate and a 0.25 m log along the path in it ("straddle"), or a
1.5 m long, 0.6 m wide alley between tall walls ("alley").
"""

import math
import time

import numpy as np
import pytest

from cqtd.checking.checker import check_plan
from cqtd.planning.astar import AStarPlanner
from cqtd.planning.base import Planner, PlanResult
from cqtd.planning.registry import (PlannerSettingsError, UnknownPlannerError, check_settings,
                                    make_planner, planner_names)
from cqtd.team.constraints import interpolate_segments
from cqtd.team.kinematics import team_pose

from team_maps import build_map, straight_task

PSI = -0.5 * math.pi
BUDGET_S = 20.0


def scenario_map(kind, resolution=0.1, corner=(0.0, 0.0)):
    """An 8 m map whose lower-left edge is at ``corner``; obstacles around its middle."""
    mx, my = corner[0] + 4.0, corner[1] + 4.0

    def terrain(x, y):
        h = np.zeros_like(x)
        if kind == "straddle":
            h[(np.abs(x - mx) <= 0.2) & (np.abs(y - my) > 0.8)] = 1.0
            h[(np.abs(x - mx) <= 1.0) & (np.abs(y - my) <= 0.15)] = 0.25
        elif kind == "alley":
            h[(np.abs(x - mx) <= 0.75) & (np.abs(y - my) > 0.3 + 1e-9)] = 1.0
        elif kind == "rock":
            h[np.hypot(x - mx, y - my) <= 0.6] = 0.8
        return h
    origin = (corner[0] + 0.5 * resolution, corner[1] + 0.5 * resolution)
    return build_map((8.0, 8.0), resolution, origin=origin, terrain=terrain)


def middle_task(corner=(0.0, 0.0), goal_psi=float("nan")):
    return straight_task((corner[0] + 2.0, corner[1] + 4.0), (corner[0] + 6.0, corner[1] + 4.0),
                         PSI, goal_psi)


def samples(emap, geom, plan):
    """The SPEC 5.1 samples of a plan: their payload poses [S, 5] and robot headings [S, 2]."""
    _, xy, yaw = interpolate_segments(plan.robots_xy[:-1], plan.robot_yaw[:-1],
                                      plan.robots_xy[1:], plan.robot_yaw[1:])
    xy = np.concatenate([plan.robots_xy[:1], xy])
    yaw = np.concatenate([plan.robot_yaw[:1], yaw])
    return team_pose(emap, geom, xy, yaw).payload, yaw


def off_axis_deg(robot_yaw, payload_yaw):
    """Each robot's heading against the payload axis, folded mod 180 deg into [0, 90] deg."""
    d = np.degrees(np.abs(robot_yaw - payload_yaw[:, None])) % 180.0
    return np.minimum(d, 180.0 - d)


def assert_valid_result(emap, geom, task, result):
    assert isinstance(result, PlanResult)
    assert result.success, result.message
    check = check_plan(emap, geom, task, result.plan)
    assert check.valid, check.reasons
    return check


# ------------------------------------------------------------------- the contract
#: Held to the contract below: every planner but the model measured alone (cqtd_model_only, the
#: benchmark's figure for the model; on flat ground its plan is valid but ~6.6 m for 4 m).
CONTRACT = [n for n in planner_names() if n != "cqtd_model_only"]


@pytest.fixture(params=CONTRACT)
def planner(request, geom):
    return make_planner(request.param, geom)


def test_registry():
    assert "astar" in planner_names()
    assert planner_names() == sorted(planner_names())
    with pytest.raises(UnknownPlannerError, match="astar"):
        make_planner("no-such-planner", None)


def test_planner_settings_override_the_config_defaults(geom):
    astar = make_planner("astar", geom, {"step_m": 0.2, "heuristic_weight": 2.0})
    assert astar.cfg.step_m == 0.2 and astar.cfg.heuristic_weight == 2.0
    assert make_planner("rrtstar", geom, {"max_iterations": 50}).cfg.max_iterations == 50
    check_settings("cqtd", {"candidates": 4, "fallback": "none", "model_dir": "/nowhere"})
    check_settings("dqn", {"model_dir": "/nowhere", "max_steps": 10})  # nothing is loaded
    for name, bad, field in [("astar", {"step_meters": 0.2}, "step_meters"),
                             ("rrtstar", {"goal_bias": 2.0}, "goal_bias"),
                             ("cqtd", {"candidates": 0}, "candidates"),
                             ("cqtd", {"fallback": "rrt"}, "fallback"),
                             ("dqn", {"model_dir": 3}, "model_dir"),
                             ("dqn", {"max_step": 3}, "max_step")]:
        with pytest.raises(PlannerSettingsError, match=field) as err:
            make_planner(name, geom, bad)
        assert "planner %s" % name in str(err.value)
    with pytest.raises(PlannerSettingsError, match="mapping"):
        check_settings("astar", [1, 2])
    # the model alone: no route, no fallback, and settings cannot put them back
    alone = make_planner("cqtd_model_only", geom, {"candidates": 4})
    assert alone.name == "cqtd_model_only" and alone.config.candidates == 4
    assert alone.config.fallback == "none" and alone.config.route_candidate is False
    with pytest.raises(PlannerSettingsError, match="cqtd_model_only.*belongs to planner cqtd"):
        check_settings("cqtd_model_only", {"fallback": "astar"})
    with pytest.raises(UnknownPlannerError):
        check_settings("warp", {})


def test_planner_is_a_planner(planner):
    assert isinstance(planner, Planner)
    assert planner.name in planner_names()


def test_plans_a_valid_path_on_flat_ground(planner, geom):
    emap = scenario_map("flat")
    task = middle_task()
    result = planner.plan(emap, task, BUDGET_S)
    assert 0.0 <= result.planning_time_s <= BUDGET_S   # the planner's own clock, not ours
    check = assert_valid_result(emap, geom, task, result)
    assert 3.8 <= check.path_length_m <= 4.5
    assert result.plan.times[0] == 0.0


def test_start_in_collision_fails_without_raising(planner):
    emap = scenario_map("rock")
    task = straight_task((4.0, 4.0), (6.0, 4.0), PSI)       # the rock is under the payload
    result = planner.plan(emap, task, BUDGET_S)
    assert isinstance(result, PlanResult)
    assert not result.success
    assert result.message


def test_tiny_budget_on_a_hard_map_fails_quickly(planner):
    emap = scenario_map("alley")
    t0 = time.perf_counter()
    result = planner.plan(emap, middle_task(), 1e-3)
    wall = time.perf_counter() - t0
    assert not result.success
    assert result.message
    assert wall < 5.0


def test_goal_off_the_map_fails_without_raising(planner):
    result = planner.plan(scenario_map("flat"), straight_task((2.0, 4.0), (9.0, 4.0), PSI),
                          BUDGET_S)
    assert not result.success and result.message


# ----------------------------------------------------------------------- astar
@pytest.fixture(scope="module")
def astar(geom):
    return AStarPlanner(geom)


def test_astar_straddles_a_low_log(astar, geom):
    emap = scenario_map("straddle")
    task = middle_task()
    result = astar.plan(emap, task, BUDGET_S)
    assert_valid_result(emap, geom, task, result)
    payload, yaw = samples(emap, geom, result.plan)
    over_log = emap.height_at(payload[:, 0], payload[:, 1]) > 0.2
    side_by_side = (off_axis_deg(yaw, payload[:, 3]) > 80.0).all(axis=1)
    assert (over_log & side_by_side).any()


def test_astar_goes_in_line_through_an_alley(astar, geom):
    emap = scenario_map("alley")
    task = middle_task()
    result = astar.plan(emap, task, BUDGET_S)
    assert_valid_result(emap, geom, task, result)
    payload, yaw = samples(emap, geom, result.plan)
    in_line = (off_axis_deg(yaw, payload[:, 3]) < 10.0).all(axis=1)
    assert in_line.any()
    in_alley = np.abs(payload[:, 0] - 4.0) < 0.75
    assert in_alley.any() and in_line[in_alley].all()


def test_astar_reaches_a_goal_yaw(astar, geom):
    emap = scenario_map("flat")
    task = middle_task(goal_psi=PSI + math.radians(60.0))
    result = astar.plan(emap, task, BUDGET_S)
    assert_valid_result(emap, geom, task, result)


@pytest.mark.parametrize("resolution, kind", [(0.05, "rock"), (0.2, "rock"), (0.2, "alley")])
def test_astar_other_resolutions(geom, resolution, kind):
    emap = scenario_map(kind, resolution)
    assert emap.resolution == resolution
    task = middle_task()
    result = AStarPlanner(geom).plan(emap, task, BUDGET_S)
    assert_valid_result(emap, geom, task, result)


def test_astar_negative_origin(geom):
    corner = (-11.3, -9.7)
    emap = scenario_map("straddle", 0.1, corner)
    assert emap.extent[1] < 0.0 and emap.extent[3] < 0.0
    task = middle_task(corner)
    result = AStarPlanner(geom).plan(emap, task, BUDGET_S)
    assert_valid_result(emap, geom, task, result)
    payload, _ = samples(emap, geom, result.plan)
    assert (emap.height_at(payload[:, 0], payload[:, 1]) > 0.2).any()   # over the log


def test_astar_reuses_the_map_cspace(geom):
    planner = AStarPlanner(geom)
    emap = scenario_map("flat")
    first = planner.cspace(emap)
    assert planner.cspace(emap) is first
    assert planner.cspace(scenario_map("flat")) is not first


def test_astar_is_deterministic(geom):
    emap = scenario_map("alley")
    a = AStarPlanner(geom).plan(emap, middle_task(), BUDGET_S).plan
    b = AStarPlanner(geom).plan(emap, middle_task(), BUDGET_S).plan
    np.testing.assert_array_equal(a.robots_xy, b.robots_xy)
    np.testing.assert_array_equal(a.times, b.times)


def test_astar_rejects_a_bad_config(geom):
    from cqtd.planning.astar import AStarConfig

    with pytest.raises(ValueError):
        AStarPlanner(geom, AStarConfig(yaw_bins=12))
    with pytest.raises(ValueError):
        AStarPlanner(geom, AStarConfig(goal_tolerance_m=0.25))


def test_astar_does_not_call_a_valid_slope_start_a_collision(astar, geom):
    """SPEC 3: robot positions follow from the payload pose (the closed chain: 3-D mount
    distance D). On a 0.24 slope along the payload axis that start is valid by SPEC 2."""
    from cqtd.team.constraints import evaluate_states
    from cqtd.team.kinematics import robots_from_payload_pose

    emap = build_map((8.0, 8.0), 0.1, origin=(0.05, 0.05), terrain=lambda x, y: 0.24 * y)
    task = middle_task()
    xy = robots_from_payload_pose(emap, geom, task.start)
    assert evaluate_states(emap, geom, xy[None], np.array([task.start_headings])).valid[0]
    result = astar.plan(emap, task, BUDGET_S)
    assert "start in collision" not in result.message
    if result.success:
        assert_valid_result(emap, geom, task, result)
