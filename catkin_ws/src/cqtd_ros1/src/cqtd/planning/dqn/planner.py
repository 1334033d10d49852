"""``dqn``: the learned baseline of Table I -- a deep Q-network over the team's payload pose
(the paper's ref. [12], deep Q-learning for cooperative object transport; the MDP:
``cqtd.planning.dqn.mdp``).

Planning is a greedy rollout of the Q-network: at each state the colliding actions are masked
out (the exact segment check; the network was trained without the mask, a collision costing a
penalty) and so are the actions leading back to a visited state (a loop guard on a
``visit_xy_m`` / ``visit_yaw_deg`` grid); it stops at the goal, at a dead end, after
``max_steps`` or at the time budget. The path is timed by ``parametrise`` (the robots'
anisotropic limits) and success is claimed only when ``check_plan`` accepts it. The model is
loaded from its folder (``cqtd.planning.dqn.folder``).
"""

import math
import time
from typing import Any, Callable, Dict, Optional, Set, Tuple

import numpy as np
import torch
from pydantic import Field

from cqtd.angles import angle_diff, wrap_angle
from cqtd.calibration import TeamGeometry
from cqtd.checking.checker import check_plan
from cqtd.config import StrictModel
from cqtd.io.task_file import Task
from cqtd.planning.base import Plan, PlanResult, PlanningFailure, timed_plan
from cqtd.planning.dqn.actions import N_ACTIONS
from cqtd.planning.dqn.folder import DQNConfig, default_model_dir, load_model
from cqtd.planning.dqn.mdp import TeamStates, make_states, observe, snap_to_goal, successors
from cqtd.planning.dqn.network import QNetwork, patch_tensor
from cqtd.team.constraints import check_segments, describe_start, evaluate_states
from cqtd.team.kinematics import closed_chain_robots
from cqtd.team.timing import parametrise
from cqtd.terrain.elevation_map import ElevationMap


class DQNPlannerConfig(StrictModel):
    """Rollout settings (the defaults are what the benchmark uses)."""

    max_steps: int = Field(400, ge=1, description="actions per task, max")
    visit_xy_m: float = Field(0.1, gt=0.0, description="m, loop-guard grid of the payload xy")
    visit_yaw_deg: float = Field(5.0, gt=0.0, description="deg, loop-guard grid of psi and h")


class DQNPlanner:
    """Greedy rollout of a trained Q-network; see the module docstring."""

    name = "dqn"

    def __init__(self, geometry: TeamGeometry, model_dir: Optional[str] = None,
                 config: DQNPlannerConfig = DQNPlannerConfig(),
                 clock: Callable[[], float] = time.perf_counter, net: Optional[QNetwork] = None,
                 model_config: Optional[DQNConfig] = None):
        """Load the model from ``model_dir`` (default ``default_model_dir()``), or use ``net``
        and ``model_config`` as given (training evaluates its network this way)."""
        self.geom = geometry
        self.cfg = config
        self.clock = clock
        if net is None or model_config is None:
            self.model_dir = model_dir or default_model_dir()
            net, model_config = load_model(self.model_dir)
        else:
            self.model_dir = model_dir or ""
        self.net = net
        self.model_config = model_config
        self.mdp = model_config.mdp

    def plan(self, emap: ElevationMap, task: Task, time_budget_s: float) -> PlanResult:
        return timed_plan(self.clock, lambda deadline: self._plan(emap, task, deadline),
                          time_budget_s)

    def _plan(self, emap: ElevationMap, task: Task, deadline: float):
        geom, mdp = self.geom, self.mdp
        if not emap.contains(task.goal[0], task.goal[1]):
            raise PlanningFailure("goal (%.2f, %.2f) is off the map" % task.goal[:2])
        xys, yaws, h = self._start(emap, task)
        state = make_states(emap, geom, mdp, np.array([task.start[:2]]), np.array([task.start[2]]),
                            np.array([h]))
        goal = np.array([task.goal], dtype=np.float64)
        visited: Set[Tuple[int, int, int, int]] = {self._key(state)}
        info: Dict[str, Any] = {"steps": 0, "masked": 0}
        for step in range(self.cfg.max_steps + 1):
            if self.clock() > deadline:
                raise PlanningFailure("time budget exceeded after %d steps" % step, info)
            reached, at_goal = snap_to_goal(emap, geom, mdp, state, goal)
            if reached[0]:
                if np.abs(at_goal.robots_xy[0] - xys[-1]).max() > 1e-9 or \
                        np.abs(at_goal.robot_yaw[0] - yaws[-1]).max() > 1e-9:
                    xys.append(at_goal.robots_xy[0])     # (not when already exactly there)
                    yaws.append(at_goal.robot_yaw[0])
                return self._finish(emap, task, xys, yaws, info)
            if step == self.cfg.max_steps:
                break
            succ = successors(emap, geom, mdp, state)
            patch, feats = observe(emap, geom, mdp, state, goal, succ.valid)
            with torch.no_grad():
                q = self.net(patch_tensor(patch), torch.from_numpy(feats))[0].numpy()
            allowed = succ.valid[0].copy()
            keys = [self._key(succ.states.take([k])) for k in range(N_ACTIONS)]
            for k in range(N_ACTIONS):
                if allowed[k] and keys[k] in visited:
                    allowed[k] = False
            info["masked"] += int(N_ACTIONS - allowed.sum())
            if not allowed.any():
                raise PlanningFailure("dead end after %d steps at (%.2f, %.2f): every action "
                                      "collides or returns to a visited state"
                                      % (step, state.center[0, 0], state.center[0, 1]), info)
            a = int(np.argmax(np.where(allowed, q, -np.inf)))
            state = succ.pick(np.array([a]))
            visited.add(keys[a])
            xys.append(state.robots_xy[0])
            yaws.append(state.robot_yaw[0])
            info["steps"] = step + 1
        raise PlanningFailure("goal not reached within %d steps" % self.cfg.max_steps, info)

    def _start(self, emap: ElevationMap, task: Task):
        """The start state, and a turn in place onto the side-by-side line when the task's
        start headings are not both on it (the MDP keeps both robots on one heading h).
        Returns (robots' xy [2, 2] per state, headings [2] per state, h)."""
        geom = self.geom
        xy = closed_chain_robots(emap, geom, np.array([task.start[:2]]), np.array([task.start[2]]),
                                 iterations=self.mdp.chain_iterations)
        yaw0 = np.array([task.start_headings], dtype=np.float64)
        first = evaluate_states(emap, geom, xy, yaw0)
        if first.violations[0]:
            raise PlanningFailure("start %s" % describe_start(emap, geom, xy[0], yaw0[0],
                                                             int(first.violations[0])))
        side = task.start[2] + 0.5 * math.pi
        # The side-by-side heading (facing either way) nearest robot 1's start heading.
        d = float(angle_diff(side, yaw0[0, 0]))
        d = (d + 0.5 * math.pi) % math.pi - 0.5 * math.pi
        target = np.full(2, yaw0[0, 0] + d)
        xys, yaws = [xy[0]], [yaw0[0]]
        if np.abs(angle_diff(target, yaw0[0])).max() > 1e-9:
            if check_segments(emap, geom, xy, yaw0, xy, target[None]).violations[0]:
                raise PlanningFailure("cannot turn the robots onto the side-by-side line at "
                                      "the start")
            xys.append(xy[0])
            yaws.append(target)
        return xys, yaws, float(target[0])

    def _finish(self, emap: ElevationMap, task: Task, xys, yaws, info):
        xy, yaw = np.array(xys), np.array(yaws)
        times = parametrise(xy, yaw, self.geom.velocity_limits)
        plan = Plan(times, xy, yaw)
        check = check_plan(emap, self.geom, task, plan)
        info = dict(info, states=len(times))
        if not check.valid:
            raise PlanningFailure("the rollout reached the goal but its plan is invalid: %s"
                                  % "; ".join(check.reasons), info)
        return plan, info

    def _key(self, state: TeamStates) -> Tuple[int, int, int, int]:
        xy_step = self.cfg.visit_xy_m
        yaw_step = math.radians(self.cfg.visit_yaw_deg)
        return (int(round(state.center[0, 0] / xy_step)), int(round(state.center[0, 1] / xy_step)),
                int(round(float(wrap_angle(state.psi[0])) / yaw_step)),
                int(round(float(wrap_angle(state.heading[0] - state.psi[0])) / yaw_step)))
