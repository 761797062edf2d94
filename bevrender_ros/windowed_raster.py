"""Windowed map rasters: pixels read tile by tile through a small LRU cache, never all at once.

A :class:`WindowedRaster` looks like a read-only ``(H, W, C)`` (or ``(H, W)``) uint8 array in
the map's *working grid* (the pixel grid :class:`~bevrender_ros.maps.GeoMap` describes: row 0 =
north, square pixels of the map's resolution in metres): it has ``shape``/``dtype``/``ndim``,
slicing returns plain arrays, and :meth:`WindowedRaster.read` returns a window with its validity
mask. Behind it, square tiles of ``tile_px`` working pixels are decoded on demand and kept in an
LRU cache of ``cache_tiles`` tiles, so memory is bounded by the cache, whatever the size of the
map. This module is the base class and its cache; the kinds are:

* :class:`~bevrender_ros.map_mosaic.FileMosaic`: one or many georeferenced files read with GDAL
  (a GeoTIFF, a VRT, a folder of GeoTIFF tiles) as one raster.
* :class:`~bevrender_ros.derived_rasters.DerivedRaster` and
  :class:`~bevrender_ros.derived_rasters.DecimatedRaster`: a function or a coarser copy of
  another raster (the matcher's gray map, a wide search's decimated map), computed per tile.

Thread-safe: the localizer crops from a second thread while the main one may crop too.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections import OrderedDict
import threading
from typing import Any

import numpy as np

from bevrender_ros.errors import MapError

#: Side of a cached tile in working-grid pixels (GeoTIFFs are usually tiled at 256 too).
TILE_PX = 256
#: Default cache size per raster layer: 64 tiles of 256 px (12.6 MB of RGB). A heading-up
#: 200 m search region at 0.229 m/px, rotated, spans at most 6 x 6 = 36 tiles.
DEFAULT_CACHE_TILES = 64
#: Default refusal limit when a whole windowed raster is turned into one array (20k x 20k).
DEFAULT_MAX_PIXELS = 400_000_000

Tile = tuple[np.ndarray, 'np.ndarray | None']


class WindowedRaster(ABC):
    """A read-only raster in the working grid, decoded tile by tile into an LRU cache.

    Subclasses implement :meth:`_load_tile`. ``shape`` is ``(H, W, C)`` or ``(H, W)`` for
    single-channel rasters; pixels are uint8.

    Args:
        height, width: working-grid size (px).
        channels: 3 for RGB, 0 for a 2D single-channel raster.
        has_mask: whether any pixel can be invalid (nodata/alpha/gaps); False = all valid.
        tile_px: side of a cached tile (px).
        cache_tiles: tiles kept in the cache (the least recently used is dropped).
        max_pixels: ``np.asarray(raster)`` (the whole raster at once) is refused beyond this.
        name: for messages (the file or folder).
    """

    def __init__(self, height: int, width: int, channels: int, has_mask: bool, *,
                 tile_px: int = TILE_PX, cache_tiles: int = DEFAULT_CACHE_TILES,
                 max_pixels: int = DEFAULT_MAX_PIXELS, name: str = '<raster>') -> None:
        if height <= 0 or width <= 0:
            raise MapError(f'{name}: empty raster ({width} x {height} px)')
        if tile_px < 16 or cache_tiles < 1:
            raise ValueError(f'tile_px must be >= 16 and cache_tiles >= 1, got {tile_px}, '
                             f'{cache_tiles}')
        self.shape: tuple[int, ...] = ((height, width, channels) if channels
                                       else (height, width))
        self.dtype = np.dtype(np.uint8)
        self.has_mask = bool(has_mask)
        self.tile_px = int(tile_px)
        self.cache_tiles = int(cache_tiles)
        self.max_pixels = int(max_pixels)
        self.name = name
        self._cache: OrderedDict[tuple[int, int], Tile] = OrderedDict()
        self._lock = threading.RLock()
        self.hits = 0
        self.misses = 0

    # --- array-like surface ----------------------------------------------------------------------
    @property
    def ndim(self) -> int:
        """2 or 3, like the array it stands for."""
        return len(self.shape)

    @property
    def size(self) -> int:
        """Number of elements of the whole raster (never allocated)."""
        return int(np.prod(self.shape))

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, key: Any) -> np.ndarray:
        """``raster[v0:v1(:step), u0:u1(:step)(, c)]`` -> a new array (reads only that window)."""
        if not isinstance(key, tuple):
            key = (key,)
        rows, cols = (list(key) + [slice(None)] * 2)[:2]
        rest = tuple(key[2:])
        h, w = self.shape[:2]

        def span(k: Any, n: int) -> tuple[int, int, int, bool]:
            if isinstance(k, (int, np.integer)):
                i = int(k) + n if k < 0 else int(k)
                if not 0 <= i < n:
                    raise IndexError(f'index {k} out of range for size {n}')
                return i, i + 1, 1, True
            if isinstance(k, slice):
                start, stop, step = k.indices(n)
                if step <= 0:
                    raise IndexError('negative slice steps are not supported')
                return start, max(start, stop), step, False
            raise IndexError(f'unsupported index {k!r} (slices and integers only)')

        v0, v1, sv, row_int = span(rows, h)
        u0, u1, su, col_int = span(cols, w)
        if v1 <= v0 or u1 <= u0:
            out = np.zeros((max(0, v1 - v0), max(0, u1 - u0)) + self.shape[2:], np.uint8)
        elif sv == 1 and su == 1:
            out, _ = self.read(v0, v1, u0, u1)
        else:
            out = self._strided(np.arange(v0, v1, sv), np.arange(u0, u1, su))
        if row_int and col_int:
            out = out[0, 0]
        elif row_int:
            out = out[0]
        elif col_int:
            out = out[:, 0]
        return out[rest] if rest else out

    def _strided(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Pixels at the given rows x columns, tile by tile (a decimated overview of a large
        area without holding the area: memory is the output plus the cache)."""
        t = self.tile_px
        out = np.empty((len(rows), len(cols)) + self.shape[2:], np.uint8)
        for ty in np.unique(rows // t):
            ri = np.flatnonzero(rows // t == ty)
            for tx in np.unique(cols // t):
                ci = np.flatnonzero(cols // t == tx)
                pix, _ = self.tile(int(ty), int(tx))
                out[np.ix_(ri, ci)] = pix[np.ix_(rows[ri] - ty * t, cols[ci] - tx * t)]
        return out

    def __array__(self, dtype: Any = None, copy: Any = None) -> np.ndarray:
        """The whole raster as one array: refused beyond ``max_pixels`` (it is what windowing
        avoids; raise the limit only for small maps)."""
        h, w = self.shape[:2]
        if h * w > self.max_pixels:
            raise MapError(f'{self.name}: reading all {w} x {h} px at once exceeds the limit of '
                           f'{self.max_pixels} pixels; this map is read window by window')
        out, _ = self.read(0, h, 0, w)
        return out if dtype is None else out.astype(dtype)

    def astype(self, dtype: Any, copy: bool = True) -> np.ndarray:
        """``np.asarray(self).astype(dtype)`` (whole raster; see :meth:`__array__`)."""
        return np.asarray(self).astype(dtype)

    # --- windows -------------------------------------------------------------------------------
    def read(self, v0: int, v1: int, u0: int, u1: int) -> tuple[np.ndarray, np.ndarray | None]:
        """Rows ``v0:v1``, columns ``u0:u1`` (inside the raster) and their validity.

        Returns:
            ``pixels`` ``(v1-v0, u1-u0[, C])`` uint8 (a new array) and ``valid``
            ``(v1-v0, u1-u0)`` bool, or None when every pixel of the window is valid.
        """
        h, w = self.shape[:2]
        if not (0 <= v0 < v1 <= h and 0 <= u0 < u1 <= w):
            raise MapError(f'{self.name}: window rows {v0}:{v1}, columns {u0}:{u1} is not '
                           f'inside the {w} x {h} px raster')
        t = self.tile_px
        out = np.empty((v1 - v0, u1 - u0) + self.shape[2:], np.uint8)
        valid: np.ndarray | None = None
        for ty in range(v0 // t, (v1 - 1) // t + 1):
            for tx in range(u0 // t, (u1 - 1) // t + 1):
                pix, tile_valid = self.tile(ty, tx)
                a0, a1 = max(v0, ty * t), min(v1, (ty + 1) * t)
                b0, b1 = max(u0, tx * t), min(u1, (tx + 1) * t)
                out[a0 - v0:a1 - v0, b0 - u0:b1 - u0] = pix[a0 - ty * t:a1 - ty * t,
                                                            b0 - tx * t:b1 - tx * t]
                if tile_valid is not None:
                    if valid is None:
                        valid = np.ones(out.shape[:2], bool)
                    valid[a0 - v0:a1 - v0, b0 - u0:b1 - u0] = tile_valid[
                        a0 - ty * t:a1 - ty * t, b0 - tx * t:b1 - tx * t]
        return out, valid

    def tile(self, ty: int, tx: int) -> Tile:
        """Tile ``(row, column)`` of the tile grid: ``(pixels, valid or None)``, cached."""
        key = (ty, tx)
        with self._lock:
            hit = self._cache.get(key)
            if hit is not None:
                self._cache.move_to_end(key)
                self.hits += 1
                return hit
            self.misses += 1
            t = self.tile_px
            h, w = self.shape[:2]
            v0, u0 = ty * t, tx * t
            pix, valid = self._load_tile(v0, min(h, v0 + t), u0, min(w, u0 + t))
            if valid is not None and valid.all():
                valid = None
            pix.setflags(write=False)
            if valid is not None:
                valid.setflags(write=False)
            self._cache[key] = (pix, valid)
            while len(self._cache) > self.cache_tiles:
                self._cache.popitem(last=False)
            return pix, valid

    def cache_info(self) -> dict[str, int]:
        """Hits, misses, tiles held and their bytes (for benchmarks and diagnostics)."""
        with self._lock:
            held = sum(p.nbytes + (0 if m is None else m.nbytes) for p, m in self._cache.values())
            return {'hits': self.hits, 'misses': self.misses, 'tiles': len(self._cache),
                    'bytes': int(held)}

    @abstractmethod
    def _load_tile(self, v0: int, v1: int, u0: int, u1: int) -> Tile:
        """Decode working rows ``v0:v1``, columns ``u0:u1`` (one tile, clipped to the raster)."""
