"""Random terrains and transport tasks (paper section IV): Perlin-noise ground, the obstacles
of the paper's scenarios, and start/goal payload poses on either side of them.

A map covers [0, size_m]^2 of the ``map`` frame (by default). It has a *travel axis* (yaw phi,
through a point near the map's centre): s runs along it, l to its left. Scenario obstacles are
*barriers*: tall walls across the whole map, perpendicular to the axis, each with one gate:
``"alley"``, a gate 0.55-1.2 m wide (less than the team's 1.50 m side-by-side width) lined by
corridor walls: passable only with the robots in line; ``"straddle"``, a gate wider than the
team with a low log (0.15-0.32 m: over a robot's 0.12 m step, under the payload's 0.39 m) along
the axis in its middle: walked through side-by-side, the log passing under the payload between
the robots (or, slower, in line along a side lane); on a slope the log is raised to stay a
step above all ground within reach of a footprint. A log *along* the travel direction is the
only low obstacle a side-by-side team can straddle; one across the path would have to be
stepped over by both robots. ``"straddle+alley"`` has one of each, 2-3 m apart; ``"open"``
none. Every map gets rocks, ramps (<= 10 deg) and small unknown (NaN) patches, kept away from
the gates. Tasks start on one side of every barrier and end on the other.

Maps may be non-square (``size_y_m``). Terrain families (``cqtd.terrain.families``) add their
own terrain through ``TerrainFeatures`` (drawn from their own random stream) and bands of the
travel axis that tasks cross; with none, every map and task is what it was before they existed
(``tests/core/terrain/test_terrain_families.py`` holds fingerprints of maps from before).
"""

import math
import os
from dataclasses import dataclass, replace
from typing import Callable, List, Optional, Tuple

import numpy as np

from cqtd.angles import wrap_angle
from cqtd.calibration import TeamGeometry, default_geometry
from cqtd.io.task_file import Task, default_start_headings, save_tasks
from cqtd.team.constraints import evaluate_states
from cqtd.team.kinematics import closed_chain_robots
from cqtd.terrain.elevation_map import ElevationMap
from cqtd.terrain.noise import fractal_noise
from cqtd.terrain.obstacles import (Barrier, Obstacle, TerrainLayout, draw_barrier, draw_ramp,
                                    draw_rock, gate_keepout, line_chord)

SCENARIOS = ("straddle", "alley", "straddle+alley", "open")

Range = Tuple[float, float]


class TerrainGenerationError(RuntimeError):
    """The generator could not place what a config asks for (e.g. no valid start/goal)."""


@dataclass(frozen=True)
class TerrainConfig:
    """Everything the generator draws from, in SI units. ``(lo, hi)`` pairs are uniform ranges
    drawn once per map (per obstacle where the field says so); counts are inclusive integer
    ranges.

    Ground: hills (fractal Perlin noise) plus fine roughness. The defaults keep the hills'
    slope under about 0.35 (mostly under 0.2), so the 0.12 m step rule holds over a 0.65 m
    footprint almost anywhere. The gate and log sizes are chosen for the default team (D 1.2 m,
    0.65 x 0.30 m footprints, 0.12 m step, 0.42 m mounts, 0.03 m clearance): the comments give
    the bound each range must respect.
    """

    size_m: float = 16.0                     # m, map side along x (and y when size_y_m is None)
    size_y_m: Optional[float] = None         # m, map side along y; None = size_m (square map)
    resolution: float = 0.1                  # m per cell
    origin: Optional[Tuple[float, float]] = None  # m, centre of cell [0, 0]; None = (res/2, res/2)
    # --- ground
    hill_amplitude_m: Range = (0.5, 1.0)     # m, heights span +-amplitude (per map)
    hill_wavelength_m: float = 8.0           # m, lattice spacing of the coarsest hill octave
    hill_octaves: int = 2
    hill_persistence: float = 0.35           # weight ratio between hill octaves
    roughness_amplitude_m: float = 0.015     # m, +- fine roughness (<= 0.02 keeps steps safe)
    roughness_wavelength_m: float = 0.8      # m
    roughness_octaves: int = 2
    roughness_persistence: float = 0.5
    # --- scenario mix: (label, weight) pairs, normalised; labels from SCENARIOS
    scenario_mix: Tuple[Tuple[str, float], ...] = (
        ("straddle", 0.3), ("alley", 0.3), ("straddle+alley", 0.2), ("open", 0.2))
    # --- barriers (tall walls across the map with one gate each)
    axis_center_jitter_m: float = 1.0        # m, +- of the axis centre from the map's, per axis
    wall_height_m: Range = (0.8, 1.5)        # m above the local ground
    wall_thickness_m: Range = (0.3, 0.5)     # m
    barrier_offset_m: float = 1.0            # m, |s| of a lone barrier from the axis centre, max
    barrier_gap_m: Range = (2.0, 3.0)        # m, "straddle+alley": free ground between barriers
    gate_edge_clearance_m: float = 3.0       # m, a gate's centre to the map's edges, at least
    alley_width_m: Range = (0.55, 1.2)       # m, free width (< 1.50 m side-by-side width)
    alley_length_m: Range = (1.5, 2.5)       # m, corridor walls' length along the axis
    straddle_gate_width_m: Range = (1.8, 2.4)  # m, free width of a straddle gate (> 1.50 m)
    log_height_m: Range = (0.15, 0.32)       # m above the local ground (> 0.12 step, < 0.39)
    log_width_m: Range = (0.2, 0.6)          # m, across the axis (< 0.90 m between footprints)
    log_length_m: Range = (1.5, 2.5)         # m, along the axis
    log_step_rise_m: float = 0.15            # m, least rise of a log over any ground within
    log_step_reach_m: float = 0.4            # this (> footprint half-diagonal): no step onto it
    gate_keepout_m: float = 2.0              # m around a gate kept free of rocks/ramps/NaN
    # --- clutter (every scenario)
    rock_count: Tuple[int, int] = (2, 6)
    rock_radius_m: Range = (0.3, 0.8)        # m, per rock
    rock_height_m: Range = (0.5, 1.2)        # m, per rock
    ramp_count: Tuple[int, int] = (0, 2)
    ramp_size_m: Range = (2.0, 4.0)          # m, each side of the plateau's footprint
    ramp_height_m: Range = (0.15, 0.5)       # m, plateau height
    ramp_slope_deg: Range = (4.0, 10.0)      # deg, side slope (<= 10)
    unknown_patch_count: Tuple[int, int] = (0, 3)
    unknown_patch_radius_m: Range = (0.15, 0.4)  # m
    central_rock_spread_m: float = 1.5       # m, "open": the first rock lies within +- this of
    #                                          the axis centre (between most starts and goals)
    placement_tries: int = 30                # random spots tried per obstacle before skipping it
    # --- tasks
    start_goal_distance_m: Range = (8.0, 14.0)  # m, payload centre to payload centre
    edge_margin_m: float = 1.2               # m, payload centre to the map's edge, at least
    approach_clearance_m: float = 1.0        # m, start/goal to a barrier's features along s
    start_yaw_noise_deg: float = 10.0        # deg, +- around "side-by-side facing the goal"
    free_goal_yaw_probability: float = 0.5   # share of goals with psi = NaN (any yaw)
    candidates_per_round: int = 1024         # start/goal candidates drawn per sampling round
    max_sampling_rounds: int = 40

    def __post_init__(self) -> None:
        ranges = [f for f in self.__dataclass_fields__ if isinstance(getattr(self, f), tuple)
                  and len(getattr(self, f)) == 2 and f not in ("scenario_mix", "origin")]
        for name in ranges:
            lo, hi = getattr(self, name)
            if not (lo <= hi and lo >= 0):
                raise ValueError("TerrainConfig.%s must be a range 0 <= lo <= hi, got %r"
                                 % (name, getattr(self, name)))
        if self.size_y_m is not None and not self.size_y_m > 0:
            raise ValueError("TerrainConfig.size_y_m must be positive (or None), got %r"
                             % (self.size_y_m,))
        if not (self.size_m > 0 and 0 < self.resolution < min(self.sides) / 4):
            raise ValueError("TerrainConfig: need size_m > 0 and 0 < resolution < size_m / 4 "
                             "(and < size_y_m / 4)")
        for label, weight in self.scenario_mix:
            if label not in SCENARIOS or weight < 0:
                raise ValueError("TerrainConfig.scenario_mix: unknown label %r or negative weight"
                                 " (labels: %s)" % (label, ", ".join(SCENARIOS)))
        if sum(w for _, w in self.scenario_mix) <= 0:
            raise ValueError("TerrainConfig.scenario_mix: weights must not all be zero")
        if not 0.0 <= self.free_goal_yaw_probability <= 1.0:
            raise ValueError("TerrainConfig.free_goal_yaw_probability must be in [0, 1]")

    @property
    def grid_origin(self) -> Tuple[float, float]:
        """Centre of cell [0, 0], m."""
        if self.origin is not None:
            return (float(self.origin[0]), float(self.origin[1]))
        return (0.5 * self.resolution, 0.5 * self.resolution)

    @property
    def square(self) -> bool:
        return self.size_y_m is None

    @property
    def sides(self) -> Tuple[float, float]:
        """(x, y) sides of the map, m."""
        return (float(self.size_m), float(self.size_m if self.size_y_m is None else self.size_y_m))

    @property
    def cells(self) -> int:
        """Cells per side along x."""
        return int(round(self.size_m / self.resolution))

    @property
    def shape(self) -> Tuple[int, int]:
        """(ny, nx) cells of the map."""
        return (int(round(self.sides[1] / self.resolution)), self.cells)

    def uniform_on_map(self, rng: np.random.Generator, inset: float, size) -> np.ndarray:
        """Offsets (m) uniform over the map's sides less ``2 inset``, ``size`` ending in 2."""
        if self.square:
            return rng.uniform(0.0, self.size_m - 2.0 * inset, size=size)
        return rng.uniform(0.0, np.array(self.sides) - 2.0 * inset, size=size)


def _streams(seed: int, n: int) -> List[np.random.Generator]:
    """n independent generators derived from one seed (ground, layout, clutter, tasks)."""
    return [np.random.default_rng(s) for s in np.random.SeedSequence(int(seed)).spawn(n)]


def _u(rng: np.random.Generator, r: Range) -> float:
    return float(rng.uniform(r[0], r[1]))


def _plan_barriers(rng: np.random.Generator, config: TerrainConfig, scenario: str,
                   center: np.ndarray, yaw: float) -> Tuple[Barrier, ...]:
    """The scenario's barriers: their gates' sizes, where they cross the axis, gate positions."""
    kinds = {"alley": ["alley"], "straddle": ["straddle"], "open": [],
             "straddle+alley": ["straddle", "alley"]}[scenario]
    rng.shuffle(kinds)
    drafts = []
    for kind in kinds:
        alley = kind == "alley"
        drafts.append(Barrier(
            kind=kind, offset=0.0, lateral=0.0, chord=(0.0, 0.0), gate_center=(0.0, 0.0),
            gate_width=_u(rng, config.alley_width_m if alley else config.straddle_gate_width_m),
            depth=_u(rng, config.alley_length_m if alley else config.log_length_m),
            wall_height=_u(rng, config.wall_height_m),
            wall_thickness=_u(rng, config.wall_thickness_m),
            log_width=0.0 if alley else _u(rng, config.log_width_m),
            log_height=0.0 if alley else _u(rng, config.log_height_m)))
    if len(drafts) == 2:   # centrelines apart by both half bands plus the free gap between
        half = 0.5 * (drafts[0].half_band + _u(rng, config.barrier_gap_m) + drafts[1].half_band)
        offsets = [-half, half]
    else:
        offsets = [rng.uniform(-1.0, 1.0) * config.barrier_offset_m for _ in drafts]
    u = np.array([math.cos(yaw), math.sin(yaw)])
    v = np.array([-u[1], u[0]])
    corner = np.array(config.grid_origin) - 0.5 * config.resolution   # the map's (x_min, y_min)
    inset = config.gate_edge_clearance_m
    barriers = []
    for draft, s in zip(drafts, offsets):
        point = center + s * u
        lo, hi = _chord(config, point, v, corner + inset, -2.0 * inset)
        lat = rng.uniform(lo, hi) if hi > lo else 0.5 * (lo + hi)
        gate = point + lat * v
        barriers.append(replace(draft, offset=float(s), lateral=float(lat),
                                chord=_chord(config, point, v, corner - draft.wall_thickness,
                                             2.0 * draft.wall_thickness),
                                gate_center=(float(gate[0]), float(gate[1]))))
    return tuple(barriers)


def _chord(config: TerrainConfig, point: np.ndarray, direction: np.ndarray,
           corner: np.ndarray, grow: float) -> Tuple[float, float]:
    """``line_chord`` through the map's rectangle from ``corner`` with each side grown by
    ``grow`` (m; negative shrinks it)."""
    if config.square:
        return line_chord(point, direction, corner, config.size_m + grow)
    lo, hi = -np.inf, np.inf
    for k, side in enumerate(config.sides):
        if abs(direction[k]) < 1e-12:
            if not corner[k] <= point[k] <= corner[k] + side + grow:
                return (0.0, -1.0)
            continue
        t = sorted(((corner[k] - point[k]) / direction[k],
                    (corner[k] + side + grow - point[k]) / direction[k]))
        lo, hi = max(lo, t[0]), min(hi, t[1])
    return (float(lo), float(hi))


def _free_spot(rng: np.random.Generator, keepout: Callable[[np.ndarray, float], bool],
               config: TerrainConfig, radius: float, near: Optional[np.ndarray] = None
               ) -> Optional[np.ndarray]:
    """A random centre (m) for a disc of ``radius`` (m) outside every keep-out, anywhere on
    the map or (``near``) in a box of +-``central_rock_spread_m`` around it; None if none."""
    lo = np.array(config.grid_origin) - 0.5 * config.resolution
    for _ in range(config.placement_tries):
        if near is not None:
            p = near + rng.uniform(-1.0, 1.0, size=2) * config.central_rock_spread_m
        else:
            p = lo + config.uniform_on_map(rng, 0.0, 2)
        if not keepout(p, radius):
            return p
    return None


def _count(rng: np.random.Generator, r: Tuple[int, int]) -> int:
    return int(rng.integers(r[0], r[1] + 1))


class TerrainFeatures:
    """Terrain a family adds to a map (``cqtd.terrain.families``), drawn at fixed points of the
    generator's order from the family's own random stream (the map's streams are untouched).

    Positions are given relative to the map's travel axis (``center`` (x, y), m, and ``yaw``,
    rad: s along it, l to its left). This base class adds nothing.
    """

    def prepare(self, barrier_bands: Tuple[Tuple[float, float], ...], margin: float) -> None:
        """Called once the scenario's barriers are planned, before anything is drawn: their
        bands (s_lo, s_hi) along the travel axis, which this family's terrain must keep
        ``margin`` (m) away from (a ramp or block in a gate could close it)."""

    def shape_ground(self, ground: np.ndarray, smooth: np.ndarray, gx: np.ndarray,
                     gy: np.ndarray, center: np.ndarray, yaw: float) -> List[Obstacle]:
        """Raise or lower ``ground`` and ``smooth`` [ny, nx] (m) in place (after the clutter
        ramps, before any obstacle); returns what it placed."""
        return []

    def place(self, elevation: np.ndarray, ground: np.ndarray, smooth: np.ndarray,
              gx: np.ndarray, gy: np.ndarray, center: np.ndarray, yaw: float,
              resolution: float) -> List[Obstacle]:
        """Draw obstacles into ``elevation`` in place (after the barriers, before the rocks and
        unknown patches); returns them."""
        return []

    def keepout(self, p: np.ndarray, radius: float, center: np.ndarray, yaw: float) -> bool:
        """True where a disc of ``radius`` (m) at ``p`` must not hold rocks or unknown patches."""
        return False

    def bands(self) -> Tuple[Tuple[float, float], ...]:
        """(s_lo, s_hi) intervals (m along the travel axis from its centre) every task crosses
        (start before all of them, goal after, or the other way round), like a barrier."""
        return ()


def _build(seed: int, config: TerrainConfig, scenario: Optional[str],
           features: Optional[TerrainFeatures] = None
           ) -> Tuple[ElevationMap, ElevationMap, TerrainLayout, np.random.Generator,
                      Tuple[Tuple[float, float], ...]]:
    """The map, its bare ground (hills, roughness, ramps; no obstacles), its layout, the
    (untouched) task stream for ``seed``, and the travel-axis bands tasks must cross (barriers'
    and ``features``')."""
    ground_rng, layout_rng, rng, task_rng = _streams(seed, 4)
    shape, res = config.shape, config.resolution
    # Ground: hills + roughness (fractal Perlin noise); ``smooth`` is the hills alone.
    smooth = _u(ground_rng, config.hill_amplitude_m) * fractal_noise(
        shape, config.hill_wavelength_m, res, config.hill_octaves, config.hill_persistence,
        ground_rng)
    ground = smooth + config.roughness_amplitude_m * fractal_noise(
        shape, config.roughness_wavelength_m, res, config.roughness_octaves,
        config.roughness_persistence, ground_rng)

    weights = np.array([w for _, w in config.scenario_mix], dtype=np.float64)
    drawn = config.scenario_mix[int(layout_rng.choice(len(weights), p=weights / weights.sum()))][0]
    scenario = drawn if scenario is None else scenario
    if scenario not in SCENARIOS:
        raise ValueError("unknown scenario %r (choose from %s)" % (scenario, ", ".join(SCENARIOS)))
    center = (np.array(config.grid_origin) + 0.5 * (np.array(config.sides) - res)
              + layout_rng.uniform(-1.0, 1.0, 2) * config.axis_center_jitter_m)
    yaw = float(layout_rng.uniform(-math.pi, math.pi))
    barriers = _plan_barriers(layout_rng, config, scenario, center, yaw)
    bands = tuple((b.offset - b.half_band, b.offset + b.half_band) for b in barriers)
    if features is not None:
        features.prepare(bands, config.gate_keepout_m)
    gx, gy = np.meshgrid(config.grid_origin[0] + res * np.arange(shape[1]),
                         config.grid_origin[1] + res * np.arange(shape[0]))

    def keepout(p: np.ndarray, radius: float) -> bool:
        return (any(gate_keepout(b, yaw, p, radius + config.gate_keepout_m) for b in barriers)
                or (features is not None and features.keepout(p, radius, center, yaw)))

    obstacles: List[Obstacle] = []
    for _ in range(_count(rng, config.ramp_count)):          # ramps raise the ground itself
        size = (_u(rng, config.ramp_size_m), _u(rng, config.ramp_size_m))
        p = _free_spot(rng, keepout, config, 0.5 * math.hypot(*size))
        if p is not None:
            obstacles.append(draw_ramp(
                ground, smooth, gx, gy, p, float(rng.uniform(-math.pi, math.pi)), size,
                _u(rng, config.ramp_height_m), math.radians(_u(rng, config.ramp_slope_deg))))
    if features is not None:
        obstacles.extend(features.shape_ground(ground, smooth, gx, gy, center, yaw))
    elevation = ground.copy()
    for b in barriers:
        obstacles.extend(draw_barrier(elevation, ground, smooth, gx, gy, b, yaw, res,
                                      config.log_step_reach_m, config.log_step_rise_m))
    if features is not None:
        obstacles.extend(features.place(elevation, ground, smooth, gx, gy, center, yaw, res))
    for k in range(_count(rng, config.rock_count)):
        radius = _u(rng, config.rock_radius_m)
        near = center if (scenario == "open" and k == 0) else None
        p = _free_spot(rng, keepout, config, radius, near=near)
        if p is not None:
            obstacles.append(draw_rock(elevation, ground, gx, gy, p, radius,
                                       _u(rng, config.rock_height_m), rng))
    for _ in range(_count(rng, config.unknown_patch_count)):
        radius = _u(rng, config.unknown_patch_radius_m)
        p = _free_spot(rng, keepout, config, radius)
        if p is not None:
            elevation[np.hypot(gx - p[0], gy - p[1]) <= radius] = np.nan
            obstacles.append(Obstacle("unknown", (float(p[0]), float(p[1])), 0.0,
                                      2 * radius, 2 * radius, 0.0))
    layout = TerrainLayout(scenario=scenario, travel_yaw=yaw,
                           axis_center=(float(center[0]), float(center[1])),
                           barriers=barriers, obstacles=tuple(obstacles))
    if features is not None:
        bands += tuple(features.bands())
    return (ElevationMap(elevation.astype(np.float32), res, config.grid_origin),
            ElevationMap(ground.astype(np.float32), res, config.grid_origin), layout, task_rng,
            bands)


def generate_terrain(seed: int, config: Optional[TerrainConfig] = None,
                     scenario: Optional[str] = None,
                     features: Optional[TerrainFeatures] = None
                     ) -> Tuple[ElevationMap, str, TerrainLayout]:
    """One random map: ``(map, scenario label, layout)``, deterministic from ``seed``.

    Args:
        seed: any non-negative int; the same seed and config give the identical map.
        config: the generator's settings (default ``TerrainConfig()``).
        scenario: force a scenario label (one of ``SCENARIOS``) instead of drawing it from
            ``config.scenario_mix``; the rest of the map is drawn from the seed as usual.
        features: a terrain family's additions (``TerrainFeatures``; None: none).
    Returns:
        the ``ElevationMap`` (float32 [n, n], m, NaN unknown), the scenario label, and the
        ``TerrainLayout`` describing the travel axis, barriers and every obstacle placed.
    """
    emap, _, layout, _, _ = _build(seed, config or TerrainConfig(), scenario, features)
    return emap, layout.scenario, layout


def generate_tasks(seed: int, config: Optional[TerrainConfig] = None, n_tasks: int = 10,
                   scenario: Optional[str] = None, geometry: Optional[TeamGeometry] = None,
                   features: Optional[TerrainFeatures] = None
                   ) -> Tuple[ElevationMap, List[Task]]:
    """One map (as ``generate_terrain(seed, config, scenario)``) and ``n_tasks`` tasks on it.

    Each task's start and goal payload poses are ``start_goal_distance_m`` apart, at least
    ``edge_margin_m`` inside the map, on opposite sides of every barrier, and valid by SPEC
    section 2 (``evaluate_states``; ``features``' bands count as barriers): the start side-by-side (both robots facing psi + pi/2),
    the goal side-by-side or in line; both robots stand on the ground (not on top of a wall,
    log or rock). Tasks carry the map's scenario label. The map does not depend on
    ``n_tasks``, and the tasks for n are the first n of those for any larger count.

    Raises:
        TerrainGenerationError: no ``n_tasks`` valid tasks within ``max_sampling_rounds``.
    """
    config = config or TerrainConfig()
    geom = geometry or default_geometry()
    emap, ground, layout, rng, bands = _build(seed, config, scenario, features)
    tasks: List[Task] = []
    for _ in range(config.max_sampling_rounds):
        for start, goal in _sample_pairs(rng, emap, ground, geom, layout, config, bands):
            if len(tasks) == n_tasks:
                return emap, tasks
            tasks.append(Task(start=start, goal=goal, start_headings=default_start_headings(
                start[2]), index=len(tasks), scenario=layout.scenario))
        if len(tasks) == n_tasks:
            return emap, tasks
    raise TerrainGenerationError(
        "seed %d (%s): found only %d of %d valid start/goal pairs in %d rounds; loosen "
        "start_goal_distance_m, edge_margin_m or approach_clearance_m"
        % (seed, layout.scenario, len(tasks), n_tasks, config.max_sampling_rounds))


def _sample_pairs(rng: np.random.Generator, emap: ElevationMap, ground: ElevationMap,
                  geom: TeamGeometry, layout: TerrainLayout, config: TerrainConfig,
                  bands: Tuple[Tuple[float, float], ...]):
    """One round of candidates; yields valid ((x, y, psi) start, (x, y, psi|nan) goal) pairs
    on either side of every band (s_lo, s_hi) of the travel axis."""
    m = config.candidates_per_round
    lo = np.array(config.grid_origin) - 0.5 * config.resolution + config.edge_margin_m
    a = lo + config.uniform_on_map(rng, config.edge_margin_m, (m, 2))
    b = lo + config.uniform_on_map(rng, config.edge_margin_m, (m, 2))
    if bands:
        u = np.array([math.cos(layout.travel_yaw), math.sin(layout.travel_yaw)])
        first = min(band[0] for band in bands)
        last = max(band[1] for band in bands)
        sa = (a - np.array(layout.axis_center)) @ u
        sb = (b - np.array(layout.axis_center)) @ u
        keep = (sa < first - config.approach_clearance_m) & \
            (sb > last + config.approach_clearance_m)
        a, b = a[keep], b[keep]
        swap = rng.random(len(a)) < 0.5            # travel either way across the barriers
        a[swap], b[swap] = b[swap].copy(), a[swap].copy()
    d = np.linalg.norm(b - a, axis=1)
    keep = (d >= config.start_goal_distance_m[0]) & (d <= config.start_goal_distance_m[1])
    a, b = a[keep], b[keep]
    k = len(a)
    if k == 0:
        return
    heading = np.arctan2(b[:, 1] - a[:, 1], b[:, 0] - a[:, 0])
    noise = math.radians(config.start_yaw_noise_deg)
    psi_start = heading - 0.5 * math.pi + rng.uniform(-noise, noise, size=k)
    free = rng.random(k) < config.free_goal_yaw_probability
    psi_goal = np.where(free, np.nan, rng.uniform(-math.pi, math.pi, size=k))
    # A free-yaw goal is checked arriving side-by-side or in line along the travel direction.
    psi_side = np.where(free, heading - 0.5 * math.pi, psi_goal)
    psi_line = np.where(free, heading, psi_goal)
    ok = _valid(emap, ground, geom, a, psi_start, psi_start + 0.5 * math.pi)
    ok &= _valid(emap, ground, geom, b, psi_side, psi_side + 0.5 * math.pi) | \
        _valid(emap, ground, geom, b, psi_line, psi_line)
    for i in np.nonzero(ok)[0]:
        start = (float(a[i, 0]), float(a[i, 1]), float(wrap_angle(psi_start[i])))
        goal = (float(b[i, 0]), float(b[i, 1]),
                float("nan") if free[i] else float(wrap_angle(psi_goal[i])))
        yield start, goal


def _valid(emap: ElevationMap, ground: ElevationMap, geom: TeamGeometry, xy: np.ndarray,
           psi: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """[K] bool: payload at ``xy`` [K, 2] (m), yaw ``psi`` [K] (rad), both robots facing
    ``heading`` [K] (rad) is valid (SPEC section 2) with both robots standing on the ground
    (within a step of the bare ground: not on top of a wall, log or rock)."""
    robots = closed_chain_robots(emap, geom, xy, psi)
    ok = evaluate_states(emap, geom, robots, np.stack([heading, heading], axis=1)).valid
    x, y = robots[..., 0], robots[..., 1]
    lift = np.abs(emap.height_at(x, y) - ground.height_at(x, y))
    return ok & (lift <= geom.step_height[None, :]).all(axis=1)


def generate_task_file(path: str, seed: int, n_tasks: int,
                       config: Optional[TerrainConfig] = None) -> List[Task]:
    """Generate one map with ``n_tasks`` tasks and write it to ``path`` (SPEC section 3)."""
    emap, tasks = generate_tasks(seed, config, n_tasks)
    save_tasks(path, emap, tasks)
    return tasks


def generate_task_files(out_dir: str, first_seed: int, n_maps: int, tasks_per_map: int,
                        config: Optional[TerrainConfig] = None) -> List[str]:
    """Write maps for seeds first_seed .. first_seed + n_maps - 1 as ``out_dir/map_<seed>.npz``.

    Returns the files' paths, in seed order.
    """
    os.makedirs(out_dir, exist_ok=True)
    paths = []
    for seed in range(int(first_seed), int(first_seed) + int(n_maps)):
        path = os.path.join(out_dir, "map_%d.npz" % seed)
        generate_task_file(path, seed, tasks_per_map, config)
        paths.append(path)
    return paths
