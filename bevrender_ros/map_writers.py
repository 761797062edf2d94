"""Writing maps: tiled GeoTIFFs (bounded memory), folders of GeoTIFF tiles, PNG/JPG + YAML.

Everything written here is read back by :func:`bevrender_ros.map_loading.load_map` with the
same georeference. Conventions are :class:`~bevrender_ros.maps.GeoMap`'s: pixels ``(H, W, 3)``
uint8 RGB, row 0 = north, square pixels of ``resolution`` metres; ``corner_utm`` = (easting,
northing) of the raster's north-west corner in a projected, metric CRS. GeoTIFFs carry it as
GeoTIFF 1.1 tags (pixel scale, one tie point at the north-west corner, "PixelIsArea") and need
a CRS with an EPSG code; the YAML sidecar also records ``origin_utm`` (the ``map`` frame's
origin).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Iterator

import cv2
import numpy as np
import yaml

from bevrender_ros.errors import MapError
from bevrender_ros.maps import GeoMap
from bevrender_ros.windowed_raster import TILE_PX

# GeoTIFF tag and key numbers (GeoTIFF 1.1 specification).
_TAG_PIXEL_SCALE = 33550
_TAG_TIEPOINT = 33922
_TAG_GEOKEYS = 34735
_KEY_MODEL_TYPE = 1024
_KEY_RASTER_TYPE = 1025
_KEY_PROJECTED_CRS = 3072
_MODEL_TYPE_PROJECTED = 1
_RASTER_PIXEL_IS_AREA = 1

__all__ = ['save_dem_geotiff', 'save_geotiff', 'save_image_yaml', 'split_into_tiles', 'TileFn',
           'write_geotiff_tiles']

#: ``tile_fn(v0, v1, u0, u1)`` -> ``(v1 - v0, u1 - u0, 3)`` uint8 RGB of those pixels.
TileFn = Callable[[int, int, int, int], np.ndarray]


def _georeference_tags(resolution: float, corner_utm: tuple[float, float], crs: str
                       ) -> list[tuple[int, str, int, Any, bool]]:
    """tifffile ``extratags`` of a north-up raster: pixel scale, the north-west tie point and
    the GeoKeyDirectory of ``crs`` (which must have an EPSG code)."""
    epsg = _epsg_code(crs)
    scale = (float(resolution), float(resolution), 0.0)
    tie = (0.0, 0.0, 0.0, float(corner_utm[0]), float(corner_utm[1]), 0.0)
    geokeys = (1, 1, 0, 3,
               _KEY_MODEL_TYPE, 0, 1, _MODEL_TYPE_PROJECTED,
               _KEY_RASTER_TYPE, 0, 1, _RASTER_PIXEL_IS_AREA,
               _KEY_PROJECTED_CRS, 0, 1, epsg)
    return [(_TAG_PIXEL_SCALE, 'd', 3, scale, True), (_TAG_TIEPOINT, 'd', 6, tie, True),
            (_TAG_GEOKEYS, 'H', len(geokeys), geokeys, True)]


def save_dem_geotiff(path: str | Path, heights: np.ndarray, resolution: float,
                     corner_utm: tuple[float, float], crs: str) -> None:
    """Write terrain heights ``(H, W)`` (m, row 0 = north) as a single-band float32 GeoTIFF:
    the DEM that :func:`bevrender_ros.terrain.load_elevation` reads (``dem_path``)."""
    import tifffile
    data = np.ascontiguousarray(np.asarray(heights, np.float32))
    if data.ndim != 2:
        raise ValueError(f'a DEM is (H, W) heights, got shape {data.shape}')
    tifffile.imwrite(path, data, photometric='minisblack', compression='zlib',
                     extratags=_georeference_tags(resolution, corner_utm, crs))


def write_geotiff_tiles(path: str | Path, height: int, width: int, tile_fn: TileFn,
                        resolution: float, corner_utm: tuple[float, float], crs: str,
                        tile_px: int = TILE_PX, nodata: int | None = None,
                        predictor: bool = False, level: int = 6) -> None:
    """Write a tiled, deflate-compressed GeoTIFF one tile at a time (bounded memory).

    ``tile_fn`` is called once per ``tile_px`` tile, row by row (edge tiles are smaller).
    BigTIFF is used when the pixels exceed 4 GB. ``crs`` must have an EPSG code. ``nodata``: a
    value GDAL reads as invalid (GDAL_NODATA tag). ``predictor``: horizontal differencing
    (TIFF predictor 2; smaller files of smooth images); ``level``: deflate level 1-9.
    """
    import tifffile
    if tile_px % 16:
        raise ValueError(f'GeoTIFF tiles must be a multiple of 16 px, got {tile_px}')
    extratags = _georeference_tags(resolution, corner_utm, crs)
    if nodata is not None:
        extratags.append((42113, 's', 0, str(int(nodata)), True))  # GDAL_NODATA

    def tiles() -> Iterator[np.ndarray]:
        for v0 in range(0, height, tile_px):
            for u0 in range(0, width, tile_px):
                v1, u1 = min(height, v0 + tile_px), min(width, u0 + tile_px)
                part = np.asarray(tile_fn(v0, v1, u0, u1))
                if part.shape != (v1 - v0, u1 - u0, 3) or part.dtype != np.uint8:
                    raise ValueError(f'tile_fn returned {part.dtype} {part.shape} for rows '
                                     f'{v0}:{v1}, columns {u0}:{u1}')
                full = np.zeros((tile_px, tile_px, 3), np.uint8)
                full[:v1 - v0, :u1 - u0] = part
                yield full

    big = height * width * 3 > 2 ** 32 - 2 ** 25
    tifffile.imwrite(path, tiles(), shape=(height, width, 3), dtype=np.uint8, photometric='rgb',
                     tile=(tile_px, tile_px), compression='zlib', bigtiff=big,
                     compressionargs={'level': int(level)}, predictor=bool(predictor),
                     extratags=extratags)


def _epsg_code(crs: str) -> int:
    """The EPSG code of ``crs`` (``'EPSG:n'`` or WKT that names one); MapError otherwise."""
    import pyproj
    code = pyproj.CRS.from_user_input(crs).to_epsg()
    if code is None:
        raise MapError(f'writing a GeoTIFF needs a CRS with an EPSG code, got {crs[:80]!r}')
    return int(code)


def save_geotiff(path: str | Path, geo_map: GeoMap) -> None:
    """Write the map as a tiled, deflate-compressed GeoTIFF (GDAL and
    :func:`~bevrender_ros.map_loading.load_map` read it), tile by tile from its pixels (BigTIFF
    beyond 4 GB)."""
    image = geo_map.image

    def part(v0: int, v1: int, u0: int, u1: int) -> np.ndarray:
        return np.asarray(image[v0:v1, u0:u1])

    write_geotiff_tiles(path, geo_map.height_px, geo_map.width_px, part, geo_map.resolution,
                        geo_map.corner_utm, geo_map.crs)


def split_into_tiles(geo_map: GeoMap, folder: str | Path, tile_m: float) -> list[Path]:
    """Write the map as a folder of GeoTIFF tiles of ``tile_m`` metres (a mosaic
    :func:`~bevrender_ros.map_loading.load_map` reads as one map; edge tiles are smaller). Returns
    the files."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    n = max(1, int(round(tile_m / geo_map.resolution)))
    files = []
    for v0 in range(0, geo_map.height_px, n):
        for u0 in range(0, geo_map.width_px, n):
            v1, u1 = min(geo_map.height_px, v0 + n), min(geo_map.width_px, u0 + n)
            corner = (geo_map.corner_utm[0] + u0 * geo_map.resolution,
                      geo_map.corner_utm[1] - v0 * geo_map.resolution)
            out = folder / f'tile_r{v0 // n:03d}_c{u0 // n:03d}.tif'

            def part(a0: int, a1: int, b0: int, b1: int, v0: int = v0, u0: int = u0
                     ) -> np.ndarray:
                return np.asarray(geo_map.image[v0 + a0:v0 + a1, u0 + b0:u0 + b1])

            write_geotiff_tiles(out, v1 - v0, u1 - u0, part, geo_map.resolution, corner,
                                geo_map.crs)
            files.append(out)
    return files


def save_image_yaml(yaml_path: str | Path, geo_map: GeoMap, image_name: str = 'map.png') -> None:
    """Write the map as PNG (or JPG by extension) + YAML sidecar."""
    yaml_path = Path(yaml_path)
    cv2.imwrite(str(yaml_path.parent / image_name),
                cv2.cvtColor(np.asarray(geo_map.image), cv2.COLOR_RGB2BGR))
    yaml_path.write_text(yaml.safe_dump({
        'image': image_name, 'resolution': geo_map.resolution,
        'corner_utm': list(geo_map.corner_utm), 'crs': geo_map.crs,
        'origin_utm': list(geo_map.origin_utm)}, sort_keys=False))
