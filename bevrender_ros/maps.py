"""Georeferenced aerial maps in memory: pixel <-> map transforms and THE crop function.

A :class:`GeoMap` is a north-up RGB orthophoto in a projected, metric CRS (e.g. UTM). The
``map`` frame of the package is a local ENU frame whose origin is ``origin_utm`` (easting,
northing) in that CRS; by default the south-west corner of the raster, so map coordinates of
the raster are non-negative.

Map pixel convention: ``(u, v)`` = (column, row), pixel centres at integers, row 0 = north.
The centre of pixel (0, 0) lies at ``(corner_e + res/2, corner_n - res/2)`` where
``(corner_e, corner_n)`` is the north-west corner of the raster (GeoTIFF "PixelIsArea").

Pixels are either an array in memory or a :class:`~bevrender_ros.windowed_raster.WindowedRaster`
that reads only the tiles a crop needs, through a small LRU cache (memory independent of the
map's size, nothing decoded at start-up). Both go through :func:`crop_heading_up`, the one crop
function of the package (training labels and the registration search region alike).
:func:`matching_map` and :func:`decimated_map` derive the matcher's single-channel and coarse
copies with the same georeference.

Opening map files is :mod:`bevrender_ros.map_loading`
(:func:`~bevrender_ros.map_loading.load_map`), writing them :mod:`bevrender_ros.map_writers`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from bevrender_ros.derived_rasters import (block_all, block_mean, DecimatedRaster, DerivedRaster,
                                           erode_valid)
from bevrender_ros.errors import MapError
from bevrender_ros.geometry import SE2
from bevrender_ros.images import to_gray
from bevrender_ros.raster_headers import check_projected_crs
from bevrender_ros.windowed_raster import WindowedRaster

# MapError is re-exported: the documented import path of the error maps raise (errors.py).
__all__ = ['crop_heading_up', 'decimated_map', 'gaussian_radius_px', 'GeoMap', 'MapError',
           'matching_map']


@dataclass(frozen=True, eq=False)
class GeoMap:
    """A north-up georeferenced raster (RGB; the matcher's copy is single-channel).

    Attributes:
        image: ``(H, W, 3)`` uint8 RGB, row 0 = north: an array (never copied by this class)
            or a :class:`~bevrender_ros.windowed_raster.WindowedRaster` (array-like, read window
            by window).
        resolution: metres per pixel (square pixels).
        corner_utm: (easting, northing) of the raster's north-west corner, in ``crs``.
        crs: e.g. ``'EPSG:32617'`` (UTM 17N), or WKT.
        origin_utm: (easting, northing) of the ``map`` frame origin, in ``crs``.
        source: where the map came from (for messages).
        valid: ``(H, W)`` bool of an in-memory image, False where it holds no data; None = all
            valid (a windowed raster carries its own mask).
    """

    image: np.ndarray | WindowedRaster
    resolution: float
    corner_utm: tuple[float, float]
    crs: str
    origin_utm: tuple[float, float]
    source: str = '<memory>'
    valid: np.ndarray | None = None

    @staticmethod
    def create(image: np.ndarray | WindowedRaster, resolution: float,
               corner_utm: tuple[float, float], crs: str,
               origin_utm: tuple[float, float] | None = None, source: str = '<memory>',
               valid: np.ndarray | None = None) -> GeoMap:
        """Validate and build a map; ``origin_utm`` defaults to the south-west corner."""
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise MapError(f'{source}: expected an (H, W, 3) uint8 RGB image, got '
                           f'{image.dtype} {image.shape}')
        if valid is not None and (valid.shape != image.shape[:2] or valid.dtype != bool):
            raise MapError(f'{source}: valid must be an (H, W) bool mask, got {valid.dtype} '
                           f'{valid.shape}')
        if not (resolution > 0 and math.isfinite(resolution)):
            raise MapError(f'{source}: resolution must be a positive number, got {resolution}')
        check_projected_crs(crs, source)
        corner = (float(corner_utm[0]), float(corner_utm[1]))
        if origin_utm is None:
            origin_utm = (corner[0], corner[1] - image.shape[0] * resolution)
        return GeoMap(image, float(resolution), corner, crs,
                      (float(origin_utm[0]), float(origin_utm[1])), source, valid)

    # --- sizes ---------------------------------------------------------------------------------
    @property
    def height_px(self) -> int:
        """Raster rows."""
        return int(self.image.shape[0])

    @property
    def width_px(self) -> int:
        """Raster columns."""
        return int(self.image.shape[1])

    @property
    def windowed(self) -> bool:
        """Whether the pixels are read window by window (not held in memory)."""
        return isinstance(self.image, WindowedRaster)

    @property
    def bounds_map(self) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max) of the raster in the ``map`` frame (m)."""
        x0 = self.corner_utm[0] - self.origin_utm[0]
        y1 = self.corner_utm[1] - self.origin_utm[1]
        return (x0, y1 - self.height_px * self.resolution,
                x0 + self.width_px * self.resolution, y1)

    def read(self, v0: int, v1: int, u0: int, u1: int) -> tuple[np.ndarray, np.ndarray | None]:
        """Pixel rows ``v0:v1``, columns ``u0:u1`` (inside the raster) and their validity.

        Returns ``(pixels, valid)``: a view (in-memory image) or a new array (windowed), and
        an ``(h, w)`` bool mask or None when every pixel of the window is valid.
        """
        if isinstance(self.image, WindowedRaster):
            return self.image.read(v0, v1, u0, u1)
        valid = None if self.valid is None else self.valid[v0:v1, u0:u1]
        return self.image[v0:v1, u0:u1], (None if valid is None or valid.all() else valid)

    # --- transforms ----------------------------------------------------------------------------
    def map_to_pixel(self, xy: np.ndarray) -> np.ndarray:
        """``map`` (x, y) in metres, shape ``(..., 2)`` -> pixel (u, v), shape ``(..., 2)``."""
        xy = np.asarray(xy, dtype=float)
        u = (xy[..., 0] + self.origin_utm[0] - self.corner_utm[0]) / self.resolution - 0.5
        v = (self.corner_utm[1] - (xy[..., 1] + self.origin_utm[1])) / self.resolution - 0.5
        return np.stack([u, v], axis=-1)

    def pixel_to_map(self, uv: np.ndarray) -> np.ndarray:
        """Pixel (u, v), shape ``(..., 2)`` -> ``map`` (x, y) in metres."""
        uv = np.asarray(uv, dtype=float)
        x = self.corner_utm[0] + (uv[..., 0] + 0.5) * self.resolution - self.origin_utm[0]
        y = self.corner_utm[1] - (uv[..., 1] + 0.5) * self.resolution - self.origin_utm[1]
        return np.stack([x, y], axis=-1)

    def map_to_utm(self, xy: np.ndarray) -> np.ndarray:
        """``map`` (x, y) -> (easting, northing) in the map's CRS."""
        xy = np.asarray(xy, dtype=float)
        return xy + np.asarray(self.origin_utm)

    def contains(self, xy: np.ndarray, margin_m: float = 0.0) -> np.ndarray | bool:
        """Whether ``map`` points ``(..., 2)`` lie in the raster, ``margin_m`` from its edge."""
        x0, y0, x1, y1 = self.bounds_map
        xy = np.asarray(xy, dtype=float)
        return ((xy[..., 0] >= x0 + margin_m) & (xy[..., 0] <= x1 - margin_m)
                & (xy[..., 1] >= y0 + margin_m) & (xy[..., 1] <= y1 - margin_m))


def crop_heading_up(geo_map: GeoMap, pose: SE2, size_px: int, resolution: float,
                    centre_offset_m: tuple[float, float] = (0.0, 0.0),
                    interpolation: int = cv2.INTER_LINEAR) -> tuple[np.ndarray, np.ndarray]:
    """THE crop function: a heading-up square crop of the map around a pose.

    Used for training labels and for the registration search region alike.

    Output pixel ``(u, v)`` shows the map point at vehicle-frame offset
    ``forward = cy_off + ((size-1)/2 - v) * resolution``, ``left = cx_off + ((size-1)/2 - u) *
    resolution`` from ``pose`` (``T_map_base``): row 0 is farthest ahead, column 0 on the left,
    the pose at the centre (shifted by ``centre_offset_m = (forward, left)`` metres).

    Args:
        geo_map: the map; only the window under the crop is read (a view of an in-memory
            raster, the cached tiles of a windowed one).
        pose: vehicle pose in ``map`` (x, y in m, ROS yaw in rad).
        size_px: side of the output in pixels.
        resolution: output metres per pixel (may differ from the map's).
        centre_offset_m: (forward, left) of the crop centre relative to the pose (m).
        interpolation: an OpenCV interpolation flag (bilinear by default).

    Returns:
        ``image`` ``(size_px, size_px[, 3])`` uint8 and ``valid`` ``(size_px, size_px)`` bool,
        False where the crop reaches beyond the raster or onto its nodata/alpha-masked pixels
        (those pixels are black).

    Raises:
        MapError: when the crop centre lies outside the map.
    """
    if size_px <= 0 or not (resolution > 0):
        raise ValueError(f'crop size and resolution must be positive, got {size_px}, {resolution}')
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    centre = (size_px - 1) / 2.0
    fwd0, left0 = centre_offset_m
    centre_xy = pose.apply(np.array([fwd0, left0]))
    if not geo_map.contains(centre_xy):
        x0, y0, x1, y1 = geo_map.bounds_map
        raise MapError(f'{geo_map.source}: pose ({centre_xy[0]:.1f}, {centre_xy[1]:.1f}) m is '
                       f'outside the map, which covers x {x0:.1f}..{x1:.1f} m, '
                       f'y {y0:.1f}..{y1:.1f} m')
    # Output pixel (u, v) -> vehicle (fwd, left) -> map (x, y) -> map pixel (mu, mv); all affine.
    # fwd = fwd0 + (centre - v) r ; left = left0 + (centre - u) r
    # x = px + c fwd - s left ; y = py + s fwd + c left
    # mu = (x + oE - cE)/R - 0.5 ; mv = (cN - y - oN)/R - 0.5
    r_out, r_map = resolution, geo_map.resolution
    px, py = pose.x, pose.y
    # d(x, y)/du and d(x, y)/dv
    dx_du, dy_du = s * r_out, -c * r_out
    dx_dv, dy_dv = -c * r_out, -s * r_out
    x_00 = px + c * (fwd0 + centre * r_out) - s * (left0 + centre * r_out)
    y_00 = py + s * (fwd0 + centre * r_out) + c * (left0 + centre * r_out)
    off_u = (geo_map.origin_utm[0] - geo_map.corner_utm[0]) / r_map - 0.5
    off_v = (geo_map.corner_utm[1] - geo_map.origin_utm[1]) / r_map - 0.5
    a = np.array([[dx_du / r_map, dx_dv / r_map, x_00 / r_map + off_u],
                  [-dy_du / r_map, -dy_dv / r_map, -y_00 / r_map + off_v]])
    # Read only the bounding window of the crop from the (possibly huge) raster: a view.
    corners = np.array([[0, 0, 1], [size_px - 1, 0, 1], [0, size_px - 1, 1],
                        [size_px - 1, size_px - 1, 1]], dtype=float) @ a.T
    h, w = geo_map.height_px, geo_map.width_px
    u0 = int(max(0, math.floor(corners[:, 0].min()) - 1))
    v0 = int(max(0, math.floor(corners[:, 1].min()) - 1))
    u1 = int(min(w, math.ceil(corners[:, 0].max()) + 2))
    v1 = int(min(h, math.ceil(corners[:, 1].max()) + 2))
    window, window_valid = geo_map.read(v0, v1, u0, u1)
    a_win = a.copy()
    a_win[0, 2] -= u0
    a_win[1, 2] -= v0
    warp: dict[str, Any] = {'flags': interpolation | cv2.WARP_INVERSE_MAP,
                            'borderMode': cv2.BORDER_CONSTANT}
    image = cv2.warpAffine(window, a_win, (size_px, size_px), borderValue=(0, 0, 0), **warp)
    # Valid where the source point lies inside the raster (analytic, no mask raster needed).
    # The crop is a convex quadrilateral in the raster: all four corners inside = all inside.
    if ((corners[:, 0] >= 0) & (corners[:, 0] <= w - 1) & (corners[:, 1] >= 0)
            & (corners[:, 1] <= h - 1)).all():
        valid = np.ones((size_px, size_px), bool)
    else:
        grid = np.arange(size_px, dtype=np.float32)
        src_u = a[0, 0] * grid[None, :] + a[0, 1] * grid[:, None] + np.float32(a[0, 2])
        src_v = a[1, 0] * grid[None, :] + a[1, 1] * grid[:, None] + np.float32(a[1, 2])
        valid = (src_u >= 0) & (src_u <= w - 1) & (src_v >= 0) & (src_v <= h - 1)
    if window_valid is not None:
        # Nodata/alpha: an output pixel is valid only when every source pixel it interpolates
        # is (the warped 0/255 mask stays 255 only then); it is black like off-map pixels.
        flag = cv2.INTER_NEAREST if interpolation == cv2.INTER_NEAREST else cv2.INTER_LINEAR
        data = cv2.warpAffine(window_valid.astype(np.uint8) * np.uint8(255), a_win,
                              (size_px, size_px), flags=flag | cv2.WARP_INVERSE_MAP,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        valid &= data == 255
    if not valid.all():
        image[~valid] = 0  # beyond the raster too, not a blend with the border
    return image, valid


# --- the matcher's single-channel map ---------------------------------------------------------
def gaussian_radius_px(sigma_px: float) -> int:
    """Half-width of the kernel ``cv2.GaussianBlur(float32, (0, 0), sigma)`` uses (px)."""
    return (int(round(sigma_px * 4 * 2 + 1)) | 1) // 2 if sigma_px > 0 else 0


def matching_map(geo_map: GeoMap, weights: tuple[float, float, float],
                 blur_m: float = 0.0, chromaticity: bool = False) -> GeoMap:
    """The single-channel map the matcher correlates against, with the same georeference.

    Gray = RGB weighted by ``weights`` (:func:`~bevrender_ros.images.to_gray`, as a
    chromaticity if ``chromaticity``), Gaussian
    low-passed with standard deviation ``blur_m`` metres when > 0, rounded to uint8. An
    in-memory map is converted at once; a windowed one tile by tile as crops need it, with a
    halo as wide as the blur kernel, so the pixels are identical either way. Pixels within the
    kernel's reach of a nodata hole are invalid too (the blur mixed the hole into them).
    """
    sigma_px = blur_m / geo_map.resolution if blur_m > 0 else 0.0

    def convert(rgb: np.ndarray) -> np.ndarray:
        gray = to_gray(rgb, weights, chromaticity)
        if sigma_px > 0:
            gray = cv2.GaussianBlur(gray, (0, 0), sigma_px)
        return np.clip(np.rint(gray), 0, 255).astype(np.uint8)

    radius = gaussian_radius_px(sigma_px)
    source = geo_map.source + ' (gray)'
    if isinstance(geo_map.image, WindowedRaster):
        image: np.ndarray | WindowedRaster = DerivedRaster(geo_map.image, convert, 0, radius,
                                                           radius, name=source)
        valid = None
    else:
        image = convert(geo_map.image)
        valid = None if geo_map.valid is None else erode_valid(geo_map.valid, radius)
    return GeoMap(image, geo_map.resolution, geo_map.corner_utm, geo_map.crs,
                  geo_map.origin_utm, source, valid)


def decimated_map(geo_map: GeoMap, factor: int) -> GeoMap:
    """``geo_map`` at ``factor`` times coarser pixels (block means; a block is valid only when
    all of it is), same north-west corner, frame and source: what a wide search matches on
    (:meth:`bevrender_ros.registration.MapMatcher.widened`). A windowed map stays windowed
    (:class:`~bevrender_ros.derived_rasters.DecimatedRaster`); ``factor`` 1 returns ``geo_map``."""
    if factor == 1:
        return geo_map
    source = f'{geo_map.source} (1/{factor})'
    if isinstance(geo_map.image, WindowedRaster):
        image: np.ndarray | WindowedRaster = DecimatedRaster(geo_map.image, factor,
                                                             name=source)
        valid = None
    else:
        if min(geo_map.height_px, geo_map.width_px) < factor:
            raise MapError(f'{geo_map.source}: too small to decimate by {factor}')
        image = block_mean(geo_map.image, factor)
        valid = None if geo_map.valid is None else block_all(geo_map.valid, factor)
    return GeoMap(image, geo_map.resolution * factor, geo_map.corner_utm, geo_map.crs,
                  geo_map.origin_utm, source, valid)
