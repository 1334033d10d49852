"""Terrain families: named distributions of maps beyond the generator's default mix, each with
its parameters drawn per map over their plausible range for the default team (SPEC section 2:
D 1.20 m, 0.65 x 0.30 m footprints, 0.12 m step, 0.42 m mounts, 0.03 m payload clearance,
25 deg payload pitch).

A family is a list of *modifiers* on top of a scenario of ``generator.SCENARIOS`` (or the
default mix): each modifier draws its parameters from the family's own random stream (seeded
by the map seed and the family's name, so the generator's streams -- and every map of the
plain scenarios -- stay as they were) and either overrides ``TerrainConfig`` fields or adds
terrain through ``generator.TerrainFeatures``. ``generate_family_tasks(name, seed, n)`` gives
the map and tasks; the tasks carry the family's name as their scenario label (so the
benchmark's per-scenario table is per family). The same (family, seed, base config) gives the
bit-identical map and tasks.

Feasibility: every task's start and goal pass the generator's own check (SPEC section 2 with
both robots on the ground, ``generator._valid``); the terrain between them is feasible by
construction where the modifier says so (gates and ramps wider than the team in line, ramps
below the step-rule slope, low blocks a step above the ground and under the payload), and
otherwise settled per task by the benchmark's feasibility re-run (``feasible`` column), as the
plain scenarios are.

Families (``FAMILIES``): ``alleys`` (0.36-2.4 m: 6 cm wider than the team in line, 0.30 m, to
wider than side by side, 1.50 m), ``blocks_along`` (the straddle gate and log over their
whole range, and a free-standing low block along the path), ``blocks_across`` (a fence of low
blocks across the path, short ones to straddle, gaps for the robots), ``tall_blocks`` (over the payload, to go
around), ``rough`` (rough ground and steeper hills), ``ramps`` (a raised plateau across the
map reached only by one ramp, 3-19 deg, 0.6 m to 10 m wide), ``unknown`` (many and large NaN
patches), ``resolution`` (0.05-0.2 m cells, non-square maps), ``far_origin`` (origins 100 m to
20 km from zero), ``goal_yaw`` (every goal with a yaw, or none), ``long_goal`` (goals 16.5-26 m
away: beyond the model's 16 m window) and ``combined`` (a drawn scenario with two to four of
the modifiers above; a family's blocks near a barrier are dropped and its ramp moved past the
barriers, so none closes a gate).

The steepest ramp: on a plane of slope a, a robot's footprint cells lie up to 0.325 m (half
its length) from its centre along the slope, so the 0.12 m step rule holds up to
atan(0.12 / 0.325) = 20.3 deg walking up or down it (38.7 deg across, on the footprint's
0.15 m half-width), less the ground's roughness: 19 deg is the largest drawn. The payload's
25 deg pitch limit is not the binding one (in line on a 20 deg ramp the payload pitches
20 deg; side by side facing up it stays level).
"""

import math
import zlib
from dataclasses import dataclass, field, replace
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

from cqtd.calibration import TeamGeometry
from cqtd.io.task_file import Task
from cqtd.terrain.elevation_map import ElevationMap
from cqtd.terrain.generator import (SCENARIOS, TerrainConfig, TerrainFeatures,
                                    generate_tasks)
from cqtd.terrain.obstacles import Obstacle, _disc_max, rectangle_mask

#: m: rocks and unknown patches keep this far from a family's blocks and ramp.
FEATURE_KEEPOUT_M = 1.5
#: m: a ramp's gate keeps its centre this far from the map's edges across the axis.
RAMP_EDGE_CLEARANCE_M = 3.0


@dataclass(frozen=True)
class Block:
    """A rectangular block relative to the travel axis: centre ``s`` along, ``l`` left of it
    (m), long side ``yaw`` (rad) from the axis, ``length`` x ``width`` (m), ``height`` (m).
    ``low``: a block to straddle (drawn like the straddle log: its top at least ``rise`` above
    all ground within ``reach``, so no robot stands on it); else a tall block over ground.
    ``cross_half`` > 0: tasks cross the band ``s`` +- it (m) of the travel axis."""

    s: float
    l: float
    yaw: float
    length: float
    width: float
    height: float
    low: bool
    reach: float = 0.4
    rise: float = 0.15
    cross_half: float = 0.0

    @property
    def s_half(self) -> float:
        """m, how far along the axis the block reaches from its centre."""
        c, s = abs(math.cos(self.yaw)), abs(math.sin(self.yaw))
        return 0.5 * (c * self.length + s * self.width)


@dataclass(frozen=True)
class RampBand:
    """A plateau ``height`` (m) above the ground on one side of a line across the travel axis,
    a cliff along the line but for one ramp of ``width`` (m) and ``slope`` (rad), centred
    ``s`` along the axis and ``lateral`` (a share of the free half-width, -1..1) across it;
    ``up`` +1: the plateau lies ahead (+s), -1: behind."""

    s: float
    lateral: float
    width: float
    slope: float
    height: float
    up: float

    @property
    def length(self) -> float:
        """m, the ramp's run along the axis."""
        return self.height / math.tan(self.slope)


def _axis_coords(gx: np.ndarray, gy: np.ndarray, center: np.ndarray, yaw: float
                 ) -> Tuple[np.ndarray, np.ndarray]:
    c, s = math.cos(yaw), math.sin(yaw)
    dx, dy = gx - center[0], gy - center[1]
    return c * dx + s * dy, -s * dx + c * dy


def _to_map(center: np.ndarray, yaw: float, s: float, l: float) -> Tuple[float, float]:
    c, si = math.cos(yaw), math.sin(yaw)
    return (float(center[0] + c * s - si * l), float(center[1] + si * s + c * l))


@dataclass
class FamilyFeatures(TerrainFeatures):
    """The blocks and ramp band of a family's map (``TerrainFeatures``)."""

    blocks: List[Block] = field(default_factory=list)
    ramps: List[RampBand] = field(default_factory=list)
    half_free: float = 0.0   # m, how far across the axis a ramp's centre may lie (lateral 1)

    def prepare(self, barrier_bands, margin) -> None:
        """Blocks within ``margin`` of a barrier's band are dropped; a ramp band that comes
        that close moves past the barriers (on its own side of their middle). Idempotent."""
        if not barrier_bands:
            return
        lo = min(b[0] for b in barrier_bands) - margin
        hi = max(b[1] for b in barrier_bands) + margin
        self.blocks = [b for b in self.blocks if b.s + b.s_half < lo or b.s - b.s_half > hi]
        moved = []
        for r in self.ramps:
            half = 0.5 * r.length
            if r.s + half >= lo and r.s - half <= hi:
                r = replace(r, s=hi + half if r.s >= 0.5 * (lo + hi) else lo - half)
            moved.append(r)
        self.ramps = moved

    def shape_ground(self, ground, smooth, gx, gy, center, yaw) -> List[Obstacle]:
        out = []
        s_ax, l_ax = _axis_coords(gx, gy, center, yaw)
        for r in self.ramps:
            lat = r.lateral * self.half_free
            ahead = r.up * (s_ax - r.s)                       # > 0 towards the plateau
            half = 0.5 * r.length
            on_ramp = np.abs(l_ax - lat) <= 0.5 * r.width
            profile = np.where(on_ramp, r.height * np.clip((ahead + half) / r.length, 0.0, 1.0),
                               np.where(ahead >= half, r.height, 0.0))
            ground += profile
            smooth += profile
            out.append(Obstacle("ramp", _to_map(center, yaw, r.s, lat), yaw, r.length,
                                r.width, r.height))
        return out

    def place(self, elevation, ground, smooth, gx, gy, center, yaw, resolution
              ) -> List[Obstacle]:
        out = []
        for b in self.blocks:
            ob = Obstacle("log" if b.low else "block", _to_map(center, yaw, b.s, b.l),
                          yaw + b.yaw, b.length, b.width, b.height)
            mask = rectangle_mask(gx, gy, ob)
            if not mask.any():
                continue
            if b.low:
                top = np.maximum(smooth[mask] + b.height,
                                 _disc_max(ground, mask, b.reach / resolution) + b.rise)
            else:
                top = ground[mask] + b.height
            elevation[mask] = np.maximum(elevation[mask], top)
            out.append(ob)
        return out

    def keepout(self, p, radius, center, yaw) -> bool:
        s, l = _axis_coords(np.asarray(p[0]), np.asarray(p[1]), center, yaw)
        s, l = float(s), float(l)
        m = radius + FEATURE_KEEPOUT_M
        for b in self.blocks:
            reach = 0.5 * math.hypot(b.length, b.width)
            if math.hypot(s - b.s, l - b.l) <= reach + m:
                return True
        for r in self.ramps:
            lat = r.lateral * self.half_free
            if abs(s - r.s) <= 0.5 * r.length + m and abs(l - lat) <= 0.5 * r.width + m:
                return True
        return False

    def bands(self) -> Tuple[Tuple[float, float], ...]:
        out = [(r.s - 0.5 * r.length, r.s + 0.5 * r.length) for r in self.ramps]
        out += [(b.s - b.cross_half, b.s + b.cross_half) for b in self.blocks if b.cross_half]
        return tuple(out)


@dataclass
class _Draft:
    """What a family's modifiers build up: config overrides, the features, the scenario and
    the drawn parameters (JSON-able, for the record)."""

    base: TerrainConfig
    overrides: Dict[str, Any] = field(default_factory=dict)
    features: FamilyFeatures = field(default_factory=FamilyFeatures)
    scenario: Optional[str] = None
    params: Dict[str, Any] = field(default_factory=dict)

    def get(self, name: str) -> Any:
        return self.overrides.get(name, getattr(self.base, name))


def _uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _log_uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def _round(v: float) -> float:
    return float(round(v, 6))


# ---------------------------------------------------------------------------- modifiers
def _alleys(rng, d: _Draft) -> None:
    """An alley from 6 cm wider than the team in line (0.30 m) to wider than side by side."""
    w = _log_uniform(rng, 0.36, 2.4)
    length = _uniform(rng, 1.0, 4.0)
    d.scenario = d.scenario or "alley"
    d.overrides.update(alley_width_m=(w, w), alley_length_m=(length, length))
    d.params.update(alley_width_m=_round(w), alley_length_m=_round(length))


def _blocks_along(rng, d: _Draft) -> None:
    """Low blocks to straddle along the path: the straddle scenario's gate and log over their
    whole range (gate 1.7-3.0 m: wider than the team side by side, 1.50 m; log 0.13-0.33 m
    high: over the 0.12 m step, under the payload's 0.39 m; 0.1-0.8 m wide: between the
    side-by-side footprints, 0.90 m apart; 1-4 m long), plus one free-standing low block
    along the path."""
    gate = _uniform(rng, 1.7, 3.0)
    lw, lh, ll = _uniform(rng, 0.1, 0.8), _uniform(rng, 0.13, 0.33), _uniform(rng, 1.0, 4.0)
    d.scenario = d.scenario or "straddle"
    d.overrides.update(straddle_gate_width_m=(gate, gate), log_width_m=(lw, lw),
                       log_height_m=(lh, lh), log_length_m=(ll, ll))
    b = Block(_uniform(rng, -4.0, 4.0), _uniform(rng, -2.0, 2.0),
              math.radians(_uniform(rng, -10.0, 10.0)), _uniform(rng, 0.8, 4.0),
              _uniform(rng, 0.15, 0.8), _uniform(rng, 0.13, 0.30), True,
              d.get("log_step_reach_m"), d.get("log_step_rise_m"))
    d.features.blocks.append(b)
    d.params.update(straddle_gate_width_m=_round(gate), log_width_m=_round(lw),
                    log_height_m=_round(lh), log_length_m=_round(ll))
    d.params.setdefault("low_blocks", []).append(
        [_round(b.length), _round(b.width), _round(b.height), _round(math.degrees(b.yaw))])


#: m, half the span of a fence of low blocks across the travel axis (past any map's edge).
FENCE_HALF_SPAN_M = 30.0


def _blocks_across(rng, d: _Draft) -> None:
    """A fence of low blocks across the path, over the whole map: blocks 0.3-2.5 m long
    across the path (the short ones, under 0.90 m, straddled side by side with a robot in
    the gap on each side; the long ones not), gaps 0.5-2.0 m (a robot's 0.30 m footprint
    passes every gap, the payload passes over the 0.13-0.30 m blocks: in line, the fence is
    passable anywhere)."""
    s0 = _uniform(rng, -1.5, 1.5)
    depth = _uniform(rng, 0.15, 0.6)            # along the path
    height = _uniform(rng, 0.13, 0.30)
    l = -FENCE_HALF_SPAN_M + _uniform(rng, 0.0, 2.0)
    blocks = []
    while l < FENCE_HALF_SPAN_M:
        length = _uniform(rng, 0.3, 2.5)
        blocks.append(Block(s0, l + 0.5 * length, 0.5 * math.pi, length, depth, height, True,
                            d.get("log_step_reach_m"), d.get("log_step_rise_m")))
        l += length + _uniform(rng, 0.5, 2.0)
    blocks[0] = replace(blocks[0], cross_half=0.5 * depth)
    d.scenario = d.scenario or "open"
    d.features.blocks.extend(blocks)
    d.params.update(fence_depth_m=_round(depth), fence_height_m=_round(height),
                    fence_blocks=len(blocks))


def _tall_blocks(rng, d: _Draft) -> None:
    """Blocks taller than the payload's clearance (to go around), near the path."""
    blocks = []
    for _ in range(int(rng.integers(2, 7))):
        blocks.append(Block(_uniform(rng, -3.0, 3.0), _uniform(rng, -2.0, 2.0),
                            _uniform(rng, -math.pi, math.pi), _uniform(rng, 0.3, 2.0),
                            _uniform(rng, 0.3, 2.0), _uniform(rng, 0.45, 1.5), False))
    k = min(range(len(blocks)), key=lambda i: abs(blocks[i].s))
    blocks[k] = replace(blocks[k], cross_half=0.25)   # tasks pass the middle one
    d.scenario = d.scenario or "open"
    d.features.blocks.extend(blocks)
    d.params["tall_blocks"] = [[_round(b.length), _round(b.width), _round(b.height)]
                               for b in blocks]


def _rough(rng, d: _Draft) -> None:
    """Rough ground (+-0.015-0.05 m: two cells differ by at most 0.10 m < the 0.12 m step) on
    steeper, shorter hills."""
    amp = _uniform(rng, 0.015, 0.05)
    wl = _uniform(rng, 0.3, 1.2)
    hills = _uniform(rng, 0.2, 1.2)
    hill_wl = _uniform(rng, 6.0, 12.0)
    d.overrides.update(roughness_amplitude_m=amp, roughness_wavelength_m=wl,
                       hill_amplitude_m=(hills, hills), hill_wavelength_m=hill_wl)
    d.params.update(roughness_amplitude_m=_round(amp), roughness_wavelength_m=_round(wl),
                    hill_amplitude_m=_round(hills), hill_wavelength_m=_round(hill_wl))


def _ramps(rng, d: _Draft) -> None:
    """A plateau across the map, reached by one ramp (3-19 deg, 0.6-10 m wide)."""
    r = RampBand(s=_uniform(rng, -1.0, 1.0), lateral=_uniform(rng, -1.0, 1.0),
                 width=_log_uniform(rng, 0.6, 10.0), slope=math.radians(_uniform(rng, 3.0, 19.0)),
                 height=_uniform(rng, 0.3, 1.0), up=1.0 if rng.random() < 0.5 else -1.0)
    r = replace(r, height=min(r.height, 4.0 * math.tan(r.slope)))   # run <= 4 m
    d.scenario = d.scenario or "open"
    d.features.ramps.append(r)
    d.params.update(ramp_slope_deg=_round(math.degrees(r.slope)), ramp_width_m=_round(r.width),
                    ramp_height_m=_round(r.height), ramp_up=r.up)


def _unknown(rng, d: _Draft) -> None:
    """Many and large unknown (NaN) patches."""
    lo = int(rng.integers(3, 8))
    hi = lo + int(rng.integers(0, 8))
    rmax = _uniform(rng, 0.4, 1.2)
    d.overrides.update(unknown_patch_count=(lo, hi), unknown_patch_radius_m=(0.15, rmax))
    d.params.update(unknown_patch_count=[lo, hi], unknown_patch_radius_max_m=_round(rmax))


def _resolution(rng, d: _Draft) -> None:
    """Cells of 0.05-0.2 m on a non-square map of 12-24 m sides."""
    res = _uniform(rng, 0.05, 0.2)
    sx, sy = _uniform(rng, 12.0, 24.0), _uniform(rng, 12.0, 24.0)
    d.overrides.update(resolution=res, size_m=sx, size_y_m=sy)
    _fit_distance(d)
    d.params.update(resolution=_round(res), size_m=[_round(sx), _round(sy)])


def _fit_distance(d: _Draft) -> None:
    """Start-goal distances that fit the map (at most 14 m and 85 % of its shorter side)."""
    sx = d.get("size_m")
    sy = d.get("size_y_m") or sx
    short = min(sx, sy)
    lo, hi = d.get("start_goal_distance_m")
    hi = min(hi, 0.85 * short)
    d.overrides["start_goal_distance_m"] = (min(lo, 0.5 * short), hi)


def _far_origin(rng, d: _Draft) -> None:
    """The map's origin 100 m to 20 km from zero, in any direction."""
    r = _log_uniform(rng, 100.0, 20000.0)
    a = _uniform(rng, -math.pi, math.pi)
    origin = (round(r * math.cos(a), 3), round(r * math.sin(a), 3))
    d.overrides["origin"] = origin
    d.params["origin"] = list(origin)


def _goal_yaw(rng, d: _Draft) -> None:
    """Every goal with a yaw, or every goal without one."""
    p = 0.0 if rng.random() < 0.5 else 1.0
    d.overrides["free_goal_yaw_probability"] = p
    d.params["free_goal_yaw_probability"] = p


def _long_goal(rng, d: _Draft) -> None:
    """Goals 16.5-26 m away (beyond the model's 16 m window) on a 30-40 m map."""
    side = _uniform(rng, 30.0, 40.0)
    d.overrides.update(size_m=side, start_goal_distance_m=(16.5, min(26.0, side - 4.0)))
    d.params.update(size_m=_round(side))


MODIFIERS = {
    "alleys": _alleys, "blocks_along": _blocks_along, "blocks_across": _blocks_across,
    "tall_blocks": _tall_blocks, "rough": _rough, "ramps": _ramps, "unknown": _unknown,
    "resolution": _resolution, "far_origin": _far_origin, "goal_yaw": _goal_yaw,
    "long_goal": _long_goal,
}

#: The families, in a fixed order (their index places their seeds in the families split, and
#: a dataset's ``families[seed % n]``): append a new family at the end, never reorder.
FAMILIES = tuple(MODIFIERS) + ("combined",)

#: Modifiers ``combined`` draws from (two to four of them; alleys set the scenario).
_COMBINABLE = ("alleys", "blocks_along", "tall_blocks", "rough", "ramps", "unknown",
               "resolution", "far_origin", "goal_yaw")


@dataclass(frozen=True)
class FamilyDraw:
    """One map's draw of a family: its config, scenario (None: the default mix), features and
    the parameters drawn (JSON-able)."""

    family: str
    seed: int
    config: TerrainConfig
    scenario: Optional[str]
    features: FamilyFeatures
    params: Dict[str, Any]


def family_rng(family: str, seed: int) -> np.random.Generator:
    """The family's own stream for a map seed (independent of the generator's streams)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed),
                                                         zlib.crc32(family.encode())]))


def draw_family(family: str, seed: int, base: Optional[TerrainConfig] = None) -> FamilyDraw:
    """The family's parameters for ``seed`` on top of ``base`` (default ``TerrainConfig()``).

    Raises:
        ValueError: an unknown family.
    """
    if family not in FAMILIES:
        raise ValueError("unknown terrain family %r (choose from %s)"
                         % (family, ", ".join(FAMILIES)))
    rng = family_rng(family, seed)
    d = _Draft(base or TerrainConfig())
    if family == "combined":
        k = int(rng.integers(2, 5))
        names = sorted(rng.choice(len(_COMBINABLE), size=k, replace=False))
        mods = [_COMBINABLE[i] for i in names]
        if "alleys" not in mods and rng.random() < 0.5:
            d.scenario = SCENARIOS[int(rng.integers(len(SCENARIOS)))]
        d.params["modifiers"] = mods
    else:
        mods = [family]
    for name in mods:
        MODIFIERS[name](rng, d)
    if d.scenario is not None:
        d.params["scenario"] = d.scenario
    config = replace(d.base, **d.overrides)
    d.features.half_free = max(0.0, 0.5 * min(config.sides) - RAMP_EDGE_CLEARANCE_M)
    return FamilyDraw(family, int(seed), config, d.scenario, d.features, d.params)


def generate_family_tasks(family: str, seed: int, n_tasks: int,
                          base: Optional[TerrainConfig] = None,
                          geometry: Optional[TeamGeometry] = None
                          ) -> Tuple[ElevationMap, List[Task], FamilyDraw]:
    """The family's map for ``seed`` and ``n_tasks`` tasks on it (``generate_tasks``), the
    tasks labelled with the family's name, and the draw.

    Raises:
        ValueError: an unknown family.
        TerrainGenerationError: no ``n_tasks`` valid start/goal pairs on the map.
    """
    draw = draw_family(family, seed, base)
    emap, tasks = generate_tasks(seed, draw.config, n_tasks, scenario=draw.scenario,
                                 geometry=geometry, features=draw.features)
    return emap, [replace(t, scenario=family) for t in tasks], draw


#: First map seed of the families test split: family i's maps are seeds
#: ``FAMILIES_FIRST_SEED + i * FAMILY_SEED_BLOCK + j`` (j < FAMILY_SEED_BLOCK).
FAMILIES_FIRST_SEED = 2_000_000
FAMILY_SEED_BLOCK = 10_000


def family_test_seeds(family: str, n_maps: int) -> List[int]:
    """The first ``n_maps`` map seeds of ``family`` in the families test split."""
    if family not in FAMILIES:
        raise ValueError("unknown terrain family %r (choose from %s)"
                         % (family, ", ".join(FAMILIES)))
    if not 0 < n_maps <= FAMILY_SEED_BLOCK:
        raise ValueError("n_maps must be 1..%d, got %d" % (FAMILY_SEED_BLOCK, n_maps))
    first = FAMILIES_FIRST_SEED + FAMILIES.index(family) * FAMILY_SEED_BLOCK
    return list(range(first, first + n_maps))


def family_of_test_seed(seed: int) -> Optional[str]:
    """The family whose test split holds ``seed``, or None outside the families split."""
    k = (int(seed) - FAMILIES_FIRST_SEED) // FAMILY_SEED_BLOCK
    if seed < FAMILIES_FIRST_SEED or k >= len(FAMILIES):
        return None
    return FAMILIES[k]
