"""Opening map files as a :class:`~bevrender_ros.maps.GeoMap`: :func:`load_map`.

Supported sources:

* a GeoTIFF (``.tif``/``.tiff``: tiled or striped, BigTIFF, Cloud-Optimized with overviews),
  a GDAL VRT (``.vrt``), or a folder of GeoTIFF tiles read as one mosaic; read window by window
  with GDAL (``rasterio``). Any projected CRS in metres; nodata values, alpha bands and
  internal masks become the validity mask; rotated rasters are refused.
* PNG/JPG + YAML sidecar (``map.yaml``), decoded into memory::

      image: ortho.png          # relative to the YAML file
      resolution: 0.229         # m/px
      corner_utm: [589000.0, 4477000.0]   # easting, northing of the NORTH-WEST corner
      crs: EPSG:32617
      origin_utm: [589000.0, 4476300.0]   # optional; default: south-west corner

``load_map(..., resolution=r)`` resamples a file source to ``r`` m/px on read (the node asks
for the BEV's resolution, so the matcher always works at it).

The georeference read is the north-west corner (``corner_utm``, easting and northing in the
file's CRS, metres) and the pixel size; the ``map`` frame's origin (``origin_utm``) is the
south-west corner unless the YAML or the caller names one (pixel and frame conventions:
:mod:`bevrender_ros.maps`). Writing maps is :mod:`bevrender_ros.map_writers`. Every problem is
a :class:`~bevrender_ros.errors.MapError` naming the file.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import yaml

from bevrender_ros.errors import MapError
from bevrender_ros.map_mosaic import FileMosaic
from bevrender_ros.maps import GeoMap
from bevrender_ros.raster_headers import read_header
from bevrender_ros.windowed_raster import DEFAULT_CACHE_TILES, DEFAULT_MAX_PIXELS

#: Suffixes of the files of a tile folder.
TILE_SUFFIXES = ('.tif', '.tiff')

__all__ = ['load_map', 'TILE_SUFFIXES']


def load_map(path: str | Path, *, origin_utm: tuple[float, float] | None = None,
             max_pixels: int = DEFAULT_MAX_PIXELS, resolution: float | None = None,
             cache_tiles: int = DEFAULT_CACHE_TILES) -> GeoMap:
    """Open a map: a GeoTIFF, a VRT, a folder of GeoTIFF tiles, or a PNG/JPG + YAML.

    GeoTIFF, VRT and tile folders are read window by window: only their headers are read
    here, pixels when a crop needs them (through an LRU cache of ``cache_tiles`` tiles of
    :data:`~bevrender_ros.windowed_raster.TILE_PX` px). A PNG/JPG is decoded into memory.

    Args:
        path: ``*.tif``/``*.tiff``/``*.vrt``, a folder of ``*.tif`` tiles (one CRS; a mosaic
            of their union, gaps invalid), or the ``*.yaml`` sidecar of a PNG/JPG.
        origin_utm: override the ``map`` frame origin (easting, northing).
        max_pixels: refuse in-memory maps (PNG/JPG) with more pixels than this before
            decoding them, and turning a windowed map into one array beyond it.
        resolution: working resolution (m/px) of a windowed map: files at another resolution
            are resampled on read; None = the file's own (the finest tile's).
        cache_tiles: tiles kept decoded per raster layer (RGB; the matcher's gray has as many).

    Raises:
        MapError: naming the file and the problem.
    """
    path = Path(path)
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.is_file()
                       and p.suffix.lower() in TILE_SUFFIXES)
        if not files:
            raise MapError(f'{path}: folder holds no GeoTIFF tiles (*.tif)')
        return _windowed([read_header(f) for f in files], path, origin_utm, max_pixels,
                         resolution, cache_tiles)
    if not path.is_file():
        raise MapError(f'{path}: map file does not exist')
    suffix = path.suffix.lower()
    if suffix in ('.tif', '.tiff', '.vrt'):
        header = read_header(path, 'VRT' if suffix == '.vrt' else 'TIFF')
        return _windowed([header], path, origin_utm, max_pixels, resolution, cache_tiles)
    if suffix in ('.yaml', '.yml'):
        return _load_image_yaml(path, origin_utm, max_pixels)
    raise MapError(f'{path}: unsupported map format {suffix!r}; expected a GeoTIFF (.tif), a '
                   'VRT (.vrt), a folder of GeoTIFF tiles, or the .yaml sidecar of a PNG/JPG')


def _windowed(headers: list, path: Path, origin_utm: tuple[float, float] | None,
              max_pixels: int, resolution: float | None, cache_tiles: int) -> GeoMap:
    raster = FileMosaic(headers, resolution, name=str(path), cache_tiles=cache_tiles,
                        max_pixels=max_pixels)
    return GeoMap.create(raster, raster.resolution, raster.corner, raster.crs, origin_utm,
                         str(path))


def _load_image_yaml(path: Path, origin_utm: tuple[float, float] | None,
                     max_pixels: int) -> GeoMap:
    try:
        meta = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise MapError(f'{path}: invalid YAML ({exc})') from None
    if not isinstance(meta, dict):
        raise MapError(f'{path}: expected a mapping with image, resolution, corner_utm, crs')
    missing = [k for k in ('image', 'resolution', 'corner_utm', 'crs') if k not in meta]
    if missing:
        raise MapError(f'{path}: missing keys {missing}')
    image_path = (path.parent / str(meta['image'])).resolve()
    if not image_path.is_file():
        raise MapError(f'{path}: image {image_path} does not exist')
    from PIL import Image
    try:
        with Image.open(image_path) as probe:  # reads the header only
            width, height = probe.size
    except Exception as exc:
        raise MapError(f'{image_path}: not a readable image ({exc})') from None
    if width * height > max_pixels:
        raise MapError(f'{image_path}: {width} x {height} px exceeds the limit of {max_pixels} '
                       'pixels (raise max_pixels if intended, or convert it to a tiled '
                       'GeoTIFF, which is read window by window)')
    bgr = cv2.imread(str(image_path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise MapError(f'{image_path}: image could not be decoded (truncated or corrupt?)')
    try:
        resolution = float(meta['resolution'])
        corner = (float(meta['corner_utm'][0]), float(meta['corner_utm'][1]))
        origin = origin_utm
        if origin is None and meta.get('origin_utm') is not None:
            origin = (float(meta['origin_utm'][0]), float(meta['origin_utm'][1]))
    except (TypeError, ValueError, IndexError) as exc:
        raise MapError(f'{path}: bad resolution/corner_utm/origin_utm ({exc})') from None
    return GeoMap.create(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), resolution, corner,
                         str(meta['crs']), origin, str(path))
