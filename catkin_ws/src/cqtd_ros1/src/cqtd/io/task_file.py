"""Task files (SPEC section 3): one elevation map and N transport tasks in an ``.npz``."""

import math
import os
import zipfile
from dataclasses import dataclass
from typing import List, Optional, Tuple

import numpy as np

from cqtd.angles import wrap_angle
from cqtd.io.atomic import replacing
from cqtd.terrain.elevation_map import ElevationMap, MapError


class TaskFileError(ValueError):
    """A task file that is missing, unreadable or breaks SPEC section 3."""


@dataclass(frozen=True)
class Task:
    """One transport task.

    Attributes:
        start: payload (x, y, psi) at the start (m, m, rad); psi is the heading from robot 1's
            mount to robot 2's.
        goal: payload (x, y, psi) goal; psi NaN = any yaw.
        start_headings: the robots' headings (rad) at the start, (robot 1, robot 2).
        index: the task's row in its file.
        scenario: a free-form label from the generator ("alley", "straddle", ...), "" if unknown.
    """

    start: Tuple[float, float, float]
    goal: Tuple[float, float, float]
    start_headings: Tuple[float, float]
    index: int = 0
    scenario: str = ""

    @property
    def goal_has_yaw(self) -> bool:
        return not math.isnan(self.goal[2])


def default_start_headings(start_yaw: float) -> Tuple[float, float]:
    """SPEC section 3 default: both robots side-by-side, facing psi + pi/2."""
    h = float(wrap_angle(start_yaw + 0.5 * math.pi))
    return (h, h)


@dataclass(frozen=True)
class TaskSet:
    """The contents of one task file: a map and its tasks."""

    map: ElevationMap
    tasks: List[Task]


def save_tasks(path: str, elevation_map: ElevationMap, tasks: List[Task]) -> None:
    """Write a SPEC section 3 task file (plus an optional ``scenarios`` string array)."""
    starts = np.array([t.start for t in tasks], dtype=np.float64).reshape(-1, 3)
    goals = np.array([t.goal for t in tasks], dtype=np.float64).reshape(-1, 3)
    headings = np.array([t.start_headings for t in tasks], dtype=np.float64).reshape(-1, 2)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    with replacing(path, ".npz") as tmp:
        np.savez_compressed(tmp, elevation=elevation_map.elevation.astype(np.float32),
                            resolution=np.float64(elevation_map.resolution),
                            origin=np.asarray(elevation_map.origin, dtype=np.float64),
                            starts=starts, goals=goals, start_headings=headings,
                            scenarios=np.array([t.scenario for t in tasks], dtype=str))


def load_tasks(path: str) -> TaskSet:
    """Read and validate a task file; every problem is a ``TaskFileError`` naming the key."""
    if not os.path.isfile(path):
        raise TaskFileError("%s: no such task file" % path)
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as err:
        raise TaskFileError("%s: not a readable .npz task file (%s)" % (path, err)) from err
    for key in ("elevation", "resolution", "origin", "starts", "goals"):
        if key not in arrays:
            raise TaskFileError("%s: missing key '%s' (SPEC section 3 needs elevation, "
                                "resolution, origin, starts, goals)" % (path, key))
    try:
        emap = ElevationMap(arrays["elevation"], float(np.asarray(arrays["resolution"]).reshape(-1)[0]),
                            arrays["origin"])
    except (MapError, IndexError, TypeError, ValueError) as err:
        raise TaskFileError("%s: bad map: %s" % (path, err)) from err
    starts = _rows(path, arrays, "starts", 3)
    goals = _rows(path, arrays, "goals", 3)
    if len(starts) != len(goals):
        raise TaskFileError("%s: %d starts but %d goals" % (path, len(starts), len(goals)))
    if not np.isfinite(starts).all():
        bad = int(np.nonzero(~np.isfinite(starts).all(axis=1))[0][0])
        raise TaskFileError("%s: key 'starts': task %d has a NaN or infinite value" % (path, bad))
    if not np.isfinite(goals[:, :2]).all() or np.isinf(goals[:, 2]).any():
        bad = int(np.nonzero(~np.isfinite(goals[:, :2]).all(axis=1) | np.isinf(goals[:, 2]))[0][0])
        raise TaskFileError("%s: key 'goals': task %d has a non-finite x/y (only psi may be NaN)"
                            % (path, bad))
    headings: Optional[np.ndarray] = None
    if "start_headings" in arrays:
        headings = _rows(path, arrays, "start_headings", 2)
        if len(headings) != len(starts):
            raise TaskFileError("%s: key 'start_headings' has %d rows for %d tasks"
                                % (path, len(headings), len(starts)))
        if not np.isfinite(headings).all():
            raise TaskFileError("%s: key 'start_headings' holds NaN or infinite values" % path)
    scenarios = [str(s) for s in arrays["scenarios"]] if "scenarios" in arrays \
        and len(arrays["scenarios"]) == len(starts) else [""] * len(starts)
    tasks = []
    for i in range(len(starts)):
        st = tuple(float(v) for v in starts[i])
        hd = (tuple(float(v) for v in headings[i]) if headings is not None
              else default_start_headings(st[2]))
        tasks.append(Task(start=st, goal=tuple(float(v) for v in goals[i]),  # type: ignore[arg-type]
                          start_headings=hd, index=i, scenario=scenarios[i]))  # type: ignore[arg-type]
    return TaskSet(map=emap, tasks=tasks)


def _rows(path: str, arrays: dict, key: str, width: int) -> np.ndarray:
    try:
        a = np.asarray(arrays[key], dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise TaskFileError("%s: key '%s' is not numeric" % (path, key)) from err
    if a.ndim == 1 and a.size == width:
        a = a.reshape(1, width)
    if a.ndim != 2 or a.shape[1] != width:
        raise TaskFileError("%s: key '%s' must have shape [N, %d], got %s"
                            % (path, key, width, a.shape))
    return a
