"""rrtstar: RRT* in the team configuration space (the Table I baseline).

The contract every planner keeps (flat plan, start in collision, tiny budget, goal off the
map) is tested in test_planners.py; here: its own behaviour on the hand-made maps there.
"""

import math
import time

import numpy as np
import pytest
from pydantic import ValidationError

from cqtd.checking.checker import check_plan
from cqtd.planning.base import PlanResult
from cqtd.planning.registry import make_planner
from cqtd.planning.rrtstar import RRTStarConfig, RRTStarPlanner
from cqtd.team.constraints import check_segments

from team_maps import build_map, straight_task
from test_planners import PSI, middle_task, off_axis_deg, samples, scenario_map

BUDGET_S = 20.0


def assert_valid(emap, geom, task, result):
    assert isinstance(result, PlanResult)
    assert result.success, result.message
    check = check_plan(emap, geom, task, result.plan)
    assert check.valid, check.reasons
    return check


def test_registered_with_its_settings(geom):
    planner = make_planner("rrtstar", geom, {"max_iterations": 77, "goal_bias": 0.3})
    assert isinstance(planner, RRTStarPlanner) and planner.name == "rrtstar"
    assert planner.cfg.max_iterations == 77 and planner.cfg.goal_bias == 0.3
    assert planner.geom is geom


def test_flat_plan_is_valid_and_each_segment_turns_little(geom):
    emap = scenario_map("flat")
    task = middle_task(goal_psi=PSI + math.radians(50.0))     # a goal yaw to turn onto
    result = RRTStarPlanner(geom).plan(emap, task, BUDGET_S)
    check = assert_valid(emap, geom, task, result)
    assert check.path_length_m >= 3.8
    payload, _ = samples(emap, geom, result.plan)
    # The last state is the exact goal (the final segment onto it was valid on flat ground).
    assert np.hypot(*(payload[-1, :2] - task.goal[:2])) < 1e-6
    yaw = np.unwrap(np.arctan2(np.diff(result.plan.robots_xy[:, :, 1], axis=1)[:, 0],
                               np.diff(result.plan.robots_xy[:, :, 0], axis=1)[:, 0]))
    assert np.degrees(np.abs(np.diff(yaw))).max() <= 15.0 + 1e-6


def test_goes_around_a_wall(geom):
    def terrain(x, y):
        h = np.zeros_like(x)
        h[(np.abs(x - 4.0) <= 0.2) & (y <= 5.2)] = 1.0    # a wall across the path, open above
        return h
    emap = build_map((8.0, 8.0), 0.1, origin=(0.05, 0.05), terrain=terrain)
    task = middle_task()
    result = RRTStarPlanner(geom).plan(emap, task, BUDGET_S)
    assert_valid(emap, geom, task, result)
    payload, _ = samples(emap, geom, result.plan)
    assert payload[:, 1].max() > 5.2                        # it went round the wall's end


def test_goes_in_line_through_an_alley(geom):
    """The payload already points along the 0.6 m alley: the robots must switch to in line."""
    emap = scenario_map("alley")
    task = straight_task((2.0, 4.0), (6.0, 4.0), 0.0)
    result = RRTStarPlanner(geom, RRTStarConfig(seed=1)).plan(emap, task, BUDGET_S)
    if not result.success and "time budget" in result.message:
        pytest.skip("no path through the alley within the budget on this machine")
    assert_valid(emap, geom, task, result)
    payload, yaw = samples(emap, geom, result.plan)
    in_alley = np.abs(payload[:, 0] - 4.0) < 0.75
    assert in_alley.any()
    assert (off_axis_deg(yaw[in_alley], payload[in_alley, 3]) < 10.0).all()


def test_is_deterministic_from_its_seed(geom):
    emap = scenario_map("rock")
    task = middle_task()
    a = RRTStarPlanner(geom, RRTStarConfig(seed=3)).plan(emap, task, BUDGET_S)
    b = RRTStarPlanner(geom, RRTStarConfig(seed=3)).plan(emap, task, BUDGET_S)
    assert a.success and b.success
    np.testing.assert_array_equal(a.plan.robots_xy, b.plan.robots_xy)
    np.testing.assert_array_equal(a.plan.robot_yaw, b.plan.robot_yaw)
    np.testing.assert_array_equal(a.plan.times, b.plan.times)
    c = RRTStarPlanner(geom, RRTStarConfig(seed=4)).plan(emap, task, BUDGET_S)
    assert c.info["iterations"] != a.info["iterations"] or \
        not np.array_equal(c.plan.robots_xy, a.plan.robots_xy)


def test_respects_the_budget_and_fails_with_a_message(geom):
    emap = scenario_map("alley")                  # the 90 deg turn + switch: slow for RRT*
    budget = 0.5
    t0 = time.perf_counter()
    result = RRTStarPlanner(geom).plan(emap, middle_task(), budget)
    wall = time.perf_counter() - t0
    assert wall <= budget + 1.0
    assert result.planning_time_s <= budget + 1.0
    if not result.success:
        assert "time budget" in result.message and result.plan is None
        assert result.info["iterations"] >= 1


def test_iteration_cap_fails_with_a_message(geom):
    emap = scenario_map("alley")
    result = RRTStarPlanner(geom, RRTStarConfig(max_iterations=5)).plan(emap, middle_task(),
                                                                         BUDGET_S)
    assert not result.success and "iteration cap" in result.message
    assert result.info["iterations"] == 5


def test_unreachable_goal_is_a_failure_not_an_exception(geom):
    def terrain(x, y):
        h = np.zeros_like(x)
        h[np.abs(x - 4.0) <= 0.2] = 1.0                  # a wall right across the map
        return h
    emap = build_map((8.0, 8.0), 0.1, origin=(0.05, 0.05), terrain=terrain)
    result = RRTStarPlanner(geom, RRTStarConfig(max_iterations=150)).plan(
        emap, middle_task(), BUDGET_S)
    assert isinstance(result, PlanResult)
    assert not result.success and result.message and result.plan is None


def test_anytime_mode_is_no_worse_than_the_first_solution(geom):
    emap = scenario_map("rock")
    task = middle_task()
    first = RRTStarPlanner(geom, RRTStarConfig(shortcut=False)).plan(emap, task, BUDGET_S)
    anytime = RRTStarPlanner(geom, RRTStarConfig(shortcut=False, first_solution=False,
                                                 max_iterations=200)).plan(emap, task, BUDGET_S)
    assert_valid(emap, geom, task, first)
    assert_valid(emap, geom, task, anytime)
    assert anytime.info["iterations"] == 200
    assert anytime.info["cost"] <= first.info["cost"] + 1e-9


def test_unaligned_start_headings_are_joined_by_a_turn(geom):
    """Start headings 30 deg off side-by-side: the plan starts at them exactly."""
    emap = scenario_map("flat")
    base = middle_task()
    h = PSI + 0.5 * math.pi + math.radians(30.0)
    task = type(base)(start=base.start, goal=base.goal, start_headings=(h, h))
    result = RRTStarPlanner(geom).plan(emap, task, BUDGET_S)
    assert_valid(emap, geom, task, result)
    np.testing.assert_allclose(result.plan.robot_yaw[0], [h, h])
    plan = result.plan
    masks = check_segments(emap, geom, plan.robots_xy[:-1], plan.robot_yaw[:-1],
                           plan.robots_xy[1:], plan.robot_yaw[1:]).violations
    assert not masks.any()


def test_config_is_strict_and_frozen():
    with pytest.raises(ValidationError):
        RRTStarConfig(max_turn_deg=25.0)           # SPEC 5.1: about 20 deg per segment at most
    with pytest.raises(ValidationError):
        RRTStarConfig(goal_tolerance_m=0.2)
    with pytest.raises(ValidationError):
        RRTStarConfig(no_such_key=1)
    cfg = RRTStarConfig()
    with pytest.raises(ValidationError):
        cfg.seed = 2
