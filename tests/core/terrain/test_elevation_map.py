"""cqtd.terrain.elevation_map: bilinear heights, rectangle cell queries, resampling, grid_map I/O."""

import math

import numpy as np
import pytest

from cqtd.terrain.elevation_map import MAX_ABS_HEIGHT_M, ElevationMap, MapError, check_heights

from team_maps import build_map, cell_centres

A, B, C = 0.3, -0.2, 1.5   # the plane z = A x + B y + C


def plane(x, y):
    return A * x + B * y + C


@pytest.fixture
def plane_map():
    """A 4 m x 3 m plane at 0.1 m with a non-trivial origin."""
    return build_map((4.0, 3.0), 0.1, origin=(-1.25, 0.35), terrain=plane)


def test_layout_matches_spec_3(plane_map):
    ny, nx = plane_map.shape
    assert (ny, nx) == (30, 40)
    xs, ys = plane_map.cell_centers()
    assert xs[3] == pytest.approx(-1.25 + 0.3)
    assert ys[2] == pytest.approx(0.35 + 0.2)
    x0, x1, y0, y1 = plane_map.extent
    assert (x0, y0) == pytest.approx((-1.30, 0.30))
    assert (x1, y1) == pytest.approx((-1.25 + 39.5 * 0.1, 0.35 + 29.5 * 0.1))


def test_bilinear_is_exact_on_a_plane(plane_map):
    rng = np.random.default_rng(0)
    xs, ys = plane_map.cell_centers()
    x = rng.uniform(xs[0], xs[-1], size=500)
    y = rng.uniform(ys[0], ys[-1], size=500)
    np.testing.assert_allclose(plane_map.height_at(x, y), plane(x, y), atol=1e-5)


def test_height_at_keeps_the_input_shape(plane_map):
    x = np.full((3, 4), 0.5)
    y = np.full((3, 4), 1.0)
    h = plane_map.height_at(x, y)
    assert h.shape == (3, 4)
    assert np.allclose(h, plane(0.5, 1.0), atol=1e-5)


def test_between_outer_centres_and_edge_uses_edge_values(plane_map):
    x0, x1, y0, y1 = plane_map.extent
    xs, ys = plane_map.cell_centers()
    y = 1.0
    # Half a cell beyond the last centre is still on the map: the edge value, finite.
    assert plane_map.height_at(x1 - 1e-9, y) == pytest.approx(plane(xs[-1], y), abs=1e-5)
    assert plane_map.height_at(x0 + 1e-9, y) == pytest.approx(plane(xs[0], y), abs=1e-5)


@pytest.mark.parametrize("dx, dy", [(-1e-6, 0.0), (1e-6, 0.0), (0.0, -1e-6), (0.0, 1e-6)])
def test_off_map_is_nan(plane_map, dx, dy):
    x0, x1, y0, y1 = plane_map.extent
    x = (x0 if dx < 0 else x1 if dx > 0 else 0.5 * (x0 + x1)) + dx
    y = (y0 if dy < 0 else y1 if dy > 0 else 0.5 * (y0 + y1)) + dy
    assert np.isnan(plane_map.height_at(x, y))


def test_nan_cell_spoils_only_the_squares_around_it():
    elev = np.zeros((6, 6), dtype=np.float32)
    elev[2, 3] = np.nan                          # centre at (0.3, 0.2), res 0.1
    emap = ElevationMap(elev, 0.1, (0.0, 0.0))
    # Inside the four squares between the NaN centre and its neighbours' centres: NaN.
    for x, y in [(0.25, 0.15), (0.35, 0.15), (0.25, 0.25), (0.35, 0.25)]:
        assert np.isnan(emap.height_at(x, y)), (x, y)
    # Outside them, the bilinear stencil misses the NaN cell.
    for x, y in [(0.15, 0.15), (0.45, 0.25), (0.35, 0.35), (0.25, 0.05)]:
        assert emap.height_at(x, y) == 0.0, (x, y)


def brute_force_inside(emap, cx, cy, yaw, lo, hi, half_w, margin):
    """Cell ids (iy * nx + ix) whose centres lie inside the rectangle shrunk (margin > 0) or
    grown (margin < 0) by ``margin`` metres."""
    gx, gy = cell_centres(emap.shape, emap.resolution, emap.origin)
    px, py = gx - cx, gy - cy
    lx = math.cos(yaw) * px + math.sin(yaw) * py
    ly = -math.sin(yaw) * px + math.cos(yaw) * py
    inside = ((lx >= lo + margin) & (lx <= hi - margin) & (np.abs(ly) <= half_w - margin))
    return set(np.flatnonzero(inside).tolist())


def test_cells_in_rectangles_match_brute_force():
    ny, nx = 40, 50
    ids = np.arange(ny * nx, dtype=np.float32).reshape(ny, nx)   # height = cell id, exact
    emap = ElevationMap(ids, 0.05, (0.4, -0.3))
    rng = np.random.default_rng(1)
    n = 40
    cx = rng.uniform(1.0, 2.2, n)      # the map spans x 0.375..2.875, y -0.325..1.675:
    cy = rng.uniform(0.3, 1.1, n)      # every rectangle (radius < 0.54 m) stays on it
    yaw = rng.uniform(-math.pi, math.pi, n)
    lo = rng.uniform(-0.5, 0.0, n)
    hi = rng.uniform(0.05, 0.5, n)
    half_w = 0.17
    heights, lx, inside, leaves = emap.cells_in_rectangles(cx, cy, yaw, lo, hi, half_w)
    assert heights.shape == lx.shape == inside.shape and heights.shape[0] == n
    for k in range(n):
        found = heights[k][inside[k]]
        assert np.isfinite(found).all()
        found_ids = [int(v) for v in found]
        assert len(found_ids) == len(set(found_ids)), "a cell counted twice"
        found_set = set(found_ids)
        surely_in = brute_force_inside(emap, cx[k], cy[k], yaw[k], lo[k], hi[k], half_w, 1e-7)
        maybe_in = brute_force_inside(emap, cx[k], cy[k], yaw[k], lo[k], hi[k], half_w, -1e-7)
        assert surely_in <= found_set <= maybe_in, k
        assert len(found_set) > 0
        # local_x is the cell centre's coordinate along the rectangle's heading.
        iy, ix = np.divmod(np.array(found_ids), nx)
        px = 0.4 + 0.05 * ix - cx[k]
        py = -0.3 + 0.05 * iy - cy[k]
        expected_lx = math.cos(yaw[k]) * px + math.sin(yaw[k]) * py
        np.testing.assert_allclose(lx[k][inside[k]], expected_lx, atol=1e-9)
    assert not leaves.any()


def test_cells_in_rectangles_on_axis_and_diagonal_headings():
    """Headings where the stencil's primary axis switches (0, 45, 90 deg, ...), rectangles
    centred on cell centres and on cell corners (centres on the boundary), one long and thin
    (the payload's shape) and one asymmetric about its reference point."""
    ny, nx = 60, 60
    ids = np.arange(ny * nx, dtype=np.float32).reshape(ny, nx)
    emap = ElevationMap(ids, 0.05, (0.0, 0.0))
    for yaw in np.arange(-4, 5) * (math.pi / 4):
        for cx, cy in ((1.5, 1.5), (1.475, 1.525)):
            for lo, hi, half_w in ((-0.7, 0.7, 0.15), (-0.12, 1.32, 0.15), (-0.325, 0.325, 0.15)):
                heights, _, inside, leaves = emap.cells_in_rectangles(
                    [cx], [cy], [yaw], lo, hi, half_w)
                found = [int(v) for v in heights[0][inside[0]]]
                assert len(found) == len(set(found))
                surely_in = brute_force_inside(emap, cx, cy, yaw, lo, hi, half_w, 1e-7)
                maybe_in = brute_force_inside(emap, cx, cy, yaw, lo, hi, half_w, -1e-7)
                assert surely_in <= set(found) <= maybe_in, (yaw, cx, lo)
                assert not leaves[0]


def test_cells_in_rectangles_non_finite_rectangles_hold_no_cells_and_leave():
    emap = build_map((2.0, 2.0), 0.05)
    _, _, inside, leaves = emap.cells_in_rectangles(
        [math.nan, 1.0, 1.0], [1.0, 1.0, 1.0], [0.0, math.nan, 0.0], -0.3, 0.3, 0.15)
    assert inside.sum(axis=1).tolist()[:2] == [0, 0] and inside[2].sum() > 0
    assert leaves.tolist() == [True, True, False]


def test_cells_in_rectangles_leaves_map_flag():
    emap = build_map((2.0, 2.0), 0.1)            # extent [-0.05, 1.95]^2
    cx = np.array([1.0, 1.0, 0.2, 1.0, 1.75])
    cy = np.array([1.0, 0.2, 1.0, 1.0, 1.0])
    yaw = np.array([0.0, 0.0, 0.0, math.pi / 4, math.pi / 2])
    # Half-length 0.3, half-width 0.15, so: centred, on the map; at y = 0.2 the box reaches
    # y = 0.05 >= -0.05, on; at x = 0.2 it reaches x = -0.1, off; turned 45 deg at the centre,
    # on; at x = 1.75 turned 90 deg it reaches x = 1.90 <= 1.95, on.
    _, _, inside, leaves = emap.cells_in_rectangles(cx, cy, yaw, -0.3, 0.3, 0.15)
    assert leaves.tolist() == [False, False, True, False, False]
    cx2 = np.array([1.85])   # x reaches 1.85 + 0.15 = 2.0 > 1.95 after the 90 deg turn
    _, _, _, leaves2 = emap.cells_in_rectangles(cx2, [1.0], [math.pi / 2], -0.3, 0.3, 0.15)
    assert leaves2.tolist() == [True]


def test_cells_off_the_map_are_nan_inside_a_leaving_rectangle():
    emap = build_map((2.0, 2.0), 0.1)
    heights, _, inside, leaves = emap.cells_in_rectangles([0.0], [1.0], [0.0], -0.3, 0.3, 0.15)
    assert leaves[0]
    assert np.isnan(heights[0][inside[0]]).any()
    assert (heights[0][inside[0]] == 0).any()


def test_resampled_plane(plane_map):
    fine = plane_map.resampled(0.037, (-1.1, 0.5), (50, 70))
    assert fine.shape == (50, 70)
    assert fine.resolution == pytest.approx(0.037)
    gx, gy = cell_centres(fine.shape, 0.037, (-1.1, 0.5))
    np.testing.assert_allclose(fine.elevation, plane(gx, gy), atol=1e-5)


def test_resampled_off_map_is_nan(plane_map):
    out = plane_map.resampled(0.1, (-2.0, 0.35), (5, 20))   # x from -2.0, map starts at -1.30
    gx, _ = cell_centres(out.shape, 0.1, (-2.0, 0.35))
    assert np.isnan(out.elevation[:, gx[0] < -1.3 - 1e-9]).all()
    assert np.isfinite(out.elevation[:, gx[0] > -1.25]).all()


def test_window_of_a_plane(plane_map):
    win = plane_map.window((0.5, 1.8), (1.0, 0.6), resolution=0.05)
    assert win.shape == (12, 20)
    xs, ys = win.cell_centers()
    assert 0.5 * (xs[0] + xs[-1]) == pytest.approx(0.5)
    assert 0.5 * (ys[0] + ys[-1]) == pytest.approx(1.8)
    gx, gy = np.meshgrid(xs, ys)
    np.testing.assert_allclose(win.elevation, plane(gx, gy), atol=1e-5)


def test_grid_map_round_trip():
    rng = np.random.default_rng(2)
    elev = rng.normal(size=(7, 11)).astype(np.float32)
    elev[3, 4] = np.nan
    emap = ElevationMap(elev, 0.25, (-3.0, 5.5))
    data, size, center = emap.to_grid_map()
    assert size == (11, 7)
    back = ElevationMap.from_grid_map(data, size, 0.25, center)
    np.testing.assert_array_equal(back.elevation, emap.elevation)
    np.testing.assert_allclose(back.origin, emap.origin, atol=1e-12)
    assert back.resolution == emap.resolution


# A 3 x 2 grid_map layer at 1 m, centred at (10, 20): rows i = 0, 1, 2 at x = 11, 10, 9
# (from the +x edge along -x), columns j = 0, 1 at y = 20.5, 19.5 (along -y). The logical
# matrix is M[i, j] = i + 3 j; stored column-major: M[0,0], M[1,0], M[2,0], M[0,1], ...
# In SPEC 3 layout elevation[iy, ix] (x = 9, 10, 11; y = 19.5, 20.5) that is:
EXPECTED_3X2 = np.array([[5.0, 4.0, 3.0],      # y = 19.5: M[2,1], M[1,1], M[0,1]
                         [2.0, 1.0, 0.0]])     # y = 20.5: M[2,0], M[1,0], M[0,0]


@pytest.mark.parametrize("data, start_index", [
    ([0, 1, 2, 3, 4, 5], (0, 0)),
    # buffer B[(i + 1) % 3, j] = M[i, j]: column 0 of B is M[2,0], M[0,0], M[1,0]
    ([2, 0, 1, 5, 3, 4], (1, 0)),
    # buffer B[i, (j + 1) % 2] = M[i, j]: column 0 of B is M[:, 1]
    ([3, 4, 5, 0, 1, 2], (0, 1)),
])
def test_grid_map_hand_built_3x2(data, start_index):
    emap = ElevationMap.from_grid_map(data, (3, 2), 1.0, (10.0, 20.0), start_index=start_index)
    np.testing.assert_array_equal(emap.elevation, EXPECTED_3X2)
    np.testing.assert_allclose(emap.origin, (9.0, 19.5))
    assert emap.height_at(11.0, 20.5) == 0.0        # M[0, 0]: the (+x, +y) corner cell
    assert emap.height_at(9.0, 20.5) == 2.0         # M[2, 0]


def test_grid_map_row_major():
    # Row-major serialisation of the same logical M: M[0,0], M[0,1], M[1,0], ...
    emap = ElevationMap.from_grid_map([0, 3, 1, 4, 2, 5], (3, 2), 1.0, (10.0, 20.0),
                                      row_major=True)
    np.testing.assert_array_equal(emap.elevation, EXPECTED_3X2)


def test_grid_map_wrong_length_is_a_map_error():
    with pytest.raises(MapError):
        ElevationMap.from_grid_map([0.0] * 5, (3, 2), 1.0, (0.0, 0.0))


@pytest.mark.parametrize("elevation", [
    np.zeros(5), np.zeros((1, 5)), np.zeros((5, 1)), np.zeros((2, 2, 2)),
])
def test_bad_shapes(elevation):
    with pytest.raises(MapError):
        ElevationMap(elevation, 0.1, (0.0, 0.0))


@pytest.mark.parametrize("resolution", [0.0, -0.1, float("nan"), float("inf"), "coarse", None])
def test_bad_resolution(resolution):
    with pytest.raises(MapError):
        ElevationMap(np.zeros((3, 3)), resolution, (0.0, 0.0))


@pytest.mark.parametrize("value", [np.inf, -np.inf])
def test_infinite_values(value):
    elev = np.zeros((3, 3))
    elev[1, 2] = value
    with pytest.raises(MapError):
        ElevationMap(elev, 0.1, (0.0, 0.0))


@pytest.mark.parametrize("origin", [(0.0,), (0.0, 1.0, 2.0), (0.0, float("nan"))])
def test_bad_origin(origin):
    with pytest.raises(MapError):
        ElevationMap(np.zeros((3, 3)), 0.1, origin)


def test_map_is_read_only(plane_map):
    with pytest.raises(ValueError):
        plane_map.elevation[0, 0] = 1.0


# ------------------------------------------------------------------ physical range
@pytest.mark.parametrize("value", [1e30, -1e30, 3e38, 1e39, 10000.5, -20000.0])
def test_heights_outside_the_physical_range_are_a_map_error(value):
    elev = np.zeros((4, 5))
    elev[2, 3] = value
    elev[3, 1] = value
    with pytest.raises(MapError) as err:
        ElevationMap(elev, 0.1, (0.0, 0.0))
    text = str(err.value)
    assert "2 of 20 cells" in text and "|h| <= %g m" % MAX_ABS_HEIGHT_M in text
    expected = np.float32(value) if abs(value) < 3.4e38 else np.inf   # past float32: inf
    assert ("e.g. %g at cell [2, 3]" % expected) in text


def test_heights_at_the_limit_and_unknown_cells_are_accepted():
    elev = np.array([[MAX_ABS_HEIGHT_M, -MAX_ABS_HEIGHT_M], [np.nan, 0.0]])
    emap = ElevationMap(elev, 0.1, (0.0, 0.0))
    assert np.isnan(emap.elevation[1, 0]) and emap.elevation[0, 0] == MAX_ABS_HEIGHT_M


def test_check_heights_takes_its_own_limit():
    check_heights(np.array([np.nan, 4.0, -4.0]), limit_m=4.0)
    with pytest.raises(MapError, match="1 of 3 cells"):
        check_heights(np.array([np.nan, 4.5, -4.0]), limit_m=4.0)


def test_non_numeric_elevation_is_a_map_error():
    with pytest.raises(MapError, match="array of numbers"):
        ElevationMap([["a", "b"], ["c", "d"]], 0.1, (0.0, 0.0))


def test_grid_map_layer_checks():
    with pytest.raises(MapError, match="has 0 values, expected rows x cols = 3 x 2 = 6"):
        ElevationMap.from_grid_map([], (3, 2), 1.0, (0.0, 0.0))
    with pytest.raises(MapError, match="at least 2 x 2"):
        ElevationMap.from_grid_map([0.0, 1.0], (2, 1), 1.0, (0.0, 0.0))
    with pytest.raises(MapError, match="outside the physical range"):
        ElevationMap.from_grid_map([0.0] * 5 + [1e30], (3, 2), 1.0, (0.0, 0.0))


def test_grid_map_start_index_past_the_size_wraps():
    data = np.arange(6, dtype=np.float32)
    a = ElevationMap.from_grid_map(data, (3, 2), 1.0, (0.0, 0.0), start_index=(1, 1))
    b = ElevationMap.from_grid_map(data, (3, 2), 1.0, (0.0, 0.0), start_index=(4, 3))
    assert np.array_equal(a.elevation, b.elevation)
    c = ElevationMap.from_grid_map(data, (3, 2), 1.0, (0.0, 0.0))
    assert not np.array_equal(a.elevation, c.elevation)
