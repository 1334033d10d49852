"""Planners by name, for the command line, the benchmark and the planner node.

A planner may be given *settings*: a dict of its config's fields (``AStarConfig``,
``RRTStarConfig``, ``CQTDConfig``, ``DQNPlannerConfig`` plus ``model_dir`` for ``dqn``),
validated before anything is built; a wrong key or value is a ``PlannerSettingsError`` that
names the planner and the field. ``ConfiguredPlanner(name, settings)`` is the picklable
factory the benchmark's worker processes build from.
"""

from dataclasses import dataclass, field
from typing import Any, Callable, Dict, List, NamedTuple, Optional

from cqtd.calibration import TeamGeometry
from cqtd.planning.astar import AStarConfig, AStarPlanner
from cqtd.planning.base import Planner
from cqtd.planning.rrtstar import RRTStarConfig, RRTStarPlanner


class UnknownPlannerError(ValueError):
    """A planner name that no planner answers to."""


class PlannerSettingsError(ValueError):
    """Settings a planner's config does not accept."""


def _parse(name: str, cls, settings: Dict[str, Any]):
    """``settings`` as an instance of the config class ``cls`` (pydantic or dataclass)."""
    try:
        if hasattr(cls, "model_validate"):
            return cls.model_validate(settings)
        return cls(**settings)
    except (TypeError, ValueError) as err:
        raise PlannerSettingsError("planner %s: bad settings %s: %s"
                                   % (name, settings, err)) from None


def _cqtd_config(settings: Dict[str, Any]):
    from cqtd.planning.diffusion import CQTDConfig  # torch: imported only when asked for
    return _parse("cqtd", CQTDConfig, settings)


#: What makes ``cqtd_model_only`` the model alone: no coarse route as a candidate, no search
#: when no sample is valid (samples and their repair only).
MODEL_ONLY = {"fallback": "none", "route_candidate": False}


def _cqtd_model_only_config(settings: Dict[str, Any]):
    clash = {k: v for k, v in settings.items() if k in MODEL_ONLY and v != MODEL_ONLY[k]}
    if clash:
        raise PlannerSettingsError("planner cqtd_model_only: is the model alone (%s); %s "
                                   "belongs to planner cqtd" % (MODEL_ONLY, clash))
    return _cqtd_config(dict(settings, **MODEL_ONLY))


def _cqtd(geometry: TeamGeometry, config) -> Planner:
    from cqtd.planning.diffusion import CQTDPlanner
    return CQTDPlanner(geometry, config)


def _named(planner: Planner, name: str) -> Planner:
    """The planner reporting as ``name`` (benchmark rows, plan files, node diagnostics)."""
    planner.name = name
    return planner


def _dqn_config(settings: Dict[str, Any]):
    from cqtd.planning.dqn.planner import DQNPlannerConfig
    rest = dict(settings)
    model_dir = rest.pop("model_dir", None)
    if model_dir is not None and not isinstance(model_dir, str):
        raise PlannerSettingsError("planner dqn: model_dir must be a folder path, got %r"
                                   % (model_dir,))
    return model_dir, _parse("dqn", DQNPlannerConfig, rest)


def _dqn(geometry: TeamGeometry, config) -> Planner:
    from cqtd.planning.dqn.planner import DQNPlanner
    model_dir, cfg = config
    return DQNPlanner(geometry, model_dir, cfg)


class _Entry(NamedTuple):
    config: Callable[[Dict[str, Any]], Any]        # settings -> validated config
    build: Callable[[TeamGeometry, Any], Planner]  # (geometry, config) -> planner


#: name -> how its settings are read and the planner built. The learned planners load their
#: model from models/ unless their settings name another folder.
_PLANNERS: Dict[str, _Entry] = {
    "astar": _Entry(lambda s: _parse("astar", AStarConfig, s), AStarPlanner),
    "cqtd": _Entry(_cqtd_config, _cqtd),
    # the shipped cqtd's own model, measured alone (the paper's CQTD row has no fallback)
    "cqtd_model_only": _Entry(_cqtd_model_only_config, lambda g, c: _named(
        _cqtd(g, c), "cqtd_model_only")),
    "dqn": _Entry(_dqn_config, _dqn),
    "rrtstar": _Entry(lambda s: _parse("rrtstar", RRTStarConfig, s), RRTStarPlanner),
}


def planner_names() -> List[str]:
    return sorted(_PLANNERS)


def _entry(name: str) -> _Entry:
    try:
        return _PLANNERS[name]
    except KeyError:
        raise UnknownPlannerError("unknown planner %r (available: %s)"
                                  % (name, ", ".join(planner_names()))) from None


def _config(name: str, settings: Optional[Dict[str, Any]]):
    """(the planner's entry, its validated config)."""
    entry = _entry(name)
    if settings is not None and not isinstance(settings, dict):
        raise PlannerSettingsError("planner %s: settings must be a mapping of config fields, "
                                   "got %r" % (name, settings))
    return entry, entry.config(dict(settings or {}))


def check_settings(name: str, settings: Optional[Dict[str, Any]] = None) -> None:
    """Raise ``UnknownPlannerError`` / ``PlannerSettingsError`` as ``make_planner`` would,
    without building the planner (no model is loaded)."""
    _config(name, settings)


def make_planner(name: str, geometry: TeamGeometry,
                 settings: Optional[Dict[str, Any]] = None) -> Planner:
    """Construct the planner called ``name`` for the team ``geometry``, with its config's
    defaults overridden by ``settings``. The compiled segment checks every planner runs
    are compiled (or loaded from numba's cache) here, before any timed plan."""
    from cqtd.team.cell_scan import warm_up

    entry, config = _config(name, settings)
    warm_up()
    return entry.build(geometry, config)


@dataclass(frozen=True)
class ConfiguredPlanner:
    """A registry planner with settings, as a picklable factory(geometry) -> Planner."""

    name: str
    settings: Dict[str, Any] = field(default_factory=dict)

    def __call__(self, geometry: TeamGeometry) -> Planner:
        return make_planner(self.name, geometry, self.settings)
