"""Rasters computed from another windowed raster, tile by tile, and their block helpers.

* :class:`DerivedRaster`: a per-pixel-neighbourhood function of another raster (the matcher's
  gray, optionally blurred map), computed per tile with a halo wide enough that the result is
  identical to applying the function to the whole raster.
* :class:`DecimatedRaster`: the raster at ``factor`` times coarser pixels (block means), what a
  wide search matches on.

Both share the base's north-west corner and orientation (row 0 = north); a derived raster has
the base's pixel grid, a decimated one ``factor`` times its metres per pixel.
:func:`block_mean`, :func:`block_all` and :func:`erode_valid` do the same to in-memory arrays,
so an in-memory map and a windowed one give identical pixels.
"""

from __future__ import annotations

from typing import Any, Callable

import cv2
import numpy as np

from bevrender_ros.errors import MapError
from bevrender_ros.windowed_raster import Tile, WindowedRaster


class DerivedRaster(WindowedRaster):
    """``fn`` applied to another raster, tile by tile with a ``halo_px`` border of context.

    ``fn`` maps a window ``(h, w[, C])`` to ``(h, w[, C'])`` and may look at most ``halo_px``
    pixels around each output pixel, treating the raster's own edges as it would on the whole
    raster (e.g. OpenCV's default reflection); each tile then equals the same part of
    ``fn(whole raster)`` exactly. ``erode_px``: invalid pixels of the base widen by this many
    pixels (values near a nodata hole that the function mixed in are invalid too).
    """

    def __init__(self, base: WindowedRaster, fn: Callable[[np.ndarray], np.ndarray],
                 channels: int, halo_px: int = 0, erode_px: int = 0, *, name: str = '',
                 **kwargs: Any) -> None:
        kwargs.setdefault('tile_px', base.tile_px)
        kwargs.setdefault('cache_tiles', base.cache_tiles)
        kwargs.setdefault('max_pixels', base.max_pixels)
        super().__init__(base.shape[0], base.shape[1], channels, base.has_mask,
                         name=name or base.name, **kwargs)
        self.base = base
        self.fn = fn
        self.halo_px = max(0, int(halo_px))
        self.erode_px = max(0, int(erode_px))

    def _load_tile(self, v0: int, v1: int, u0: int, u1: int) -> Tile:
        h, w = self.shape[:2]
        m = max(self.halo_px, self.erode_px)
        a0, a1, b0, b1 = max(0, v0 - m), min(h, v1 + m), max(0, u0 - m), min(w, u1 + m)
        pix, valid = self.base.read(a0, a1, b0, b1)
        out = self.fn(pix)[v0 - a0:v1 - a0, u0 - b0:u1 - b0]
        if valid is not None:
            valid = erode_valid(valid, self.erode_px)[v0 - a0:v1 - a0, u0 - b0:u1 - b0]
        return np.ascontiguousarray(out), valid


class DecimatedRaster(WindowedRaster):
    """Another raster at ``factor`` times coarser pixels: each pixel the mean of a
    ``factor x factor`` block of the base (a box low-pass, so nothing aliases), valid only when
    the whole block is. Rows and columns of the base beyond a whole block are left out.

    A coarse tile reads ``factor^2`` base tiles' worth of pixels once; its own cache then holds
    ``factor^2`` times the area per tile (a wide search region fits it).
    """

    def __init__(self, base: WindowedRaster, factor: int, *, name: str = '',
                 **kwargs: Any) -> None:
        if factor < 2:
            raise ValueError(f'factor must be >= 2, got {factor}')
        kwargs.setdefault('tile_px', base.tile_px)
        kwargs.setdefault('cache_tiles', base.cache_tiles)
        kwargs.setdefault('max_pixels', base.max_pixels)
        h, w = base.shape[0] // factor, base.shape[1] // factor
        if h < 1 or w < 1:
            raise MapError(f'{base.name}: {base.shape[1]} x {base.shape[0]} px is too small to '
                           f'decimate by {factor}')
        super().__init__(h, w, base.shape[2] if base.ndim == 3 else 0, base.has_mask,
                         name=name or base.name, **kwargs)
        self.base = base
        self.factor = int(factor)

    def _load_tile(self, v0: int, v1: int, u0: int, u1: int) -> Tile:
        k = self.factor
        pix, valid = self.base.read(v0 * k, v1 * k, u0 * k, u1 * k)
        return block_mean(pix, k), None if valid is None else block_all(valid, k)


def block_mean(pix: np.ndarray, k: int) -> np.ndarray:
    """``(H, W[, C])`` uint8 -> ``(H // k, W // k[, C])``: the rounded mean of each k x k block."""
    h, w = pix.shape[0] // k, pix.shape[1] // k
    blocks = pix[:h * k, :w * k].reshape((h, k, w, k) + pix.shape[2:])
    return np.rint(blocks.mean(axis=(1, 3), dtype=np.float32)).astype(np.uint8)


def block_all(valid: np.ndarray, k: int) -> np.ndarray:
    """``(H, W)`` bool -> ``(H // k, W // k)``: True where the whole k x k block is."""
    h, w = valid.shape[0] // k, valid.shape[1] // k
    return np.asarray(valid[:h * k, :w * k].reshape(h, k, w, k).all(axis=(1, 3)))


def erode_valid(valid: np.ndarray, radius_px: int) -> np.ndarray:
    """Shrink the valid area by ``radius_px`` (square structuring element); the raster's edge
    does not erode (pixels beyond it are not data, the crop's own test handles them)."""
    if radius_px <= 0 or valid.all():
        return valid
    kernel = np.ones((2 * radius_px + 1, 2 * radius_px + 1), np.uint8)
    return cv2.erode(valid.astype(np.uint8), kernel, borderType=cv2.BORDER_CONSTANT,
                     borderValue=1).astype(bool)
