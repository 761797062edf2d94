"""The ground under the BEV on uneven terrain: a digital elevation model (DEM) and VIO tilt.

Without a DEM every renderer takes the ground as the plane ``z = 0`` of ``base_link``: right on
flat land, and wrong on hills, where ground 10-30 m away lies above or below that plane and the
ground projection puts what the cameras see metres from where it is (the error grows with the
square of the range: seen from 1.8 m up, ground 20 m away and 0.75 m below the plane is drawn
at 14 m, 0.75 m above it at 34 m). With a DEM of the map area and the VIO's roll and pitch
(gravity-aligned VIO knows them to a fraction of a degree) the ground under each BEV pixel is
known:

* a BEV pixel is a *level* offset ``(x, y)`` from the vehicle in the heading frame (yaw only),
  as the north-up orthophoto it is matched against is level;
* its ground height is the DEM's at the map point ``prior @ (x, y)`` minus the DEM's at the
  vehicle (``base_link`` is on the ground under the vehicle centre);
* the point goes into ``base_link`` through the VIO's roll and pitch.

The prior (the search centre) is off by the localization error, so the heights come from a
place a few metres away: the DEM must be smooth at that scale (terrain, not canopy: a DTM).
Measured on a simulated world with 4.7 m of relief (validation world 135, IPM, single frames,
the terrain's own heights): median fix error 2.05 m on the ``base_link`` plane, 0.35 m on the
DEM with the VIO's tilt; the DEM without the tilt (2.51 m) or the tilt without the DEM (1.93 m)
do not help on their own (README, "Terrain and shadows").

:func:`load_elevation` reads a single-band GeoTIFF of heights in the map's CRS;
:class:`TerrainGround` turns it into the ``(N, N, 3)`` ``base_link`` points of a frame's BEV
pixels, which :class:`~bevrender_ros.ipm.IpmRenderer` projects into the cameras.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any
import warnings

import cv2
import numpy as np

from bevrender_ros.errors import MapError
from bevrender_ros.geometry import BevGeometry, rotation_from_rpy, SE2, Tilt
from bevrender_ros.maps import GeoMap
from bevrender_ros.point_sampling import remap_points
from bevrender_ros.raster_headers import import_rasterio

#: Area of the DEM read around the map (m): a search or BEV near the edge still finds heights.
DEM_MARGIN_M = 100.0

#: Largest DEM window read into memory (pixels, float32: 4 bytes each).
MAX_DEM_PIXELS = 100_000_000

__all__ = ['DEM_MARGIN_M', 'ElevationModel', 'load_elevation', 'MAX_DEM_PIXELS', 'TerrainGround']


@dataclass(frozen=True, eq=False)
class ElevationModel:
    """Terrain heights on the ``map`` frame.

    Attributes:
        heights: ``(H, W)`` float32 heights (m, any vertical datum), row 0 = north; NaN = no
            data.
        resolution: metres per pixel (square pixels).
        x0, y1: ``map`` coordinates of the raster's west and north edges (m).
        source: where it came from (for messages).
    """

    heights: np.ndarray
    resolution: float
    x0: float
    y1: float
    source: str = '<memory>'

    def sample(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Bilinear heights (m) at ``map`` points (arrays of one shape); NaN outside the raster
        and next to no-data pixels."""
        x = np.asarray(x, np.float64)
        u = (x - self.x0) / self.resolution - 0.5
        v = (self.y1 - np.asarray(y, np.float64)) / self.resolution - 0.5
        return remap_points(self.heights, u, v, border=cv2.BORDER_CONSTANT,
                            border_value=float('nan')).reshape(x.shape)


def load_elevation(path: str | Path, geo_map: GeoMap, margin_m: float = DEM_MARGIN_M,
                   max_pixels: int = MAX_DEM_PIXELS) -> ElevationModel:
    """Read the part of a DEM GeoTIFF (or VRT) that covers ``geo_map`` (plus ``margin_m``).

    The DEM must be north-up, single-band heights in metres, in the map's CRS (reproject it
    first, e.g. ``gdalwarp -t_srs``); its resolution is free (1-10 m DTMs are typical). Its
    nodata value becomes NaN.

    Raises:
        MapError: naming the file: unreadable, not a DEM, another CRS, rotated, not covering
            the map, too large.
    """
    rasterio = import_rasterio()
    from rasterio.windows import from_bounds
    path = Path(path)
    if not path.is_file():
        raise MapError(f'{path}: DEM file does not exist')
    try:
        with warnings.catch_warnings():
            warnings.simplefilter('ignore')
            with rasterio.open(path) as src:
                return _read_window(src, path, geo_map, margin_m, max_pixels, from_bounds)
    except MapError:
        raise
    except Exception as exc:  # RasterioIOError and GDAL's CPLE_* errors
        raise MapError(f'{path}: not a readable DEM ({type(exc).__name__}: {exc})') from None


def _read_window(src: Any, path: Path, geo_map: GeoMap, margin_m: float, max_pixels: int,
                 from_bounds: Any) -> ElevationModel:
    from pyproj import CRS
    t = src.transform
    if src.count != 1:
        raise MapError(f'{path}: a DEM has one band of heights, this file has {src.count}')
    if src.crs is None:
        raise MapError(f'{path}: no georeference (no CRS); is this a GeoTIFF?')
    if abs(t.b) > 1e-12 or abs(t.d) > 1e-12 or not (t.a > 0 and t.e < 0):
        raise MapError(f'{path}: the DEM must be north-up (no rotation); warp it first '
                       '(e.g. gdalwarp)')
    if not CRS.from_user_input(src.crs.to_wkt()).equals(CRS.from_user_input(geo_map.crs)):
        raise MapError(f"{path}: DEM CRS {src.crs} differs from the map's {geo_map.crs}; "
                       f'reproject it (e.g. gdalwarp -t_srs {geo_map.crs})')
    if abs(abs(t.e) - t.a) > 1e-6 * t.a:
        raise MapError(f'{path}: DEM pixels must be square, got {t.a} x {-t.e} m')
    x_min, y_min, x_max, y_max = geo_map.bounds_map
    east0, north0 = geo_map.origin_utm
    want = (east0 + x_min - margin_m, north0 + y_min - margin_m,
            east0 + x_max + margin_m, north0 + y_max + margin_m)
    have = src.bounds
    if have.right <= want[0] or have.left >= want[2] or have.top <= want[1] \
            or have.bottom >= want[3]:
        raise MapError(f'{path}: DEM does not overlap the map {geo_map.source}')
    window = from_bounds(max(want[0], have.left), max(want[1], have.bottom),
                         min(want[2], have.right), min(want[3], have.top), transform=t)
    window = window.round_offsets().round_lengths()
    if window.width * window.height > max_pixels:
        raise MapError(f'{path}: the DEM window over the map is {int(window.width)} x '
                       f'{int(window.height)} px, more than {max_pixels}; resample it coarser')
    heights = src.read(1, window=window, masked=True)
    data = np.ma.filled(heights.astype(np.float32), np.nan)
    if not np.isfinite(data).any():
        raise MapError(f'{path}: the DEM holds no heights over the map')
    wt = src.window_transform(window)
    return ElevationModel(np.ascontiguousarray(data), float(wt.a), float(wt.c) - east0,
                          float(wt.f) - north0, str(path))


class TerrainGround:
    """Where each BEV pixel's ground is, in ``base_link``, on a DEM (see the module text).

    Args:
        geometry: the BEV render grid.
        dem: the terrain heights on the ``map`` frame.
    """

    def __init__(self, geometry: BevGeometry, dem: ElevationModel) -> None:
        n = geometry.render_size
        grid = np.stack(np.meshgrid(np.arange(n), np.arange(n), indexing='xy'), axis=-1)
        self.offsets = geometry.bev_pixel_to_vehicle(grid)   # (N, N, 2) level, heading frame
        self.dem = dem

    def points(self, pose: SE2, tilt: Tilt) -> np.ndarray | None:
        """``(N, N, 3)`` ``base_link`` coordinates (m) of the ground under each BEV pixel.

        Args:
            pose: ``T_map_base`` (the search centre).
            tilt: the vehicle's roll and pitch against gravity.

        Returns None where the DEM has no height under the vehicle (off the DEM): the caller
        then uses the ``base_link`` plane. Pixels without a height keep the vehicle's.
        """
        here = float(self.dem.sample(np.array([pose.x]), np.array([pose.y]))[0])
        if not np.isfinite(here):
            return None
        c, s = np.cos(pose.yaw), np.sin(pose.yaw)
        dx, dy = self.offsets[..., 0], self.offsets[..., 1]
        heights = self.dem.sample(pose.x + c * dx - s * dy, pose.y + s * dx + c * dy)
        dz = np.where(np.isfinite(heights), heights - here, 0.0)
        level = np.concatenate([self.offsets, dz[..., None]], axis=-1)
        # level = R p_base with R = Ry(pitch) Rx(roll): p_base = R^T level (row vectors: @ R).
        return level @ rotation_from_rpy(tilt.roll, tilt.pitch, 0.0)
