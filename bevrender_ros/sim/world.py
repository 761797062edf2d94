"""The synthetic off-road world: terrain, land cover, 3D objects and the aerial map of it.

Everything lives in the ``map`` frame (x east, y north, z up, metres) of the generated
:class:`~bevrender_ros.maps.GeoMap`, whose origin is the raster's south-west corner. Rasters of
this module share the aerial map's pixel grid (``(H, W)``, row 0 north, pixel centres at
integers) unless they say otherwise; the terrain heightfield has its own, coarser grid with the
same corner.

The generation is split so that the driven path can be planned on the terrain before the objects
are placed (no tree stands on the path): :func:`generate_ground`, then :func:`place_objects`,
then :func:`render_aerial`.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import cv2
import numpy as np

from bevrender_ros.maps import GeoMap
from bevrender_ros.sim.canopy import CanopyMasks, Vegetation
from bevrender_ros.sim.noise import fbm, remap_points
from bevrender_ros.sim.presets import WorldParams

# Object primitive kinds (axis-aligned ellipsoids in the map frame).
TRUNK, CROWN, BUSH, ROCK = 0, 1, 2, 3
KIND_NAMES = ('trunk', 'crown', 'bush', 'rock')


def sun_vector(yaw_deg: float, elevation_deg: float) -> np.ndarray:
    """Unit vector towards the sun in ``map``; ``yaw_deg`` is a ROS yaw (CCW from east)."""
    yaw, el = math.radians(yaw_deg), math.radians(elevation_deg)
    return np.array([math.cos(el) * math.cos(yaw), math.cos(el) * math.sin(yaw), math.sin(el)])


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
class Objects:
    """3D objects as axis-aligned ellipsoids (``N`` primitives; a tree is a trunk and a crown).

    Attributes:
        kind: ``(N,)`` int8, one of TRUNK, CROWN, BUSH, ROCK.
        centre: ``(N, 3)`` float32 ellipsoid centres in ``map`` (m).
        axes: ``(N, 3)`` float32 semi-axes along map x, y, z (m).
        colour: ``(N, 3)`` float32 base RGB reflectance in 0..1.
        ground_z: ``(N,)`` float32 terrain height under the centre (m).
    """

    kind: np.ndarray
    centre: np.ndarray
    axes: np.ndarray
    colour: np.ndarray
    ground_z: np.ndarray

    @staticmethod
    def empty() -> Objects:
        """No objects."""
        return Objects(np.zeros(0, np.int8), np.zeros((0, 3), np.float32),
                       np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32),
                       np.zeros(0, np.float32))

    def __len__(self) -> int:
        return int(self.kind.shape[0])

    def counts(self) -> dict[str, int]:
        """Number of primitives per kind name (trees = crowns)."""
        return {KIND_NAMES[k]: int(np.count_nonzero(self.kind == k)) for k in range(4)}


@dataclass
class Ground:
    """The ground layers of a world before objects are placed.

    Attributes:
        geo_map: georeference (its image is a placeholder until :func:`render_aerial`).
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


# --- objects -----------------------------------------------------------------------------------
def _sample_points(rng: np.random.Generator, ground: Ground, density: np.ndarray,
                   spacing_m: float) -> np.ndarray:
    """Random points with local density ``density / spacing_m**2`` (``density`` 0..1 raster)."""
    if spacing_m <= 0:
        return np.zeros((0, 2))
    x0, y0, x1, y1 = ground.geo_map.bounds_map
    n_cand = rng.poisson((x1 - x0) * (y1 - y0) / spacing_m ** 2)
    xy = np.stack([rng.uniform(x0, x1, n_cand), rng.uniform(y0, y1, n_cand)], axis=1)
    uv = np.round(ground.geo_map.map_to_pixel(xy)).astype(int)
    n = density.shape[0]
    uv = np.clip(uv, 0, n - 1)
    keep = rng.random(n_cand) < density[uv[:, 1], uv[:, 0]]
    return xy[keep]


def _far_from_path(xy: np.ndarray, path_xy: np.ndarray | None, clearance: np.ndarray
                   ) -> np.ndarray:
    """Bool mask: points whose distance to every path point exceeds their ``clearance``."""
    if path_xy is None or len(path_xy) == 0 or len(xy) == 0:
        return np.ones(len(xy), bool)
    from scipy.spatial import cKDTree
    dist, _ = cKDTree(path_xy).query(xy)
    return dist > clearance


def place_objects(ground: Ground, params: WorldParams, rng: np.random.Generator,
                  path_xy: np.ndarray | None = None) -> Objects:
    """Trees (trunk + crown, 3-12 m), bushes (0.5-2 m) and rocks (0.3-1.5 m).

    Args:
        path_xy: ``(M, 2)`` densely sampled driven path in ``map``; objects keep
            ``params.path_clearance_m`` from it (trees: their crown radius more).
    """
    kinds, centres, axes, colours = [], [], [], []
    open_g = ground.open_ground
    # --- trees -----------------------------------------------------------------------------
    tree_density = np.clip(ground.forest + 0.0, 0, 1) * open_g
    forest_xy = _sample_points(rng, ground, tree_density, params.forest_tree_spacing_m)
    lone_xy = _sample_points(rng, ground, open_g * (1.0 - ground.forest),
                             params.open_tree_spacing_m)
    tree_xy = np.vstack([forest_xy, lone_xy])
    nt = len(tree_xy)
    height = rng.uniform(3.0, 12.0, nt) ** 1.0
    conifer = rng.random(nt) < 0.35
    crown_r = np.where(conifer, rng.uniform(0.18, 0.26, nt), rng.uniform(0.26, 0.4, nt)) * height
    crown_r = np.clip(crown_r, 1.0, 5.0)
    crown_half_h = np.where(conifer, rng.uniform(0.3, 0.4, nt), rng.uniform(0.22, 0.32, nt)) \
        * height
    keep = _far_from_path(tree_xy, path_xy, params.path_clearance_m + crown_r)
    tree_xy, height, conifer = tree_xy[keep], height[keep], conifer[keep]
    crown_r, crown_half_h = crown_r[keep], crown_half_h[keep]
    nt = len(tree_xy)
    gz = ground.terrain.sample(tree_xy[:, 0], tree_xy[:, 1]) if nt else np.zeros(0)
    trunk_r = np.clip(0.025 * height, 0.1, 0.3)
    crown_z = gz + height - crown_half_h
    trunk_top = crown_z
    green = np.where(conifer[:, None], [0.16, 0.25, 0.12], [0.24, 0.34, 0.14])
    green = green * rng.uniform(0.8, 1.2, (nt, 1)) * rng.uniform(0.9, 1.1, (nt, 3))
    for i in range(nt):
        kinds += [TRUNK, CROWN]
        centres += [(tree_xy[i, 0], tree_xy[i, 1], gz[i] + 0.5 * trunk_top[i] - 0.5 * gz[i]),
                    (tree_xy[i, 0], tree_xy[i, 1], crown_z[i])]
        axes += [(trunk_r[i], trunk_r[i], 0.5 * (trunk_top[i] - gz[i]) + 0.3),
                 (crown_r[i], crown_r[i], crown_half_h[i])]
        colours += [(0.30, 0.24, 0.18), tuple(green[i])]
    # --- bushes ----------------------------------------------------------------------------
    bush_xy = np.vstack([
        _sample_points(rng, ground, ground.scrub * open_g, params.bush_spacing_scrub_m),
        _sample_points(rng, ground, (1 - ground.scrub) * open_g, params.bush_spacing_open_m)])
    nb = len(bush_xy)
    bh = rng.uniform(0.5, 2.0, nb)
    br = bh * rng.uniform(0.5, 0.9, nb)
    keep = _far_from_path(bush_xy, path_xy, params.path_clearance_m + br)
    bush_xy, bh, br = bush_xy[keep], bh[keep], br[keep]
    nb = len(bush_xy)
    bgz = ground.terrain.sample(bush_xy[:, 0], bush_xy[:, 1]) if nb else np.zeros(0)
    bcol = np.array([0.30, 0.37, 0.18]) * rng.uniform(0.75, 1.2, (nb, 1)) \
        * rng.uniform(0.9, 1.1, (nb, 3))
    for i in range(nb):
        kinds.append(BUSH)
        centres.append((bush_xy[i, 0], bush_xy[i, 1], bgz[i] + 0.5 * bh[i]))
        axes.append((br[i] * rng.uniform(0.85, 1.15), br[i] * rng.uniform(0.85, 1.15),
                     0.5 * bh[i] + 0.05))
        colours.append(tuple(bcol[i]))
    # --- rocks: partly buried, flattened ellipsoids ----------------------------------------
    rock_density = open_g * (0.4 + 0.6 * (1.0 - ground.vegetation))
    rock_xy = _sample_points(rng, ground, rock_density, params.rock_spacing_m)
    nr = len(rock_xy)
    rs = rng.uniform(0.3, 1.5, nr)
    keep = _far_from_path(rock_xy, path_xy, params.path_clearance_m + rs)
    rock_xy, rs = rock_xy[keep], rs[keep]
    nr = len(rock_xy)
    rgz = ground.terrain.sample(rock_xy[:, 0], rock_xy[:, 1]) if nr else np.zeros(0)
    grey = rng.uniform(0.38, 0.62, (nr, 1)) * np.array([1.0, 0.97, 0.92]) \
        * rng.uniform(0.95, 1.05, (nr, 3))
    for i in range(nr):
        az = 0.5 * rs[i] * rng.uniform(0.7, 1.1)
        kinds.append(ROCK)
        centres.append((rock_xy[i, 0], rock_xy[i, 1], rgz[i] + 0.3 * az))
        axes.append((0.5 * rs[i] * rng.uniform(0.9, 1.6), 0.5 * rs[i] * rng.uniform(0.9, 1.6),
                     az))
        colours.append(tuple(grey[i]))
    if not kinds:
        return Objects.empty()
    centre = np.asarray(centres, np.float32)
    obj = Objects(np.asarray(kinds, np.int8), centre, np.asarray(axes, np.float32),
                  np.asarray(colours, np.float32), np.zeros(len(kinds), np.float32))
    obj.ground_z = ground.terrain.sample(centre[:, 0], centre[:, 1]).astype(np.float32)
    return obj


# --- shading and the aerial view ---------------------------------------------------------------
def hillshade(terrain: Terrain, shape: tuple[int, int], sun: np.ndarray) -> np.ndarray:
    """Relative terrain illumination at map resolution, ``(H, W)`` float32, 1 on flat ground."""
    hg = cv2.resize(terrain.hgrad, (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)
    gx, gy = hg[..., 1], hg[..., 2]
    # Unit normal (-gx, -gy, 1)/|.|; cosine to the sun relative to a flat surface's.
    dot = (-gx * sun[0] - gy * sun[1] + sun[2]) / np.sqrt(1.0 + gx * gx + gy * gy)
    return np.clip(0.35 + 0.65 * dot / sun[2], 0.4, 1.6).astype(np.float32)


def shadow_mask(objects: Objects, geo_map: GeoMap, sun: np.ndarray) -> np.ndarray:
    """Where the objects' shadows fall on (locally flat) ground, ``(H, W)`` float32 0..1."""
    shape = (geo_map.height_px, geo_map.width_px)
    mask = np.zeros(shape, np.uint8)
    if len(objects) == 0:
        return mask.astype(np.float32)
    el = math.asin(float(np.clip(sun[2], 0.05, 1.0)))
    horiz = sun[:2] / max(1e-9, float(np.linalg.norm(sun[:2])))
    res = geo_map.resolution
    shift = 3
    s = float(1 << shift)
    angle = math.degrees(math.atan2(-(-horiz[1]), -horiz[0]))  # anti-sun, image v points south
    uv_c = geo_map.map_to_pixel(objects.centre[:, :2].astype(np.float64))
    for i in range(len(objects)):
        ax, ay, az = (float(v) for v in objects.axes[i])
        zc = float(objects.centre[i, 2] - objects.ground_z[i])
        a = 0.5 * (ax + ay)
        along = math.sqrt(a * a * math.sin(el) ** 2 + az * az * math.cos(el) ** 2) / math.sin(el)
        off = zc / math.tan(el)
        cu = uv_c[i, 0] - horiz[0] * off / res
        cv = uv_c[i, 1] + horiz[1] * off / res
        if objects.kind[i] == TRUNK:
            # A trunk casts a thin line from its foot along the anti-sun direction.
            top = zc + az
            length = top / math.tan(el) / res
            p0 = (int(round(uv_c[i, 0] * s)), int(round(uv_c[i, 1] * s)))
            p1 = (int(round((uv_c[i, 0] - horiz[0] * length) * s)),
                  int(round((uv_c[i, 1] + horiz[1] * length) * s)))
            cv2.line(mask, p0, p1, 255, max(1, int(round(2 * ax / res))), cv2.LINE_AA, shift)
            continue
        cv2.ellipse(mask, (int(round(cu * s)), int(round(cv * s))),
                    (max(1, int(round(along / res * s))), max(1, int(round(a / res * s)))),
                    angle, 0, 360, 255, -1, cv2.LINE_AA, shift)
    # A slight penumbra; the sun's disc is half a degree wide.
    return cv2.GaussianBlur(mask, (0, 0), 1.0).astype(np.float32) / 255.0


def draw_tops(image: np.ndarray, objects: Objects, geo_map: GeoMap, sun: np.ndarray,
              texture: np.ndarray) -> None:
    """Draw the objects as seen from straight above, in place, z-buffered by their top height.

    Args:
        image: ``(H, W, 3)`` float32 RGB 0..1 (modified).
        texture: ``(H, W)`` float32 unit-std noise for leaf and stone detail.
    """
    h, w = image.shape[:2]
    res = geo_map.resolution
    top = np.full((h, w), -np.inf, np.float32)
    uv_c = geo_map.map_to_pixel(objects.centre[:, :2].astype(np.float64))
    leafy = np.array([0.0, 0.3, 0.25, 0.15], np.float32)  # texture strength per kind
    ambient = 0.45
    for i in np.argsort(objects.centre[:, 2] + objects.axes[:, 2]):
        kind = int(objects.kind[i])
        if kind == TRUNK:
            continue
        ax, ay, az = (float(v) for v in objects.axes[i])
        cu, cv = uv_c[i]
        u0 = max(0, int(math.floor(cu - ax / res)) - 1)
        u1 = min(w, int(math.ceil(cu + ax / res)) + 2)
        v0 = max(0, int(math.floor(cv - ay / res)) - 1)
        v1 = min(h, int(math.ceil(cv + ay / res)) + 2)
        if u0 >= u1 or v0 >= v1:
            continue
        dx = (np.arange(u0, u1, dtype=np.float32) - cu)[None, :] * res / ax
        dy = -(np.arange(v0, v1, dtype=np.float32) - cv)[:, None] * res / ay
        q = 1.0 - dx * dx - dy * dy
        inside = q > 0
        if not inside.any():
            continue
        dz = np.sqrt(np.maximum(q, 0.0))
        z = objects.centre[i, 2] + az * dz
        # Normal of the ellipsoid at the top surface point.
        nx, ny, nz = dx / ax, dy / ay, dz / az
        norm = np.sqrt(nx * nx + ny * ny + nz * nz) + 1e-9
        lam = np.maximum(0.0, (nx * sun[0] + ny * sun[1] + nz * sun[2]) / norm)
        tex = np.clip(texture[v0:v1, u0:u1], -2.0, 2.0)
        # Normalised so that a flat top in the sun has the object's base colour.
        shade = (ambient + (1 - ambient) * lam) / (ambient + (1 - ambient) * sun[2])
        shade *= 1.0 + leafy[kind] * tex
        if kind in (CROWN, BUSH):
            # Leaf clumps: gaps between clumps are darker (self-shadowed canopy).
            shade *= 1.0 - 0.3 * np.clip(-tex, 0.0, 1.5)
        shade = np.clip(shade, 0.15, 1.3)
        alpha = np.clip(q * min(ax, ay) / res * 0.7, 0.0, 1.0)
        sel = inside & (z > top[v0:v1, u0:u1])
        alpha = np.where(sel, alpha, 0.0)[..., None]
        col = objects.colour[i][None, None, :] * shade[..., None]
        win = image[v0:v1, u0:u1]
        win *= 1.0 - alpha
        win += alpha * col
        top_win = top[v0:v1, u0:u1]
        top_win[sel] = z[sel]


def leaf_texture(rng: np.random.Generator, shape: tuple[int, int], resolution: float
                 ) -> np.ndarray:
    """Unit-std noise with 0.3-1.5 m clumps, ``(H, W)`` float32, for canopy and stone detail."""
    return fbm(rng, shape, 1.5 / resolution, octaves=3, gain=0.6, smallest_cell_px=1.0)


def render_aerial(ground: Ground, objects: Objects, sun: np.ndarray,
                  rng: np.random.Generator) -> np.ndarray:
    """The orthophoto of the world, ``(H, W, 3)`` uint8 RGB: shaded ground, cast shadows, and
    the tops of trees, bushes and rocks, with the mild blur and noise of an aerial camera."""
    geo_map = ground.geo_map
    shape = (geo_map.height_px, geo_map.width_px)
    light = hillshade(ground.terrain, shape, sun)
    light *= 1.0 - 0.5 * shadow_mask(objects, geo_map, sun)
    image = ground.albedo * light[..., None]
    if len(objects):
        draw_tops(image, objects, geo_map, sun, leaf_texture(rng, shape, geo_map.resolution))
    # Mosaicking of aerial frames leaves slow brightness changes of a few per cent.
    image *= (1.0 + 0.03 * fbm(rng, shape, 300.0 / geo_map.resolution, octaves=2))[..., None]
    image = cv2.GaussianBlur(image, (0, 0), 0.5)
    image += 0.006 * rng.standard_normal(image.shape, dtype=np.float32)
    return np.clip(image * 255.0 + 0.5, 0, 255).astype(np.uint8)


def ground_from_image(geo_map: GeoMap, params: WorldParams, rng: np.random.Generator,
                      vegetation: CanopyMasks | None = None) -> Ground:
    """Ground layers from a user orthophoto: its pixels are the albedo, relief is gentle.

    The map frame is re-anchored at the raster's south-west corner (the simulator's convention).

    Args:
        vegetation: the orthophoto's canopy and shadow masks when its trees and bushes are
            drawn in 3D (:func:`objects_from_vegetation`): the ground under the crowns is then
            filled from the open ground around them (the crowns stand there in 3D) and the
            shadows of the map's capture are lifted to the surrounding ground level (the
            ground-time sun casts its own).
    """
    image = np.asarray(geo_map.image)  # the whole orthophoto (a windowed map is read here)
    albedo = image.astype(np.float32) / 255.0
    if vegetation is not None and vegetation.canopy.any():
        albedo = _ground_under_vegetation(image, vegetation, geo_map.resolution)
    r, g, b = albedo[..., 0], albedo[..., 1], albedo[..., 2]
    # Greenness as a proxy for live vegetation (where a season shift acts).
    vegetation_share = np.clip((g - np.maximum(r, b)) * 8.0 + 0.3, 0.0, 1.0).astype(np.float32)
    n_h, n_w = image.shape[:2]
    geo = GeoMap.create(image, geo_map.resolution, geo_map.corner_utm, geo_map.crs,
                        source=geo_map.source)
    x0, _, x1, y1 = geo.bounds_map
    hres = params.height_resolution
    gentle = WorldParams(relief_m=min(params.relief_m, 2.0), water_fraction=0.0,
                         height_resolution=hres)
    hh = int(math.ceil(n_h * geo.resolution / hres))
    hw = int(math.ceil(n_w * geo.resolution / hres))
    terrain = make_terrain(gentle, rng, x0, y1, (hh, hw))
    zeros = np.zeros((n_h, n_w), np.float32)
    return Ground(geo, albedo, vegetation_share, np.ones_like(zeros), zeros, zeros, terrain)


def _ground_under_vegetation(image: np.ndarray, masks: CanopyMasks, resolution: float
                             ) -> np.ndarray:
    """The orthophoto's ground without its crowns and with its shadows lifted, ``(H, W, 3)``
    float32 RGB 0..1: crowns inpainted from the ground around them (a little darker: the
    forest floor under a crown), shadow pixels brightened to the local level of lit ground."""
    canopy = cv2.dilate(masks.canopy.astype(np.uint8),
                        cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3)))
    shadow = masks.shadow & ~canopy.astype(bool)
    img = image.astype(np.float32) / 255.0
    luma = img @ np.array([0.299, 0.587, 0.114], np.float32)
    lit = ~(canopy.astype(bool) | shadow)
    win = max(3, int(round(6.0 / resolution))) | 1
    lit_f = lit.astype(np.float32)
    sh_f = shadow.astype(np.float32)
    lit_n = np.maximum(cv2.blur(lit_f, (win, win)), 1e-3)
    lit_rgb = cv2.blur(img * lit_f[..., None], (win, win)) / lit_n[..., None]
    sh_luma = cv2.blur(luma * sh_f, (win, win)) / np.maximum(cv2.blur(sh_f, (win, win)), 1e-3)
    # In shadow: the colour of the lit ground around it, with the shadow's own texture.
    texture = np.clip(luma / np.maximum(sh_luma, 0.02), 0.5, 1.6)
    relit = np.clip(lit_rgb * texture[..., None], 0.0, 1.0)
    img = np.where(shadow[..., None], relit, img)
    # Inpainting at a quarter of the resolution is plenty for a smooth fill, and fast.
    small = cv2.resize(img, None, fx=0.25, fy=0.25, interpolation=cv2.INTER_AREA)
    small_mask = (cv2.resize(canopy.astype(np.float32), (small.shape[1], small.shape[0]),
                             interpolation=cv2.INTER_AREA) > 0).astype(np.uint8)
    filled = cv2.inpaint((small * 255).astype(np.uint8), small_mask, 3, cv2.INPAINT_TELEA)
    filled = cv2.resize(filled, (img.shape[1], img.shape[0]),
                        interpolation=cv2.INTER_LINEAR).astype(np.float32) / 255.0
    under = canopy.astype(bool)
    img[under] = 0.8 * filled[under]
    return img


def objects_from_vegetation(veg: Vegetation, ground: Ground, rng: np.random.Generator,
                            path_xy: np.ndarray | None = None, clearance_m: float = 2.5
                            ) -> tuple[Objects, int]:
    """3D trees (trunk + crown) and bushes at the detected crowns, in the image's colours.

    Crowns keep ``clearance_m`` plus their radius from the driven path (the vehicle drives
    through a gap there); returns the objects and how many detections were dropped for it.
    """
    if len(veg) == 0:
        return Objects.empty(), 0
    xy = ground.geo_map.pixel_to_map(veg.uv)
    keep = _far_from_path(xy, path_xy, clearance_m + veg.radius_m)
    dropped = int(np.count_nonzero(~keep))
    xy, r, h = xy[keep], veg.radius_m[keep], veg.height_m[keep]
    tree, colour = veg.is_tree[keep], veg.colour[keep]
    if len(xy) == 0:
        return Objects.empty(), dropped
    gz = ground.terrain.sample(xy[:, 0], xy[:, 1]).astype(np.float64)
    kinds, centres, axes, colours = [], [], [], []
    squash = rng.uniform(0.9, 1.1, (len(xy), 2))
    for i in range(len(xy)):
        if tree[i]:
            crown_half_h = float(np.clip(0.35 * h[i], 0.6 * r[i], 1.6 * r[i]))
            crown_half_h = min(crown_half_h, 0.5 * h[i])
            crown_z = gz[i] + h[i] - crown_half_h
            trunk_r = float(np.clip(0.025 * h[i], 0.1, 0.3))
            kinds += [TRUNK, CROWN]
            centres += [(xy[i, 0], xy[i, 1], 0.5 * (gz[i] + crown_z)),
                        (xy[i, 0], xy[i, 1], crown_z)]
            axes += [(trunk_r, trunk_r, 0.5 * (crown_z - gz[i]) + 0.3),
                     (r[i] * squash[i, 0], r[i] * squash[i, 1], crown_half_h)]
            colours += [(0.30, 0.24, 0.18), tuple(colour[i])]
        else:
            kinds.append(BUSH)
            centres.append((xy[i, 0], xy[i, 1], gz[i] + 0.5 * h[i]))
            axes.append((r[i] * squash[i, 0], r[i] * squash[i, 1], 0.5 * h[i] + 0.05))
            colours.append(tuple(colour[i]))
    centre = np.asarray(centres, np.float32)
    obj = Objects(np.asarray(kinds, np.int8), centre, np.asarray(axes, np.float32),
                  np.asarray(colours, np.float32), np.zeros(len(kinds), np.float32))
    obj.ground_z = ground.terrain.sample(centre[:, 0], centre[:, 1]).astype(np.float32)
    return obj, dropped
