"""Running one transport: plan from where the team is, keep the shared clock, decide replans.

``TransportExecutive`` is the clock and replan policy under ``cqtd.planning.transport.Transport``
(the goal loop the team planner node and the benchmark's closed loop run). ``plan_from`` turns the
team's current fused poses into a task (start = the payload pose and the robots' headings as
they are) and plans it; ``step`` advances the shared progress clock from the robots' lag behind
their references and says when to replan: the team strayed from the plan, the map changed under
the remaining path, or someone asked.
"""

import math
from dataclasses import dataclass
from typing import Any, Dict, Optional, Tuple

import numpy as np
from pydantic import Field, model_validator

from cqtd.angles import angle_diff
from cqtd.calibration import TeamGeometry
from cqtd.config import StrictModel
from cqtd.io.task_file import Task
from cqtd.planning.base import Plan, Planner, PlanResult
from cqtd.team.cell_scan import warm_up
from cqtd.team.constraints import check_segments
from cqtd.terrain.elevation_map import ElevationMap
from cqtd.tracking.progress import ProgressClock, ProgressConfig
from cqtd.tracking.reference import sample_plan


class ExecutiveConfig(StrictModel):
    """Team planner settings (config/planner.yaml)."""


    planner: str = Field("cqtd", min_length=1,
                         description="planner name (cqtd, astar, rrtstar, dqn)")
    planner_settings: Dict[str, Any] = Field(
        default_factory=dict, description="the planner's config fields to override "
                                          "(cqtd.planning.registry); {} = its defaults")
    time_budget: float = Field(10.0, gt=0.0, le=600.0, description="s per planning call")
    replan_deviation: float = Field(0.5, gt=0.0, le=5.0,
                                    description="m: replan when a robot is this far off its "
                                                "reference")
    replan_cooldown: float = Field(3.0, ge=0.0, le=60.0, description="s between replans")
    max_replans: int = Field(10, ge=0, le=1000, description="per transport goal")
    goal_tolerance: float = Field(0.2, gt=0.0, le=1.0, description="m: payload at the goal")
    goal_yaw_tolerance_deg: float = Field(15.0, gt=0.0, le=180.0, description="deg")
    progress: ProgressConfig = ProgressConfig()

    @model_validator(mode="after")
    def _settings_fit_the_planner(self) -> "ExecutiveConfig":
        if self.planner_settings:  # a wrong field is a start-up error, like an unknown key
            from cqtd.planning.registry import check_settings

            check_settings(self.planner, self.planner_settings)
        return self


@dataclass(frozen=True)
class StepResult:
    """One tick of the executive.

    Attributes:
        t_ref: s along the plan; rate: the clock's rate (1 on schedule, 0 held).
        lag: m, the worse robot's distance from its reference.
        done: the plan is complete and the payload at the goal.
        replan: why a replan is due ("" if none).
    """

    t_ref: float
    rate: float
    lag: float
    done: bool
    replan: str


def payload_pose(robots_xy: np.ndarray) -> Tuple[float, float, float]:
    """Payload (x, y, psi) from the robots' xy [2, 2] (planar mid-point, robot 1 -> robot 2)."""
    d = robots_xy[1] - robots_xy[0]
    c = robots_xy.mean(axis=0)
    return float(c[0]), float(c[1]), math.atan2(float(d[1]), float(d[0]))


class TransportExecutive:
    """One goal at a time: plan, follow with the shared clock, replan when needed.

    ``planner`` runs ``plan_from``; a driver that plans elsewhere (``cqtd.planning.transport``)
    hands its results to ``adopt``."""

    def __init__(self, config: ExecutiveConfig, geometry: TeamGeometry,
                 planner: Optional[Planner]):
        self.cfg = config
        self.geom = geometry
        self.planner = planner
        self.clock = ProgressClock(config.progress)
        self.plan: Optional[Plan] = None
        self.goal: Optional[Tuple[float, float, float]] = None
        self.replans = 0
        self._last_plan_time = -math.inf
        self._replan_request = ""
        # the path checks on a new map (map_blocks_remaining_path) run compiled loops: compile
        # or load them now, not inside the clock's lock (0.35 s from numba's cache here)
        warm_up()

    def plan_from(self, now: float, emap: ElevationMap, goal: Tuple[float, float, float],
                  robots_xy: np.ndarray, robot_yaw: np.ndarray,
                  time_budget: Optional[float] = None) -> PlanResult:
        """Plan from the robots' current poses to the payload ``goal`` (x, y, psi; psi NaN =
        any yaw) with this executive's planner. On success the plan becomes current and the
        clock restarts at ``now``."""
        task = self.task_from(robots_xy, robot_yaw, goal)
        result = self.planner.plan(emap, task, time_budget or self.cfg.time_budget)
        self.adopt(now, now, goal, result)
        return result

    @staticmethod
    def task_from(robots_xy: np.ndarray, robot_yaw: np.ndarray,
                  goal: Tuple[float, float, float]) -> Task:
        """The task from the robots' poses (start = their payload pose and headings) to
        ``goal``."""
        start = payload_pose(np.asarray(robots_xy, dtype=np.float64))
        return Task(start=start, goal=tuple(goal),  # type: ignore[arg-type]
                    start_headings=(float(robot_yaw[0]), float(robot_yaw[1])))

    def adopt(self, requested_at: float, now: float, goal: Tuple[float, float, float],
              result: PlanResult, replan: bool = False) -> None:
        """A planning call's ``result`` for ``goal``, asked for at ``requested_at`` (the
        cooldown counts from there; a pending replan request is settled): on success the plan
        becomes current and the clock restarts at ``now``. ``replan``: count it as one."""
        self.goal = tuple(goal)  # type: ignore[assignment]
        self._last_plan_time = requested_at
        self._replan_request = ""
        if replan:
            self.replans += 1
        if result.success and result.plan is not None:
            self.plan = result.plan
            self.clock.reset(now, result.plan.duration)

    def clear(self) -> None:
        self.plan = None
        self.goal = None
        self.replans = 0

    def request_replan(self, reason: str = "requested") -> None:
        self._replan_request = reason

    def map_blocks_remaining_path(self, emap: ElevationMap) -> bool:
        """Whether a new map makes the rest of the current plan invalid (SPEC 2 rules)."""
        if self.plan is None:
            return False
        k = max(0, int(np.searchsorted(self.plan.times, self.clock.t_ref, side="right")) - 1)
        xy, yaw = self.plan.robots_xy[k:], self.plan.robot_yaw[k:]
        if len(xy) < 2:
            return False
        return bool(check_segments(emap, self.geom, xy[:-1], yaw[:-1], xy[1:], yaw[1:]
                                   ).violations.any())

    def at_goal(self, robots_xy: np.ndarray) -> bool:
        if self.goal is None:
            return False
        x, y, psi = payload_pose(np.asarray(robots_xy, dtype=np.float64))
        ok = math.hypot(x - self.goal[0], y - self.goal[1]) <= self.cfg.goal_tolerance
        if not math.isnan(self.goal[2]):
            ok = ok and abs(float(angle_diff(psi, self.goal[2]))) <= math.radians(
                self.cfg.goal_yaw_tolerance_deg)
        return ok

    def step(self, now: float, robots_xy: Optional[np.ndarray], hold: bool = False
             ) -> StepResult:
        """Advance the shared clock. ``robots_xy`` None (no fresh poses) or ``hold`` (safety
        STOP) keeps the clock where it is."""
        if self.plan is None:
            return StepResult(0.0, 0.0, float("nan"), False, "")
        if robots_xy is None or hold:
            self.clock.hold(now)
            return StepResult(self.clock.t_ref, 0.0, float("nan"), self.clock.done, "")
        ref_xy = sample_plan(self.plan, self.clock.t_ref).xy
        lag = float(np.linalg.norm(np.asarray(robots_xy) - ref_xy, axis=1).max())
        end_xy = self.plan.robots_xy[-1]
        final_ok = float(np.linalg.norm(np.asarray(robots_xy) - end_xy, axis=1).max()) \
            <= self.cfg.progress.goal_tolerance
        self.clock.update(now, lag, final_ok)
        reason = self._replan_request
        if not reason and lag > self.cfg.replan_deviation:
            reason = "team strayed %.2f m from the plan" % lag
        if reason and (now - self._last_plan_time < self.cfg.replan_cooldown
                       or self.replans >= self.cfg.max_replans) and reason != "requested":
            reason = ""
        return StepResult(self.clock.t_ref, self.clock.rate, lag,
                          self.clock.done and self.at_goal(robots_xy), reason)
