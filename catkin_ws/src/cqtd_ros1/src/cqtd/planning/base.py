"""The ``Planner`` interface every planner implements, and the values it returns."""

from dataclasses import dataclass, field
from typing import Any, Callable, Dict, Optional, Tuple

import numpy as np

from cqtd.io.task_file import Task
from cqtd.terrain.elevation_map import ElevationMap

try:  # Python >= 3.8
    from typing import Protocol, runtime_checkable
except ImportError:  # pragma: no cover
    from typing_extensions import Protocol, runtime_checkable  # type: ignore


@dataclass(frozen=True, eq=False)  # holds arrays: compare fields explicitly
class Plan:
    """A time-stamped team trajectory of L states in the map frame.

    Attributes:
        times: [L] s from the start, strictly increasing, times[0] == 0.
        robots_xy: [L, 2, 2] robots' (x, y), m.
        robot_yaw: [L, 2] robots' headings, rad.
    """

    times: np.ndarray
    robots_xy: np.ndarray
    robot_yaw: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.times)
        if np.shape(self.robots_xy) != (n, 2, 2) or np.shape(self.robot_yaw) != (n, 2):
            raise ValueError("plan arrays disagree: %d times, robots_xy %s, robot_yaw %s"
                             % (n, np.shape(self.robots_xy), np.shape(self.robot_yaw)))

    def __len__(self) -> int:
        return len(self.times)

    @property
    def duration(self) -> float:
        return float(self.times[-1]) if len(self.times) else 0.0


@dataclass(frozen=True, eq=False)  # holds arrays: compare fields explicitly
class PlanResult:
    """What a planner returns for one task.

    Attributes:
        success: the planner believes the plan valid (the checker decides).
        plan: the trajectory; None when ``success`` is False and nothing was found.
        planning_time_s: wall time spent on this task, s.
        message: why it failed, or notes ("" when none).
        info: planner-specific figures (expansions, fallback used, ...), JSON-serialisable.
    """

    success: bool
    plan: Optional[Plan]
    planning_time_s: float
    message: str = ""
    info: Dict[str, Any] = field(default_factory=dict)


def plan_source(info: Dict[str, Any]) -> str:
    """What produced a plan, from its ``PlanResult.info``: ``source`` (the cqtd planner's
    "sample", "route", "repair" or "astar"), with "with 0.10 m margin"
    (``fallback_margin_m``; "with margin" where older results lack it) or "without margin"
    when ``fallback_margin`` says which search found it; "" when the planner does not say.
    The benchmark's tables and the plan message on the robots use it."""
    if not info.get("source"):
        return ""
    label = str(info["source"])
    if "fallback_margin" in info:
        if not info["fallback_margin"]:
            label += " without margin"
        elif "fallback_margin_m" in info:
            label += " with %.2f m margin" % float(info["fallback_margin_m"])
        else:
            label += " with margin"
    return label


@runtime_checkable
class Planner(Protocol):
    """A team planner. Construct it once (model loading is not planning time), then call
    ``plan`` per task; it must return within about ``time_budget_s`` and never raise for a
    task it cannot solve (it returns ``success=False`` with a message instead)."""

    name: str

    def plan(self, emap: ElevationMap, task: Task, time_budget_s: float) -> PlanResult:
        """Plan the transport of ``task`` on ``emap`` within ``time_budget_s`` seconds."""
        ...


class PlanningFailure(Exception):
    """Raised inside a planner's search for a task it cannot solve; ``timed_plan`` turns it
    into a failed ``PlanResult`` with this message and ``info``."""

    def __init__(self, message: str, info: Optional[Dict[str, Any]] = None):
        super().__init__(message)
        self.info = info or {}


def timed_plan(clock: Callable[[], float], solve: Callable[[float], Tuple[Plan, Dict[str, Any]]],
               time_budget_s: float) -> PlanResult:
    """Run ``solve(deadline)`` (deadline = now + ``time_budget_s`` on ``clock``), returning
    (plan, info), as a ``PlanResult`` timed on ``clock``; a ``PlanningFailure`` it raises is a
    failed result with its message and info."""
    t0 = clock()
    try:
        plan, info = solve(t0 + time_budget_s)
    except PlanningFailure as fail:
        return PlanResult(False, None, clock() - t0, str(fail), fail.info)
    return PlanResult(True, plan, clock() - t0, "", info)

