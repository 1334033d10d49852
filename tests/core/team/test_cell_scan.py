"""cqtd.team.cell_scan: the compiled cell loops of ``evaluate_states`` give bit-equal results.

``reference_evaluate_states`` is ``evaluate_states`` as it was before the loops were compiled
(revision 977404d): every rectangle's cells through ``ElevationMap.cells_in_rectangles``'
[N, K] arrays. Both run on tens of thousands of random team states over generated maps (rocks,
walls, logs, ramps, NaN patches; 0.05, 0.1 and 0.2 m cells; a map far from the origin; a
widened team), including states off the map, over unknown cells, with stretched and squeezed
mount spans, and batches that mix short and long rectangles; every output must match bit for
bit (NaN where NaN).
"""

import math

import numpy as np
import pytest

from cqtd.calibration import default_geometry
from cqtd.team.constraints import StateCheck, Violation, evaluate_states, relative_yaw
from cqtd.team.kinematics import mounts_from_payload, team_pose
from cqtd.terrain.generator import TerrainConfig, generate_terrain


def reference_evaluate_states(emap, geom, robots_xy, robot_yaw) -> StateCheck:
    """``evaluate_states`` of revision 977404d (numpy arrays over candidate cells)."""
    pose = team_pose(emap, geom, robots_xy, robot_yaw)
    n = pose.payload.shape[0]
    mask = np.zeros(n, dtype=np.int64)
    steps = np.zeros((n, 2))
    for i in range(2):
        h, _, inside, leaves = emap.cells_in_rectangles(
            pose.robots_xy[:, i, 0], pose.robots_xy[:, i, 1], pose.robot_yaw[:, i],
            -0.5 * geom.footprint_length[i], 0.5 * geom.footprint_length[i],
            0.5 * geom.footprint_width[i])
        dev = np.abs(h - pose.robot_z[:, i:i + 1])
        dev = np.where(inside, dev, 0.0)
        step = np.max(dev, axis=1) if dev.shape[1] else np.zeros(n)
        bad = leaves | ~(step <= geom.step_height[i])
        steps[:, i] = step
        mask |= bad.astype(np.int64) << Violation(i)
    a = pose.mounts[:, 0]
    b = pose.mounts[:, 1]
    ab = b[:, :2] - a[:, :2]
    length = np.hypot(ab[:, 0], ab[:, 1])
    safe_len = np.where(length > 1e-9, length, 1e-9)
    t_over = geom.overhang / geom.mount_distance
    h, lx, inside, leaves = emap.cells_in_rectangles(
        a[:, 0], a[:, 1], pose.payload[:, 3], -t_over * safe_len, (1.0 + t_over) * safe_len,
        0.5 * geom.payload_width)
    t = lx / safe_len[:, None]
    bottom = a[:, 2:3] + t * (b[:, 2:3] - a[:, 2:3])
    gap = np.where(inside, bottom - h - geom.clearance, np.inf)
    min_gap = np.min(gap, axis=1) if gap.shape[1] else np.full(n, np.inf)
    bad_payload = leaves | ~(min_gap >= 0.0) | ~np.isfinite(bottom[:, 0])
    mask |= bad_payload.astype(np.int64) << Violation.PAYLOAD_TERRAIN
    dist_err = pose.mount_distance - geom.mount_distance
    mask |= (~(np.abs(dist_err) <= geom.distance_tolerance)).astype(np.int64) \
        << Violation.MOUNT_DISTANCE
    dz = b[:, 2] - a[:, 2]
    mask |= (~(np.abs(dz) <= geom.mount_distance * math.sin(geom.max_pitch))).astype(np.int64) \
        << Violation.PAYLOAD_PITCH
    if geom.max_relative_yaw is not None:
        rel = relative_yaw(pose.robot_yaw, pose.payload[:, 3])
        bad = (np.abs(rel) > geom.max_relative_yaw).any(axis=1)
        mask |= bad.astype(np.int64) << Violation.JOINT_YAW
    return StateCheck(mask, dist_err, pose.payload[:, 4], steps, min_gap)


def _random_states(rng, emap, n):
    """Team states scattered over (and a little beyond) the map, any yaw and headings."""
    x0, x1, y0, y1 = emap.extent
    center = np.stack([rng.uniform(x0 - 0.5, x1 + 0.5, n), rng.uniform(y0 - 0.5, y1 + 0.5, n)],
                      axis=1)
    psi = rng.uniform(-math.pi, math.pi, n)
    span = 1.2 + rng.choice([0.0, 0.0, 0.02, -0.05, 0.1, -0.6], n)   # some break the distance
    xy = mounts_from_payload(center, psi, span)
    heading = psi[:, None] + rng.choice([0.5 * math.pi, 0.0, -0.5 * math.pi], (n, 1)) \
        + rng.normal(0.0, 0.3, (n, 2))
    return xy, heading


MAPS = [
    (3, {}),
    (4, {"scenario_mix": (("alley", 1.0),)}),
    (5, {"scenario_mix": (("straddle", 1.0),), "unknown_patch_count": (3, 6)}),
    (6, {"resolution": 0.05, "size_m": 10.0}),
    (7, {"resolution": 0.2}),
    (8, {"origin": (-3000.05, 1200.05)}),
]


@pytest.mark.parametrize("seed, overrides", MAPS)
def test_compiled_cell_loops_match_the_array_version(seed, overrides):
    emap = generate_terrain(seed, TerrainConfig(**overrides))[0]
    rng = np.random.default_rng(seed)
    for geom in (default_geometry(), default_geometry().widened(0.1)):
        for batch in (1, 7, 4000):
            xy, yaw = _random_states(rng, emap, batch if batch > 1 else 50)
            if batch == 1:
                pairs = [(xy[k:k + 1], yaw[k:k + 1]) for k in range(len(xy))]
            else:
                pairs = [(xy, yaw)]
            for sx, sy in pairs:
                got = evaluate_states(emap, geom, sx, sy)
                want = reference_evaluate_states(emap, geom, sx, sy)
                assert np.array_equal(got.violations, want.violations)
                for name in ("distance_error", "pitch", "robot_step", "payload_gap"):
                    assert np.array_equal(getattr(got, name), getattr(want, name),
                                          equal_nan=True), name
    # The states hit every rule and also pass, so the comparison covers both outcomes.
    xy, yaw = _random_states(np.random.default_rng(seed + 100), emap, 4000)
    v = evaluate_states(emap, default_geometry(), xy, yaw).violations
    assert (v == 0).any()
    for rule in (Violation.ROBOT_1_TERRAIN, Violation.PAYLOAD_TERRAIN, Violation.MOUNT_DISTANCE):
        assert (v & (1 << rule)).any() and ((v & (1 << rule)) == 0).any()


# ---------------------------------------------------------------- build_cspace's stencil loops
def _reference_view(grid, shape):
    H, pad, k = grid
    ny, nx = H.shape[0] - 2 * pad, H.shape[1] - 2 * pad

    def view(dx, dy):
        return H[pad + dy:pad + dy + ny:k, pad + dx:pad + dx + nx:k][:shape[0], :shape[1]]
    return view


def reference_step_ok(grid, stencil, z_r, step):
    """``cspace._step_ok`` of revision 977404d (one shifted-array operation per cell)."""
    view = _reference_view(grid, z_r.shape)
    ix, iy, _ = stencil
    worst = np.zeros_like(z_r)
    for dx, dy in zip(ix, iy):
        worst = np.maximum(worst, np.abs(view(int(dx), int(dy)) - z_r))
    return worst <= step


def reference_payload_ok(grid, geom, a_off, psi, za, zb, res):
    """``cspace._payload_ok`` of revision 977404d."""
    from cqtd.planning.cspace import _rect_stencil

    view = _reference_view(grid, za.shape)
    D = geom.mount_distance / res
    t_over = geom.overhang / geom.mount_distance
    ix, iy, lx = _rect_stencil(a_off, psi, -t_over * D, (1 + t_over) * D,
                               0.5 * geom.payload_width / res)
    worst = np.full_like(za, -np.inf)
    for dx, dy, x in zip(ix, iy, lx):
        t = x / D
        worst = np.maximum(worst, view(int(dx), int(dy)) + geom.clearance - (za + t * (zb - za)))
    return worst <= 0.0


@pytest.mark.parametrize("seed, overrides", MAPS[:2] + MAPS[3:])
def test_compiled_cspace_loops_match_the_array_version(seed, overrides, monkeypatch):
    from cqtd.planning import cspace

    emap = generate_terrain(seed, TerrainConfig(**overrides))[0]
    for geom in (default_geometry(), default_geometry().widened(0.1)):
        got = cspace.build_cspace(emap, geom)
        with monkeypatch.context() as m:
            m.setattr(cspace, "_step_ok", reference_step_ok)
            m.setattr(cspace, "_payload_ok", reference_payload_ok)
            want = cspace.build_cspace(emap, geom)
        assert np.array_equal(got.valid, want.valid)
        assert np.array_equal(got.turnable, want.turnable)
        assert 0.2 < got.valid.mean() < 0.95


def test_cspace_loops_at_their_thresholds():
    """Thresholds exactly at (and a float64 hair around) the float32 deviations: the compiled
    loops compare as numpy did (the float64 scalar cast to float32)."""
    from cqtd.planning import cspace

    rng = np.random.default_rng(0)
    pad, k = 6, 2
    H = rng.normal(0.0, 0.1, (40 + 2 * pad, 36 + 2 * pad)).astype(np.float32)
    H[pad + 5, pad + 7] = np.nan
    grid = (H, pad, k)
    z_r = rng.normal(0.0, 0.1, (20, 18)).astype(np.float32)
    stencil = (rng.integers(-4, 5, 9), rng.integers(-4, 5, 9), None)
    view = _reference_view(grid, z_r.shape)
    worst = np.zeros_like(z_r)
    for dx, dy in zip(stencil[0], stencil[1]):
        worst = np.maximum(worst, np.abs(view(int(dx), int(dy)) - z_r))
    for w in worst.reshape(-1)[:40]:
        if not np.isfinite(w):
            continue
        for step in (float(w), float(w) * (1 + 1e-9), float(w) * (1 - 1e-9),
                     float(np.nextafter(w, np.float32(1))), float(np.nextafter(w, np.float32(0)))):
            assert np.array_equal(cspace._step_ok(grid, stencil, z_r, step),
                                  reference_step_ok(grid, stencil, z_r, step))
