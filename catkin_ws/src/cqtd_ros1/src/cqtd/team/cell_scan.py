"""The cell loops of ``constraints.evaluate_states``, compiled by numba.

For N rotated rectangles (robot footprints, payload footprints) these visit the cells whose
centres lie inside each one and reduce over them, without the [N, K] candidate arrays of
``ElevationMap.cells_in_rectangles``: the candidate cells of a rectangle are those of
``ElevationMap._rectangle_stencils`` for that rectangle alone, the inside test is the same
expression, and each reduction is a max or min (exact, whatever the order), so the results are
bit-equal to the array version's whatever rectangles it was batched with. The caller passes
cos/sin of the headings (numpy's, as the array version used) and every per-state quantity;
only +, -, *, /, floor, ceil and comparisons happen here (no fast-math: IEEE as numpy does).
"""

import math

import numba
import numpy as np

#: ``_rectangle_stencils``' slack (cells) and ``cells_in_rectangles``' inside test slack (m).
_TOL = 1e-6
_EPS = 1e-9


@numba.njit(cache=True, nogil=True)
def _stencil(origin_x, origin_y, res, cx, cy, c, s, lo, hi, half_width):
    """``_rectangle_stencils`` for one rectangle: (along_x, iu0, n_u, n_v, fu, fv, cv / cu,
    band) so that line k holds cells iu0 + k across u and ceil(v_lo(k) - tol) + j along v."""
    finite = (math.isfinite(cx) and math.isfinite(cy) and math.isfinite(c)
              and math.isfinite(lo) and math.isfinite(hi))
    if not finite:
        c = 1.0
        s = 0.0
        mid = 0.0
        half_len = 0.0 / res
        px = 0.0 + c * mid
        py = 0.0 + s * mid
    else:
        mid = 0.5 * (lo + hi)
        half_len = (0.5 * (hi - lo)) / res
        px = cx + c * mid
        py = cy + s * mid
    half_w = half_width / res
    fx = (px - origin_x) / res
    fy = (py - origin_y) / res
    along_x = abs(c) >= abs(s)
    if along_x:
        fu, fv, cu, cv = fx, fy, c, s
    else:
        fu, fv, cu, cv = fy, fx, s, c
    reach_u = half_len * abs(cu) + half_w * abs(cv)
    band = half_w / abs(cu)
    n_u = int(math.floor(2.0 * reach_u + 2 * _TOL)) + 2
    n_v = int(math.floor(2.0 * band + 2 * _TOL)) + 2
    iu0 = math.ceil(fu - reach_u - _TOL)
    return along_x, iu0, n_u, n_v, fu, fv, cv / cu, band


@numba.njit(cache=True, nogil=True)
def _leaves(x0, x1, y0, y1, cx, cy, c, s, lo, hi, half_width):
    """The rectangle reaches outside the map's area (one of its corners does)."""
    for corner in range(4):
        kxl = lo if corner == 0 or corner == 3 else hi
        kyl = -half_width if corner < 2 else half_width
        kx = cx + c * kxl - s * kyl
        ky = cy + s * kxl + c * kyl
        if not (kx >= x0 and kx <= x1 and ky >= y0 and ky <= y1):
            return True
    return False


@numba.njit(cache=True, nogil=True)
def robot_steps(elev, origin_x, origin_y, res, x0, x1, y0, y1, cx, cy, c, s, lo, hi,
                half_width, z):
    """Per rectangle n: the largest |H(cell) - z[n]| over the cells inside it (0 with none;
    NaN where an inside cell is unknown, off the map, or z[n] is NaN), and whether it leaves
    the map. Arrays [N]; ``elev`` float32 [ny, nx]."""
    n_rect = cx.shape[0]
    ny, nx = elev.shape
    step = np.zeros(n_rect)
    leaves = np.zeros(n_rect, np.bool_)
    for n in range(n_rect):
        along_x, iu0, n_u, n_v, fu, fv, slope, band = _stencil(
            origin_x, origin_y, res, cx[n], cy[n], c[n], s[n], lo[n], hi[n], half_width)
        worst = 0.0
        for k in range(n_u):
            iu = iu0 + k
            iv0 = math.ceil(fv + (iu - fu) * slope - band - _TOL)
            for j in range(n_v):
                iv = iv0 + j
                if along_x:
                    ix, iy = int(iu), int(iv)
                else:
                    ix, iy = int(iv), int(iu)
                px = origin_x + ix * res - cx[n]
                py = origin_y + iy * res - cy[n]
                lx = c[n] * px + s[n] * py
                ly = -s[n] * px + c[n] * py
                if not (lx >= lo[n] - _EPS and lx <= hi[n] + _EPS
                        and abs(ly) <= half_width + _EPS):
                    continue
                if ix >= 0 and ix < nx and iy >= 0 and iy < ny:
                    h = np.float64(elev[iy, ix])
                else:
                    h = np.nan
                dev = abs(h - z[n])
                if math.isnan(dev):
                    worst = np.nan
                elif dev > worst:      # NaN stays: dev > NaN is False
                    worst = dev
        step[n] = worst
        leaves[n] = _leaves(x0, x1, y0, y1, cx[n], cy[n], c[n], s[n], lo[n], hi[n],
                            half_width)
    return step, leaves


@numba.njit(cache=True, nogil=True)
def payload_gaps(elev, origin_x, origin_y, res, x0, x1, y0, y1, cx, cy, c, s, lo, hi,
                 half_width, za, zb, safe_len, clearance):
    """Per payload rectangle n (referenced at mount a, local x along the axis): the least
    bottom(t) - H(cell) - clearance over the cells inside it (inf with none; NaN where an
    inside cell is unknown or off the map), bottom(t) = za + t (zb - za), t = local x /
    safe_len; whether the bottom at the first candidate cell is finite; and whether the
    rectangle leaves the map. Arrays [N]."""
    n_rect = cx.shape[0]
    ny, nx = elev.shape
    gap = np.full(n_rect, np.inf)
    first_finite = np.zeros(n_rect, np.bool_)
    leaves = np.zeros(n_rect, np.bool_)
    for n in range(n_rect):
        along_x, iu0, n_u, n_v, fu, fv, slope, band = _stencil(
            origin_x, origin_y, res, cx[n], cy[n], c[n], s[n], lo[n], hi[n], half_width)
        least = np.inf
        first = True
        for k in range(n_u):
            iu = iu0 + k
            iv0 = math.ceil(fv + (iu - fu) * slope - band - _TOL)
            for j in range(n_v):
                iv = iv0 + j
                if along_x:
                    ix, iy = int(iu), int(iv)
                else:
                    ix, iy = int(iv), int(iu)
                px = origin_x + ix * res - cx[n]
                py = origin_y + iy * res - cy[n]
                lx = c[n] * px + s[n] * py
                ly = -s[n] * px + c[n] * py
                t = lx / safe_len[n]
                bottom = za[n] + t * (zb[n] - za[n])
                if first:
                    first_finite[n] = math.isfinite(bottom)
                    first = False
                if not (lx >= lo[n] - _EPS and lx <= hi[n] + _EPS
                        and abs(ly) <= half_width + _EPS):
                    continue
                if ix >= 0 and ix < nx and iy >= 0 and iy < ny:
                    h = np.float64(elev[iy, ix])
                else:
                    h = np.nan
                g = bottom - h - clearance
                if math.isnan(g):
                    least = np.nan
                elif g < least:        # NaN stays: g < NaN is False
                    least = g
        gap[n] = least
        leaves[n] = _leaves(x0, x1, y0, y1, cx[n], cy[n], c[n], s[n], lo[n], hi[n],
                            half_width)
    return gap, first_finite, leaves
