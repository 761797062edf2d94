"""A mosaic of georeferenced files read as one windowed raster: :class:`FileMosaic`.

One or many rasters read with GDAL (``rasterio``): a GeoTIFF (tiled, striped, BigTIFF, COG), a
VRT, or a folder of GeoTIFF tiles treated as one mosaic, all in one projected CRS (metres). The
working grid spans the union of their extents from its north-west corner (``corner``: easting,
northing), row 0 = north, at one resolution (m/px). Nodata values, alpha bands and internal
masks become the validity mask; pixels no file covers are invalid. Files whose resolution
differs from the working grid's are resampled on read (area average when shrinking, which lets
GDAL use a COG's overviews; bilinear when enlarging); files on the grid are copied pixel for
pixel. A file that cannot be read later is a :class:`~bevrender_ros.errors.MapReadError`.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
import math
import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from bevrender_ros.errors import MapError, MapReadError
from bevrender_ros.raster_headers import import_rasterio, RasterHeader
from bevrender_ros.windowed_raster import Tile, WindowedRaster

_EPS = 1e-6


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
        headers: the files (:func:`~bevrender_ros.raster_headers.read_header`), all in the
            same CRS.
        resolution: working resolution (m/px) or None.
        name: for messages.
        open_files: datasets kept open at once (the others are reopened on demand).
        **kwargs: :class:`~bevrender_ros.windowed_raster.WindowedRaster` options (``tile_px``,
            ``cache_tiles``, ``max_pixels``).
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
            ds = import_rasterio().open(path)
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
