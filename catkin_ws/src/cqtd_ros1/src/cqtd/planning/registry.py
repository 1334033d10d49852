"""Planners by name, for the command line, the benchmark and the planner node."""

from typing import Callable, Dict, List

from cqtd.calibration import TeamGeometry
from cqtd.planning.astar import AStarPlanner
from cqtd.planning.base import Planner
from cqtd.planning.rrtstar import RRTStarPlanner


def _cqtd(geometry: TeamGeometry) -> Planner:
    from cqtd.planning.diffusion import CQTDPlanner  # torch: imported only when asked for
    return CQTDPlanner(geometry)


def _dqn(geometry: TeamGeometry) -> Planner:
    from cqtd.planning.dqn import DQNPlanner
    return DQNPlanner(geometry)


class UnknownPlannerError(ValueError):
    """A planner name that no planner answers to."""


#: name -> factory(geometry) -> Planner. The learned planners load their model from models/.
_FACTORIES: Dict[str, Callable[[TeamGeometry], Planner]] = {
    "astar": AStarPlanner,
    "cqtd": _cqtd,
    "dqn": _dqn,
    "rrtstar": RRTStarPlanner,
}


def planner_names() -> List[str]:
    return sorted(_FACTORIES)


def make_planner(name: str, geometry: TeamGeometry) -> Planner:
    """Construct the planner called ``name`` for the team ``geometry``."""
    try:
        factory = _FACTORIES[name]
    except KeyError:
        raise UnknownPlannerError("unknown planner %r (available: %s)"
                                  % (name, ", ".join(planner_names()))) from None
    return factory(geometry)
