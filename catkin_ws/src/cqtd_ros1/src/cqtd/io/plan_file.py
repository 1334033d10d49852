"""Plan files (SPEC section 4): JSON, one entry per task."""

import json
import math
import os
from dataclasses import dataclass
from typing import Any, Dict, List, Optional

import numpy as np

from cqtd.calibration import TeamGeometry
from cqtd.io.atomic import write_text_atomic
from cqtd.planning.base import Plan, PlanResult
from cqtd.team.kinematics import team_pose
from cqtd.terrain.elevation_map import ElevationMap

FORMAT = "cqtd-plan/1"


class PlanFileError(ValueError):
    """A plan file that is missing, unreadable or breaks SPEC section 4."""


@dataclass(frozen=True)
class PlanEntry:
    """One task's entry in a plan file (what the checker reads)."""

    index: int
    success: bool
    planning_time_s: float
    message: str
    plan: Optional[Plan]


def plan_to_states(emap: ElevationMap, geom: TeamGeometry, plan: Plan) -> List[Dict[str, Any]]:
    """SPEC section 4 states of a plan, heights and pitch derived on the map."""
    pose = team_pose(emap, geom, plan.robots_xy, plan.robot_yaw)
    states = []
    for k in range(len(plan)):
        robots = [[float(pose.robots_xy[k, i, 0]), float(pose.robots_xy[k, i, 1]),
                   _num(pose.robot_z[k, i]), float(pose.robot_yaw[k, i])] for i in range(2)]
        states.append({"t": float(plan.times[k]),
                       "payload": [_num(v) for v in pose.payload[k]],
                       "robots": robots})
    return states


def _num(v: float) -> Optional[float]:
    v = float(v)
    return v if math.isfinite(v) else None


def write_plan_file(path: str, planner: str, emap: ElevationMap, geom: TeamGeometry,
                    results: List[PlanResult], indices: List[int]) -> None:
    """Write results (one per task, in ``indices`` order) as a SPEC section 4 file."""
    tasks = []
    for idx, res in zip(indices, results):
        entry: Dict[str, Any] = {"index": int(idx), "success": bool(res.success),
                                 "planning_time_s": round(float(res.planning_time_s), 6),
                                 "message": res.message,
                                 "states": (plan_to_states(emap, geom, res.plan)
                                            if res.plan is not None else [])}
        if res.info:
            entry["info"] = res.info
        tasks.append(entry)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    write_text_atomic(path, json.dumps({"format": FORMAT, "planner": planner, "tasks": tasks}))


def read_plan_file(path: str) -> Dict[int, PlanEntry]:
    """Parse a plan file into entries by task index. Only t and the robots' x, y, yaw are
    read back into the ``Plan``; the checker trusts no other field."""
    if not os.path.isfile(path):
        raise PlanFileError("%s: no such plan file" % path)
    try:
        with open(path) as f:
            doc = json.load(f)
    except (OSError, ValueError) as err:
        raise PlanFileError("%s: not valid JSON (%s)" % (path, err)) from err
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise PlanFileError("%s: 'format' must be %r" % (path, FORMAT))
    if not isinstance(doc.get("tasks"), list):
        raise PlanFileError("%s: 'tasks' must be a list" % path)
    entries: Dict[int, PlanEntry] = {}
    for n, t in enumerate(doc["tasks"]):
        where = "%s: tasks[%d]" % (path, n)
        try:
            idx = int(t["index"])
            states = t.get("states") or []
            plan = None
            if states:
                times = np.array([float(s["t"]) for s in states])
                robots = np.array([[[float(v) for v in r[:2]] + [float(r[3])] for r in s["robots"]]
                                   for s in states])
                if robots.shape != (len(states), 2, 3):
                    raise ValueError("each state needs two robots [x, y, z, yaw]")
                plan = Plan(times, robots[:, :, :2], robots[:, :, 2])
            entries[idx] = PlanEntry(idx, bool(t["success"]), float(t.get("planning_time_s", 0.0)),
                                     str(t.get("message", "")), plan)
        except (KeyError, TypeError, ValueError, IndexError) as err:
            raise PlanFileError("%s: malformed entry (%s)" % (where, err)) from err
    return entries
