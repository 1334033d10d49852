"""Terrain families (cqtd.terrain.families) and the generator's plain scenarios kept as they were."""
import hashlib
import json
import math
import os

import numpy as np
import pytest

from cqtd.calibration import default_geometry
from cqtd.team.constraints import evaluate_states
from cqtd.team.kinematics import closed_chain_robots
from cqtd.terrain.families import (FAMILIES, FAMILIES_FIRST_SEED, Block, FamilyFeatures,
                                   RampBand, draw_family, family_of_test_seed,
                                   family_test_seeds, generate_family_tasks)
from cqtd.terrain.generator import SCENARIOS, TerrainConfig, generate_tasks

from repo_paths import FIXTURES

GEOM = default_geometry()
GOLDEN = os.path.join(FIXTURES, "generator_golden.json")
FLAT = TerrainConfig(hill_amplitude_m=(0.0, 0.0), rock_count=(0, 0), ramp_count=(0, 0),
                     unknown_patch_count=(0, 0))


def fingerprint(emap, tasks):
    """sha256 of the map (elevation bytes, origin, resolution) and every task's poses and label."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(emap.elevation).tobytes())
    h.update(np.asarray(emap.origin, np.float64).tobytes())
    h.update(np.float64(emap.resolution).tobytes())
    for t in tasks:
        h.update(np.array(list(t.start) + list(t.goal) + list(t.start_headings),
                          np.float64).tobytes())
        h.update(t.scenario.encode())
    return h.hexdigest()


def test_plain_scenarios_are_bit_identical_to_before_the_families():
    """Fingerprints written by the generator before families existed (Table I's maps
    1,000,000.. among them): every scenario, drawn and forced, and a non-default config
    (tests/fixtures/generator_golden.json, with the numpy and CPU they were taken on)."""
    import platform

    with open(GOLDEN) as f:
        stored = json.load(f)
    if (np.__version__, platform.machine()) != (stored["numpy"], stored["machine"]):
        pytest.skip("fingerprints taken with numpy %s on %s (the last bit of sin, exp etc. "
                    "may differ on another numpy or CPU)" % (stored["numpy"], stored["machine"]))
    golden = stored["fingerprints"]
    for key, digest in sorted(golden.items()):
        seed, what = key.split("/")
        if what == "cfg":
            emap, tasks = generate_tasks(int(seed), TerrainConfig(
                size_m=20.0, resolution=0.05, origin=(-3.0, 5.0)), 3)
        else:
            emap, tasks = generate_tasks(int(seed), None, 5,
                                         scenario=None if what == "drawn" else what)
        assert fingerprint(emap, tasks) == digest, key
    assert len(golden) == 8 * (1 + len(SCENARIOS)) + 2


def starts_and_goals_valid(emap, tasks):
    for t in tasks:
        robots = closed_chain_robots(emap, GEOM, np.array([t.start[:2]]), np.array([t.start[2]]))
        assert evaluate_states(emap, GEOM, robots, np.array([t.start_headings])).valid[0]
        psi = t.goal[2]
        if math.isnan(psi):
            continue
        robots = closed_chain_robots(emap, GEOM, np.array([t.goal[:2]]), np.array([psi]))
        ok = [evaluate_states(emap, GEOM, robots, np.array([[h, h]])).valid[0]
              for h in (psi, psi + 0.5 * math.pi)]
        assert any(ok)


@pytest.mark.parametrize("family", FAMILIES)
def test_every_family_gives_valid_deterministic_tasks(family):
    for seed in family_test_seeds(family, 2):
        emap, tasks, draw = generate_family_tasks(family, seed, 4, geometry=GEOM)
        again, tasks2, _ = generate_family_tasks(family, seed, 4, geometry=GEOM)
        assert fingerprint(emap, tasks) == fingerprint(again, tasks2)
        assert [t.scenario for t in tasks] == [family] * 4
        assert json.loads(json.dumps(draw.params)) == draw.params
        starts_and_goals_valid(emap, tasks)
    other, _, _ = generate_family_tasks(family, seed + 1, 4, geometry=GEOM)
    assert other.elevation.shape != emap.elevation.shape or not np.array_equal(
        other.elevation, emap.elevation, equal_nan=True)


def draws(family, n=150):
    return [draw_family(family, s) for s in range(n)]


def test_family_parameters_span_their_ranges():
    widths = [d.params["alley_width_m"] for d in draws("alleys")]
    assert 0.36 <= min(widths) < 0.45 and 2.0 < max(widths) <= 2.4
    slopes = [d.params["ramp_slope_deg"] for d in draws("ramps")]
    assert 3.0 <= min(slopes) < 5.0 and 17.0 < max(slopes) <= 19.0
    rw = [d.params["ramp_width_m"] for d in draws("ramps")]
    assert min(rw) < 1.0 and max(rw) > 7.0
    res = [d.config for d in draws("resolution")]
    assert min(c.resolution for c in res) < 0.06 and max(c.resolution for c in res) > 0.19
    assert all(c.size_y_m is not None and c.shape[0] != c.shape[1] or
               c.size_y_m == c.size_m for c in res)
    assert sum(c.shape[0] != c.shape[1] for c in res) > 100
    far = [math.hypot(*d.config.origin) for d in draws("far_origin")]
    assert min(far) >= 100.0 and max(far) > 10000.0
    yaw = {d.config.free_goal_yaw_probability for d in draws("goal_yaw")}
    assert yaw == {0.0, 1.0}
    assert all(d.config.start_goal_distance_m[0] > 16.0 for d in draws("long_goal"))
    logs = [d.params for d in draws("blocks_along")]
    assert min(p["log_width_m"] for p in logs) < 0.2 and max(p["log_width_m"] for p in logs) > 0.7
    assert all(0.12 < p["log_height_m"] < 0.39 and p["straddle_gate_width_m"] > 1.5 + 0.15
               for p in logs)
    along = [b for d in draws("blocks_along") for b in d.features.blocks]
    across = [b for d in draws("blocks_across") for b in d.features.blocks]
    assert all(abs(b.yaw) <= math.radians(10.0) + 1e-9 for b in along)
    assert all(abs(b.yaw - 0.5 * math.pi) <= math.radians(10.0) + 1e-9 for b in across)
    assert all(0.12 < b.height < 0.39 and b.width < 0.9 and b.low for b in along + across)
    tall = [b for d in draws("tall_blocks") for b in d.features.blocks]
    assert all(b.height > 0.42 and not b.low for b in tall)
    mods = [tuple(d.params["modifiers"]) for d in draws("combined")]
    assert all(2 <= len(m) <= 4 for m in mods) and len(set(mods)) > 30


def test_long_goals_lie_beyond_the_models_window():
    emap, tasks, _ = generate_family_tasks("long_goal", family_test_seeds("long_goal", 1)[0], 3)
    assert all(math.hypot(t.goal[0] - t.start[0], t.goal[1] - t.start[1]) > 16.0 for t in tasks)


def test_non_square_maps_and_far_origins():
    seed = family_test_seeds("resolution", 1)[0]
    emap, tasks, draw = generate_family_tasks("resolution", seed, 3)
    assert emap.elevation.shape == draw.config.shape
    assert emap.resolution == pytest.approx(draw.config.resolution)
    x0, x1, y0, y1 = emap.extent
    assert x1 - x0 == pytest.approx(draw.config.sides[0], abs=emap.resolution)
    assert y1 - y0 == pytest.approx(draw.config.sides[1], abs=emap.resolution)
    for t in tasks:
        assert x0 < t.start[0] < x1 and y0 < t.start[1] < y1
        assert x0 < t.goal[0] < x1 and y0 < t.goal[1] < y1
    seed = family_test_seeds("far_origin", 1)[0]
    emap, tasks, draw = generate_family_tasks("far_origin", seed, 3)
    np.testing.assert_allclose(emap.origin, draw.config.origin)
    assert all(math.hypot(*t.start[:2]) > 90.0 for t in tasks)


def team_ok(emap, center, psi, heading):
    robots = closed_chain_robots(emap, GEOM, np.array([center]), np.array([psi]))
    return bool(evaluate_states(emap, GEOM, robots, np.array([[heading, heading]])).valid[0])


def test_the_steepest_ramp_is_walkable_and_its_cliff_is_not():
    """On the flat config, a 19 deg ramp (the largest drawn): the team side by side facing up
    it stands on it; straddling the cliff beside it, it does not."""
    from cqtd.terrain.generator import generate_terrain

    ramp = RampBand(s=0.0, lateral=0.0, width=3.0, slope=math.radians(19.0), height=0.9,
                    up=1.0)
    feats = FamilyFeatures(ramps=[ramp], half_free=5.0)
    emap, _, layout = generate_terrain(3, FLAT, scenario="open", features=feats)
    c, yaw = np.array(layout.axis_center), layout.travel_yaw
    u = np.array([math.cos(yaw), math.sin(yaw)])
    v = np.array([-u[1], u[0]])
    # side by side: payload axis across the travel axis, robots facing along it (up the ramp)
    assert team_ok(emap, c, yaw - 0.5 * math.pi, yaw)
    assert emap.height_at(*(c + 2.0 * u)) - emap.height_at(*(c - 2.0 * u)) == pytest.approx(
        0.9, abs=0.05)
    beside = c + 3.0 * v + 0.5 * ramp.length * u       # on the cliff line, off the ramp
    assert not team_ok(emap, beside, yaw - 0.5 * math.pi, yaw)
    steeper = FamilyFeatures(ramps=[RampBand(0.0, 0.0, 3.0, math.radians(26.0), 0.9, 1.0)],
                             half_free=5.0)
    emap2, _, _ = generate_terrain(3, FLAT, scenario="open", features=steeper)
    assert not team_ok(emap2, c, yaw - 0.5 * math.pi, yaw)   # past the step rule's ~20 deg


def test_a_low_block_is_straddled_side_by_side_and_not_stepped_on():
    from cqtd.terrain.generator import generate_terrain

    block = Block(0.0, 0.0, 0.0, 3.0, 0.5, 0.3, True)
    emap, _, layout = generate_terrain(4, FLAT, scenario="open",
                                       features=FamilyFeatures(blocks=[block]))
    c, yaw = np.array(layout.axis_center), layout.travel_yaw
    top = emap.height_at(*c)
    assert top - emap.height_at(*(c + 1.5 * np.array([-math.sin(yaw), math.cos(yaw)]))) > 0.25
    assert team_ok(emap, c, yaw - 0.5 * math.pi, yaw)       # block between the robots
    assert not team_ok(emap, c + 0.85 * np.array([-math.sin(yaw), math.cos(yaw)]),
                       yaw - 0.5 * math.pi, yaw)            # a robot on the block's edge
    tall = Block(0.0, 0.0, 0.0, 3.0, 0.5, 0.8, False)
    emap, _, _ = generate_terrain(4, FLAT, scenario="open",
                                  features=FamilyFeatures(blocks=[tall]))
    assert not team_ok(emap, c, yaw - 0.5 * math.pi, yaw)   # too tall for the payload


def test_the_families_split_has_its_own_seeds():
    seen = set()
    for f in FAMILIES:
        seeds = family_test_seeds(f, 5)
        assert all(family_of_test_seed(s) == f for s in seeds)
        assert min(seeds) >= FAMILIES_FIRST_SEED
        seen.update(seeds)
    assert len(seen) == 5 * len(FAMILIES)
    assert family_of_test_seed(1_000_000) is None and family_of_test_seed(5) is None
    with pytest.raises(ValueError, match="unknown terrain family"):
        draw_family("swamp", 0)
    with pytest.raises(ValueError, match="unknown terrain family"):
        family_test_seeds("swamp", 1)


def test_cli_terrain_family(tmp_path, capsys):
    from cqtd.cli import main
    from cqtd.io.task_file import load_tasks

    out = str(tmp_path / "ramps.npz")
    assert main(["terrain", "--out", out, "--family", "ramps", "--tasks", "2",
                 "--seed", "2050000"]) == 0
    ts = load_tasks(out)
    emap, tasks, _ = generate_family_tasks("ramps", 2050000, 2)
    np.testing.assert_array_equal(ts.map.elevation, emap.elevation)
    assert [t.scenario for t in ts.tasks] == ["ramps", "ramps"]
    assert main(["terrain", "--out", out, "--family", "swamp"]) == 2
    assert "unknown terrain family" in capsys.readouterr().err
    assert main(["terrain", "--out", out, "--family", "ramps", "--scenario", "alley"]) == 2


def test_the_fence_of_low_blocks_crosses_the_whole_map():
    from cqtd.terrain.generator import generate_terrain

    seed = family_test_seeds("blocks_across", 1)[0]
    draw = draw_family("blocks_across", seed)
    emap, _, layout = generate_terrain(seed, draw.config, draw.scenario, draw.features)
    logs = [o for o in layout.obstacles if o.kind == "log"]
    assert len(logs) >= 6
    c, yaw = np.array(layout.axis_center), layout.travel_yaw
    u = np.array([math.cos(yaw), math.sin(yaw)])
    s_of = [float((np.array(o.center) - c) @ u) for o in logs]
    assert max(s_of) - min(s_of) < 1e-6     # one line across the axis
    lengths = sorted(b.length for b in draw.features.blocks)
    assert lengths[0] < 0.9 < lengths[-1]   # some to straddle side by side, some not
