"""The cast shadows of an orthophoto lifted: a map whose capture-time shadows do not pull fixes.

An orthophoto shows the shadows of the hour it was flown: dark bands beside every tree, all
falling the same way (the anti-sun direction). The cameras on the ground see the shadows of
their own hour, or none under cloud. The matcher's cues follow the dark bands, so on a real
orthophoto they agree with each other and are wrong together: on the validation worlds on the
training orthophoto (ortho-541-131..135) IPM fixes whose two cues agreed within 0.3 m were still
0.16-1.68 m off in the median, up to 42 % of them over 2 m, pulled along the image's anti-sun
direction. With the shadows lifted from the map (this module), the same fixes were 0.12-0.26 m
off and none over 2 m; on procedural maps it changed nothing (README, "Real orthophotos").

Lifting: the canopy and shadow masks of :func:`bevrender_ros.canopy.vegetation_masks`, then
each shadow pixel takes the colour of the open lit ground around it (:data:`MAP_RELIGHTING`:
within 12 m, the penumbra left out, a wider window inside large shadows), times the shadow's
own texture (:func:`relight_shadows`). Crowns are kept: the cameras see trees.
:func:`write_lifted_map` does it tile by tile with a halo wide enough that every tile sees
what the whole image would show around it (bounded memory, any map size), with one anti-sun
direction for the whole map (:func:`map_anti_sun`, from its central part).

Images are ``(H, W, 3)`` RGB on the map's pixel grid (row 0 north); lengths in metres.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
import math
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from bevrender_ros.canopy import CanopyParams, vegetation_masks
from bevrender_ros.errors import MapError
from bevrender_ros.maps import GeoMap

SAMPLE_M = 450.0         # side of the central square the map's anti-sun direction comes from
TILE_PX = 512            # side of the tiles the lifted map is written in


@dataclass(frozen=True)
class Relighting:
    """Where a shadow pixel's new colour comes from (lengths in metres).

    Attributes:
        window_m: side of the window whose lit open ground gives the colour.
        margin_m: lit ground nearer than this to a shadow or crown is left out (the penumbra
            and the masks' rims are darker than open ground).
        fallback_m: a wider window, blended in where ``window_m`` holds under 10 % lit ground
            (inside large shadows); None: none.
    """

    window_m: float
    margin_m: float = 0.0
    fallback_m: float | None = None

    @property
    def reach_m(self) -> float:
        """How far from a pixel its relighting looks."""
        return max(self.window_m, self.fallback_m or 0.0) / 2 + self.margin_m


#: The map's lifting (``bevrender lift-shadows``). Chosen on the training orthophoto
#: (validation map ortho-541): the lifted shadows' luma against the open lit ground within
#: 20 m, median 0.80 / 0.75 / 0.72 at 0-0.5 / 0.5-1.5 / 1.5-3 m inside a shadow with the
#: simulator's settings below, 0.98 / 0.95 / 0.92 with these.
MAP_RELIGHTING = Relighting(window_m=12.0, margin_m=0.5, fallback_m=30.0)
#: The ground the simulator's cameras see under an orthophoto's shadows
#: (:mod:`bevrender_ros.sim.image_world`); kept as the worlds measured so far were made.
SIM_RELIGHTING = Relighting(window_m=6.0)
TEXTURE_WINDOW_M = 6.0   # the shadow's local mean luma that its texture is taken against
# Around a tile, what its masks and relighting depend on: the local ground level (two box means
# of ground_window_m, half of it each side), the caster search, the masks' morphology (~1 m) and
# the relighting.
HALO_M = CanopyParams.ground_window_m + CanopyParams.caster_reach_m + 1.0 \
    + max(MAP_RELIGHTING.reach_m, TEXTURE_WINDOW_M / 2)
LUMA = np.array([0.299, 0.587, 0.114], np.float32)


def relight_shadows(rgb: np.ndarray, lit_away: np.ndarray, shadow: np.ndarray,
                    resolution: float, how: Relighting = MAP_RELIGHTING) -> np.ndarray:
    """Shadow pixels brightened to the colour of the lit ground around them.

    Args:
        rgb: ``(H, W, 3)`` float32 RGB 0..1.
        lit_away: ``(H, W)`` bool, pixels that are neither lit ground nor shadow (the crowns).
        shadow: ``(H, W)`` bool, the cast shadows to lift.
        resolution: metres per pixel.
        how: the windows (:class:`Relighting`).

    Returns:
        ``(H, W, 3)`` float32 RGB 0..1: outside ``shadow`` the input; in it the mean colour of
        the lit ground around (``how``), times the pixel's luma relative to the shadow's mean
        within :data:`TEXTURE_WINDOW_M` (its texture, clipped to 0.5..1.6).
    """
    luma = rgb @ LUMA
    away = lit_away | shadow
    if how.margin_m > 0:
        k = 2 * int(round(how.margin_m / resolution)) + 1
        away = cv2.dilate(away.astype(np.uint8),
                          cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))).astype(bool)
    lit_f = (~away).astype(np.float32)

    def lit_mean(window_m: float) -> tuple[np.ndarray, np.ndarray]:
        win = max(3, int(round(window_m / resolution))) | 1
        share = cv2.blur(lit_f, (win, win))
        return cv2.blur(rgb * lit_f[..., None], (win, win)) / np.maximum(share, 1e-3)[..., None], \
            share

    lit_rgb, share = lit_mean(how.window_m)
    if how.fallback_m is not None:
        wide, _ = lit_mean(how.fallback_m)
        weight = np.clip(share / 0.1, 0.0, 1.0)[..., None]
        lit_rgb = weight * lit_rgb + (1.0 - weight) * wide
    win = max(3, int(round(TEXTURE_WINDOW_M / resolution))) | 1
    sh_f = shadow.astype(np.float32)
    sh_luma = cv2.blur(luma * sh_f, (win, win)) / np.maximum(cv2.blur(sh_f, (win, win)), 1e-3)
    texture = np.clip(luma / np.maximum(sh_luma, 0.02), 0.5, 1.6)
    relit = np.clip(lit_rgb * texture[..., None], 0.0, 1.0)
    return np.where(shadow[..., None], relit, rgb)


def lift_shadows(image: np.ndarray, resolution: float, anti_sun: tuple[float, float] | None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The image with its cast shadows lifted, and the shadow mask.

    Args:
        image: ``(H, W, 3)`` uint8 RGB.
        anti_sun: unit (east, north) direction the shadows fall in (None: estimated from this
            image; see :func:`map_anti_sun` for one direction over a tiled map).

    Returns:
        ``(H, W, 3)`` uint8 RGB and the ``(H, W)`` bool shadow mask that was lifted (all False,
        and the image unchanged, where no shadow direction is found: without one, dark pixels
        cannot be told from cast shadows).
    """
    canopy, shadow, direction = vegetation_masks(image, resolution, anti_sun=anti_sun)
    if direction is None:
        return image.copy(), np.zeros(image.shape[:2], bool)
    rgb = image.astype(np.float32) / 255.0
    out = relight_shadows(rgb, canopy, shadow, resolution)
    return (out * 255.0 + 0.5).astype(np.uint8), shadow


def map_anti_sun(geo_map: GeoMap, sample_m: float = SAMPLE_M) -> tuple[float, float] | None:
    """The direction the map's shadows fall in, unit (east, north), or None without shadows.

    Estimated (:func:`bevrender_ros.canopy.estimate_shadow_direction`) on the central
    ``sample_m`` square of the map: an orthophoto is flown within minutes, so one sun."""
    side = int(round(sample_m / geo_map.resolution))
    h, w = geo_map.height_px, geo_map.width_px
    v0, u0 = max(0, (h - side) // 2), max(0, (w - side) // 2)
    pixels, _ = geo_map.read(v0, min(h, v0 + side), u0, min(w, u0 + side))
    return vegetation_masks(np.asarray(pixels), geo_map.resolution)[2]


@dataclass
class LiftReport:
    """What :func:`write_lifted_map` did: the direction used and the share of pixels lifted."""

    anti_sun: tuple[float, float]
    shadow_share: float
    tiles: int


def tile_count(geo_map: GeoMap, tile_px: int = TILE_PX) -> int:
    """How many ``tile_px`` tiles :func:`write_lifted_map` lifts for ``geo_map``."""
    return math.ceil(geo_map.height_px / tile_px) * math.ceil(geo_map.width_px / tile_px)


def write_lifted_map(geo_map: GeoMap, out: str | Path, anti_sun: tuple[float, float],
                     tile_px: int = TILE_PX, on_tile: Callable[[], None] | None = None
                     ) -> LiftReport:
    """Write ``geo_map`` with its shadows lifted as a tiled GeoTIFF (same grid and CRS).

    Each ``tile_px`` tile is lifted with :data:`HALO_M` of the map around it, so tiles join
    without seams. Invalid pixels (nodata, alpha) stay invalid: written as 0 with GDAL_NODATA
    0, valid pixels at least 1 in every band. ``on_tile`` is called after each tile (progress).
    """
    from bevrender_ros.map_writers import write_geotiff_tiles
    halo = int(math.ceil(HALO_M / geo_map.resolution))
    h, w = geo_map.height_px, geo_map.width_px
    masked = geo_map.valid is not None or bool(getattr(geo_map.image, 'has_mask', False))
    counts = [0, 0]

    def tile(v0: int, v1: int, u0: int, u1: int) -> np.ndarray:
        a0, a1, b0, b1 = max(0, v0 - halo), min(h, v1 + halo), max(0, u0 - halo), min(w, u1 + halo)
        pixels, valid = geo_map.read(a0, a1, b0, b1)
        lifted, shadow = lift_shadows(np.asarray(pixels), geo_map.resolution, anti_sun)
        core = np.s_[v0 - a0:v1 - a0, u0 - b0:u1 - b0]
        part = lifted[core]
        counts[0] += int(np.count_nonzero(shadow[core]))
        counts[1] += part.shape[0] * part.shape[1]
        if masked:
            part = np.maximum(part, 1)
            if valid is not None:
                part[~valid[core]] = 0
        if on_tile is not None:
            on_tile()
        return part

    write_geotiff_tiles(out, h, w, tile, geo_map.resolution, geo_map.corner_utm, geo_map.crs,
                        tile_px=tile_px, nodata=0 if masked else None)
    return LiftReport(anti_sun, counts[0] / max(1, counts[1]), tile_count(geo_map, tile_px))


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``lift-shadows`` subcommand."""
    p = sub.add_parser(
        'lift-shadows', help="write a map with the orthophoto's cast shadows lifted",
        description="Write a copy of an aerial map (same grid, CRS and validity) whose cast "
                    'shadows are lifted to the colour of the lit ground around them, crowns '
                    'kept; point map_path at it. For real orthophotos with hard shadows: the '
                    "capture's shadows otherwise pull fixes along the anti-sun direction.")
    p.add_argument('map', type=Path,
                   help='aerial map: GeoTIFF, VRT, tile folder or PNG/JPG + YAML')
    p.add_argument('--out', type=Path, required=True, help='GeoTIFF to write')
    p.add_argument('--anti-sun', type=float, nargs=2, metavar=('EAST', 'NORTH'),
                   help='direction the shadows fall in (default: estimated from the central '
                        f'{SAMPLE_M:.0f} m of the map)')
    p.add_argument('--force', action='store_true', help='overwrite --out if it exists')
    p.add_argument('--quiet', action='store_true', help='no progress bar')
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Execute ``bevrender lift-shadows``."""
    from tqdm import tqdm
    from bevrender_ros.map_loading import load_map
    if args.out.exists() and not args.force:
        raise MapError(f'{args.out} exists (--force overwrites it)')
    if args.out.resolve() == args.map.resolve():
        raise MapError('--out must not be the input map')
    geo_map = load_map(args.map)
    anti_sun: tuple[float, float] | None
    if args.anti_sun is not None:
        east, north = args.anti_sun
        norm = math.hypot(east, north)
        if not norm > 0.0 or not math.isfinite(norm):
            raise MapError(f'--anti-sun {east:g} {north:g} is not a direction')
        anti_sun = (east / norm, north / norm)
    else:
        anti_sun = map_anti_sun(geo_map)
    if anti_sun is None:
        raise MapError(f'{args.map}: no cast shadows found (no anti-sun direction in its '
                       'central part); the map needs no lifting, or give --anti-sun')
    with tqdm(total=tile_count(geo_map), unit='tile', desc='lifting shadows',
              disable=args.quiet, dynamic_ncols=True) as bar:
        report = write_lifted_map(geo_map, args.out, anti_sun, on_tile=bar.update)
    bearing = math.degrees(math.atan2(anti_sun[0], anti_sun[1])) % 360.0
    print(f'{args.out}: {geo_map.width_px} x {geo_map.height_px} px, shadows falling towards '
          f'(E {anti_sun[0]:.2f}, N {anti_sun[1]:.2f}) (bearing {bearing:.0f} deg), '
          f'{100.0 * report.shadow_share:.1f} % of the pixels lifted; set map_path to it')
    return 0
