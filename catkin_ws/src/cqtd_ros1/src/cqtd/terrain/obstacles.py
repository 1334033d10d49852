"""Obstacle shapes for the terrain generator, drawn into elevation grids, and their metadata.

Every ``draw_*`` function works on full grids: ``gx``, ``gy`` [ny, nx] are the map-frame x, y
(m) of the cell centres, ``ground`` [ny, nx] the ground's elevation (m) that obstacle heights
are measured from, and ``elevation`` [ny, nx] the grid being drawn into (modified in place).
A cell belongs to a shape when its centre lies inside it. Yaws are rad, REP 103.
"""

import math
from dataclasses import dataclass
from typing import List, Tuple

import numpy as np


@dataclass(frozen=True)
class Obstacle:
    """One placed obstacle, as a (rotated) rectangle or disc in the map frame.

    Attributes:
        kind: "wall", "alley" (the free corridor between walls), "log", "rock", "ramp",
            "unknown" (a NaN patch).
        center: (x, y), m.
        yaw: direction of the ``length`` side, rad.
        length, width: m (a disc's diameter twice for rocks and NaN patches).
        height: m above the local ground (a ramp's plateau height; 0 for "alley", "unknown").
    """

    kind: str
    center: Tuple[float, float]
    yaw: float
    length: float
    width: float
    height: float


@dataclass(frozen=True)
class Barrier:
    """A wall across the whole map, perpendicular to the travel axis, with one gate.

    Attributes:
        kind: "alley" (gate narrower than the side-by-side team, lined by corridor walls) or
            "straddle" (gate wider than the team, a low log along the axis in its middle).
        offset: s, m along the travel axis from the layout's axis centre to the wall's centreline.
        lateral: l, m from the axis to the gate's centre (positive left of the travel direction).
        chord: (l_lo, l_hi), m: where the wall's centreline enters and leaves the map grown by
            the wall's thickness on every side (so the wall's ends lie wholly off the map).
        gate_center: (x, y) of the gate's centre, m.
        gate_width: free width of the gate between the walls, m.
        depth: along the axis, m: the corridor walls' length ("alley") or the log's ("straddle").
        wall_height, wall_thickness: m.
        log_width, log_height: m; 0 for an alley.
    """

    kind: str
    offset: float
    lateral: float
    chord: Tuple[float, float]
    gate_center: Tuple[float, float]
    gate_width: float
    depth: float
    wall_height: float
    wall_thickness: float
    log_width: float = 0.0
    log_height: float = 0.0

    @property
    def half_band(self) -> float:
        """How far (m, along s) the barrier's features reach from its centreline."""
        return 0.5 * max(self.wall_thickness, self.depth)


@dataclass(frozen=True)
class TerrainLayout:
    """What the generator placed on a map (the ``obstacle_metadata`` of ``generate_terrain``).

    Attributes:
        scenario: "straddle", "alley", "straddle+alley" or "open".
        travel_yaw: the travel axis's direction, rad; tasks cross the barriers along it.
        axis_center: (x, y), m: the point of the axis that barrier offsets count from.
        barriers: the barriers, in the order they were drawn.
        obstacles: every obstacle placed, walls and gates included.
    """

    scenario: str
    travel_yaw: float
    axis_center: Tuple[float, float]
    barriers: Tuple[Barrier, ...]
    obstacles: Tuple[Obstacle, ...]

    def kinds(self) -> List[str]:
        return [o.kind for o in self.obstacles]


def _local(gx: np.ndarray, gy: np.ndarray, center, yaw: float) -> Tuple[np.ndarray, np.ndarray]:
    """Cell centres in a frame at ``center`` (m) rotated by ``yaw`` (rad): (along, across)."""
    c, s = math.cos(yaw), math.sin(yaw)
    dx, dy = gx - center[0], gy - center[1]
    return c * dx + s * dy, -s * dx + c * dy


def line_chord(point: np.ndarray, direction: np.ndarray, corner: np.ndarray, side: float
               ) -> Tuple[float, float]:
    """The interval (lo, hi) of t where ``point + t * direction`` (m) lies inside the square
    [corner, corner + side]^2 (m); lo > hi when the line misses it."""
    lo, hi = -np.inf, np.inf
    for k in range(2):
        if abs(direction[k]) < 1e-12:
            if not corner[k] <= point[k] <= corner[k] + side:
                return (0.0, -1.0)
            continue
        t = sorted(((corner[k] - point[k]) / direction[k],
                    (corner[k] + side - point[k]) / direction[k]))
        lo, hi = max(lo, t[0]), min(hi, t[1])
    return (float(lo), float(hi))


def rectangle_mask(gx: np.ndarray, gy: np.ndarray, ob: Obstacle) -> np.ndarray:
    """[ny, nx] bool: cells whose centre lies inside the obstacle's rectangle."""
    lx, ly = _local(gx, gy, ob.center, ob.yaw)
    return (np.abs(lx) <= 0.5 * ob.length) & (np.abs(ly) <= 0.5 * ob.width)


def _at(center: Tuple[float, float], yaw: float, along: float, left: float
        ) -> Tuple[float, float]:
    """The point ``along`` (m) ahead and ``left`` (m) to the left of ``yaw`` from ``center``."""
    c, s = math.cos(yaw), math.sin(yaw)
    return (center[0] + c * along - s * left, center[1] + s * along + c * left)


def barrier_obstacles(b: Barrier, travel_yaw: float) -> List[Obstacle]:
    """The barrier's walls (and log or alley corridor) as rectangles."""
    across = travel_yaw + 0.5 * math.pi      # the wall's long side runs across the axis
    half_gate = 0.5 * b.gate_width
    out = []
    lo, hi = b.chord
    for a, z in ((lo, b.lateral - half_gate), (b.lateral + half_gate, hi)):
        if z > a:
            mid = _at(b.gate_center, travel_yaw, 0.0, 0.5 * (a + z) - b.lateral)
            out.append(Obstacle("wall", mid, across, z - a, b.wall_thickness, b.wall_height))
    if b.kind == "alley":
        for side in (-1.0, 1.0):
            mid = _at(b.gate_center, travel_yaw, 0.0, side * (half_gate + 0.5 * b.wall_thickness))
            out.append(Obstacle("wall", mid, travel_yaw, b.depth, b.wall_thickness,
                                b.wall_height))
        out.append(Obstacle("alley", b.gate_center, travel_yaw, b.depth, b.gate_width, 0.0))
    else:
        out.append(Obstacle("log", b.gate_center, travel_yaw, b.depth, b.log_width,
                            b.log_height))
    return out


def draw_barrier(elevation: np.ndarray, ground: np.ndarray, smooth: np.ndarray,
                 gx: np.ndarray, gy: np.ndarray, b: Barrier, travel_yaw: float,
                 resolution: float, log_reach: float, log_rise: float) -> List[Obstacle]:
    """Raise the barrier's walls (``ground`` + height) and log in ``elevation``.

    The log's top follows the hills (``smooth`` + log height, no roughness) but stays at least
    ``log_rise`` (m) above all ``ground`` within ``log_reach`` (m) of each of its cells, so that
    on a slope, too, no robot whose footprint touches the log stands within a step of it.
    Returns the barrier's ``Obstacle``s.
    """
    obstacles = barrier_obstacles(b, travel_yaw)
    for ob in obstacles:
        if ob.kind == "wall":
            mask = rectangle_mask(gx, gy, ob)
            elevation[mask] = ground[mask] + ob.height
        elif ob.kind == "log":
            mask = rectangle_mask(gx, gy, ob)
            top = np.maximum(smooth[mask] + ob.height,
                             _disc_max(ground, mask, log_reach / resolution) + log_rise)
            elevation[mask] = np.maximum(elevation[mask], top)
    return obstacles


def _disc_max(grid: np.ndarray, mask: np.ndarray, radius_cells: float) -> np.ndarray:
    """[K] the maximum of ``grid`` within ``radius_cells`` of each of the K ``mask`` cells."""
    r = int(math.ceil(radius_cells))
    iy, ix = np.nonzero(mask)
    out = np.full(iy.shape, -np.inf)
    ny, nx = grid.shape
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            if dx * dx + dy * dy <= radius_cells * radius_cells:
                jy, jx = np.clip(iy + dy, 0, ny - 1), np.clip(ix + dx, 0, nx - 1)
                out = np.maximum(out, grid[jy, jx])
    return out


def gate_keepout(b: Barrier, travel_yaw: float, p: np.ndarray, margin: float) -> bool:
    """True when point ``p`` (m) is within ``margin`` (m) of the gate's features (its
    corridor or log, the gate's opening and the wall ends beside it)."""
    c, s = math.cos(travel_yaw), math.sin(travel_yaw)
    dx, dy = p[0] - b.gate_center[0], p[1] - b.gate_center[1]
    along, across = c * dx + s * dy, -s * dx + c * dy
    return (abs(along) <= b.half_band + margin
            and abs(across) <= 0.5 * b.gate_width + b.wall_thickness + margin)


def draw_rock(elevation: np.ndarray, ground: np.ndarray, gx: np.ndarray, gy: np.ndarray,
              center: np.ndarray, radius: float, height: float, rng: np.random.Generator
              ) -> Obstacle:
    """A dome of ``height`` (m) over ``ground`` with an irregular outline of mean ``radius``
    (m; two random harmonics, +-15 % each), merged into ``elevation`` by maximum."""
    dx, dy = gx - center[0], gy - center[1]
    theta = np.arctan2(dy, dx)
    amp = rng.uniform(0.0, 0.15, size=2)
    phase = rng.uniform(0.0, 2.0 * math.pi, size=2)
    outline = radius * (1.0 + amp[0] * np.cos(2 * theta + phase[0])
                        + amp[1] * np.cos(3 * theta + phase[1]))
    q = np.clip(1.0 - (dx * dx + dy * dy) / (outline * outline), 0.0, None)
    inside = q > 0.0
    top = ground + height * np.sqrt(q)
    elevation[inside] = np.maximum(elevation[inside], top[inside])
    return Obstacle("rock", (float(center[0]), float(center[1])), 0.0,
                    2.0 * radius, 2.0 * radius, height)


def draw_ramp(ground: np.ndarray, smooth: np.ndarray, gx: np.ndarray, gy: np.ndarray,
              center: np.ndarray, yaw: float, size: Tuple[float, float], height: float,
              slope: float) -> Obstacle:
    """A plateau on a ``size`` = (length, width) (m) rectangle with sides of ``slope`` (rad),
    added to ``ground`` and ``smooth`` in place. The plateau is lowered where the rectangle is
    too small for its ramps to reach ``height`` (m)."""
    run = 0.5 * min(size)
    height = min(height, math.tan(slope) * run)
    ramp_len = height / math.tan(slope)
    ob = Obstacle("ramp", (float(center[0]), float(center[1])), float(yaw), float(size[0]),
                  float(size[1]), float(height))
    lx, ly = _local(gx, gy, ob.center, ob.yaw)
    inset = np.minimum(0.5 * size[0] - np.abs(lx), 0.5 * size[1] - np.abs(ly))
    profile = height * np.clip(inset / ramp_len, 0.0, 1.0)
    ground += profile
    smooth += profile
    return ob
