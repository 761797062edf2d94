"""Windowed map rasters: pixels read tile by tile through a small LRU cache, never all at once.

A :class:`WindowedRaster` looks like a read-only ``(H, W, C)`` (or ``(H, W)``) uint8 array in
the map's *working grid* (the pixel grid :class:`~bevrender_ros.maps.GeoMap` describes): it has
``shape``/``dtype``/``ndim``, slicing returns plain arrays, and :meth:`WindowedRaster.read`
returns a window with its validity mask. Behind it, square tiles of ``tile_px`` working pixels
are decoded on demand and kept in an LRU cache of ``cache_tiles`` tiles, so memory is bounded by
the cache, whatever the size of the map. Two kinds:

* :class:`FileMosaic`: one or many georeferenced rasters read with GDAL (``rasterio``): a
  GeoTIFF (tiled, striped, BigTIFF, COG), a VRT, or a folder of GeoTIFF tiles treated as one
  mosaic. Nodata values, alpha bands and internal masks become the validity mask. Files whose
  resolution differs from the working grid's are resampled on read (area average when
  shrinking, which lets GDAL use a COG's overviews; bilinear when enlarging); files on the grid
  are copied pixel for pixel.
* :class:`DerivedRaster`: a per-pixel-neighbourhood function of another raster (the matcher's
  gray, optionally blurred map), computed per tile with a halo wide enough that the result is
  identical to applying the function to the whole raster.

Thread-safe: the localizer crops from a second thread while the main one may crop too.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
import math
import os
from pathlib import Path
import threading
from typing import Any, Callable, Sequence

import cv2
import numpy as np

from bevrender_ros.errors import MapError, MapReadError

#: Side of a cached tile in working-grid pixels (GeoTIFFs are usually tiled at 256 too).
TILE_PX = 256
#: Default cache size per raster layer: 64 tiles of 256 px (12.6 MB of RGB). A heading-up
#: 200 m search region at 0.229 m/px, rotated, spans at most 6 x 6 = 36 tiles.
DEFAULT_CACHE_TILES = 64
#: Default refusal limit when a whole windowed raster is turned into one array (20k x 20k).
DEFAULT_MAX_PIXELS = 400_000_000
#: GDAL's own block cache (MB): our tile cache already holds the decoded pixels, so GDAL's
#: default (5 % of the RAM) would only duplicate them. An explicit GDAL_CACHEMAX wins.
GDAL_CACHE_MB = '16'

_EPS = 1e-6


Tile = tuple[np.ndarray, 'np.ndarray | None']


class WindowedRaster:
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

    def _load_tile(self, v0: int, v1: int, u0: int, u1: int) -> Tile:
        """Decode working rows ``v0:v1``, columns ``u0:u1`` (one tile, clipped to the raster)."""
        raise NotImplementedError


# --- files via GDAL ----------------------------------------------------------------------------
def _rasterio() -> Any:
    """Import rasterio with GDAL's block cache kept small (see :data:`GDAL_CACHE_MB`)."""
    os.environ.setdefault('GDAL_CACHEMAX', GDAL_CACHE_MB)
    os.environ.setdefault('GDAL_DISABLE_READDIR_ON_OPEN', 'EMPTY_DIR')
    import rasterio
    return rasterio


@dataclass(frozen=True)
class RasterHeader:
    """What start-up reads of one georeferenced file: its header only, no pixels.

    Attributes:
        path: the file.
        width, height: native size (px).
        left, top: easting, northing of the north-west corner (CRS units, metres).
        xres, yres: native pixel size (m), both positive (north-up).
        crs: ``'EPSG:n'`` or WKT.
        bands: 1-based band indexes read as RGB (three, or the gray band three times).
        has_mask: whether nodata, an alpha band or an internal mask can make pixels invalid.
    """

    path: Path
    width: int
    height: int
    left: float
    top: float
    xres: float
    yres: float
    crs: str
    bands: tuple[int, int, int]
    has_mask: bool

    @property
    def right(self) -> float:
        """Easting of the east edge."""
        return self.left + self.width * self.xres

    @property
    def bottom(self) -> float:
        """Northing of the south edge."""
        return self.top - self.height * self.yres


def read_header(path: Path, kind: str = 'TIFF') -> RasterHeader:
    """Open ``path`` with GDAL and check it is a north-up, 8-bit, georeferenced raster.

    Raises:
        MapError: naming the file and the problem (unreadable, no georeference, rotated,
            geographic CRS, not 8-bit, unsupported band layout).
    """
    rasterio = _rasterio()
    from rasterio.enums import ColorInterp, MaskFlags
    import warnings
    try:
        with warnings.catch_warnings():
            warnings.simplefilter('ignore')  # NotGeoreferencedWarning: we say it ourselves
            with rasterio.open(path) as src:
                width, height, count = src.width, src.height, src.count
                transform, crs = src.transform, src.crs
                dtypes, flags = src.dtypes, src.mask_flag_enums
                interp = src.colorinterp
    except Exception as exc:  # RasterioIOError, CPLE_* errors of a damaged header
        raise MapError(f'{path}: not a readable {kind} ({type(exc).__name__}: {exc})') from None
    if crs is None:
        raise MapError(f'{path}: no georeference (no CRS in the GeoKeyDirectory, no '
                       'geotransform); is this a GeoTIFF?')
    if transform.is_identity:
        raise MapError(f'{path}: no georeference (identity geotransform); is this a GeoTIFF?')
    if abs(transform.b) > 1e-12 or abs(transform.d) > 1e-12:
        raise MapError(f'{path}: rotated or sheared geotransform is not supported; warp the '
                       'map north-up first (e.g. gdalwarp)')
    if not (transform.a > 0 and transform.e < 0):
        raise MapError(f'{path}: the raster must be north-up with columns going east, got '
                       f'pixel size ({transform.a}, {transform.e})')
    epsg = crs.to_epsg()
    crs_text = f'EPSG:{epsg}' if epsg else crs.to_wkt()
    check_projected_crs(crs_text, str(path))
    if any(d != 'uint8' for d in dtypes):
        raise MapError(f'{path}: expected 8-bit samples, got {sorted(set(dtypes))}')
    alpha = [i + 1 for i, c in enumerate(interp) if c == ColorInterp.alpha]
    colour = [i + 1 for i in range(count) if i + 1 not in alpha]
    if len(colour) >= 3:
        bands = (colour[0], colour[1], colour[2])
    elif len(colour) == 1:
        bands = (colour[0],) * 3
    else:
        raise MapError(f'{path}: expected an RGB, RGBA, gray or gray+alpha raster, got {count} '
                       'bands')
    has_mask = any(flag != [MaskFlags.all_valid] for flag in flags)
    return RasterHeader(Path(path), int(width), int(height), float(transform.c),
                        float(transform.f), float(transform.a), float(-transform.e), crs_text,
                        bands, has_mask)


def check_projected_crs(crs: str, source: str) -> None:
    """Accept projected CRSs in metres (UTM and the like); refuse geographic ones."""
    try:
        import pyproj
        parsed = pyproj.CRS.from_user_input(crs)
    except Exception as exc:  # pyproj raises its own CRSError, plus TypeError on junk
        raise MapError(f'{source}: unknown CRS {crs!r} ({exc})') from None
    if not parsed.is_projected:
        raise MapError(f'{source}: CRS {crs} is not projected (geographic degrees); reproject '
                       'the map to a metric CRS such as UTM')
    unit = parsed.axis_info[0].unit_name if parsed.axis_info else ''
    if unit not in ('metre', 'meter'):
        raise MapError(f'{source}: CRS {crs} has units {unit!r}; metres are required')


def _npx(length: float) -> int:
    """Whole pixels in ``length`` pixels' worth, snapping values within 1e-6 of an integer."""
    near = round(length)
    return int(near) if abs(length - near) < _EPS else int(math.floor(length))


@dataclass(frozen=True)
class _Placement:
    """Where one file lands in the working grid."""

    header: RasterHeader
    col0: float   # working-grid column of the file's west edge
    row0: float   # working-grid row of the file's north edge
    scale_x: float  # native pixels per working pixel
    scale_y: float

    @property
    def exact(self) -> bool:
        """Same resolution and whole-pixel offsets: copied pixel for pixel, no resampling."""
        return (abs(self.scale_x - 1) < _EPS and abs(self.scale_y - 1) < _EPS
                and abs(self.col0 - round(self.col0)) < _EPS
                and abs(self.row0 - round(self.row0)) < _EPS)


class FileMosaic(WindowedRaster):
    """One or several georeferenced files read as one raster in a common working grid.

    The working grid spans the union of the files' extents, north-west corner first, at
    ``resolution`` m/px (default: the finest file's). Where files overlap, the later one in the
    given order wins where it is valid; pixels no file covers are invalid.

    Args:
        headers: the files (:func:`read_header`), all in the same CRS.
        resolution: working resolution (m/px) or None.
        name: for messages.
        open_files: datasets kept open at once (the others are reopened on demand).
        **kwargs: :class:`WindowedRaster` options (``tile_px``, ``cache_tiles``, ``max_pixels``).
    """

    def __init__(self, headers: Sequence[RasterHeader], resolution: float | None = None, *,
                 name: str = '<mosaic>', open_files: int = 8, **kwargs: Any) -> None:
        if not headers:
            raise MapError(f'{name}: no raster files')
        crs = headers[0].crs
        for h in headers[1:]:
            if h.crs != crs:
                raise MapError(f'{h.path}: CRS {h.crs} differs from {headers[0].path}\'s {crs}; '
                               'all tiles of a mosaic must share one CRS')
        res = float(resolution) if resolution else min(min(h.xres, h.yres) for h in headers)
        if not (res > 0 and math.isfinite(res)):
            raise MapError(f'{name}: resolution must be a positive number, got {resolution}')
        left = min(h.left for h in headers)
        top = max(h.top for h in headers)
        width = _npx((max(h.right for h in headers) - left) / res)
        height = _npx((top - min(h.bottom for h in headers)) / res)
        self.resolution = res
        self.corner = (left, top)
        self.crs = crs
        self.placements = [_Placement(h, (h.left - left) / res, (top - h.top) / res,
                                      res / h.xres, res / h.yres) for h in headers]
        whole = (len(headers) == 1 and self.placements[0].col0 == 0
                 and self.placements[0].row0 == 0
                 and _npx(headers[0].width / self.placements[0].scale_x) == width
                 and _npx(headers[0].height / self.placements[0].scale_y) == height)
        super().__init__(height, width, 3, has_mask=not whole or any(h.has_mask for h in headers),
                         name=name, **kwargs)
        self._open: OrderedDict[Path, Any] = OrderedDict()
        self._open_files = max(1, int(open_files))
        self._pid = os.getpid()

    def close(self) -> None:
        """Close the open datasets (they are reopened when needed)."""
        with self._lock:
            for ds in self._open.values():
                ds.close()
            self._open.clear()

    def _dataset(self, path: Path) -> Any:
        if self._pid != os.getpid():
            # A forked child: the parent's handles share file offsets with it; open its own.
            self._open = OrderedDict()
            self._pid = os.getpid()
        ds = self._open.get(path)
        if ds is not None:
            self._open.move_to_end(path)
            return ds
        try:
            ds = _rasterio().open(path)
        except Exception as exc:
            raise MapReadError(f'{path}: cannot be reopened ({type(exc).__name__}: '
                               f'{exc})') from None
        self._open[path] = ds
        while len(self._open) > self._open_files:
            self._open.popitem(last=False)[1].close()
        return ds

    def _load_tile(self, v0: int, v1: int, u0: int, u1: int) -> Tile:
        pix = np.zeros((v1 - v0, u1 - u0, 3), np.uint8)
        valid = np.zeros((v1 - v0, u1 - u0), bool)
        for place in self.placements:
            h = place.header
            # Working pixels this file covers entirely.
            c0 = max(u0, math.ceil(place.col0 - _EPS))
            c1 = min(u1, math.floor(place.col0 + h.width / place.scale_x + _EPS))
            r0 = max(v0, math.ceil(place.row0 - _EPS))
            r1 = min(v1, math.floor(place.row0 + h.height / place.scale_y + _EPS))
            if c1 <= c0 or r1 <= r0:
                continue
            data, mask = self._read_file(place, r0, r1, c0, c1)
            dst = (slice(r0 - v0, r1 - v0), slice(c0 - u0, c1 - u0))
            if mask is None:
                pix[dst] = data
                valid[dst] = True
            else:
                pix[dst][mask] = data[mask]
                valid[dst] |= mask
        return pix, valid

    def _read_file(self, place: _Placement, r0: int, r1: int, c0: int, c1: int
                   ) -> tuple[np.ndarray, np.ndarray | None]:
        """Working rows ``r0:r1``, columns ``c0:c1`` from one file: RGB and mask (or None)."""
        from rasterio.enums import Resampling
        from rasterio.windows import Window
        h = place.header
        ds = self._dataset(h.path)
        shape = (r1 - r0, c1 - c0)
        if place.exact:
            window = Window(c0 - round(place.col0), r0 - round(place.row0), shape[1], shape[0])
            kw: dict[str, Any] = {}
        else:
            window = Window((c0 - place.col0) * place.scale_x, (r0 - place.row0) * place.scale_y,
                            shape[1] * place.scale_x, shape[0] * place.scale_y)
            shrink = place.scale_x > 1 + _EPS or place.scale_y > 1 + _EPS
            kw = {'out_shape': shape,
                  'resampling': Resampling.average if shrink else Resampling.bilinear}
        try:
            bands = ds.read(list(h.bands), window=window,
                            out_shape=(3, *shape) if kw else None,
                            resampling=kw.get('resampling', Resampling.nearest))
            mask = None
            if h.has_mask:
                mask = ds.dataset_mask(window=window, out_shape=shape if kw else None,
                                       resampling=Resampling.nearest) > 0
        except Exception as exc:  # a damaged tile: say which file and where
            raise MapReadError(f'{h.path}: pixels of window {window} cannot be read '
                               f'({type(exc).__name__}: {exc})') from None
        return np.ascontiguousarray(np.moveaxis(bands, 0, -1)), mask


# --- derived rasters ---------------------------------------------------------------------------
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
