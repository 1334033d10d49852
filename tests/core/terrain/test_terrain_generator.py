"""The terrain and task generator (cqtd.terrain.generator, .obstacles, .noise)."""
import math
import time

import numpy as np
import pytest
from scipy.ndimage import minimum_filter

from cqtd.angles import angle_diff
from cqtd.calibration import default_geometry
from cqtd.io.task_file import default_start_headings, load_tasks
from cqtd.team.constraints import Violation, evaluate_states
from cqtd.team.kinematics import closed_chain_robots
from cqtd.terrain.generator import (SCENARIOS, TerrainConfig, TerrainGenerationError,
                                    generate_task_file, generate_task_files, generate_tasks,
                                    generate_terrain)
from cqtd.terrain.noise import fractal_noise, perlin_noise

GEOM = default_geometry()
SEEDS = (0, 1, 2)
BARE = TerrainConfig(rock_count=(0, 0), ramp_count=(0, 0), unknown_patch_count=(0, 0))


def team_valid(emap, centers, psi, heading):
    """[N] validity of payload centres [N, 2] at yaws psi [N], both robots facing heading [N]."""
    centers = np.asarray(centers, dtype=float).reshape(-1, 2)
    psi = np.broadcast_to(np.asarray(psi, dtype=float), (len(centers),))
    heading = np.broadcast_to(np.asarray(heading, dtype=float), (len(centers),))
    robots = closed_chain_robots(emap, GEOM, centers, psi)
    return evaluate_states(emap, GEOM, robots, np.stack([heading, heading], axis=1)).valid


def nearest_height(emap, xy):
    """Nearest-cell elevation (m) at points [N, 2] (no bilinear blur across wall edges)."""
    fx, fy = emap.cell_index(xy[:, 0], xy[:, 1])
    return emap.elevation[np.rint(fy).astype(int), np.rint(fx).astype(int)]


def height_above_low_ground(emap, radius_m=1.0):
    """[ny, nx] each cell's height above the lowest known cell within ``radius_m`` (NaN -> inf)."""
    r = int(round(radius_m / emap.resolution))
    off = np.arange(-r, r + 1)
    disc = np.hypot(*np.meshgrid(off, off)) <= r
    e = np.where(np.isnan(emap.elevation), np.inf, emap.elevation)
    return e - minimum_filter(e, footprint=disc, mode="nearest")


def axes(layout):
    u = np.array([math.cos(layout.travel_yaw), math.sin(layout.travel_yaw)])
    return u, np.array([-u[1], u[0]])


# ---------------------------------------------------------------------------------- noise
def test_noise_is_deterministic_bounded_and_varied():
    a = fractal_noise((60, 90), 3.0, 0.1, 4, 0.5, np.random.default_rng(7))
    b = fractal_noise((60, 90), 3.0, 0.1, 4, 0.5, np.random.default_rng(7))
    c = fractal_noise((60, 90), 3.0, 0.1, 4, 0.5, np.random.default_rng(8))
    assert a.shape == (60, 90)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    for n in (a, c):
        assert n.min() >= -1.0 and n.max() <= 1.0
        assert n.std() > 0.1 and n.max() - n.min() > 0.6   # not flat, uses the range
        assert abs(n.mean()) < 0.3


def test_perlin_octave_is_smooth_at_its_scale():
    n = perlin_noise((200, 200), 4.0, 0.05, np.random.default_rng(3))
    step = 0.05 / 4.0   # lattice units per cell; a unit-gradient octave changes < 4 per unit
    assert np.abs(np.diff(n, axis=0)).max() < 4.0 * step
    assert np.abs(np.diff(n, axis=1)).max() < 4.0 * step


@pytest.mark.parametrize("args", [((10, 10), 0.0, 0.1, 2, 0.5), ((10, 10), 1.0, 0.1, 0, 0.5),
                                  ((10, 10), 1.0, -0.1, 2, 0.5), ((10, 10), 1.0, 0.1, 2, 0.0)])
def test_noise_rejects_bad_arguments(args):
    with pytest.raises(ValueError):
        fractal_noise(*args, rng=np.random.default_rng(0))


# ------------------------------------------------------------------------ maps and seeds
def test_same_seed_same_map_and_tasks_other_seed_differs():
    m1, t1 = generate_tasks(5, None, 4)
    m2, t2 = generate_tasks(5, None, 4)
    m3, _ = generate_tasks(6, None, 4)
    assert np.array_equal(m1.elevation, m2.elevation, equal_nan=True)
    np.testing.assert_array_equal([t.start + t.goal for t in t1], [t.start + t.goal for t in t2])
    assert not np.array_equal(m1.elevation, m3.elevation, equal_nan=True)
    # the map does not depend on the number of tasks, and fewer tasks are a prefix of more
    m4, t4 = generate_tasks(5, None, 2)
    assert np.array_equal(m1.elevation, m4.elevation, equal_nan=True)
    np.testing.assert_array_equal([t.start + t.goal for t in t4],
                                  [t.start + t.goal for t in t1[:2]])
    emap, label, layout = generate_terrain(5)
    assert np.array_equal(emap.elevation, m1.elevation, equal_nan=True)
    assert label == layout.scenario == t1[0].scenario


def test_map_shape_resolution_origin():
    emap, _, _ = generate_terrain(0)
    assert emap.shape == (160, 160) and emap.elevation.dtype == np.float32
    assert emap.resolution == pytest.approx(0.1)
    np.testing.assert_allclose(emap.origin, [0.05, 0.05])
    np.testing.assert_allclose(emap.extent, [0.0, 16.0, 0.0, 16.0], atol=1e-9)
    small, _, _ = generate_terrain(0, TerrainConfig(size_m=8.0, resolution=0.2,
                                                    origin=(-4.0, 2.0)), scenario="open")
    assert small.shape == (40, 40) and small.resolution == pytest.approx(0.2)
    np.testing.assert_allclose(small.origin, [-4.0, 2.0])


def test_default_mix_draws_every_scenario_and_mix_is_configurable():
    labels = {generate_terrain(seed)[1] for seed in range(40)}
    assert labels == set(SCENARIOS)
    only = TerrainConfig(scenario_mix=(("alley", 1.0), ("open", 0.0)))
    assert {generate_terrain(seed, only)[1] for seed in range(8)} == {"alley"}


def test_generation_is_fast():
    generate_terrain(0)
    t0 = time.perf_counter()
    for seed in range(5):
        generate_terrain(seed)
    assert (time.perf_counter() - t0) / 5 < 0.5


@pytest.mark.parametrize("bad", [dict(rock_height_m=(1.0, 0.5)), dict(resolution=0.0),
                                 dict(scenario_mix=(("cave", 1.0),)),
                                 dict(scenario_mix=(("open", 0.0),)),
                                 dict(free_goal_yaw_probability=1.5)])
def test_config_rejects_bad_values(bad):
    with pytest.raises(ValueError):
        TerrainConfig(**bad)


def test_unknown_scenario_and_impossible_tasks_are_clear_errors():
    with pytest.raises(ValueError, match="unknown scenario"):
        generate_terrain(0, scenario="cave")
    far = TerrainConfig(start_goal_distance_m=(30.0, 40.0), max_sampling_rounds=2)
    with pytest.raises(TerrainGenerationError, match="valid start/goal"):
        generate_tasks(0, far, 3)


# ---------------------------------------------------------------------------------- tasks
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_tasks_are_valid_apart_inside_and_across_the_barriers(scenario):
    for seed in SEEDS:
        emap, tasks = generate_tasks(seed, None, 6, scenario=scenario)
        _, _, layout = generate_terrain(seed, None, scenario=scenario)
        u, _ = axes(layout)
        assert len(tasks) == 6 and [t.index for t in tasks] == list(range(6))
        starts = np.array([t.start for t in tasks])
        goals = np.array([t.goal for t in tasks])
        dist = np.linalg.norm(goals[:, :2] - starts[:, :2], axis=1)
        assert ((dist >= 8.0) & (dist <= 14.0)).all()
        for p in (starts, goals):
            assert ((p[:, :2] >= 1.2) & (p[:, :2] <= 14.8)).all()
        for t, s, g in zip(tasks, starts, goals):
            assert t.scenario == scenario
            assert t.start_headings == default_start_headings(t.start[2])
            travel = math.atan2(g[1] - s[1], g[0] - s[0])
            assert abs(angle_diff(s[2] + 0.5 * math.pi, travel)) <= math.radians(10.0) + 1e-9
            assert team_valid(emap, [s[:2]], s[2], s[2] + 0.5 * math.pi).all()
            yaws = [g[2]] if t.goal_has_yaw else np.linspace(-math.pi, math.pi, 24, endpoint=False)
            assert any(team_valid(emap, [g[:2]], y, y + 0.5 * math.pi)[0]
                       or team_valid(emap, [g[:2]], y, y)[0] for y in yaws)
            for bar in layout.barriers:   # start and goal on opposite sides of every barrier
                side = [float((p[:2] - layout.axis_center) @ u) - bar.offset for p in (s, g)]
                assert side[0] * side[1] < 0 and min(abs(v) for v in side) > bar.half_band


def test_about_half_the_goals_leave_the_yaw_free():
    free = [t.goal_has_yaw for seed in range(6) for t in generate_tasks(seed, None, 10)[1]]
    assert 0.3 < 1.0 - np.mean(free) < 0.7


# ------------------------------------------------------------------------------ obstacles
@pytest.mark.parametrize("scenario", ["alley", "straddle+alley"])
def test_alley_is_a_narrow_gap_in_a_tall_wall_across_the_map(scenario):
    for seed in SEEDS:
        emap, _, layout = generate_terrain(seed, None, scenario=scenario)
        bar = [b for b in layout.barriers if b.kind == "alley"][0]
        assert 0.55 <= bar.gate_width <= 1.2 and bar.wall_height >= 0.8
        u, v = axes(layout)
        gate = np.array(bar.gate_center)
        tall = height_above_low_ground(emap) > 0.6

        def is_tall(points):
            ix, iy = emap.cell_index(points[:, 0], points[:, 1])
            return tall[np.rint(iy).astype(int), np.rint(ix).astype(int)]

        # along the wall's centreline: tall everywhere on the map except in the gap
        lat = np.arange(bar.chord[0] + 0.1, bar.chord[1] - 0.1, 0.02) - bar.lateral
        line = gate[None] + lat[:, None] * v
        on_map = emap.contains(line[:, 0], line[:, 1])
        half = 0.5 * bar.gate_width
        wall = on_map & (np.abs(lat) >= half + emap.resolution)
        gap = np.abs(lat) <= half - emap.resolution
        assert is_tall(line[wall]).all() and not is_tall(line[gap]).any()
        for seg in (wall & (lat < 0), wall & (lat > 0)):   # >= 3 m from the gate's centre to
            assert seg.sum() * 0.02 > 3.0 - half - 0.3     # the map's edge, walled all along
        # the corridor: free along its axis, walled on both sides, for its whole depth
        s = np.linspace(-0.5 * bar.depth + 0.1, 0.5 * bar.depth - 0.1, 20)
        assert not is_tall(gate[None] + s[:, None] * u).any()
        for side in (-1, 1):
            off = side * (half + 0.5 * bar.wall_thickness)
            assert is_tall(gate[None] + s[:, None] * u + off * v).all()
        # in line the team fits through; side-by-side (1.50 m wide) it cannot be at ground level
        inline = team_valid(emap, gate[None] + s[:, None] * u, layout.travel_yaw,
                            layout.travel_yaw)
        assert inline.all()
        assert bar.gate_width < GEOM.mount_distance + GEOM.footprint_width.max()


@pytest.mark.parametrize("scenario", ["straddle", "straddle+alley"])
def test_straddle_log_is_too_tall_to_step_on_but_passes_under_the_payload(scenario):
    for seed in SEEDS:
        emap, _, layout = generate_terrain(seed, None, scenario=scenario)
        bar = [b for b in layout.barriers if b.kind == "straddle"][0]
        u, v = axes(layout)
        gate = np.array(bar.gate_center)
        s = np.linspace(-0.5 * bar.depth + 0.1, 0.5 * bar.depth - 0.1, 20)
        axis = gate[None] + s[:, None] * u
        side = 0.5 * bar.log_width + 0.2
        around = 0.5 * (nearest_height(emap, axis + side * v)
                        + nearest_height(emap, axis - side * v))
        rise = nearest_height(emap, axis) - around
        assert ((rise > 0.12) & (rise >= 0.15 - 0.04) & (rise <= 0.35)).all()
        assert bar.log_width < GEOM.mount_distance - GEOM.footprint_width.max()
        # side-by-side, facing along the log, the team straddles it for its whole length ...
        psi = layout.travel_yaw - 0.5 * math.pi
        assert team_valid(emap, axis, psi, layout.travel_yaw).all()
        # ... but a robot stepping onto it breaks the step rule: robot 2 beside the log, facing
        # it, its front 0.125 m over the log's edge
        beside = axis + (0.5 * bar.log_width + 0.2) * v
        robots = np.stack([beside + 1.2 * u, beside], axis=1)
        check = evaluate_states(emap, GEOM, robots, np.full((len(s), 2), layout.travel_yaw
                                                            - 0.5 * math.pi))
        assert ((check.violations & (1 << Violation.ROBOT_2_TERRAIN)) != 0).all()
        # the gate's walls are tall and the team is narrower than the gate
        tall = height_above_low_ground(emap) > 0.6
        beside = gate[None] + (0.5 * bar.gate_width + 0.5 * bar.wall_thickness) * np.array([v, -v])
        ix, iy = emap.cell_index(beside[:, 0], beside[:, 1])
        assert tall[np.rint(iy).astype(int), np.rint(ix).astype(int)].all()
        assert bar.gate_width > GEOM.mount_distance + GEOM.footprint_width.max()


def test_open_maps_have_rocks_and_every_map_can_have_clutter():
    kinds = set()
    for seed in range(6):
        _, _, layout = generate_terrain(seed, None, scenario="open")
        assert layout.barriers == () and "wall" not in layout.kinds()
        kinds |= set(layout.kinds())
    assert {"rock", "ramp", "unknown"} <= kinds
    emap, _, layout = generate_terrain(0, TerrainConfig(unknown_patch_count=(3, 3)), "open")
    assert np.isnan(emap.elevation).any() and layout.kinds().count("unknown") == 3


def test_bare_ground_is_not_an_obstacle_field():
    """Hills and roughness alone leave >= 90 % of random team poses valid under the step rule."""
    rng = np.random.default_rng(0)
    for seed in range(4):
        emap, _, layout = generate_terrain(seed, BARE, scenario="open")
        assert layout.obstacles == ()
        n = 1000
        centers = rng.uniform(1.2, 14.8, size=(n, 2))
        robots = closed_chain_robots(emap, GEOM, centers, rng.uniform(-math.pi, math.pi, n))
        check = evaluate_states(emap, GEOM, robots, rng.uniform(-math.pi, math.pi, (n, 2)))
        step_ok = (check.violations & 0b11) == 0   # ROBOT_1_TERRAIN, ROBOT_2_TERRAIN
        assert step_ok.mean() >= 0.9 and check.valid.mean() >= 0.9
        assert np.nanmax(emap.elevation) - np.nanmin(emap.elevation) > 0.3   # yet not flat


# ------------------------------------------------------------------------------- files
def test_task_file_round_trips(tmp_path):
    path = str(tmp_path / "one.npz")
    tasks = generate_task_file(path, 3, 5)
    emap, _ = generate_tasks(3, None, 5)
    loaded = load_tasks(path)
    assert np.array_equal(loaded.map.elevation, emap.elevation, equal_nan=True)
    assert loaded.map.resolution == pytest.approx(emap.resolution)
    np.testing.assert_allclose(loaded.map.origin, emap.origin)
    assert len(loaded.tasks) == 5
    for a, b in zip(loaded.tasks, tasks):
        np.testing.assert_array_equal(a.start + a.goal, b.start + b.goal)   # NaN yaws included
        assert a.start_headings == pytest.approx(b.start_headings)
        assert a.scenario == b.scenario and a.index == b.index


def test_task_files_one_per_map(tmp_path):
    paths = generate_task_files(str(tmp_path / "out"), 10, 2, 3)
    assert [p.split("/")[-1] for p in paths] == ["map_10.npz", "map_11.npz"]
    sets = [load_tasks(p) for p in paths]
    assert [len(s.tasks) for s in sets] == [3, 3]
    assert not np.array_equal(sets[0].map.elevation, sets[1].map.elevation, equal_nan=True)
