"""Randomized map styles: every seed of a styled preset (``offroad-varied``) looks different.

A :class:`MapStyle` is drawn from the seed alone (its own random stream, so the world's other
streams are untouched) and changes what the aerial map and the world look like:

* palette: hue, saturation and brightness of the grass, the colour of the bare soil;
* season: spring (lush), summer, dry summer (yellow, brown grass), autumn (dry grass, orange
  and red broadleaf crowns);
* texture: an extra patchiness of the ground at a random scale and contrast, and grain;
* vegetation: forest share and spacing, isolated trees, scrub, bushes, rocks, the share of
  conifers and the size of the trees;
* trails and bare soil: the number and width of the dirt tracks, narrow foot or mown trails,
  extra bare-soil patches;
* water and relief.

The procedural presets (``easy``, ``offroad``, ``hard``) draw no style: their worlds stay
bit-identical. Colours are RGB reflectances 0..1, lengths metres.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
import math
from typing import Any

import cv2
import numpy as np

from bevrender_ros.images import LUMA_WEIGHTS
from bevrender_ros.sim.noise import fbm
from bevrender_ros.sim.presets import WorldParams

SEASONS = ('spring', 'summer', 'dry', 'autumn')
#: Soil tints (multipliers of the generator's brown soil): brown, red, grey, sand.
SOIL_TINTS = ((1.0, 1.0, 1.0), (1.15, 0.88, 0.78), (0.92, 0.95, 1.02), (1.18, 1.12, 0.95))
_STYLE_STREAM = 5717


@dataclass(frozen=True)
class MapStyle:
    """One drawn style (values, not ranges). Angles in degrees, lengths in metres."""

    season: str
    grass_hue_deg: float
    grass_saturation: float
    grass_brightness: float
    dry_grass: float            # 0..1 share of the grass turned dry (yellow/brown)
    soil_tint: tuple[float, float, float]
    patch_scale_m: float
    patch_contrast: float
    grain_contrast: float
    extra_soil_fraction: float
    n_trails: int
    trail_width_m: float
    trail_tone: float           # > 1: lighter trails (mown), < 1: darker (trodden, wet)
    conifer_share: float
    tree_scale: float
    autumn_share: float         # share of broadleaf crowns in autumn colours
    world: dict[str, Any]    # the WorldParams fields the style sets

    def to_dict(self) -> dict[str, object]:
        """Plain data for world.yaml."""
        d = asdict(self)
        d['soil_tint'] = list(self.soil_tint)
        d['world'] = {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.world.items()}
        return {k: (round(v, 4) if isinstance(v, float) else v) for k, v in d.items()}


def draw_style(seed: int) -> MapStyle:
    """The style of a seed (deterministic; independent of every other random stream)."""
    rng = np.random.default_rng([int(seed), _STYLE_STREAM])
    season = SEASONS[int(rng.integers(len(SEASONS)))]
    dry = {'spring': 0.0, 'summer': rng.uniform(0.0, 0.25), 'dry': rng.uniform(0.45, 0.9),
           'autumn': rng.uniform(0.2, 0.5)}[season]
    world = {
        'relief_m': float(rng.uniform(2.0, 12.0)),
        'water_fraction': float(rng.choice([0.0, rng.uniform(0.01, 0.08)])),
        'n_tracks': int(rng.integers(2, 10)),
        'track_width_m': (float(rng.uniform(2.2, 3.2)), float(rng.uniform(3.3, 4.6))),
        'forest_fraction': float(rng.uniform(0.05, 0.45)),
        'forest_tree_spacing_m': float(rng.uniform(3.5, 7.0)),
        'open_tree_spacing_m': float(rng.uniform(25.0, 120.0)),
        'scrub_fraction': float(rng.uniform(0.03, 0.35)),
        'bush_spacing_scrub_m': float(rng.uniform(2.5, 6.0)),
        'bush_spacing_open_m': float(rng.uniform(10.0, 40.0)),
        'rock_spacing_m': float(rng.uniform(15.0, 80.0)),
    }
    return MapStyle(
        season=season,
        grass_hue_deg=float(rng.uniform(-14.0, 14.0)),
        grass_saturation=float(rng.uniform(0.7, 1.2) * (1.05 if season == 'spring' else 1.0)),
        grass_brightness=float(rng.uniform(0.8, 1.2)),
        dry_grass=float(dry),
        soil_tint=SOIL_TINTS[int(rng.integers(len(SOIL_TINTS)))],
        patch_scale_m=float(math.exp(rng.uniform(math.log(4.0), math.log(40.0)))),
        patch_contrast=float(rng.uniform(0.0, 0.25)),
        grain_contrast=float(rng.uniform(0.0, 0.15)),
        extra_soil_fraction=float(rng.choice([0.0, rng.uniform(0.02, 0.2)])),
        n_trails=int(rng.integers(0, 7)),
        trail_width_m=float(rng.uniform(0.8, 1.6)),
        trail_tone=float(rng.choice([rng.uniform(1.1, 1.3), rng.uniform(0.75, 0.9)])),
        conifer_share=float(rng.uniform(0.1, 0.9)),
        tree_scale=float(rng.uniform(0.6, 1.0)),
        autumn_share=float(rng.uniform(0.4, 0.9) if season == 'autumn' else 0.0),
        world=world)


def style_world_params(base: WorldParams, style: MapStyle) -> WorldParams:
    """``base`` with the style's vegetation, track, water and relief settings."""
    return replace(base, **style.world)


def style_rng(seed: int, part: int) -> np.random.Generator:
    """The stream that applies a style's random detail: ``part`` 1 the ground (trails,
    patches), 2 the objects (sizes, colours)."""
    return np.random.default_rng([int(seed), _STYLE_STREAM, int(part)])


def _hue_rotate(rgb: np.ndarray, degrees: float) -> np.ndarray:
    from bevrender_ros.sim.appearance import _hue_matrix
    return rgb @ _hue_matrix(degrees).T


def apply_ground_style(ground: Any, style: MapStyle, rng: np.random.Generator) -> None:
    """Recolour and retexture a generated :class:`~bevrender_ros.sim.world.Ground` in place:
    palette and season on the vegetated ground, soil tint elsewhere, patchiness and grain,
    extra bare soil, narrow trails."""
    from bevrender_ros.sim.world import _draw_polyline, _smooth_curve, _smoothstep
    albedo, veg = ground.albedo, ground.vegetation
    shape = veg.shape
    res = ground.geo_map.resolution
    lum_w = np.asarray(LUMA_WEIGHTS, np.float32)
    # --- palette and season on the vegetated share ----------------------------------------
    grass = albedo.copy()
    if style.grass_hue_deg:
        grass = _hue_rotate(grass, style.grass_hue_deg)
    lum = grass @ lum_w
    grass = lum[..., None] + np.float32(style.grass_saturation) * (grass - lum[..., None])
    grass *= np.float32(style.grass_brightness)
    if style.dry_grass > 0:
        dry = lum[..., None] * np.array([1.32, 1.1, 0.6], np.float32)
        grass = grass * (1 - style.dry_grass) + dry * style.dry_grass
    w = veg[..., None]
    soil = albedo * np.asarray(style.soil_tint, np.float32)
    albedo[:] = grass * w + soil * (1 - w)
    # --- extra bare soil ------------------------------------------------------------------
    if style.extra_soil_fraction > 0:
        field = fbm(rng, shape, 18.0 / res, octaves=5)
        thr = float(np.quantile(field, 1.0 - style.extra_soil_fraction))
        bare = _smoothstep(field, thr - 0.1, thr + 0.25) * ground.open_ground
        base = np.array([0.50, 0.42, 0.31], np.float32) * np.asarray(style.soil_tint, np.float32)
        tex = 1.0 + 0.08 * fbm(rng, shape, 2.0 / res, octaves=3)
        colour = base[None, None] * tex[..., None]
        albedo *= 1 - bare[..., None]
        albedo += colour * bare[..., None]
        veg *= 1 - bare
    # --- narrow trails (foot paths, mown strips) ------------------------------------------
    if style.n_trails:
        mask = np.zeros(shape, np.uint8)
        x0, y0, x1, y1 = ground.geo_map.bounds_map
        size = x1 - x0
        for _ in range(style.n_trails):
            start = rng.uniform(0.1, 0.9, 2) * size + np.array([x0, y0])
            pts = _smooth_curve(rng, start, rng.uniform(-math.pi, math.pi),
                                rng.uniform(150, 600), 2.0, 0.02)
            _draw_polyline(mask, ground.geo_map, pts, style.trail_width_m)
        trail = cv2.GaussianBlur(mask, (0, 0), 0.8).astype(np.float32) / 255.0
        albedo *= (1.0 + (style.trail_tone - 1.0) * trail)[..., None]
    # --- patchiness and grain -------------------------------------------------------------
    if style.patch_contrast > 0:
        patches = fbm(rng, shape, style.patch_scale_m / res, octaves=3)
        albedo *= (1.0 + style.patch_contrast * np.clip(patches, -2, 2) * 0.5)[..., None]
    if style.grain_contrast > 0:
        grain = fbm(rng, shape, 0.6 / res, octaves=2, gain=0.6, smallest_cell_px=1.0)
        albedo *= (1.0 + style.grain_contrast * np.clip(grain, -2, 2) * 0.5)[..., None]
    np.clip(albedo, 0.0, 1.0, out=albedo)


def apply_object_style(objects: Any, style: MapStyle, rng: np.random.Generator) -> None:
    """Resize and recolour placed :class:`~bevrender_ros.sim.objects.Objects` in place.

    Trees only shrink (``tree_scale``, conifers narrower than broadleaf crowns), so the path
    clearance kept by the placement still holds. Autumn turns broadleaf crowns orange, red or
    yellow; dry seasons fade bushes.
    """
    from bevrender_ros.sim.objects import BUSH, CROWN, TRUNK
    kind = objects.kind
    crowns = np.flatnonzero(kind == CROWN)
    trunks = np.flatnonzero(kind == TRUNK)
    if len(crowns) and len(trunks) == len(crowns):
        # place_objects writes each tree as (trunk, crown) in a row.
        gz = objects.ground_z[crowns].astype(np.float64)
        c = objects.centre[crowns].astype(np.float64)
        a = objects.axes[crowns].astype(np.float64)
        top = c[:, 2] + a[:, 2] - gz
        scale = np.minimum(style.tree_scale * rng.uniform(0.9, 1.1, len(crowns)), 1.0)
        conifer = (a[:, 0] / np.maximum(top, 1e-3)) < 0.27
        extra = max(0.0, (style.conifer_share - 0.35) / 0.65)
        make_conifer = ~conifer & (rng.random(len(crowns)) < extra)
        r = a[:, 0] * scale * np.where(make_conifer, 0.7, 1.0)
        ry = a[:, 1] * scale * np.where(make_conifer, 0.7, 1.0)
        half = a[:, 2] * scale * np.where(make_conifer, 1.25, 1.0)
        new_top = top * scale
        half = np.minimum(half, 0.5 * new_top)
        cz = gz + new_top - half
        objects.centre[crowns, 2] = cz
        objects.axes[crowns, 0], objects.axes[crowns, 1], objects.axes[crowns, 2] = r, ry, half
        t = crowns - 1   # the trunk before each crown
        objects.centre[t, 2] = 0.5 * (gz + cz)
        objects.axes[t, 2] = 0.5 * (cz - gz) + 0.3
        conifer |= make_conifer
        green = np.array([0.16, 0.25, 0.12], np.float32)
        objects.colour[crowns[make_conifer]] = green * rng.uniform(
            0.8, 1.2, (int(make_conifer.sum()), 1)).astype(np.float32)
        if style.autumn_share > 0:
            broad = crowns[~conifer]
            turn = broad[rng.random(len(broad)) < style.autumn_share]
            palette = np.array([[0.55, 0.33, 0.10], [0.50, 0.18, 0.10], [0.60, 0.50, 0.15]],
                               np.float32)
            pick = palette[rng.integers(0, 3, len(turn))]
            objects.colour[turn] = pick * rng.uniform(0.8, 1.15, (len(turn), 1)).astype(
                np.float32)
    bushes = np.flatnonzero(kind == BUSH)
    if len(bushes) and style.dry_grass > 0.3:
        col = objects.colour[bushes]
        lum = col @ np.asarray(LUMA_WEIGHTS, np.float32)
        dry = lum[:, None] * np.array([1.3, 1.1, 0.6], np.float32)
        k = np.float32(0.6 * style.dry_grass)
        objects.colour[bushes] = col * (1 - k) + dry * k
