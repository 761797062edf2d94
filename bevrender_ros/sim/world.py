"""The ground of a synthetic off-road world: the terrain heightfield and the land cover.

Everything lives in the ``map`` frame (x east, y north, z up, metres) of the generated
:class:`~bevrender_ros.maps.GeoMap`, whose origin is the raster's south-west corner. Rasters of
this module share the aerial map's pixel grid (``(H, W)``, row 0 north, pixel centres at
integers) unless they say otherwise; the terrain heightfield has its own, coarser grid with the
same corner. Colours are RGB reflectances 0..1.

The generation is split so that the driven path can be planned on the terrain before the objects
are placed (no tree stands on the path): :func:`generate_ground` (here), then
:func:`~bevrender_ros.sim.objects.place_objects`, then
:func:`~bevrender_ros.sim.aerial.render_aerial`. A world on a user orthophoto takes its ground
from :func:`~bevrender_ros.sim.image_world.ground_from_image` instead.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import cv2
import numpy as np

from bevrender_ros.maps import GeoMap
from bevrender_ros.point_sampling import remap_points
from bevrender_ros.sim.noise import fbm
from bevrender_ros.sim.presets import WorldParams

#: Ground height of the map's z = 0 above the WGS84 ellipsoid (m); Pittsburgh is ~300 m.
BASE_ALTITUDE_M = 300.0


@dataclass
class Terrain:
    """A smooth heightfield over the map.

    Attributes:
        height: ``(Hh, Wh)`` float32 terrain height in ``map`` z (m).
        resolution: metres per heightfield pixel.
        x0, y1: ``map`` coordinates of the grid's north-west corner (m).
        water_level: z of the flat water surface (m); ``-inf`` when there is no water.
    """

    height: np.ndarray
    resolution: float
    x0: float
    y1: float
    water_level: float

    def __post_init__(self) -> None:
        gy, gx = np.gradient(self.height.astype(np.float64), self.resolution)
        # Row index grows southwards, so d/dy (north) is minus the row derivative.
        self.hgrad = np.ascontiguousarray(
            np.stack([self.height, gx, -gy], axis=-1).astype(np.float32))

    def to_pixel(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``map`` (x, y) arrays -> heightfield pixel (u, v) float32 arrays."""
        u = (np.asarray(x, np.float32) - np.float32(self.x0)) / np.float32(self.resolution) - 0.5
        v = (np.float32(self.y1) - np.asarray(y, np.float32)) / np.float32(self.resolution) - 0.5
        return u.astype(np.float32), v.astype(np.float32)

    def sample(self, x: np.ndarray, y: np.ndarray, with_gradient: bool = False) -> np.ndarray:
        """Bilinear height (m) at ``map`` points; ``(..., 3)`` (h, dh/dx, dh/dy) if asked."""
        x = np.asarray(x, np.float32)
        shape = x.shape
        u, v = self.to_pixel(x.reshape(-1), np.asarray(y, np.float32).reshape(-1))
        out = remap_points(self.hgrad if with_gradient else self.height, u, v)
        return out.reshape(shape + ((3,) if with_gradient else ()))

    def height_at(self, x: float, y: float) -> float:
        """Height (m) at one ``map`` point."""
        return float(self.sample(np.array([x]), np.array([y]))[0])


@dataclass
class Ground:
    """The ground layers of a world before objects are placed.

    Attributes:
        geo_map: georeference (its image is left blank until :func:`render_aerial`
            paints it).
        albedo: ``(H, W, 3)`` float32 ground reflectance RGB 0..1, no shading, shadows, objects.
        vegetation: ``(H, W)`` float32 0..1, how much of a pixel is live vegetation (grass,
            scrub): where a season shift acts.
        open_ground: ``(H, W)`` float32 0..1, where objects may stand (0 on water and tracks).
        forest: ``(H, W)`` float32 0..1 forest density; ``scrub`` the same for bushes.
        terrain: the heightfield.
    """

    geo_map: GeoMap
    albedo: np.ndarray
    vegetation: np.ndarray
    open_ground: np.ndarray
    forest: np.ndarray
    scrub: np.ndarray
    terrain: Terrain


def _smoothstep(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    t = np.clip((x - lo) / (hi - lo), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _blend(base: np.ndarray, colour: np.ndarray, weight: np.ndarray) -> None:
    """In place: ``base = base * (1 - w) + colour * w`` for (H, W, 3) colour arrays."""
    w = weight[..., None]
    base *= 1.0 - w
    base += colour * w


def _palette(weights: list[np.ndarray], colours: list[tuple[float, float, float]]
             ) -> np.ndarray:
    """Normalised mix of colours, ``(H, W, 3)`` float32."""
    total = np.zeros(weights[0].shape, np.float32)
    out = np.zeros(weights[0].shape + (3,), np.float32)
    for w, c in zip(weights, colours):
        total += w
        out += w[..., None] * np.asarray(c, np.float32)
    out /= np.maximum(total, 1e-6)[..., None]
    return out


def make_terrain(params: WorldParams, rng: np.random.Generator, x0: float, y1: float,
                 size_px: tuple[int, int]) -> Terrain:
    """A smooth heightfield: a few octaves from ~250 m to ~15 m, ponds in the lowest places."""
    hres = params.height_resolution
    shape = size_px
    if params.relief_m <= 0:
        return Terrain(np.zeros(shape, np.float32), hres, x0, y1, -math.inf)
    h = fbm(rng, shape, 250.0 / hres, octaves=5, gain=0.45)
    h = (h - h.min()) / max(1e-6, float(h.max() - h.min())) * params.relief_m
    level = -math.inf
    if params.water_fraction > 0:
        level = float(np.quantile(h, params.water_fraction))
        h = np.maximum(h, level)
    h -= np.float32(level if math.isfinite(level) else h.mean())
    level = 0.0 if math.isfinite(level) else -math.inf
    return Terrain(h.astype(np.float32), hres, x0, y1, level)


def _smooth_curve(rng: np.random.Generator, start: np.ndarray, heading: float, length: float,
                  step: float, curvature_sigma: float) -> np.ndarray:
    """A smooth random curve from ``start``: ``(M, 2)`` points ``step`` metres apart."""
    n = max(2, int(length / step))
    # Curvature is low-pass filtered white noise: smooth bends of ~30-100 m.
    raw = rng.standard_normal(n + 64)
    kernel = np.exp(-0.5 * (np.arange(-32, 33) / 10.0) ** 2)
    kappa = np.convolve(raw, kernel / np.sqrt((kernel ** 2).sum()), mode='same')[32:32 + n]
    yaw = heading + np.cumsum(kappa * curvature_sigma * step)
    pts = start + np.cumsum(np.stack([np.cos(yaw), np.sin(yaw)], axis=1) * step, axis=0)
    return np.vstack([start[None], pts])


def _offset_curve(pts: np.ndarray, offset: float) -> np.ndarray:
    """Shift a polyline ``(M, 2)`` sideways by ``offset`` metres (positive: to the left)."""
    d = np.gradient(pts, axis=0)
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
    return pts + offset * np.stack([-d[:, 1], d[:, 0]], axis=1)


def _draw_polyline(mask: np.ndarray, geo_map: GeoMap, pts: np.ndarray, width_m: float,
                   value: int = 255) -> None:
    """Anti-aliased thick polyline of ``map`` points onto a uint8 raster (sub-pixel accurate)."""
    uv = geo_map.map_to_pixel(pts)
    shift = 3
    poly = np.round((uv + 0.5) * (1 << shift) - 0.5).astype(np.int32).reshape(-1, 1, 2)
    thick = max(1, int(round(width_m / geo_map.resolution)))
    cv2.polylines(mask, [poly], False, value, thickness=thick, lineType=cv2.LINE_AA, shift=shift)


def generate_ground(params: WorldParams, rng: np.random.Generator) -> Ground:
    """Terrain and land cover (grass, scrub, soil, dirt tracks, water) of a new world."""
    res = params.resolution
    n = int(round(params.size_m / res))
    shape = (n, n)
    # Georeference of the n x n raster; its image is replaced by render_aerial.
    geo_map = GeoMap.create(np.zeros((n, n, 3), np.uint8), res, params.corner_utm, params.crs)
    x0, _, _, y1 = geo_map.bounds_map
    hn = int(math.ceil(n * res / params.height_resolution))
    terrain = make_terrain(params, rng, x0, y1, (hn, hn))
    # Terrain at map resolution: water, shore and slope-dependent cover follow it.
    h_full = cv2.resize(terrain.height, (n, n), interpolation=cv2.INTER_LINEAR)
    px_m = 1.0 / res  # pixels per metre
    # --- grass: several tones at several scales, plus fine clumpy texture ------------------
    g1 = fbm(rng, shape, 60 * px_m, octaves=4)
    g2 = fbm(rng, shape, 12 * px_m, octaves=4)
    fine = fbm(rng, shape, 3 * px_m, octaves=4, gain=0.7)
    grain = fbm(rng, shape, 0.8 * px_m, octaves=2, gain=0.6, smallest_cell_px=1.0)
    albedo = _palette(
        [_smoothstep(g1, -1.2, 0.6), _smoothstep(-g1, -0.5, 1.0), _smoothstep(g2, 0.3, 1.5),
         0.5 * _smoothstep(g1 + 0.5 * g2, 0.8, 2.0)],
        [(0.36, 0.42, 0.20), (0.30, 0.37, 0.17), (0.45, 0.47, 0.25), (0.56, 0.52, 0.34)])
    albedo *= (1.0 + 0.07 * fine + 0.05 * grain)[..., None]
    vegetation = np.ones(shape, np.float32)
    # --- scrub: darker, clumpy -------------------------------------------------------------
    s_field = fbm(rng, shape, 70 * px_m, octaves=4)
    s_thr = float(np.quantile(s_field, 1.0 - params.scrub_fraction)) if params.scrub_fraction > 0 \
        else 1e9
    scrub = _smoothstep(s_field, s_thr - 0.3, s_thr + 0.3)
    clumps = _smoothstep(fine + 0.6 * grain, 0.0, 1.2)
    scrub_col = np.asarray((0.29, 0.32, 0.17), np.float32) * (0.8 + 0.3 * clumps)[..., None]
    _blend(albedo, scrub_col, 0.85 * scrub)
    # --- bare soil patches, more on slopes and ridges --------------------------------------
    slope = np.hypot(*np.gradient(h_full, res)).astype(np.float32)
    b_field = fbm(rng, shape, 25 * px_m, octaves=5) + 4.0 * slope
    b_thr = float(np.quantile(b_field, 0.93))
    soil = _smoothstep(b_field + 0.3 * fine, b_thr - 0.15, b_thr + 0.35)
    soil_col = _palette([_smoothstep(g2, -1, 1), _smoothstep(-g2, -1, 1)],
                        [(0.52, 0.44, 0.33), (0.43, 0.36, 0.27)])
    soil_col *= (1.0 + 0.08 * fine + 0.06 * grain)[..., None]
    _blend(albedo, soil_col, soil)
    vegetation *= 1.0 - soil
    # --- dirt tracks: smooth curves a few metres wide, with wheel ruts ---------------------
    track = np.zeros(shape, np.uint8)
    ruts = np.zeros(shape, np.uint8)
    size = n * res
    for _ in range(params.n_tracks):
        start = rng.uniform(0.1 * size, 0.9 * size, 2) + np.array([x0, y1 - size])
        heading = rng.uniform(-math.pi, math.pi)
        width = rng.uniform(*params.track_width_m)
        for direction in (0.0, math.pi):  # grow both ways from an interior point
            pts = _smooth_curve(rng, start, heading + direction, rng.uniform(250, 700), 2.0,
                                0.012)
            _draw_polyline(track, geo_map, pts, width)
            for side in (-1.0, 1.0):
                _draw_polyline(ruts, geo_map, _offset_curve(pts, side * 0.3 * width), 0.45)
    track_w = cv2.GaussianBlur(track, (0, 0), 1.2).astype(np.float32) / 255.0
    rut_w = cv2.GaussianBlur(ruts, (0, 0), 0.8).astype(np.float32) / 255.0 * track_w
    track_col = np.asarray((0.60, 0.53, 0.42), np.float32) * (1.0 + 0.06 * grain
                                                              + 0.05 * fine)[..., None]
    # The median between the ruts keeps some grass.
    _blend(albedo, track_col, track_w * (0.9 - 0.25 * _smoothstep(g2 + fine, 0.5, 2.0)))
    _blend(albedo, np.asarray((0.44, 0.38, 0.29), np.float32)[None, None] * np.ones_like(albedo),
           0.8 * rut_w)
    vegetation *= 1.0 - track_w
    # --- water in the low places, with a muddy shore ---------------------------------------
    water = np.zeros(shape, np.float32)
    if math.isfinite(terrain.water_level):
        depth = terrain.water_level + 0.05 - h_full
        water = _smoothstep(depth + 0.02 * fine, 0.0, 0.04)
        shore = _smoothstep(depth + 0.05 * fine, -0.35, 0.0) * (1.0 - water)
        _blend(albedo, np.asarray((0.36, 0.32, 0.25), np.float32) * np.ones_like(albedo),
               0.8 * shore)
        water_col = np.asarray((0.15, 0.19, 0.18), np.float32) * (1.0 + 0.06 * g2)[..., None]
        _blend(albedo, water_col, water)
        vegetation *= 1.0 - np.maximum(water, shore)
    np.clip(albedo, 0.0, 1.0, out=albedo)
    f_field = fbm(rng, shape, 90 * px_m, octaves=4)
    f_thr = float(np.quantile(f_field, 1.0 - params.forest_fraction)) \
        if params.forest_fraction > 0 else 1e9
    forest = _smoothstep(f_field, f_thr - 0.1, f_thr + 0.25)
    open_ground = np.clip(1.0 - np.maximum(track_w * 1.5, water * 2.0), 0.0, 1.0)
    return Ground(geo_map, albedo, vegetation, open_ground, forest, scrub, terrain)
