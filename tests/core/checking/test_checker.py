"""cqtd.checking.checker: SPEC section 5 on hand-built plans, each rule broken on its own."""

import math

import numpy as np
import pytest

from cqtd.checking.checker import check_plan, path_length
from cqtd.io.task_file import Task
from cqtd.planning.base import Plan
from cqtd.team.timing import parametrise

from team_maps import build_map, team_state

PSI = -0.5 * math.pi          # payload axis along -y: robots side-by-side facing +x
START = (2.0, 4.0)
GOAL = (5.0, 4.0)


@pytest.fixture(scope="module")
def flat():
    return build_map((8.0, 8.0), 0.1, origin=(0.05, 0.05))


def make_plan(geom, centers, psi=PSI, speed_factor=1.0):
    """Side-by-side states through payload ``centers``, stamped at ``speed_factor`` x the
    minimum-time parametrisation."""
    states = [team_state(c, psi) for c in centers]
    xy = np.concatenate([s[0] for s in states])
    yaw = np.concatenate([s[1] for s in states])
    return Plan(parametrise(xy, yaw, geom.velocity_limits) / speed_factor, xy, yaw)


def task(start=START, start_psi=PSI, goal=GOAL, goal_psi=float("nan"), headings=(0.0, 0.0)):
    return Task(start=(start[0], start[1], start_psi), goal=(goal[0], goal[1], goal_psi),
                start_headings=headings)


@pytest.fixture(scope="module")
def plan(geom):
    return make_plan(geom, [(2.0, 4.0), (3.0, 4.0), (4.0, 4.0), (5.0, 4.0)])


def replaced(plan, times=None, xy=None, yaw=None):
    return Plan(plan.times if times is None else times,
                plan.robots_xy if xy is None else xy,
                plan.robot_yaw if yaw is None else yaw)


def assert_invalid(result, words):
    assert not result.valid
    assert any(words in r for r in result.reasons), result.reasons


def test_valid_plan_passes(flat, geom, plan):
    res = check_plan(flat, geom, task(), plan)
    assert res.valid, res.reasons
    assert res.reasons == []
    assert res.duration_s == pytest.approx(6.0)           # 3 m forward at 0.5 m/s
    assert res.max_distance_error_m == pytest.approx(0.0, abs=1e-9)


def test_path_length_of_a_straight_plan(flat, geom, plan):
    assert check_plan(flat, geom, task(), plan).path_length_m == pytest.approx(3.0)
    assert path_length(flat, geom, plan) == pytest.approx(3.0)


def test_path_length_counts_height_changes(geom):
    ramp = build_map((8.0, 8.0), 0.1, origin=(0.05, 0.05), terrain=lambda x, y: 0.1 * x)
    p = make_plan(geom, [(2.0, 4.0), (5.0, 4.0)])
    assert path_length(ramp, geom, p) == pytest.approx(math.hypot(3.0, 0.3), abs=1e-5)


def test_single_state_plan_at_goal(flat, geom):
    p = make_plan(geom, [(2.0, 4.0)])
    assert check_plan(flat, geom, task(goal=START), p).valid
    assert_invalid(check_plan(flat, geom, task(), p), "from the goal")


def test_first_stamp_not_zero(flat, geom, plan):
    assert_invalid(check_plan(flat, geom, task(), replaced(plan, times=plan.times + 0.5)),
                   "first state at t")


@pytest.mark.parametrize("k, value", [(2, None), (2, -1.0)])
def test_stamps_not_strictly_increasing(flat, geom, plan, k, value):
    t = plan.times.copy()
    t[k] = t[k - 1] if value is None else t[k - 1] + value
    assert_invalid(check_plan(flat, geom, task(), replaced(plan, times=t)),
                   "not strictly increasing")


def test_start_xy_off(flat, geom, plan):
    assert_invalid(check_plan(flat, geom, task(start=(2.0, 4.1)), plan), "from the start")
    assert check_plan(flat, geom, task(start=(2.0, 4.04)), plan).valid


def test_start_yaw_off(flat, geom, plan):
    assert_invalid(check_plan(flat, geom, task(start_psi=PSI + math.radians(5.0)), plan),
                   "payload yaw")
    assert check_plan(flat, geom, task(start_psi=PSI + math.radians(2.0)), plan).valid


def test_start_yaw_is_directed(flat, geom, plan):
    # The same poses with the robots' roles swapped: psi is 180 deg off.
    assert_invalid(check_plan(flat, geom, task(start_psi=PSI + math.pi), plan), "payload yaw")


@pytest.mark.parametrize("robot", [0, 1])
def test_robot_heading_off_its_start_heading(flat, geom, plan, robot):
    headings = [0.0, 0.0]
    headings[robot] = math.radians(5.0)
    res = check_plan(flat, geom, task(headings=tuple(headings)), plan)
    assert_invalid(res, "robot %d's first heading" % (robot + 1))


def test_goal_not_reached(flat, geom, plan):
    assert_invalid(check_plan(flat, geom, task(goal=(5.3, 4.0)), plan), "from the goal")
    assert check_plan(flat, geom, task(goal=(5.15, 4.0)), plan).valid


def test_goal_yaw(flat, geom, plan):
    assert_invalid(check_plan(flat, geom, task(goal_psi=PSI + math.radians(20.0)), plan),
                   "off the goal")
    assert check_plan(flat, geom, task(goal_psi=PSI + math.radians(10.0)), plan).valid
    assert check_plan(flat, geom, task(goal_psi=PSI), plan).valid
    # NaN: any yaw, even the reversed one.
    assert check_plan(flat, geom, task(goal_psi=float("nan")), plan).valid
    assert_invalid(check_plan(flat, geom, task(goal_psi=PSI + math.pi), plan), "off the goal")


def test_segment_through_an_obstacle(geom, plan):
    wall = build_map((8.0, 8.0), 0.1, origin=(0.05, 0.05),
                     terrain=lambda x, y: np.where(np.abs(x - 3.55) < 1e-6, 1.0, 0.0))
    res = check_plan(wall, geom, task(), plan)
    assert_invalid(res, "segment(s) break SPEC 2, first 1->2")
    assert "robot_1_terrain" in " ".join(res.reasons)


def test_start_state_in_collision(geom, plan):
    block = build_map((8.0, 8.0), 0.1, origin=(0.05, 0.05),
                      terrain=lambda x, y: np.where(np.hypot(x - 2.0, y - 4.6) < 0.15, 0.5, 0.0))
    assert_invalid(check_plan(block, geom, task(), plan), "state 0: robot_1_terrain")


@pytest.mark.parametrize("factor, valid", [(1.04, True), (1.1, False), (1.5, False)])
def test_velocity_limit_with_5_percent_slack(flat, geom, factor, valid):
    p = make_plan(geom, [(2.0, 4.0), (3.0, 4.0), (5.0, 4.0)], speed_factor=factor)
    res = check_plan(flat, geom, task(), p)
    assert res.valid == valid, res.reasons
    if not valid:
        assert_invalid(res, "v_x is %.2f x its limit" % factor)


def test_lateral_and_turn_rates_are_checked(flat, geom):
    # Robots facing +y walk along +x: lateral at 0.25 m/s is the limit.
    sideways = make_plan(geom, [(2.0, 4.0), (3.0, 4.0)], psi=0.0, speed_factor=1.1)
    res = check_plan(flat, geom, task(start_psi=0.0, goal=(3.0, 4.0), headings=(0.5 * math.pi,) * 2),
                     sideways)
    assert_invalid(res, "v_y is 1.10 x")
    xy, yaw = team_state(START, PSI)
    turn = Plan(np.array([0.0, 1.0]), np.concatenate([xy, xy]),
                np.concatenate([yaw, yaw + 0.6]))             # 0.6 rad in 1 s
    assert_invalid(check_plan(flat, geom, task(goal=START), turn), "omega is 1.20 x")


def test_mount_distance_stretched(flat, geom, plan):
    xy = plan.robots_xy.copy()
    xy[2, 1, 1] -= 0.05                     # robot 2 (at y = 3.4) 5 cm farther away
    res = check_plan(flat, geom, task(), replaced(plan, xy=xy))
    assert_invalid(res, "mount_distance")
    assert res.max_distance_error_m == pytest.approx(0.05, abs=1e-6)


@pytest.mark.parametrize("field", ["times", "xy", "yaw"])
def test_nan_in_plan(flat, geom, plan, field):
    t, xy, yaw = plan.times.copy(), plan.robots_xy.copy(), plan.robot_yaw.copy()
    {"times": t, "xy": xy[..., 0], "yaw": yaw}[field][1] = np.nan
    res = check_plan(flat, geom, task(), Plan(t, xy, yaw))
    assert_invalid(res, "NaN")


def test_empty_plan(flat, geom):
    empty = Plan(np.zeros(0), np.zeros((0, 2, 2)), np.zeros((0, 2)))
    assert_invalid(check_plan(flat, geom, task(), empty), "no states")
    assert_invalid(check_plan(flat, geom, task(), None), "no states")


def test_plan_leaving_the_map(flat, geom):
    # A straight run off the +x edge and back is invalid even on flat ground.
    p = make_plan(geom, [(2.0, 4.0), (7.9, 4.0), (5.0, 4.0)])
    assert_invalid(check_plan(flat, geom, task(), p), "segment(s) break SPEC 2")
