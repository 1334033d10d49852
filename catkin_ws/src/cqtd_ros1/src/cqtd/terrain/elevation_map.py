"""The elevation map H: (x, y) -> z of SPEC section 3.

``elevation[iy, ix]`` is the cell whose centre is at
``(origin[0] + ix * resolution, origin[1] + iy * resolution)`` in the ``map`` frame (m);
NaN marks an unknown cell. The map covers the cells' squares: x from
``origin[0] - res/2`` to ``origin[0] + (nx - 1/2) res``, and the same for y.

Every known height is finite and within ``MAX_ABS_HEIGHT_M`` of the frame's zero: a value
outside it is garbage (an uninitialised buffer, a sentinel such as 1e30 or inf), not terrain,
and the planners' float32 and torch arithmetic is not safe on it (a map of 1e30 walls killed
the diffusion planner's process with SIGSEGV inside ``torch.autograd.grad``).
"""

from dataclasses import dataclass
from typing import Dict, Optional, Sequence, Tuple

import numpy as np


#: m: the largest |height| a map may hold (the deepest and highest terrain on Earth lie within
#: 11 km of sea level; a map frame's zero is near the robots). NaN, not a sentinel, marks an
#: unknown cell.
MAX_ABS_HEIGHT_M = 1.0e4


class MapError(ValueError):
    """A malformed elevation map (shape, resolution, origin, layout, heights)."""


def check_heights(elevation: np.ndarray, limit_m: float = MAX_ABS_HEIGHT_M) -> None:
    """Raise ``MapError`` unless every value of ``elevation`` (any shape, m) is NaN (unknown) or
    finite with |h| <= ``limit_m``; the message gives how many cells are bad and the first one
    (row-major order) with its value."""
    elev = np.asarray(elevation)
    with np.errstate(invalid="ignore"):
        bad = np.abs(elev) > limit_m   # NaN compares False: unknown is allowed; inf is bad
    n_bad = int(np.count_nonzero(bad))
    if n_bad:
        first = np.unravel_index(int(np.argmax(bad)), elev.shape)
        raise MapError("elevation has %d of %d cells outside the physical range |h| <= %g m "
                       "(e.g. %g at cell %s); unknown cells must be NaN"
                       % (n_bad, elev.size, limit_m, float(elev[first]),
                          list(int(i) for i in first)))


@dataclass(frozen=True, eq=False)  # holds arrays: compare fields explicitly
class ElevationMap:
    """An elevation grid in the map frame.

    Attributes:
        elevation: float32 [ny, nx], metres, NaN = unknown, else |h| <= ``MAX_ABS_HEIGHT_M``.
        resolution: metres per cell, > 0.
        origin: float64 [2], map-frame (x, y) of the centre of cell [0, 0], metres.
    """

    elevation: np.ndarray
    resolution: float
    origin: np.ndarray

    def __post_init__(self) -> None:
        try:
            with np.errstate(over="ignore", invalid="ignore"):  # out of float32: inf, caught below
                elev = np.asarray(self.elevation, dtype=np.float32)
        except (TypeError, ValueError) as err:
            raise MapError("elevation must be an array of numbers: %s" % err) from err
        if elev.ndim != 2 or elev.shape[0] < 2 or elev.shape[1] < 2:
            raise MapError("elevation must be a 2-D array of at least 2 x 2 cells, got shape %s"
                           % (np.shape(self.elevation),))
        check_heights(elev)
        try:
            res = float(self.resolution)
        except (TypeError, ValueError) as err:
            raise MapError("resolution must be a number, got %r" % (self.resolution,)) from err
        if not np.isfinite(res) or res <= 0.0:
            raise MapError("resolution must be a positive number of metres, got %r" % (res,))
        origin = np.asarray(self.origin, dtype=np.float64).reshape(-1)
        if origin.shape != (2,) or not np.isfinite(origin).all():
            raise MapError("origin must be two finite numbers (x, y), got %r" % (self.origin,))
        elev.setflags(write=False)
        origin.setflags(write=False)
        object.__setattr__(self, "elevation", elev)
        object.__setattr__(self, "resolution", res)
        object.__setattr__(self, "origin", origin)

    # ----------------------------------------------------------------- layout
    @property
    def shape(self) -> Tuple[int, int]:
        """(ny, nx)."""
        return self.elevation.shape  # type: ignore[return-value]

    def summary(self) -> Dict[str, float]:
        """What the map is, for diagnostics: cells (nx, ny), resolution (m), size (m), origin
        (m), the share of cells known (not NaN), and the known heights' range (m)."""
        ny, nx = self.shape
        known = np.isfinite(self.elevation)
        out = {"nx": nx, "ny": ny, "resolution_m": float(self.resolution),
               "size_x_m": nx * float(self.resolution), "size_y_m": ny * float(self.resolution),
               "origin_x_m": float(self.origin[0]), "origin_y_m": float(self.origin[1]),
               "known_fraction": float(known.mean()) if known.size else 0.0,
               "min_height_m": float("nan"), "max_height_m": float("nan")}
        if known.any():
            out["min_height_m"] = float(np.min(self.elevation[known]))
            out["max_height_m"] = float(np.max(self.elevation[known]))
        return out

    @property
    def extent(self) -> Tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the area the cells cover, metres."""
        ny, nx = self.shape
        h = 0.5 * self.resolution
        return (self.origin[0] - h, self.origin[0] + (nx - 0.5) * self.resolution,
                self.origin[1] - h, self.origin[1] + (ny - 0.5) * self.resolution)

    def contains(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """True where (x, y) (m, any matching shapes) lies on the map's area."""
        x0, x1, y0, y1 = self.extent
        x = np.asarray(x)
        y = np.asarray(y)
        return (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)

    def cell_index(self, x: np.ndarray, y: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """Continuous cell coordinates (ix, iy) of points (m); cell centres are integers."""
        return ((np.asarray(x) - self.origin[0]) / self.resolution,
                (np.asarray(y) - self.origin[1]) / self.resolution)

    def cell_centers(self) -> Tuple[np.ndarray, np.ndarray]:
        """Map-frame x [nx] and y [ny] of the cell centres, metres."""
        ny, nx = self.shape
        return (self.origin[0] + self.resolution * np.arange(nx),
                self.origin[1] + self.resolution * np.arange(ny))

    # ---------------------------------------------------------------- heights
    def height_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Bilinear elevation at points (m) -> metres, same shape as the inputs.

        Between the outermost cell centres and the map's edge the nearest edge values are
        used; off the map, or where any of the four cells used is unknown, the result is NaN.
        """
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        ny, nx = self.shape
        fx, fy = self.cell_index(x, y)
        fx_c = np.clip(fx, 0.0, nx - 1.0)
        fy_c = np.clip(fy, 0.0, ny - 1.0)
        ix0 = np.minimum(np.floor(fx_c).astype(np.int64), nx - 2)
        iy0 = np.minimum(np.floor(fy_c).astype(np.int64), ny - 2)
        tx = fx_c - ix0
        ty = fy_c - iy0
        e = self.elevation
        h = ((1 - tx) * (1 - ty) * e[iy0, ix0] + tx * (1 - ty) * e[iy0, ix0 + 1]
             + (1 - tx) * ty * e[iy0 + 1, ix0] + tx * ty * e[iy0 + 1, ix0 + 1])
        return np.where(self.contains(x, y), h, np.nan)

    def cells_in_rectangles(self, cx: np.ndarray, cy: np.ndarray, yaw: np.ndarray,
                            x_lo: np.ndarray, x_hi: np.ndarray, half_width: float
                            ) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Cells whose centres lie inside rotated rectangles, for N rectangles at once.

        Rectangle k spans local x in [x_lo[k], x_hi[k]] (m, along its heading yaw[k], rad) and
        local |y| <= half_width (m) around its reference point (cx[k], cy[k]) (m).

        Returns ``(heights, local_x, inside, leaves_map)``: the K candidate cells' heights
        [N, K] (m, NaN off the map), their local x [N, K] (m), which lie inside [N, K] (bool),
        and whether each rectangle reaches outside the map's area [N] (bool).
        """
        cx = np.asarray(cx, dtype=np.float64).reshape(-1)
        cy = np.asarray(cy, dtype=np.float64).reshape(-1)
        yaw = np.asarray(yaw, dtype=np.float64).reshape(-1)
        lo = np.broadcast_to(np.asarray(x_lo, dtype=np.float64), cx.shape)
        hi = np.broadcast_to(np.asarray(x_hi, dtype=np.float64), cx.shape)
        res = self.resolution
        c, s = np.cos(yaw), np.sin(yaw)
        ix, iy = self._rectangle_stencils(cx, cy, c, s, lo, hi, half_width)
        px = self.origin[0] + ix * res - cx[:, None]
        py = self.origin[1] + iy * res - cy[:, None]
        lx = c[:, None] * px + s[:, None] * py
        ly = -s[:, None] * px + c[:, None] * py
        eps = 1e-9
        inside = ((lx >= lo[:, None] - eps) & (lx <= hi[:, None] + eps)
                  & (np.abs(ly) <= half_width + eps))
        ny, nx = self.shape
        on_map = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
        heights = self.elevation[np.clip(iy, 0, ny - 1), np.clip(ix, 0, nx - 1)].astype(np.float64)
        heights[~on_map] = np.nan
        # The rectangle leaves the map when one of its corners does (the map area is convex).
        kxl = np.stack([lo, hi, hi, lo], axis=1)
        kyl = np.array([-half_width, -half_width, half_width, half_width])[None, :]
        kx = cx[:, None] + c[:, None] * kxl - s[:, None] * kyl
        ky = cy[:, None] + s[:, None] * kxl + c[:, None] * kyl
        leaves = ~self.contains(kx, ky).all(axis=1)
        return heights, lx, inside, leaves

    def _rectangle_stencils(self, cx, cy, c, s, lo, hi, half_width: float
                            ) -> Tuple[np.ndarray, np.ndarray]:
        """Candidate cells (ix, iy) [N, K] that hold every cell centre inside each rectangle.

        Per rectangle, the map axis nearer its long axis is the primary one (u, the other v):
        the candidates are the lines of cells across u that the rectangle spans and, on each,
        the run of cells across the rectangle's width band (at most 2 * half_width / |cos|
        long, |cos| >= 1/sqrt 2 by the axis choice). A few times fewer cells than a square
        around the rectangle, and the same K for all N (the largest needed) to stay vectorised.
        A non-finite rectangle gets any cells (the callers' inside test rejects them all).
        """
        res = self.resolution
        tol = 1e-6   # cells: include centres on the boundary, where the caller's eps admits them
        finite = np.isfinite(cx) & np.isfinite(cy) & np.isfinite(c) & np.isfinite(lo) \
            & np.isfinite(hi)
        c = np.where(finite, c, 1.0)
        s = np.where(finite, s, 0.0)
        mid = np.where(finite, 0.5 * (lo + hi), 0.0)
        half_len = np.where(finite, 0.5 * (hi - lo), 0.0) / res
        half_w = half_width / res
        fx, fy = self.cell_index(np.where(finite, cx, 0.0) + c * mid,
                                 np.where(finite, cy, 0.0) + s * mid)
        along_x = np.abs(c) >= np.abs(s)
        fu, fv = np.where(along_x, fx, fy), np.where(along_x, fy, fx)
        cu, cv = np.where(along_x, c, s), np.where(along_x, s, c)
        reach_u = half_len * np.abs(cu) + half_w * np.abs(cv)   # half the span along u, cells
        band = half_w / np.abs(cu)                              # half the band across v, cells
        n_u = int(np.floor(2.0 * reach_u.max() + 2 * tol)) + 2 if c.size else 1
        n_v = int(np.floor(2.0 * band.max() + 2 * tol)) + 2 if c.size else 1
        iu = np.ceil(fu - reach_u - tol)[:, None] + np.arange(n_u)[None, :]          # [N, U]
        v_lo = fv[:, None] + (iu - fu[:, None]) * (cv / cu)[:, None] - band[:, None]
        iv = np.ceil(v_lo - tol)[:, :, None] + np.arange(n_v)[None, None, :]       # [N, U, V]
        iu = np.broadcast_to(iu[:, :, None], iv.shape)
        ax = along_x[:, None, None]
        ix = np.where(ax, iu, iv).reshape(len(c), n_u * n_v).astype(np.int64)
        iy = np.where(ax, iv, iu).reshape(len(c), n_u * n_v).astype(np.int64)
        return ix, iy

    # ------------------------------------------------------------ conversions
    def resampled(self, resolution: float, origin: Sequence[float],
                  shape: Tuple[int, int]) -> "ElevationMap":
        """The map bilinearly resampled onto another grid (NaN where unknown or off the map).

        Args:
            resolution: the new grid's metres per cell.
            origin: map-frame (x, y) of the new grid's cell [0, 0] centre, m.
            shape: (ny, nx) of the new grid.
        """
        ny, nx = shape
        xs = origin[0] + resolution * np.arange(nx)
        ys = origin[1] + resolution * np.arange(ny)
        gx, gy = np.meshgrid(xs, ys)
        return ElevationMap(self.height_at(gx, gy).astype(np.float32), resolution, origin)

    def window(self, center: Sequence[float], size: Tuple[float, float],
               resolution: Optional[float] = None) -> "ElevationMap":
        """A square-celled window of ``size`` (m, (x, y)) centred at ``center`` (m)."""
        res = self.resolution if resolution is None else float(resolution)
        nx = max(2, int(round(size[0] / res)))
        ny = max(2, int(round(size[1] / res)))
        origin = (center[0] - 0.5 * (nx - 1) * res, center[1] - 0.5 * (ny - 1) * res)
        return self.resampled(res, origin, (ny, nx))

    @classmethod
    def from_grid_map(cls, data: Sequence[float], size: Tuple[int, int], resolution: float,
                      center: Sequence[float], start_index: Tuple[int, int] = (0, 0),
                      row_major: bool = False) -> "ElevationMap":
        """Build a map from one grid_map layer (``grid_map_msgs/GridMap`` layout).

        grid_map stores a layer as a matrix of ``size = (rows, cols)`` where row index i runs
        along -x and column index j along -y from the map's (+x, +y) corner, serialised
        column-major (``layout.dim[0].label == "column_index"``) unless ``row_major``; the
        matrix is a circular buffer starting at ``start_index`` (outer/inner start index).

        Args:
            data: the layer's ``Float32MultiArray.data``, rows * cols values.
            size: (rows, cols) = cells along x and along y.
            resolution: m per cell.
            center: map-frame (x, y) of the grid map's centre (``info.pose.position``), m.
        """
        rows, cols = int(size[0]), int(size[1])
        if rows < 2 or cols < 2:
            raise MapError("grid map of %d x %d cells: at least 2 x 2 needed" % (rows, cols))
        try:
            with np.errstate(over="ignore", invalid="ignore"):  # out of float32: inf, rejected
                flat = np.asarray(data, dtype=np.float32).reshape(-1)
        except (TypeError, ValueError) as err:
            raise MapError("grid map layer is not an array of numbers: %s" % err) from err
        if flat.size != rows * cols:
            raise MapError("grid map layer has %d values, expected rows x cols = %d x %d = %d"
                           % (flat.size, rows, cols, rows * cols))
        if row_major:
            mat = flat.reshape(rows, cols)
        else:
            mat = flat.reshape(cols, rows).T
        shift = (-(int(start_index[0]) % rows), -(int(start_index[1]) % cols))
        if shift != (0, 0):   # a copy of the whole layer: only when the buffer has wrapped
            mat = np.roll(mat, shift=shift, axis=(0, 1))
        elevation = mat[::-1, ::-1].T  # [iy, ix] with ix along +x, iy along +y
        res = float(resolution)
        origin = (center[0] - 0.5 * rows * res + 0.5 * res,
                  center[1] - 0.5 * cols * res + 0.5 * res)
        return cls(np.ascontiguousarray(elevation), res, origin)

    def to_grid_map(self) -> Tuple[np.ndarray, Tuple[int, int], Tuple[float, float]]:
        """The inverse of ``from_grid_map``: (column-major data, (rows, cols), centre)."""
        ny, nx = self.shape
        mat = self.elevation.T[::-1, ::-1]  # [i, j]: i along -x, j along -y
        data = np.ascontiguousarray(mat.T).reshape(-1)
        x0, x1, y0, y1 = self.extent
        return data, (nx, ny), (0.5 * (x0 + x1), 0.5 * (y0 + y1))
