"""Small hand-made maps and team states shared by the core's tests.

Maps are built from their cell centres, so a test states its obstacles in map-frame metres.
Team states follow SPEC section 2: robot 1 at centre - D/2 (cos psi, sin psi), robot 2 at
centre + D/2 (cos psi, sin psi); side-by-side robots face psi + pi/2, in-line ones psi.
"""

import math
from typing import Callable, Optional, Sequence, Tuple

import numpy as np

from cqtd.io.task_file import Task, default_start_headings
from cqtd.terrain.elevation_map import ElevationMap

SIDE_BY_SIDE = 0.5 * math.pi   # robot heading minus payload yaw
IN_LINE = 0.0


def cell_centres(shape: Tuple[int, int], resolution: float,
                 origin: Sequence[float] = (0.0, 0.0)) -> Tuple[np.ndarray, np.ndarray]:
    """Map-frame x and y [ny, nx] of every cell centre of a (ny, nx) grid."""
    ny, nx = shape
    xs = origin[0] + resolution * np.arange(nx)
    ys = origin[1] + resolution * np.arange(ny)
    return np.meshgrid(xs, ys)


def build_map(size_m: Tuple[float, float], resolution: float,
              origin: Sequence[float] = (0.0, 0.0),
              terrain: Optional[Callable[[np.ndarray, np.ndarray], np.ndarray]] = None
              ) -> ElevationMap:
    """A map of ``size_m`` (x, y) metres; ``terrain(x, y)`` gives the heights (flat 0 if None)."""
    shape = (int(round(size_m[1] / resolution)), int(round(size_m[0] / resolution)))
    gx, gy = cell_centres(shape, resolution, origin)
    heights = np.zeros(shape) if terrain is None else terrain(gx, gy)
    return ElevationMap(np.asarray(heights, dtype=np.float32), resolution, origin)


def team_state(center: Sequence[float], psi: float, formation: float = SIDE_BY_SIDE,
               span: float = 1.2) -> Tuple[np.ndarray, np.ndarray]:
    """One team state: robots' xy [1, 2, 2] and headings [1, 2] for a payload pose."""
    u = 0.5 * span * np.array([math.cos(psi), math.sin(psi)])
    c = np.asarray(center, dtype=np.float64)
    xy = np.array([[c - u, c + u]])
    yaw = np.full((1, 2), psi + formation)
    return xy, yaw


def straight_task(start: Sequence[float], goal: Sequence[float], psi: float,
                  goal_psi: float = float("nan")) -> Task:
    """A task from payload xy ``start`` to ``goal`` at yaw psi, side-by-side start headings."""
    return Task(start=(float(start[0]), float(start[1]), psi),
                goal=(float(goal[0]), float(goal[1]), goal_psi),
                start_headings=default_start_headings(psi))
