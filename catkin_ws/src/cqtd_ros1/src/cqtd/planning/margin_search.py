"""The ``cqtd`` planner's search: ``astar`` on the team widened by each margin in turn (largest
first, each at most a share of the budget left), then on the true team.

A plan of the widened team keeps room for tracking error around obstacles (the robots' few cm
no longer touch them when the plan is driven); every plan it returns is checked with the true
geometry. ``info["fallback_margin"]`` says whether a widened search found it and
``info["fallback_margin_m"]`` its margin (0 for the true team).

``MarginSearch`` is a ``Planner``: the ``cqtd`` planner runs it in-process after the model
(``search: "after"``) or in a worker process beside the model (``search: "parallel"``, built
there by the picklable ``MarginSearchFactory``).
"""

import time
from dataclasses import dataclass, field
from typing import Callable, Dict, List, Sequence

from cqtd.calibration import TeamGeometry
from cqtd.checking.checker import check_plan
from cqtd.io.task_file import Task
from cqtd.planning.base import PlanResult
from cqtd.terrain.elevation_map import ElevationMap


class MarginSearch:
    """``astar`` with each margin in turn, then without (see the module docstring)."""

    name = "astar"

    def __init__(self, geometry: TeamGeometry, margins_m: Sequence[float] = (0.10,),
                 margin_share: float = 0.5, clock: Callable[[], float] = time.perf_counter):
        self.geom = geometry
        self.margins = sorted((float(m) for m in margins_m if m > 0), reverse=True) \
            if margin_share > 0 else []
        self.share = float(margin_share)
        self.clock = clock
        self._astar: Dict[float, object] = {}

    def planner(self, margin_m: float = 0.0):
        """The ``astar`` of the team widened by ``margin_m`` (0: the true team), built once."""
        if margin_m not in self._astar:
            from cqtd.planning.astar import AStarPlanner

            self._astar[margin_m] = AStarPlanner(
                self.geom.widened(margin_m) if margin_m > 0 else self.geom)
        return self._astar[margin_m]

    def plan(self, emap: ElevationMap, task: Task, time_budget_s: float) -> PlanResult:
        t0 = self.clock()
        for margin in self.margins:
            left = time_budget_s - (self.clock() - t0)
            if left <= 0.0:
                break
            res = self.planner(margin).plan(emap, task, self.share * left)
            if res.success and res.plan is not None \
                    and check_plan(emap, self.geom, task, res.plan).valid:
                return PlanResult(True, res.plan, self.clock() - t0, res.message, dict(
                    res.info, fallback_margin=True, fallback_margin_m=margin))
        left = time_budget_s - (self.clock() - t0)
        info = {"fallback_margin": False, "fallback_margin_m": 0.0}
        if left <= 0.0:
            return PlanResult(False, None, self.clock() - t0, "time budget spent", info)
        res = self.planner().plan(emap, task, left)
        return PlanResult(res.success, res.plan, self.clock() - t0, res.message,
                          dict(res.info, **info))


@dataclass(frozen=True)
class MarginSearchFactory:
    """Picklable ``factory(geometry) -> MarginSearch`` (for a worker process)."""

    margins_m: List[float] = field(default_factory=lambda: [0.10])
    margin_share: float = 0.5

    def __call__(self, geometry: TeamGeometry) -> MarginSearch:
        return MarginSearch(geometry, self.margins_m, self.margin_share)
