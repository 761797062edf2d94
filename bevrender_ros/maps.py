"""Georeferenced aerial maps: loading, saving, pixel <-> map transforms and THE crop function.

A :class:`GeoMap` is a north-up RGB orthophoto in a projected, metric CRS (e.g. UTM). The
``map`` frame of the package is a local ENU frame whose origin is ``origin_utm`` (easting,
northing) in that CRS; by default the south-west corner of the raster, so map coordinates of
the raster are non-negative.

Map pixel convention: ``(u, v)`` = (column, row), pixel centres at integers, row 0 = north.
The centre of pixel (0, 0) lies at ``(corner_e + res/2, corner_n - res/2)`` where
``(corner_e, corner_n)`` is the north-west corner of the raster (GeoTIFF "PixelIsArea").

Supported files:

* GeoTIFF (``.tif``/``.tiff``) with ModelPixelScale + ModelTiepoint (or an axis-aligned
  ModelTransformation) and a projected EPSG code in the GeoKeyDirectory.
* PNG/JPG + YAML sidecar (``map.yaml``)::

      image: ortho.png          # relative to the YAML file
      resolution: 0.229         # m/px
      corner_utm: [589000.0, 4477000.0]   # easting, northing of the NORTH-WEST corner
      crs: EPSG:32617
      origin_utm: [589000.0, 4476300.0]   # optional; default: south-west corner
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from bevrender_ros.errors import MapError
from bevrender_ros.geometry import SE2

#: Default refusal limit for map rasters, checked before any pixel is decoded (20k x 20k RGB).
DEFAULT_MAX_PIXELS = 400_000_000

# GeoTIFF tag and key numbers (GeoTIFF 1.1 specification).
_TAG_PIXEL_SCALE = 33550
_TAG_TIEPOINT = 33922
_TAG_TRANSFORMATION = 34264
_TAG_GEOKEYS = 34735
_KEY_MODEL_TYPE = 1024
_KEY_RASTER_TYPE = 1025
_KEY_PROJECTED_CRS = 3072
_MODEL_TYPE_PROJECTED = 1
_RASTER_PIXEL_IS_AREA = 1
_RASTER_PIXEL_IS_POINT = 2


@dataclass(frozen=True, eq=False)
class GeoMap:
    """A north-up georeferenced RGB raster.

    Attributes:
        image: ``(H, W, 3)`` uint8 RGB, row 0 = north. Never copied by this class.
        resolution: metres per pixel (square pixels).
        corner_utm: (easting, northing) of the raster's north-west corner, in ``crs``.
        crs: e.g. ``'EPSG:32617'`` (UTM 17N).
        origin_utm: (easting, northing) of the ``map`` frame origin, in ``crs``.
        source: where the map came from (for messages).
    """

    image: np.ndarray
    resolution: float
    corner_utm: tuple[float, float]
    crs: str
    origin_utm: tuple[float, float]
    source: str = '<memory>'

    @staticmethod
    def create(image: np.ndarray, resolution: float, corner_utm: tuple[float, float], crs: str,
               origin_utm: tuple[float, float] | None = None, source: str = '<memory>'
               ) -> GeoMap:
        """Validate and build a map; ``origin_utm`` defaults to the south-west corner."""
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise MapError(f'{source}: expected an (H, W, 3) uint8 RGB image, got '
                           f'{image.dtype} {image.shape}')
        if not (resolution > 0 and math.isfinite(resolution)):
            raise MapError(f'{source}: resolution must be a positive number, got {resolution}')
        _check_crs(crs, source)
        corner = (float(corner_utm[0]), float(corner_utm[1]))
        if origin_utm is None:
            origin_utm = (corner[0], corner[1] - image.shape[0] * resolution)
        return GeoMap(image, float(resolution), corner, crs,
                      (float(origin_utm[0]), float(origin_utm[1])), source)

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
    def bounds_map(self) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max) of the raster in the ``map`` frame (m)."""
        x0 = self.corner_utm[0] - self.origin_utm[0]
        y1 = self.corner_utm[1] - self.origin_utm[1]
        return (x0, y1 - self.height_px * self.resolution,
                x0 + self.width_px * self.resolution, y1)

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
        geo_map: the map; only the needed window is read (no copy of the raster).
        pose: vehicle pose in ``map`` (x, y in m, ROS yaw in rad).
        size_px: side of the output in pixels.
        resolution: output metres per pixel (may differ from the map's).
        centre_offset_m: (forward, left) of the crop centre relative to the pose (m).
        interpolation: an OpenCV interpolation flag (bilinear by default).

    Returns:
        ``image`` ``(size_px, size_px, 3)`` uint8 and ``valid`` ``(size_px, size_px)`` bool, False
        where the crop reaches beyond the raster (those pixels are black).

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
    window = geo_map.image[v0:v1, u0:u1]
    a_win = a.copy()
    a_win[0, 2] -= u0
    a_win[1, 2] -= v0
    image = cv2.warpAffine(window, a_win, (size_px, size_px),
                           flags=interpolation | cv2.WARP_INVERSE_MAP,
                           borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0))
    # Valid where the source point lies inside the raster (analytic, no mask raster needed).
    # The crop is a convex quadrilateral in the raster: all four corners inside = all inside.
    if ((corners[:, 0] >= 0) & (corners[:, 0] <= w - 1) & (corners[:, 1] >= 0)
            & (corners[:, 1] <= h - 1)).all():
        return image, np.ones((size_px, size_px), bool)
    grid = np.arange(size_px, dtype=np.float32)
    src_u = a[0, 0] * grid[None, :] + a[0, 1] * grid[:, None] + np.float32(a[0, 2])
    src_v = a[1, 0] * grid[None, :] + a[1, 1] * grid[:, None] + np.float32(a[1, 2])
    valid = (src_u >= 0) & (src_u <= w - 1) & (src_v >= 0) & (src_v <= h - 1)
    return image, valid


# --- loading -----------------------------------------------------------------------------------
def load_map(path: str | Path, *, origin_utm: tuple[float, float] | None = None,
             max_pixels: int = DEFAULT_MAX_PIXELS) -> GeoMap:
    """Load a GeoTIFF or a PNG/JPG + YAML map.

    Args:
        path: ``*.tif``/``*.tiff`` GeoTIFF, or the ``*.yaml`` sidecar of a PNG/JPG.
        origin_utm: override the ``map`` frame origin (easting, northing).
        max_pixels: refuse rasters with more pixels than this, before decoding them.

    Raises:
        MapError: naming the file and the problem.
    """
    path = Path(path)
    if not path.is_file():
        raise MapError(f'{path}: map file does not exist')
    suffix = path.suffix.lower()
    if suffix in ('.tif', '.tiff'):
        return _load_geotiff(path, origin_utm, max_pixels)
    if suffix in ('.yaml', '.yml'):
        return _load_image_yaml(path, origin_utm, max_pixels)
    raise MapError(f'{path}: unsupported map format {suffix!r}; expected a GeoTIFF (.tif) or '
                   'the .yaml sidecar of a PNG/JPG')


def _check_crs(crs: str, source: str) -> None:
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


def _load_geotiff(path: Path, origin_utm: tuple[float, float] | None,
                  max_pixels: int) -> GeoMap:
    import tifffile
    try:
        with tifffile.TiffFile(path) as tif:
            page = tif.pages.first
            shape = page.shape
            tags = {tag.code: tag.value for tag in page.tags.values()}
            n_pixels = int(np.prod(shape[:2]))
            if n_pixels > max_pixels:
                raise MapError(f'{path}: {shape[1]} x {shape[0]} px exceeds the limit of '
                               f'{max_pixels} pixels (raise max_pixels if intended)')
            image = page.asarray()
    except MapError:
        raise
    except Exception as exc:  # tifffile raises TiffFileError, ValueError, struct errors...
        raise MapError(f'{path}: not a readable TIFF ({type(exc).__name__}: {exc})') from None
    image = _to_rgb8(image, path)
    try:
        crs = _geotiff_crs(tags, path)
        if _TAG_TRANSFORMATION in tags:
            m = np.asarray(tags[_TAG_TRANSFORMATION], dtype=float).reshape(4, 4)
            if abs(m[0, 1]) > 1e-9 or abs(m[1, 0]) > 1e-9:
                raise MapError(f'{path}: rotated or sheared geotransform is not supported; '
                               'warp the map north-up first (e.g. gdalwarp)')
            scale_x, scale_y, corner = m[0, 0], -m[1, 1], (m[0, 3], m[1, 3])
        elif _TAG_PIXEL_SCALE in tags and _TAG_TIEPOINT in tags:
            scale = np.asarray(tags[_TAG_PIXEL_SCALE], dtype=float)
            tie = np.asarray(tags[_TAG_TIEPOINT], dtype=float)
            if tie.size < 6:
                raise MapError(f'{path}: ModelTiepointTag has {tie.size} values, expected 6')
            scale_x, scale_y = scale[0], scale[1]
            corner = (tie[3] - tie[0] * scale_x, tie[4] + tie[1] * scale_y)
        else:
            raise MapError(f'{path}: no georeference (ModelPixelScale/ModelTiepoint or '
                           'ModelTransformation tags); is this a GeoTIFF?')
        if scale_x <= 0 or not math.isclose(scale_x, scale_y, rel_tol=1e-6):
            raise MapError(f'{path}: pixels must be square and north-up, got scale '
                           f'({scale_x}, {scale_y})')
        keys = _geokeys(tags)
        if keys.get(_KEY_RASTER_TYPE) == _RASTER_PIXEL_IS_POINT:
            corner = (corner[0] - scale_x / 2.0, corner[1] + scale_x / 2.0)
    except MapError:
        raise
    except (TypeError, ValueError, IndexError, KeyError) as exc:
        # Tags of the wrong length or type (a corrupt or hand-made file): one clear error.
        raise MapError(f'{path}: malformed GeoTIFF georeference tags ({type(exc).__name__}: '
                       f'{exc})') from None
    return GeoMap.create(image, float(scale_x), corner, crs, origin_utm, str(path))


def _geokeys(tags: dict[int, Any]) -> dict[int, int]:
    raw = tags.get(_TAG_GEOKEYS)
    if raw is None:
        return {}
    raw = [int(v) for v in raw]
    keys: dict[int, int] = {}
    for i in range(raw[3]):
        key, location, _count, value = raw[4 + 4 * i: 8 + 4 * i]
        if location == 0:  # value stored inline
            keys[key] = value
    return keys


def _geotiff_crs(tags: dict[int, Any], path: Path) -> str:
    keys = _geokeys(tags)
    if not keys:
        raise MapError(f'{path}: no GeoKeyDirectory; cannot tell the CRS')
    model = keys.get(_KEY_MODEL_TYPE)
    if model != _MODEL_TYPE_PROJECTED:
        raise MapError(f'{path}: GeoTIFF model type {model} is not projected; a metric CRS '
                       'such as UTM is required')
    epsg = keys.get(_KEY_PROJECTED_CRS)
    if epsg is None or epsg == 32767:
        raise MapError(f'{path}: user-defined projection is not supported; use an EPSG code')
    return f'EPSG:{epsg}'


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
                       'pixels (raise max_pixels if intended)')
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


def _to_rgb8(image: np.ndarray, path: Path) -> np.ndarray:
    if image.dtype != np.uint8:
        raise MapError(f'{path}: expected 8-bit samples, got {image.dtype}')
    if image.ndim == 2:
        return np.repeat(image[:, :, None], 3, axis=2)
    if image.ndim == 3 and image.shape[2] in (3, 4):
        return image[:, :, :3] if image.shape[2] == 4 else image
    raise MapError(f'{path}: expected an RGB raster, got shape {image.shape}')


# --- saving ------------------------------------------------------------------------------------
def save_geotiff(path: str | Path, geo_map: GeoMap) -> None:
    """Write the map as a tiled, deflate-compressed GeoTIFF (GDAL and :func:`load_map` read it)."""
    import tifffile
    epsg = int(geo_map.crs.split(':')[1])
    scale = (geo_map.resolution, geo_map.resolution, 0.0)
    tie = (0.0, 0.0, 0.0, geo_map.corner_utm[0], geo_map.corner_utm[1], 0.0)
    geokeys = (1, 1, 0, 3,
               _KEY_MODEL_TYPE, 0, 1, _MODEL_TYPE_PROJECTED,
               _KEY_RASTER_TYPE, 0, 1, _RASTER_PIXEL_IS_AREA,
               _KEY_PROJECTED_CRS, 0, 1, epsg)
    tifffile.imwrite(
        path, geo_map.image, photometric='rgb', tile=(256, 256), compression='zlib',
        extratags=[(_TAG_PIXEL_SCALE, 'd', 3, scale, True),
                   (_TAG_TIEPOINT, 'd', 6, tie, True),
                   (_TAG_GEOKEYS, 'H', len(geokeys), geokeys, True)])


def save_image_yaml(yaml_path: str | Path, geo_map: GeoMap, image_name: str = 'map.png') -> None:
    """Write the map as PNG (or JPG by extension) + YAML sidecar."""
    yaml_path = Path(yaml_path)
    cv2.imwrite(str(yaml_path.parent / image_name), cv2.cvtColor(geo_map.image, cv2.COLOR_RGB2BGR))
    yaml_path.write_text(yaml.safe_dump({
        'image': image_name, 'resolution': geo_map.resolution,
        'corner_utm': list(geo_map.corner_utm), 'crs': geo_map.crs,
        'origin_utm': list(geo_map.origin_utm)}, sort_keys=False))
