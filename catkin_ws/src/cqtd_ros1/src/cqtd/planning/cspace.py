"""The team's configuration space on a lattice, precomputed for a whole map at once.

Lattice vertex (b, m, jy, jx): payload centre at map cell (k jx, k jy) (k cells per lattice
step), payload yaw psi_b = b * 2 pi / B, formation m (SIDE_BY_SIDE: robots face psi + pi/2;
IN_LINE: robots face psi). The robots stand at centre -+ D/2 (cos psi, sin psi): the planar
span is D, so on a slope the 3-D mount distance grows (sqrt(D^2 + dz^2)), which the
distance rule bounds. For a fixed (b, m) every robot and payload box sits at the same
sub-cell offset from its vertex, so the cells under it form one fixed stencil and each SPEC
section 2 rule becomes a few dozen shifted-array operations over the whole map -- exact at
the vertices. ``turnable[b]`` says each robot can turn in place through any heading there
(every cell within its box's half-diagonal passes the step rule: a conservative disc).

Segments between vertices are not covered by this table; the planner checks its final path
with ``check_segments`` and searches again around any segment that fails.
"""

import math
from dataclasses import dataclass
from typing import List, Tuple

import numba
import numpy as np

from cqtd.calibration import TeamGeometry
from cqtd.terrain.elevation_map import ElevationMap

SIDE_BY_SIDE = 0
IN_LINE = 1
#: Robot heading minus payload yaw in each formation (mod pi; boxes are symmetric).
FORMATION_OFFSET = (0.5 * math.pi, 0.0)


@dataclass(frozen=True, eq=False)  # holds arrays: compare fields explicitly
class LatticeCSpace:
    """Vertex validity of one map's lattice.

    Attributes:
        valid: bool [B, 2, ny, nx]: vertex (b, m, jy, jx) satisfies every SPEC 2 rule.
        turnable: bool [B, ny, nx]: both robots can turn in place through any heading.
        k: map cells per lattice step; step_m = k * resolution.
        origin: map-frame (x, y) of vertex (0, 0), m.
        step_m: lattice spacing, m.
        yaw_bins: B.
    """

    valid: np.ndarray
    turnable: np.ndarray
    k: int
    origin: Tuple[float, float]
    step_m: float
    yaw_bins: int

    def center(self, jx, jy):
        """Map-frame payload centre of vertices (jx, jy), m."""
        return (self.origin[0] + np.asarray(jx) * self.step_m,
                self.origin[1] + np.asarray(jy) * self.step_m)

    def yaw(self, b):
        return np.asarray(b) * (2.0 * math.pi / self.yaw_bins)


def lattice_step_cells(resolution: float, step_m: float) -> int:
    """Cells per lattice step: the multiple of the map resolution nearest ``step_m`` (>= 1)."""
    return max(1, int(round(step_m / resolution)))


def build_cspace(emap: ElevationMap, geom: TeamGeometry, step_m: float = 0.1,
                 yaw_bins: int = 24) -> LatticeCSpace:
    """Precompute vertex validity for the lattice over ``emap`` (see the module docstring)."""
    res = emap.resolution
    k = lattice_step_cells(res, step_m)
    D = geom.mount_distance
    reach = 0.5 * D + geom.overhang + float(np.hypot(np.max(geom.footprint_length),
                                                      np.max(geom.footprint_width))) + res
    pad = int(math.ceil(reach / res)) + 2
    H = np.pad(emap.elevation.astype(np.float32), pad, constant_values=np.nan)
    ny, nx = emap.shape
    jy = np.arange(0, ny, k)
    jx = np.arange(0, nx, k)
    shape = (len(jy), len(jx))

    def view(dx: int, dy: int) -> np.ndarray:
        """H at lattice cells shifted by (dx, dy) cells, [len(jy), len(jx)]."""
        return H[pad + dy:pad + dy + ny:k, pad + dx:pad + dx + nx:k][:shape[0], :shape[1]]

    grid = (H, pad, k)    # what the compiled stencil loops read: H[pad + dy + a k, pad + dx + b k]

    # Centres (m) of the lattice vertices, for the map-edge test.
    cx = emap.origin[0] + jx * res
    cy = emap.origin[1] + jy * res
    x0, x1, y0, y1 = emap.extent
    valid = np.zeros((yaw_bins, 2) + shape, dtype=bool)
    turnable = np.zeros((yaw_bins,) + shape, dtype=bool)
    for b in range(yaw_bins):
        psi = b * 2.0 * math.pi / yaw_bins
        u = np.array([math.cos(psi), math.sin(psi)])
        offsets = (-0.5 * D * u, 0.5 * D * u)
        z_mount = []
        disc_ok = np.ones(shape, dtype=bool)
        robot_ok: List[List[np.ndarray]] = [[], []]
        for i, off in enumerate(offsets):
            z_r = _bilinear(view, off / res)
            z_mount.append(z_r + geom.mount_height[i])
            half_diag = 0.5 * float(np.hypot(geom.footprint_length[i], geom.footprint_width[i]))
            disc = _disc_stencil(off / res, half_diag / res)
            disc_ok &= _step_ok(grid, disc, z_r, geom.step_height[i])
            for m in (SIDE_BY_SIDE, IN_LINE):
                theta = psi + FORMATION_OFFSET[m]
                st = _rect_stencil(off / res, theta, -0.5 * geom.footprint_length[i] / res,
                                   0.5 * geom.footprint_length[i] / res,
                                   0.5 * geom.footprint_width[i] / res)
                ok = _step_ok(grid, st, z_r, geom.step_height[i])
                corners = _rect_corners(off, theta, 0.5 * geom.footprint_length[i],
                                        0.5 * geom.footprint_width[i])
                robot_ok[m].append(ok & _inside_map(cx, cy, corners, (x0, x1, y0, y1)))
        za, zb = z_mount
        dz = zb - za
        chain_ok = ((np.abs(dz) <= D * math.sin(geom.max_pitch))
                    & (np.abs(np.sqrt(D * D + dz * dz) - D) <= geom.distance_tolerance))
        payload_ok = chain_ok & _payload_ok(grid, geom, offsets[0] / res, psi, za, zb, res)
        t_over = geom.overhang / D
        corners = _rect_corners(offsets[0], psi, None, 0.5 * geom.payload_width,
                                x_lo=-t_over * D, x_hi=(1 + t_over) * D)
        payload_ok &= _inside_map(cx, cy, corners, (x0, x1, y0, y1))
        for m in (SIDE_BY_SIDE, IN_LINE):
            valid[b, m] = payload_ok & robot_ok[m][0] & robot_ok[m][1]
        turnable[b] = disc_ok
    return LatticeCSpace(valid, turnable, k, (float(cx[0]), float(cy[0])), k * res, yaw_bins)


def _bilinear(view, off: np.ndarray) -> np.ndarray:
    """Bilinear height at each vertex + ``off`` (cells)."""
    fx, fy = math.floor(off[0]), math.floor(off[1])
    tx, ty = off[0] - fx, off[1] - fy
    return ((1 - tx) * (1 - ty) * view(fx, fy) + tx * (1 - ty) * view(fx + 1, fy)
            + (1 - tx) * ty * view(fx, fy + 1) + tx * ty * view(fx + 1, fy + 1))


def _candidates(center: np.ndarray, radius: float):
    r = int(math.ceil(radius)) + 1
    base = np.rint(center).astype(int)
    ox, oy = np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1))
    return base[0] + ox.reshape(-1), base[1] + oy.reshape(-1)


def _rect_stencil(center: np.ndarray, theta: float, lo: float, hi: float, half_w: float):
    """Integer cell offsets whose centres lie in the rectangle (cell units) at ``center``."""
    mid = 0.5 * (lo + hi)
    c, s = math.cos(theta), math.sin(theta)
    ix, iy = _candidates(center + mid * np.array([c, s]), math.hypot(0.5 * (hi - lo), half_w))
    px, py = ix - center[0], iy - center[1]
    lx = c * px + s * py
    ly = -s * px + c * py
    eps = 1e-9
    keep = (lx >= lo - eps) & (lx <= hi + eps) & (np.abs(ly) <= half_w + eps)
    return ix[keep], iy[keep], lx[keep]


def _disc_stencil(center: np.ndarray, radius: float):
    ix, iy = _candidates(center, radius)
    keep = np.hypot(ix - center[0], iy - center[1]) <= radius + 1e-9
    return ix[keep], iy[keep], None


def _step_ok(grid, stencil, z_r: np.ndarray, step: float) -> np.ndarray:
    """Every stencil cell within ``step`` of the robot height (NaN anywhere fails).

    float32 throughout, as the numpy expression ``max |view(dx, dy) - z_r| <= step`` over a
    float32 grid computed it (numpy < 2 casts the scalar ``step`` to float32)."""
    ix, iy, _ = stencil
    H, pad, k = grid
    return _step_ok_kernel(H, pad, k, np.asarray(ix, np.int64), np.asarray(iy, np.int64),
                           np.ascontiguousarray(z_r, dtype=np.float32), np.float32(step))


def _payload_ok(grid, geom: TeamGeometry, a_off: np.ndarray, psi: float, za: np.ndarray,
                zb: np.ndarray, res: float) -> np.ndarray:
    """Cells under the payload stay ``clearance`` below its bottom (Eqs. 4, 13).

    Per stencil cell at axial fraction t: H + clearance - (za + t (zb - za)) <= 0, in float32
    as the numpy expression over the float32 grid computed it (t and the clearance cast to
    float32 first)."""
    D = geom.mount_distance / res
    t_over = geom.overhang / geom.mount_distance
    ix, iy, lx = _rect_stencil(a_off, psi, -t_over * D, (1 + t_over) * D,
                               0.5 * geom.payload_width / res)
    H, pad, k = grid
    t32 = (np.asarray(lx, dtype=np.float64) / D).astype(np.float32)
    return _payload_ok_kernel(H, pad, k, np.asarray(ix, np.int64), np.asarray(iy, np.int64),
                              t32, np.float32(geom.clearance),
                              np.ascontiguousarray(za, dtype=np.float32),
                              np.ascontiguousarray(zb, dtype=np.float32))


@numba.njit(cache=True, nogil=True)
def _max_dev(hr, zr, wr, br):
    """wr = max(wr, |hr - zr|), br |= NaN, over one lattice row."""
    for b in range(wr.shape[0]):
        d = abs(hr[b] - zr[b])
        wr[b] = max(d, wr[b])
        br[b] = br[b] | (d != d)


@numba.njit(cache=True, nogil=True)
def _max_excess(hr, t, clearance, z0, z1, wr, br):
    """wr = max(wr, hr + clearance - (z0 + t (z1 - z0))), br |= NaN, over one lattice row."""
    for b in range(wr.shape[0]):
        v = (hr[b] + clearance) - (z0[b] + t * (z1[b] - z0[b]))
        wr[b] = max(v, wr[b])
        br[b] = br[b] | (v != v)


@numba.njit(cache=True, nogil=True)
def _step_ok_kernel(H, pad, k, ix, iy, z_r, step):
    """max over the stencil of |H - z_r| <= step, in float32; a NaN anywhere fails (as the
    NaN-propagating np.maximum made it). Row by row over slices, so the loops vectorise."""
    ly, lx = z_r.shape
    worst = np.zeros((ly, lx), np.float32)
    bad = np.zeros((ly, lx), np.bool_)
    for c in range(ix.shape[0]):
        for a in range(ly):
            row, col = pad + iy[c] + a * k, pad + ix[c]
            if k == 1:
                _max_dev(H[row, col:col + lx], z_r[a], worst[a], bad[a])
            else:
                _max_dev(H[row, col:col + (lx - 1) * k + 1:k], z_r[a], worst[a], bad[a])
    return ~bad & (worst <= step)


@numba.njit(cache=True, nogil=True)
def _payload_ok_kernel(H, pad, k, ix, iy, t32, clearance, za, zb):
    """max over the stencil of H + clearance - (za + t (zb - za)) <= 0 (float32, as above)."""
    ly, lx = za.shape
    worst = np.full((ly, lx), -np.inf, np.float32)
    bad = np.zeros((ly, lx), np.bool_)
    for c in range(ix.shape[0]):
        for a in range(ly):
            row, col = pad + iy[c] + a * k, pad + ix[c]
            if k == 1:
                _max_excess(H[row, col:col + lx], t32[c], clearance, za[a], zb[a], worst[a],
                            bad[a])
            else:
                _max_excess(H[row, col:col + (lx - 1) * k + 1:k], t32[c], clearance, za[a],
                            zb[a], worst[a], bad[a])
    return ~bad & (worst <= 0.0)


def _rect_corners(center: np.ndarray, theta: float, half_len, half_w: float,
                  x_lo: float = 0.0, x_hi: float = 0.0) -> np.ndarray:
    """Corner offsets (m) [4, 2] from the vertex of a rectangle referenced at ``center``."""
    if half_len is not None:
        x_lo, x_hi = -half_len, half_len
    c, s = math.cos(theta), math.sin(theta)
    lx = np.array([x_lo, x_hi, x_hi, x_lo])
    ly = np.array([-half_w, -half_w, half_w, half_w])
    return np.stack([center[0] + c * lx - s * ly, center[1] + s * lx + c * ly], axis=1)


def _inside_map(cx: np.ndarray, cy: np.ndarray, corners: np.ndarray, extent) -> np.ndarray:
    """Vertices [ny, nx] whose rectangle (corner offsets [4, 2]) stays on the map."""
    x0, x1, y0, y1 = extent
    okx = (cx + corners[:, 0].min() >= x0) & (cx + corners[:, 0].max() <= x1)
    oky = (cy + corners[:, 1].min() >= y0) & (cy + corners[:, 1].max() <= y1)
    return oky[:, None] & okx[None, :]
