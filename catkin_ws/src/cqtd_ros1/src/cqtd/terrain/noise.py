"""Perlin gradient noise and its fractal (multi-octave) sum on a regular grid, in numpy.

The grid is the elevation map's: value ``[iy, ix]`` belongs to the point
``(ix * resolution, iy * resolution)`` metres from the grid's first cell. Noise lives on a
square lattice of ``cell_size_m`` spacing; every lattice node gets a random unit gradient,
and a point's value blends the four surrounding nodes' ramps (gradient . offset) with the
quintic fade 6t^5 - 15t^4 + 10t^3 (Perlin 2002, "Improving noise"). Values are zero on the
nodes, so each octave draws a random sub-cell phase shift too. Everything is drawn from the
``numpy.random.Generator`` passed in: the same generator state gives the same array.
"""

import math
from typing import Tuple

import numpy as np

#: A 2-D Perlin octave with unit gradients stays within +-sqrt(1/2); this maps it to +-1.
_UNIT_SCALE = math.sqrt(2.0)


def _fade(t: np.ndarray) -> np.ndarray:
    """Perlin's quintic blend 6t^5 - 15t^4 + 10t^3 (zero first and second derivatives at 0, 1)."""
    return t * t * t * (t * (t * 6.0 - 15.0) + 10.0)


def perlin_noise(shape: Tuple[int, int], cell_size_m: float, resolution: float,
                 rng: np.random.Generator) -> np.ndarray:
    """One octave of gradient noise on a ``shape`` = (ny, nx) grid, float64 in [-1, 1].

    Args:
        shape: (ny, nx) grid cells.
        cell_size_m: lattice spacing, m (features are about this wide; the wavelength).
        resolution: grid spacing, m per cell.
        rng: the source of the gradients and the phase shift (advanced by this call).
    """
    ny, nx = int(shape[0]), int(shape[1])
    if ny < 1 or nx < 1:
        raise ValueError("shape must be positive, got %r" % (shape,))
    if not (cell_size_m > 0.0 and resolution > 0.0):
        raise ValueError("cell_size_m and resolution must be positive, got %r and %r"
                         % (cell_size_m, resolution))
    step = resolution / cell_size_m                       # lattice units per grid cell
    phase = rng.random(2)                                 # (x, y) shift, lattice units
    gx = phase[0] + step * np.arange(nx)                  # [nx] lattice x of each column
    gy = phase[1] + step * np.arange(ny)                  # [ny] lattice y of each row
    x0 = np.floor(gx).astype(np.int64)
    y0 = np.floor(gy).astype(np.int64)
    fx = gx - x0                                          # [nx] in [0, 1)
    fy = gy - y0                                          # [ny]
    angle = rng.uniform(0.0, 2.0 * math.pi, size=(int(y0[-1]) + 2, int(x0[-1]) + 2))
    grad_x = np.cos(angle)
    grad_y = np.sin(angle)

    def ramp(dx: int, dy: int) -> np.ndarray:
        """Node (x0 + dx, y0 + dy)'s gradient . (point - node), [ny, nx]."""
        iy = (y0 + dy)[:, None]
        ix = (x0 + dx)[None, :]
        return grad_x[iy, ix] * (fx - dx)[None, :] + grad_y[iy, ix] * (fy - dy)[:, None]

    u = _fade(fx)[None, :]
    v = _fade(fy)[:, None]
    bottom = ramp(0, 0) + u * (ramp(1, 0) - ramp(0, 0))
    top = ramp(0, 1) + u * (ramp(1, 1) - ramp(0, 1))
    value = (bottom + v * (top - bottom)) * _UNIT_SCALE
    return np.clip(value, -1.0, 1.0)


def fractal_noise(shape: Tuple[int, int], cell_size_m: float, resolution: float, octaves: int,
                  persistence: float, rng: np.random.Generator, lacunarity: float = 2.0
                  ) -> np.ndarray:
    """Fractal Brownian motion: a weighted sum of Perlin octaves, float64 [ny, nx] in [-1, 1].

    Octave k has lattice spacing ``cell_size_m / lacunarity**k`` and weight
    ``persistence**k``; the sum is divided by the total weight, so it stays within [-1, 1].

    Args:
        shape: (ny, nx) grid cells.
        cell_size_m: the first (coarsest) octave's lattice spacing, m.
        resolution: grid spacing, m per cell.
        octaves: number of octaves, >= 1.
        persistence: weight ratio between successive octaves, > 0 (0.5: each finer octave
            half as tall; with lacunarity 2 every octave then adds the same slope).
        rng: the source of randomness (advanced by this call).
        lacunarity: spacing ratio between successive octaves, > 1.
    """
    if octaves < 1:
        raise ValueError("octaves must be >= 1, got %r" % (octaves,))
    if not persistence > 0.0:
        raise ValueError("persistence must be positive, got %r" % (persistence,))
    if not lacunarity > 1.0:
        raise ValueError("lacunarity must exceed 1, got %r" % (lacunarity,))
    total = np.zeros((int(shape[0]), int(shape[1])))
    weight_sum = 0.0
    for k in range(int(octaves)):
        weight = persistence ** k
        total += weight * perlin_noise(shape, cell_size_m / lacunarity ** k, resolution, rng)
        weight_sum += weight
    return total / weight_sum
