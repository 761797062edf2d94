"""Fast, deterministic multi-octave value noise built with numpy and ``cv2.resize``.

Every octave is a random lattice upsampled bicubically to the output size, with a random
sub-cell offset, so the sum has detail at every scale and no period (unlike a tiled texture).
All outputs are float32 and zero-mean with unit standard deviation unless stated.
"""

from __future__ import annotations

import math

import cv2
import numpy as np


def _normalise(field: np.ndarray) -> np.ndarray:
    field -= field.mean()
    std = float(field.std())
    if std > 1e-12:
        field /= std
    return field


def value_noise(rng: np.random.Generator, shape: tuple[int, int], cell_px: float) -> np.ndarray:
    """One octave of smooth noise, ``shape`` ``(H, W)`` float32, features ``cell_px`` pixels apart.

    The lattice is upsampled with bicubic interpolation (``cv2.resize``: exact weights, no
    banding); a random offset of up to one cell decorrelates octaves that share a cell size.
    Very coarse octaves are built at a reduced size first to bound the memory of the upsample.
    """
    h, w = shape
    cell = max(float(cell_px), 1.0)
    if cell > 64.0:
        factor = cell / 32.0
        small = value_noise(rng, (int(math.ceil(h / factor)) + 2, int(math.ceil(w / factor)) + 2),
                            32.0)
        big = cv2.resize(small, (int(round(small.shape[1] * factor)),
                                 int(round(small.shape[0] * factor))),
                         interpolation=cv2.INTER_LINEAR)
        return np.ascontiguousarray(big[:h, :w])
    gh, gw = int(math.ceil(h / cell)) + 3, int(math.ceil(w / cell)) + 3
    lattice = rng.standard_normal((gh, gw)).astype(np.float32)
    if cell <= 1.0:
        return lattice[:h, :w].copy()
    big = cv2.resize(lattice, (int(round(gw * cell)), int(round(gh * cell))),
                     interpolation=cv2.INTER_CUBIC)
    oy, ox = (int(v) for v in rng.integers(0, max(1, int(cell)), size=2))
    oy, ox = oy + int(cell), ox + int(cell)
    return np.ascontiguousarray(big[oy:oy + h, ox:ox + w])


def fbm(rng: np.random.Generator, shape: tuple[int, int], largest_cell_px: float,
        octaves: int = 5, gain: float = 0.5, smallest_cell_px: float = 1.5) -> np.ndarray:
    """Fractal (multi-octave) noise, ``(H, W)`` float32, zero mean, unit std.

    Args:
        rng: the random source (consumed deterministically).
        shape: output ``(H, W)`` in pixels.
        largest_cell_px: feature size of the coarsest octave (pixels).
        octaves: number of octaves, each half the cell size of the previous one.
        gain: amplitude ratio between successive octaves (0.5: pink-ish noise).
        smallest_cell_px: octaves finer than this are skipped (they would only alias).
    """
    acc = np.zeros(shape, np.float32)
    amp, cell = 1.0, float(largest_cell_px)
    for _ in range(octaves):
        if cell < smallest_cell_px:
            break
        acc += np.float32(amp) * value_noise(rng, shape, cell)
        amp *= gain
        cell /= 2.0
    return _normalise(acc)


def tileable_noise(rng: np.random.Generator, size: int, cells: tuple[int, ...] = (4, 8, 16, 32),
                   gain: float = 0.6) -> np.ndarray:
    """Periodic fractal noise, ``(size, size)`` float32 with unit std, for ``BORDER_WRAP`` lookups.

    Used only for small-scale surface detail (leaves, grass blades), where a period of many
    metres is invisible. ``cells`` are lattice counts per period, each must divide ``size``.
    """
    acc = np.zeros((size, size), np.float32)
    amp = 1.0
    for n in cells:
        lattice = rng.standard_normal((n, n)).astype(np.float32)
        step = size // n
        # Pad with wrapped lattice rows so bicubic interpolation is periodic, then crop.
        padded = np.pad(lattice, 2, mode='wrap')
        big = cv2.resize(padded, ((n + 4) * step, (n + 4) * step), interpolation=cv2.INTER_CUBIC)
        acc += np.float32(amp) * big[2 * step:2 * step + size, 2 * step:2 * step + size]
        amp *= gain
    return _normalise(acc)


def noise_1d(rng: np.random.Generator, n: int, cell: float, octaves: int = 3) -> np.ndarray:
    """Smooth 1-D noise of length ``n`` (float64, unit std), features ``cell`` samples apart."""
    return fbm(rng, (1, n), cell, octaves=octaves, smallest_cell_px=2.0)[0].astype(np.float64)
