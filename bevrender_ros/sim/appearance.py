"""The appearance gap between the aerial map and the ground cameras, drawn once per sequence.

The aerial map and the ground sequence are "captured" at different times: another season (a hue
rotation, saturation and brightness change, grass drier or lusher), another sun (direction and
elevation, hence other cast shadows and terrain shading), and every camera has its own exposure
and white balance, noise, optical blur and vignetting. ``easy`` draws none of it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
import math

import cv2
import numpy as np

from bevrender_ros.images import LUMA_WEIGHTS
from bevrender_ros.sim.aerial import hillshade, shadow_mask, sun_vector
from bevrender_ros.sim.objects import Objects
from bevrender_ros.sim.presets import AppearanceParams
from bevrender_ros.sim.world import Ground


@dataclass(frozen=True)
class SequenceAppearance:
    """The drawn appearance of one sequence (values, not ranges). Angles in degrees."""

    hue_deg: float
    saturation: float
    brightness: float
    dry_grass: float          # > 0: ground grass drier than on the map, < 0: lusher
    sun_yaw_deg: float        # ROS yaw towards the sun at ground-capture time
    sun_elevation_deg: float
    shadow_strength: float
    camera_log_gain: tuple[float, ...]             # per camera
    white_balance: tuple[tuple[float, float, float], ...]  # per camera, RGB gains
    exposure_drift: float     # std of the slow per-frame log-gain drift
    noise_sigma: float
    blur_sigma_px: float
    lod_bias: float
    haze_distance_m: float
    detail_strength: float
    vignetting: float
    ground_is_map: bool

    def to_dict(self) -> dict[str, object]:
        """Plain data for world.yaml."""
        d = asdict(self)
        d['camera_log_gain'] = [round(float(v), 6) for v in self.camera_log_gain]
        d['white_balance'] = [[round(float(v), 6) for v in wb] for wb in self.white_balance]
        return {k: (round(v, 6) if isinstance(v, float) else v) for k, v in d.items()}

    @property
    def sun(self) -> np.ndarray:
        """Unit vector towards the ground-time sun in ``map``."""
        return sun_vector(self.sun_yaw_deg, self.sun_elevation_deg)


def draw_appearance(params: AppearanceParams, map_sun_yaw_deg: float, map_sun_elevation_deg: float,
                    n_cameras: int, rng: np.random.Generator) -> SequenceAppearance:
    """Draw a sequence's appearance from the preset's ranges."""
    k = params.season_strength
    jitter = params.sun_yaw_jitter_deg
    if params.ground_is_map:
        sun_yaw, sun_el = map_sun_yaw_deg, map_sun_elevation_deg
    else:
        sun_yaw = map_sun_yaw_deg + float(rng.uniform(-jitter, jitter))
        sun_el = float(rng.uniform(*params.sun_elevation_range_deg))
    gains = np.exp(params.white_balance_sigma * rng.standard_normal((n_cameras, 3)))
    wb = tuple((float(r), float(g), float(b)) for r, g, b in gains)
    return SequenceAppearance(
        hue_deg=float(k * rng.uniform(-1, 1) * params.hue_shift_deg),
        saturation=float(1.0 + k * (rng.uniform(*params.saturation_range) - 1.0)),
        brightness=float(1.0 + k * (rng.uniform(*params.brightness_range) - 1.0)),
        dry_grass=float(k * rng.uniform(-0.5, 1.0) * params.dry_grass_max),
        sun_yaw_deg=float((sun_yaw + 180.0) % 360.0 - 180.0),
        sun_elevation_deg=float(sun_el),
        shadow_strength=float(params.shadow_strength),
        camera_log_gain=tuple(float(v) for v in params.exposure_sigma
                              * rng.standard_normal(n_cameras)),
        white_balance=wb,
        exposure_drift=float(0.5 * params.exposure_sigma),
        noise_sigma=float(params.noise_sigma),
        blur_sigma_px=float(params.blur_sigma_px),
        lod_bias=float(params.lod_bias),
        haze_distance_m=float(params.haze_distance_m),
        detail_strength=float(params.detail_strength),
        vignetting=float(params.vignetting),
        ground_is_map=bool(params.ground_is_map))


def _hue_matrix(degrees: float) -> np.ndarray:
    """3x3 RGB rotation about the grey axis by ``degrees`` (keeps grey grey)."""
    a = math.radians(degrees)
    c, s = math.cos(a), math.sin(a)
    k = 1.0 / 3.0
    r = math.sqrt(k)
    return np.array([
        [c + (1 - c) * k, k * (1 - c) - r * s, k * (1 - c) + r * s],
        [k * (1 - c) + r * s, c + (1 - c) * k, k * (1 - c) - r * s],
        [k * (1 - c) - r * s, k * (1 - c) + r * s, c + (1 - c) * k]], np.float32)


def season_shift(rgb: np.ndarray, vegetation: np.ndarray | None, app: SequenceAppearance
                 ) -> np.ndarray:
    """Apply the season / colour gap to reflectances ``(..., 3)`` float32 0..1 (new array).

    Args:
        vegetation: ``(...)`` 0..1 share of live vegetation (where grass dries), or None.
    """
    out: np.ndarray = rgb.astype(np.float32, copy=True)
    lum = out @ np.array(LUMA_WEIGHTS, np.float32)
    if vegetation is not None and app.dry_grass != 0.0:
        if app.dry_grass > 0:
            target = lum[..., None] * np.array([1.3, 1.12, 0.62], np.float32)
        else:
            target = lum[..., None] * np.array([0.78, 1.2, 0.62], np.float32)
        w = (abs(app.dry_grass) * vegetation)[..., None]
        out = out * (1.0 - w) + target * w
    if app.hue_deg != 0.0:
        out = out @ _hue_matrix(app.hue_deg).T
    if app.saturation != 1.0:
        lum = out @ np.array(LUMA_WEIGHTS, np.float32)
        out = lum[..., None] + app.saturation * (out - lum[..., None])
    out *= np.float32(app.brightness)
    return np.clip(out, 0.0, 1.0)


def ground_texture(ground: Ground, objects: Objects, map_image: np.ndarray,
                   app: SequenceAppearance) -> np.ndarray:
    """What the cameras see on the ground, ``(H, W, 3)`` uint8 on the map's pixel grid.

    ``easy`` (``ground_is_map``) returns the map image itself: a camera view is then an exact
    warp of the map. Otherwise: the season-shifted albedo, shaded by the ground-time sun, with
    the objects' ground-time shadows (the objects themselves are drawn in 3D by the renderer).
    """
    if app.ground_is_map:
        return map_image
    shape = map_image.shape[:2]
    albedo = season_shift(ground.albedo, ground.vegetation, app)
    light = hillshade(ground.terrain, shape, app.sun)
    # Lower sun: dimmer ground overall (relative to the map capture), never below 60 %.
    light *= np.float32(0.6 + 0.4 * math.sin(math.radians(app.sun_elevation_deg)) / math.sin(
        math.radians(55.0)))
    if len(objects):
        light *= 1.0 - app.shadow_strength * shadow_mask(objects, ground.geo_map, app.sun)
    albedo *= light[..., None]
    return np.clip(albedo * 255.0 + 0.5, 0, 255).astype(np.uint8)


def vignetting_mask(width: int, height: int, strength: float) -> np.ndarray:
    """``(H, W)`` float32 gain, 1 at the centre and ``1 - strength`` in the corners."""
    u = (np.arange(width, dtype=np.float32) - (width - 1) / 2) / ((width - 1) / 2)
    v = (np.arange(height, dtype=np.float32) - (height - 1) / 2) / ((height - 1) / 2)
    r2 = (u[None, :] ** 2 + v[:, None] ** 2) / 2.0
    return (1.0 - strength * r2).astype(np.float32)


def finish_image(linear: np.ndarray, app: SequenceAppearance, cam_index: int, log_gain: float,
                 vignette: np.ndarray | None, rng: np.random.Generator) -> np.ndarray:
    """Camera response: exposure, white balance, vignetting, blur, noise -> ``(H, W, 3)`` uint8.

    Args:
        linear: ``(H, W, 3)`` float32 scene colour 0..1 (modified in place).
        log_gain: this frame's exposure (log of the gain).
    """
    gain = np.asarray(app.white_balance[cam_index], np.float32) * np.float32(math.exp(log_gain))
    img = linear
    img *= gain * np.float32(255.0)
    if vignette is not None:
        img *= vignette[..., None]
    if app.blur_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), app.blur_sigma_px)
    if app.noise_sigma > 0:
        # Read noise plus shot noise (grows with the signal).
        sigma = app.noise_sigma * (0.6 + 0.4 * np.sqrt(np.maximum(img, 0.0) / 128.0))
        img += sigma * rng.standard_normal(img.shape, dtype=np.float32)
    np.clip(img, 0.0, 255.0, out=img)
    return (img + 0.5).astype(np.uint8)
