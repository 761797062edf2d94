"""The aerial map of a synthetic world: the sun, terrain shading, cast shadows, object tops.

Sun vectors are unit vectors towards the sun in ``map`` (x east, y north, z up). Rasters share
the aerial map's pixel grid (``(H, W)``, row 0 north, pixel centres at integers); colours are
float32 RGB 0..1 until :func:`render_aerial` returns the uint8 orthophoto. The shading and
shadow helpers also light the ground texture of the cameras (:mod:`bevrender_ros.sim.appearance`).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from bevrender_ros.maps import GeoMap
from bevrender_ros.sim.noise import fbm
from bevrender_ros.sim.objects import BUSH, CROWN, Objects, TRUNK
from bevrender_ros.sim.world import Ground, Terrain


def sun_vector(yaw_deg: float, elevation_deg: float) -> np.ndarray:
    """Unit vector towards the sun in ``map``; ``yaw_deg`` is a ROS yaw (CCW from east)."""
    yaw, el = math.radians(yaw_deg), math.radians(elevation_deg)
    return np.array([math.cos(el) * math.cos(yaw), math.cos(el) * math.sin(yaw), math.sin(el)])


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
