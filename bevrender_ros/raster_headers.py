"""Reading the header of a georeferenced raster file with GDAL (``rasterio``), no pixels.

:func:`read_header` opens a GeoTIFF (tiled, striped, BigTIFF, COG) or a VRT and returns a
:class:`RasterHeader`: size in pixels, north-west corner (easting, northing) and pixel size in
metres of its CRS, the bands read as RGB and whether nodata / alpha / an internal mask can make
pixels invalid. Only north-up, 8-bit rasters in a projected CRS in metres are accepted
(:func:`check_projected_crs`); anything else is a :class:`~bevrender_ros.errors.MapError`
naming the file. :func:`import_rasterio` is the package's one import of GDAL, with its block
cache kept small.
"""

from __future__ import annotations

from dataclasses import dataclass
import os
from pathlib import Path
from typing import Any

from bevrender_ros.errors import MapError

#: GDAL's own block cache (MB): our tile cache already holds the decoded pixels, so GDAL's
#: default (5 % of the RAM) would only duplicate them. An explicit GDAL_CACHEMAX wins.
GDAL_CACHE_MB = '16'


def import_rasterio() -> Any:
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
    rasterio = import_rasterio()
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
