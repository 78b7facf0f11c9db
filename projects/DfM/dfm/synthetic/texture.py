"""Procedural textures anchored in surface coordinates.

Every texture is a pure function of a point's coordinates on its surface
(world ``x, z`` for the ground, box-local face coordinates for cuboids) and
an integer seed, so a surface looks the same from every frame and moves
with its object. Octaves finer than the pixel footprint fade to their mean
(frequency clamping) instead of aliasing.
"""
from typing import Sequence, Tuple, Union

import numpy as np

IntOrArray = Union[int, np.ndarray]

_MASK32 = 0xFFFFFFFF


def hash_uniform(ix: np.ndarray, iy: np.ndarray,
                 seed: IntOrArray) -> np.ndarray:
    """Deterministic pseudo-random values in ``[0, 1)`` on an integer
    lattice.

    Args:
        ix, iy: integer lattice coordinates (int64 arrays, same shape).
        seed: int or int64 array broadcastable to ``ix``.

    Returns:
        float64 array of the shape of ``ix``.
    """
    h = (ix * 374761393 + iy * 668265263 +
         np.asarray(seed, dtype=np.int64) * 1442695041) & _MASK32
    h = ((h ^ (h >> 13)) * 1274126177) & _MASK32
    h = ((h ^ (h >> 16)) * 739982445) & _MASK32
    h = h ^ (h >> 15)
    return h.astype(np.float64) / 4294967296.0


_TABLE_BITS = 8
_TABLE_MASK = (1 << _TABLE_BITS) - 1
#: Lattice values of a 256x256 torus, drawn once from ``hash_uniform``.
_LATTICE = hash_uniform(
    np.arange(1 << 2 * _TABLE_BITS, dtype=np.int64), np.int64(0),
    0).astype(np.float32)


def _lattice_offsets(seed: IntOrArray) -> Tuple[np.ndarray, np.ndarray]:
    """Per-seed offsets into the lattice torus (multiplicative hashing)."""
    s = np.asarray(seed, dtype=np.int64) & 0x7FFFFFFF
    return (((s * 2654435761) >> 16) & _TABLE_MASK).astype(
        np.int32), (((s * 2246822519) >> 16) & _TABLE_MASK).astype(np.int32)


def _lattice_noise(x: np.ndarray, y: np.ndarray, off_x: IntOrArray,
                   off_y: IntOrArray) -> np.ndarray:
    x0 = np.floor(x)
    y0 = np.floor(y)
    fx = (x - x0).astype(np.float32)
    fy = (y - y0).astype(np.float32)
    ix = x0.astype(np.int32) + off_x
    iy = y0.astype(np.int32) + off_y
    i0 = ix & _TABLE_MASK
    i1 = (ix + 1) & _TABLE_MASK
    j0 = (iy & _TABLE_MASK) << _TABLE_BITS
    j1 = ((iy + 1) & _TABLE_MASK) << _TABLE_BITS
    sx = fx * fx * (np.float32(3.0) - np.float32(2.0) * fx)
    sy = fy * fy * (np.float32(3.0) - np.float32(2.0) * fy)
    v00 = _LATTICE[j0 | i0]
    v10 = _LATTICE[j0 | i1]
    v01 = _LATTICE[j1 | i0]
    v11 = _LATTICE[j1 | i1]
    bottom = v00 + (v10 - v00) * sx
    top = v01 + (v11 - v01) * sx
    return bottom + (top - bottom) * sy


def value_noise(x: np.ndarray, y: np.ndarray, seed: IntOrArray) -> np.ndarray:
    """Smooth 2D value noise in ``[0, 1]`` with unit lattice spacing
    (smoothstep interpolation of lattice values; the lattice repeats every
    256 cells, shifted per seed).

    Args:
        x, y: float64 coordinates (same shape, ``|x|, |y| < 2**30``).
        seed: int or int64 array broadcastable to ``x``.

    Returns:
        float32 array of the shape of ``x``.
    """
    return _lattice_noise(x, y, *_lattice_offsets(seed))


def fbm(x: np.ndarray, y: np.ndarray, seed: IntOrArray, cells: Sequence[float],
        footprint: np.ndarray) -> np.ndarray:
    """Sum of value-noise octaves with footprint-dependent fading.

    Octave ``i`` has lattice spacing ``cells[i]`` (metres) and amplitude
    proportional to ``cells[i] ** 0.3``. An octave is at full strength where
    its spacing is at least twice the pixel footprint and fades linearly to
    its mean (0.5) where the spacing equals the footprint.

    Args:
        x, y: ``(N,)`` surface coordinates in metres.
        seed: int or ``(N,)`` int64 seeds.
        cells: lattice spacings in metres.
        footprint: ``(N,)`` size of a pixel on the surface in metres.

    Returns:
        ``(N,)`` float32 values in ``[0, 1]`` with mean about 0.5.
    """
    off_x, off_y = _lattice_offsets(seed)
    inv_foot = 1.0 / np.maximum(footprint, 1e-9).astype(np.float32)
    total = np.zeros(np.shape(x), dtype=np.float32)
    amp_sum = 0.0
    for octave, cell in enumerate(cells):
        amp = np.float32(float(cell)**0.3)
        weight = np.clip(np.float32(cell) * inv_foot - 1, 0, 1)
        noise = _lattice_noise(x / cell, y / cell, off_x + 101 * octave,
                               off_y + 37 * octave)
        total += amp * (0.5 + weight * (noise - 0.5))
        amp_sum += float(amp)
    return total / np.float32(amp_sum)


def box_filtered_interval(x: np.ndarray, low: float, high: float,
                          width: np.ndarray) -> np.ndarray:
    """Coverage of ``[low, high)`` by a pixel of size ``width`` centred at
    ``x``: the exact box-filtered (anti-aliased) indicator, in ``[0, 1]``.

    Args:
        x: ``(N,)`` coordinates; low, high: interval (scalars or ``(N,)``).
        width: ``(N,)`` pixel footprint along ``x`` (> 0).
    """
    width = np.maximum(width, 1e-9)
    lo = np.clip(x - width / 2, low, high)
    hi = np.clip(x + width / 2, low, high)
    return (hi - lo) / width


def box_filtered_periodic(x: np.ndarray, period: float, low: float,
                          high: float, width: np.ndarray) -> np.ndarray:
    """Box-filtered indicator of ``(x mod period) in [low, high)``
    (``0 <= low < high <= period``), exact for any footprint ``width``."""
    width = np.maximum(width, 1e-9)

    def cumulative(t):
        turns = np.floor(t / period)
        return turns * (high - low) + np.clip(t - turns * period, low,
                                              high) - low

    return (cumulative(x + width / 2) - cumulative(x - width / 2)) / width
