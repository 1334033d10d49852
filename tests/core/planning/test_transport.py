"""The transport goal loop (cqtd.planning.transport): its states and decisions driven directly
through scripted inputs, and the same scenarios through cqtd.execution (the benchmark's closed
loop, which runs the same class): the same decisions in the same order.

Maps are 8 m x 8 m; the team starts side-by-side at (2, 4) (payload axis along -y, robots facing
+x) and goes 4 m along +x.
"""

import math
import os
import re

import numpy as np
import pytest
import yaml

from cqtd.execution import ExecutionConfig, execute_plan
from cqtd.planning.astar import AStarPlanner
from cqtd.planning.base import Plan, PlanResult
from cqtd.planning.transport import (ABORTED, DONE, ENDED, FOLLOWING, HOLDING, PLANNING,
                                     PREEMPTED, REPLANNING, WAITING, Transport, TransportConfig)
from cqtd.safety.monitor import PayloadMonitor, SafetyConfig, SafetyLevel
from cqtd.team.kinematics import closed_chain_robots
from cqtd.team.timing import parametrise
from cqtd.tracking.reference import sample_plan

from team_maps import build_map, straight_task

from repo_paths import ROOT  # noqa: E402

REPO = str(ROOT)
PSI = -0.5 * math.pi
RATE = 20.0


def flat_map():
    return build_map((8.0, 8.0), 0.1, (0.05, 0.05))


def task():
    return straight_task((2.0, 4.0), (6.0, 4.0), PSI)


def offset_plan(geom, offset=0.7):
    """Both robots walk from x = 2 to 6, ``offset`` m to the left of where the team stands."""
    x = np.linspace(2.0, 6.0, 9)
    xy = np.stack([np.stack([x, np.full_like(x, 4.6 + offset)], axis=1),
                   np.stack([x, np.full_like(x, 3.4 + offset)], axis=1)], axis=1)
    yaw = np.zeros((9, 2))
    return Plan(parametrise(xy, yaw, geom.velocity_limits), xy, yaw)


def stretch_plan():
    """Robot 2 walks 1 m off sideways while robot 1 stands: the payload is stretched."""
    xy = np.array([[[2.0, 4.6], [2.0, 3.4]], [[2.0, 4.6], [2.0, 2.4]]])
    return Plan(np.array([0.0, 8.0]), xy, np.zeros((2, 2)))


def shape(decisions):
    """The decisions as (state, reason) with the numbers masked (the simulated estimates and
    the scripted poses differ in the last centimetres)."""
    return [(d.state, re.sub(r"\d+(\.\d+)?", "#", d.reason)) for d in decisions]


def drive(geom, cfg, plan, replanner, follows, until=60.0):
    """The transport on scripted inputs: fused poses where ``follows(plan_id)`` says the team
    is on its reference (exactly there), else where it stands; the real safety monitor's verdict
    on those poses; ticks at 20 Hz; each plan request answered at once (the first with
    ``plan``, replans by ``replanner``)."""
    emap, t = flat_map(), task()
    tr = Transport(cfg, geom, None)
    assert tr.on_map(0.0, emap) == ""
    tr.start(0.0, t.goal, 20.0, any_yaw=True)
    monitor = PayloadMonitor(SafetyConfig(), geom, emap)
    xy = closed_chain_robots(emap, geom, np.array([t.start[:2]]), np.array([t.start[2]]))[0]
    yaw = np.array(t.start_headings, dtype=float)
    plans = 0
    for k in range(int(until * RATE)):
        now = k / RATE
        current = tr.executive.plan
        if current is not None and follows(tr.plan_id):
            ref = sample_plan(current, tr.executive.clock.t_ref)
            xy, yaw = ref.xy, ref.yaw
        poses = [(float(xy[i, 0]), float(xy[i, 1]), float(yaw[i])) for i in range(2)]
        for i in range(2):
            assert tr.on_pose(i, now, *poses[i])
        status = monitor.update(now, poses, [now, now], [True, True], [now, now])
        tr.on_safety(now, int(status.level), status.latched, status.reasons)
        tr.tick(now)
        req = tr.request
        if req is not None:
            res = PlanResult(True, plan, 0.0) if not req.replan else \
                replanner.plan(req.map, req.task, req.time_budget)
            plans += int(res.success)
            tr.on_plan_result(now, req, res, "plan-%d" % plans)
        if tr.state in ENDED:
            break
    return tr


@pytest.mark.parametrize("scenario", ["deviation_replans", "stop_aborts"])
def test_the_class_and_the_benchmarks_closed_loop_decide_alike(geom, scenario):
    """A plan beside the team: it strayed, replans from where it stands and reaches the goal.
    A plan that stretches the payload: the monitor's latched STOP aborts the goal, naming it."""
    if scenario == "deviation_replans":
        plan, follows = offset_plan(geom), (lambda pid: pid != "plan-1")
        overrides = {"replan_cooldown": 0.0}   # no cooldown: it replans before it moves
    else:
        plan, follows, overrides = stretch_plan(), (lambda pid: True), {}
    direct = drive(geom, TransportConfig(goal_tolerance=0.2, **overrides), plan,
                   AStarPlanner(geom), follows)
    run = execute_plan(flat_map(), geom, task(), plan, seed=7,
                       config=ExecutionConfig(**overrides), replanner=AStarPlanner(geom),
                       time_budget=20.0)
    expected = {
        "deviation_replans": [
            (WAITING, ""), (PLANNING, ""), (FOLLOWING, ""),
            (REPLANNING, "team strayed # m from the plan"),
            (FOLLOWING, "team strayed # m from the plan"), (DONE, "goal reached")],
        "stop_aborts": [
            (WAITING, ""), (PLANNING, ""), (FOLLOWING, ""),
            (ABORTED, "team STOP: mount-distance error # m > # m (clear_stop, then send the "
                      "goal again: it plans from where the team stands)")]}[scenario]
    assert shape(direct.decisions) == expected
    assert shape(run.decisions) == expected
    if scenario == "deviation_replans":
        assert direct.executive.replans == run.replans == 1
        assert run.success, run.message
    else:
        assert run.stopped and not run.success and run.replans == 0
    # planning starts once the monitor has settled (its start-up STOP), in both
    assert direct.decisions[1].t == pytest.approx(run.decisions[1].t, abs=0.1)


def test_without_a_replanner_the_run_holds_retries_and_aborts(geom):
    """Holding after a failed replan, the trackers still report their error on the old plan:
    with the default thresholds the monitor STOPs; with looser ones the retries run out."""
    strict = execute_plan(flat_map(), geom, task(), offset_plan(geom), seed=7,
                          config=ExecutionConfig(replan_cooldown=0.0, max_replans=2))
    assert [d.state for d in strict.decisions][-2:] == [HOLDING, ABORTED]
    assert strict.stopped and "tracking error" in strict.decisions[-1].reason
    cfg = ExecutionConfig.model_validate({
        "replan_cooldown": 0.0, "max_replans": 2,
        "safety": {"tracking_error_slow": 2.0, "tracking_error_stop": 3.0}})
    run = execute_plan(flat_map(), geom, task(), offset_plan(geom), seed=7, config=cfg)
    states = [d.state for d in run.decisions]
    assert states == [WAITING, PLANNING, FOLLOWING, REPLANNING, HOLDING, REPLANNING, HOLDING,
                      ABORTED]
    assert run.replans == 2 and not run.success and not run.stopped
    assert "no replan left (max_replans 2)" in run.message
    assert "transport aborted" in run.message


# ----------------------------------------------------------------------------- unit tests
class Team:
    """Scripted inputs: both robots' poses and an OK verdict at every tick."""

    def __init__(self, geom, cfg=None):
        self.tr = Transport(cfg or TransportConfig(), geom, None)
        t = task()
        self.xy = closed_chain_robots(flat_map(), geom, np.array([t.start[:2]]),
                                      np.array([t.start[2]]))[0]
        self.yaw = np.array(t.start_headings, dtype=float)
        self.now = 0.0
        self.level, self.latched, self.reasons = SafetyLevel.OK, False, ()

    def tick(self, n=1, poses=True):
        for _ in range(n):
            self.now += 1.0 / RATE
            if poses:
                for i in range(2):
                    self.tr.on_pose(i, self.now, self.xy[i, 0], self.xy[i, 1], self.yaw[i])
            self.tr.on_safety(self.now, self.level, self.latched, self.reasons)
            out = self.tr.tick(self.now)
        return out

    def answer(self, result):
        req = self.tr.request
        assert req is not None
        assert self.tr.on_plan_result(self.now, req, result, "p%d" % len(self.tr.decisions))
        return req


def straight(geom, end=(6.0, 4.0)):
    """From the team's start to ``end`` (payload), side-by-side."""
    x = np.linspace(2.0, end[0], 9)
    xy = np.stack([np.stack([x, np.full_like(x, end[1] + 0.6)], axis=1),
                   np.stack([x, np.full_like(x, end[1] - 0.6)], axis=1)], axis=1)
    yaw = np.zeros((9, 2))
    return Plan(parametrise(xy, yaw, geom.velocity_limits), xy, yaw)


def test_a_goal_waits_for_its_inputs_and_names_what_is_missing(geom):
    team = Team(geom, TransportConfig(wait_for_inputs=1.0))
    team.tr.start(0.0, (6.0, 4.0, float("nan")), any_yaw=True)
    assert team.tr.state == WAITING
    team.tick(3)
    assert team.tr.state == WAITING and team.tr.request is None      # no map yet
    team.tr.reject_map("no layer 'elevation'")
    team.tick(20)
    assert team.tr.state == ABORTED
    assert team.tr.reason == "no map (no layer 'elevation') within 1.0 s"
    team.tr.start(team.now, (float("nan"), 4.0, 0.0))
    assert team.tr.state == ABORTED and team.tr.reason == "goal holds NaN or infinite values"
    assert not team.tr.on_pose(0, team.now, float("nan"), 0.0, 0.0)  # dropped
    assert "all NaN" in team.tr.on_map(team.now, build_map((8.0, 8.0), 0.1, (0.05, 0.05),
                                                           lambda x, y: x * np.nan))
    assert team.tr.map is None
    team.tr.on_map(team.now, flat_map())
    team.now += 1.0                                     # the poses are old now
    team.tr.start(team.now, (6.0, 4.0, 0.0), time_budget=0.0)
    team.tick(5, poses=False)
    assert team.tr.state == WAITING
    team.level = SafetyLevel.STOP
    team.reasons = ("STOP: starting: every input present, settling for 2.0 s",)
    team.tick(2)
    assert team.tr.state == WAITING                     # a start-up STOP: not ready yet
    assert "settling" in team.tr.missing_input(team.now)
    team.level, team.reasons = SafetyLevel.OK, ()
    team.tick()
    req = team.tr.request
    assert team.tr.state == PLANNING and not req.replan
    assert req.time_budget == TransportConfig().time_budget    # 0 = the config's
    assert req.task.start == pytest.approx((2.0, 4.0, PSI))
    team.answer(PlanResult(False, None, 0.1, "start in collision"))
    assert team.tr.state == ABORTED and team.tr.reason == "planning failed: start in collision"


def test_a_failed_replan_holds_and_is_retried_after_the_cooldown_until_none_is_left(geom):
    """The named bug: the node retried a failed replan back to back, past max_replans and
    the cooldown (its last clock step, stale while the team held, kept asking)."""
    team = Team(geom, TransportConfig(replan_cooldown=1.0, max_replans=2))
    team.tr.on_map(0.0, flat_map())
    team.tr.start(0.0, (6.0, 4.0, float("nan")), any_yaw=True)
    team.tick()
    team.answer(PlanResult(True, straight(geom), 0.0))
    team.tick(int(1.2 * RATE))                  # past the cooldown
    team.xy = team.xy + np.array([0.0, 0.7])    # pushed aside
    team.tick()
    assert team.tr.state == REPLANNING and "strayed" in team.tr.reason
    team.answer(PlanResult(False, None, 0.5, "no path"))
    assert team.tr.state == HOLDING and team.tr.reason == "replan failed: no path"
    out = team.tick(int(0.9 * RATE) - 1)
    assert team.tr.state == HOLDING and not out.active         # holds: no retry yet
    team.tick(4)
    assert team.tr.state == REPLANNING and team.tr.reason == "retry after replan failed: no path"
    team.answer(PlanResult(False, None, 0.5, "no path"))
    assert team.tr.executive.replans == 2
    team.tick(int(1.1 * RATE))
    assert team.tr.state == ABORTED
    assert team.tr.reason == "replan failed: no path; no replan left (max_replans 2)"


def test_teleop_holds_the_clock_and_the_hand_back_replans_from_where_the_team_is(geom):
    team = Team(geom, TransportConfig(replan_cooldown=0.5))
    team.tr.on_map(0.0, flat_map())
    team.tr.start(0.0, (6.0, 4.0, float("nan")), any_yaw=True)
    assert team.tr.request_replan() == (False, "no transport in progress")
    team.tick()
    team.answer(PlanResult(True, straight(geom), 0.0))
    assert team.tick().active
    team.tr.on_mux(0, "teleop")
    out = team.tick(10)
    assert not out.active and out.rate == 0.0 and team.tr.state == FOLLOWING
    team.xy = team.xy + np.array([0.0, 0.3])
    team.tr.on_mux(0, "auto")
    out = team.tick()
    assert not out.active                       # held until the replan
    req = team.tr.request
    assert team.tr.state == REPLANNING and req.note == "teleop handed back"
    assert req.task.start[1] == pytest.approx(4.3)                    # from where it is
    team.answer(PlanResult(True, straight(geom, (6.0, 4.3)), 0.0))
    assert team.tr.state == FOLLOWING and team.tick().active
    assert team.tr.request_replan() == (True, "replan requested")
    team.tick()
    assert team.tr.state == REPLANNING and team.tr.reason == "requested"
    stale = team.tr.request
    team.tr.preempt(team.now)
    assert team.tr.state == PREEMPTED
    assert not team.tr.on_plan_result(team.now, stale, PlanResult(True, straight(geom), 0.0))
    assert team.tr.state == PREEMPTED and not team.tick().active


def test_a_map_that_blocks_the_rest_of_the_path_replans_and_a_lost_verdict_aborts(geom):
    team = Team(geom, TransportConfig(replan_cooldown=0.0))
    team.tr.on_map(0.0, flat_map())
    team.tr.start(0.0, (6.0, 4.0, float("nan")), any_yaw=True)
    team.tick()
    team.answer(PlanResult(True, straight(geom), 0.0))
    team.tick(2)

    def wall(x, y):
        h = np.zeros_like(x)
        h[np.abs(x - 4.0) <= 0.15] = 1.0
        return h
    assert team.tr.on_map(team.now, build_map((8.0, 8.0), 0.1, (0.05, 0.05), wall)) == ""
    team.tick()
    assert team.tr.state == REPLANNING
    assert team.tr.reason == "the map changed under the remaining path"
    team.answer(PlanResult(True, straight(geom), 0.0))
    team.tick()
    team.now += 0.5                              # the monitor went silent
    for i in range(2):
        team.tr.on_pose(i, team.now, team.xy[i, 0], team.xy[i, 1], team.yaw[i])
    team.tr.tick(team.now)
    assert team.tr.state == ABORTED
    assert team.tr.reason.startswith("no safety verdict for 0.5")


def test_planner_yaml_is_the_transport_config_and_execution_shares_its_loop_settings():
    with open(os.path.join(REPO, "catkin_ws", "src", "cqtd_ros1", "config", "planner.yaml")) as f:
        data = yaml.safe_load(f)
    assert TransportConfig.model_validate(data) == TransportConfig()
    assert set(data) == set(TransportConfig.model_fields)
    for key in ("replan_deviation", "replan_cooldown", "max_replans", "wait_for_inputs"):
        assert ExecutionConfig.model_fields[key].default == TransportConfig.model_fields[
            key].default, key
    with pytest.raises(ValueError):
        ExecutionConfig(replan_deviation=0.0)
