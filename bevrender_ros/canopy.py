"""Trees and shrubs found in an RGB orthophoto: where they stand, how wide and how tall.

A world built on a real orthophoto (``bevrender simulate --map-image``) should show the ground
cameras what is there: trunks and crowns from the side, not crowns painted flat on the ground;
and a map made from one is matched better with its cast shadows lifted
(:mod:`bevrender_ros.shadow_lifting`). This module finds the woody vegetation in the image and
the shadows it casts from three cues:

* colour: vegetation is green-dominant (excess green), canopy is darker than the open ground
  (meadow, soil) around it;
* texture: a crown is rough at the metre scale (leaf clumps, gaps), a meadow is smooth;
* shadow: trees cast dark shadows, all offset the same way (the anti-sun direction), whose
  length gives the height.

Crowns are split with a marker watershed of the canopy mask's distance transform (one marker
per local maximum, at least ``min_separation_m`` apart). Each crown's height comes from its
shadow: the global anti-sun direction and the sun elevation are estimated from the image
itself (cross-correlation of the canopy and shadow masks; median ratio of crown-size height to
shadow length), then each crown's own shadow length scales its height. Crowns without a
measurable shadow get the height their width suggests.

Images are ``(H, W, 3)`` uint8 RGB on the map's pixel grid (row 0 north); lengths in metres.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import cv2
import numpy as np
from scipy import ndimage


@dataclass(frozen=True)
class CanopyParams:
    """Thresholds of the detector (dimensionless unless the name gives a unit)."""

    min_excess_green: float = 0.015    # (2g - r - b) / (r + g + b) of vegetation
    canopy_darkness: float = 0.75      # without shadows: canopy luma below this share of ground
    shadow_darkness: float = 0.55      # shadow luma below this share of the local ground luma
    min_roughness: float = 0.045       # std of log-luma over ~1 m that marks leaves
    ground_window_m: float = 25.0      # window of the local ground brightness
    min_separation_m: float = 3.5      # crown markers at least this far apart
    min_radius_m: float = 0.45         # smaller blobs are ignored
    bush_radius_m: float = 0.9         # casters narrower than this (before scaling) are bushes
    radius_scale: float = 1.5          # crown radius / radius of the caster area seen
    tree_height_per_radius: float = 4.0   # allometry: height / crown radius of a tree
    bush_height_per_radius: float = 1.6
    max_radius_m: float = 6.0
    shadow_search_m: float = 15.0      # longest shadow offset considered
    caster_reach_m: float = 6.0        # a crown pixel has shadow at most this far anti-sun
    min_height_m: float = 0.6
    max_height_m: float = 30.0


@dataclass
class Vegetation:
    """Detected trees and bushes, one row each.

    Attributes:
        uv: ``(N, 2)`` float64 crown centres in map pixels (column, row).
        radius_m: ``(N,)`` crown radius (m), from the crown's area.
        height_m: ``(N,)`` top height above the ground (m).
        is_tree: ``(N,)`` bool, False for bushes.
        colour: ``(N, 3)`` float32 mean RGB 0..1 of the crown's sunlit pixels.
        from_shadow: ``(N,)`` bool, whether the height came from the crown's own shadow.
    """

    uv: np.ndarray
    radius_m: np.ndarray
    height_m: np.ndarray
    is_tree: np.ndarray
    colour: np.ndarray
    from_shadow: np.ndarray

    def __len__(self) -> int:
        return int(self.uv.shape[0])


@dataclass
class CanopyMasks:
    """Per-pixel results, ``(H, W)`` each: ``canopy`` and ``shadow`` bool, ``labels`` int32
    crown index + 1 (0: no crown); ``anti_sun`` the unit (east, north) direction shadows fall
    and ``tan_elevation`` the sun's, as estimated (None when the image shows no shadows)."""

    canopy: np.ndarray
    shadow: np.ndarray
    labels: np.ndarray
    anti_sun: tuple[float, float] | None
    tan_elevation: float | None


def _box_mean(x: np.ndarray, size_px: int) -> np.ndarray:
    size = max(1, int(size_px)) | 1
    return cv2.blur(x, (size, size), borderType=cv2.BORDER_REFLECT)


def _features(image: np.ndarray, resolution: float, p: CanopyParams
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per pixel: luma relative to the local open ground, excess green, blue-minus-red and
    roughness (std of log-luma over about a metre), ``(H, W)`` float32 each."""
    rgb = image.astype(np.float32) / 255.0
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    luma = 0.299 * r + 0.587 * g + 0.114 * b
    exg = (2.0 * g - r - b) / (r + g + b + 1e-3)
    log_l = np.log(luma + 0.02)
    win = int(round(p.ground_window_m / resolution))
    # The local ground level: the mean of the brighter half of the window (robust to canopy
    # and shadow covering much of it).
    mean = _box_mean(log_l, win)
    bright = np.where(log_l > mean, log_l, mean)
    rel = np.exp(log_l - _box_mean(bright, win))
    k = max(3, int(round(1.0 / resolution)))
    mu = _box_mean(log_l, k)
    rough = np.sqrt(np.maximum(_box_mean(log_l * log_l, k) - mu * mu, 0.0))
    return rel, exg, b - r, _box_mean(rough, k)


def _disk(diameter_px: float) -> np.ndarray:
    d = max(1, int(round(diameter_px))) | 1
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (d, d))


def vegetation_masks(image: np.ndarray, resolution: float, params: CanopyParams | None = None,
                     anti_sun: tuple[float, float] | None = None
                     ) -> tuple[np.ndarray, np.ndarray, tuple[float, float] | None]:
    """Canopy and shadow masks, ``(H, W)`` bool each, and the anti-sun direction.

    ``anti_sun`` (unit east, north) is estimated from the image when not given (tiles of one
    map share the direction found on a larger part of it).

    Shadows are dark (relative to the local open ground) and bluish (lit by the sky only).
    A crown is vegetation that casts one: rough, green, not in shadow, with shadow just beyond
    it in the anti-sun direction. Without shadows (overcast imagery, no direction), crowns are
    the rough vegetation darker than the open ground.
    """
    p = params or CanopyParams()
    rel, exg, blue, rough = _features(image, resolution, p)
    shadow = (rel < p.shadow_darkness) & (blue > -0.05)
    shadow = cv2.morphologyEx(shadow.astype(np.uint8), cv2.MORPH_OPEN,
                              _disk(0.4 / resolution)).astype(bool)
    veg = (exg > p.min_excess_green) & ~shadow
    leafy = veg & (rough > p.min_roughness)
    direction = anti_sun or estimate_shadow_direction(leafy, shadow, resolution,
                                                      p.shadow_search_m)
    if direction is None:
        canopy = leafy & (rel < p.canopy_darkness)
    else:
        # Pixels with shadow 0.3 m to caster_reach_m beyond them (anti-sun): the casters.
        du, dv = direction[0], -direction[1]
        near: np.ndarray = np.zeros(shadow.shape, np.uint8)
        s8 = shadow.astype(np.uint8)
        h, w = shadow.shape
        for dist_m in np.arange(0.3, p.caster_reach_m + 0.01, 0.2):
            tu, tv = du * dist_m / resolution, dv * dist_m / resolution
            m = np.array([[1, 0, -tu], [0, 1, -tv]], np.float32)
            near |= cv2.warpAffine(s8, m, (w, h), flags=cv2.INTER_NEAREST,
                                   borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        canopy = veg & near.astype(bool) & (rough > 0.5 * p.min_roughness)
    c8: np.ndarray = canopy.astype(np.uint8)
    c8 = cv2.morphologyEx(c8, cv2.MORPH_CLOSE, _disk(0.8 / resolution))
    c8 = cv2.morphologyEx(c8, cv2.MORPH_OPEN, _disk(0.5 / resolution))
    canopy = c8.astype(bool) & ~shadow
    return canopy, shadow & ~canopy, direction


def split_crowns(canopy: np.ndarray, resolution: float, params: CanopyParams | None = None
                 ) -> np.ndarray:
    """Crown labels ``(H, W)`` int32 (0: none) by a marker watershed of the distance map."""
    p = params or CanopyParams()
    dist = cv2.distanceTransform(canopy.astype(np.uint8), cv2.DIST_L2, 5)
    smooth = cv2.GaussianBlur(dist, (0, 0), max(0.5, 0.3 / resolution))
    sep = max(3, int(round(p.min_separation_m / resolution)))
    peaks = (smooth == ndimage.maximum_filter(smooth, size=sep)) \
        & (dist >= p.min_radius_m / resolution)
    markers, n = ndimage.label(peaks)
    if n == 0:
        return np.zeros(canopy.shape, np.int32)
    # One marker per plateau: keep the labels as they are (a flat top is one crown).
    relief = np.clip(255.0 - smooth * (255.0 / max(float(smooth.max()), 1e-6)), 0, 255)
    relief = relief.astype(np.uint8)
    markers = markers.astype(np.int32)
    markers[~canopy] = -1   # background is never flooded
    labels = ndimage.watershed_ift(relief, markers)
    labels[~canopy] = 0
    return np.maximum(labels, 0).astype(np.int32)


def estimate_shadow_direction(canopy: np.ndarray, shadow: np.ndarray, resolution: float,
                              search_m: float = 15.0) -> tuple[float, float] | None:
    """Unit (east, north) direction in which shadows fall, or None without clear shadows.

    The shadow mask is the canopy mask shifted away from the sun (and cut by the canopy
    itself): the peak of their cross-correlation within ``search_m`` gives the shift.
    """
    if shadow.sum() < 50 or canopy.sum() < 50:
        return None
    a = canopy.astype(np.float32) - canopy.mean()
    s = shadow.astype(np.float32) - shadow.mean()
    fa = np.fft.rfft2(a)
    fs = np.fft.rfft2(s)
    corr = np.fft.irfft2(fs * np.conj(fa), s=a.shape)
    r = int(round(search_m / resolution))
    corr = np.fft.fftshift(corr)
    cy, cx = a.shape[0] // 2, a.shape[1] // 2
    win = corr[cy - r:cy + r + 1, cx - r:cx + r + 1]
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
    far = (yy * yy + xx * xx) >= 4  # the zero shift says nothing about the direction
    win = np.where(far & (yy * yy + xx * xx <= r * r), win, -np.inf)
    iy, ix = np.unravel_index(int(np.argmax(win)), win.shape)
    if not np.isfinite(win[iy, ix]) or win[iy, ix] <= 0:
        return None
    dx, dy = float(xx[iy, ix]), float(yy[iy, ix])
    n = math.hypot(dx, dy)
    return (dx / n, -dy / n)   # rows grow southwards


def _shadow_lengths(labels: np.ndarray, shadow: np.ndarray, uv: np.ndarray,
                    radius_px: np.ndarray, direction: tuple[float, float], resolution: float,
                    search_m: float) -> np.ndarray:
    """Per crown: distance (m) from its centre to the end of the shadow along ``direction``.

    Marches from the centre through the crown and then the shadow; NaN where no shadow pixel
    follows the crown's edge within a metre.
    """
    h, w = labels.shape
    step = 0.5  # px
    n_steps = int(search_m / resolution / step)
    du, dv = direction[0], -direction[1]
    out = np.full(len(uv), np.nan)
    t = np.arange(n_steps) * step
    for i in range(len(uv)):
        u = np.round(uv[i, 0] + t * du).astype(int)
        v = np.round(uv[i, 1] + t * dv).astype(int)
        ok = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        u, v = u[ok], v[ok]
        if len(u) < 2:
            continue
        own = labels[v, u] == i + 1
        dark = shadow[v, u]
        # Leave the crown, allowing gaps of ~1 m, then follow the shadow while it lasts.
        past = np.flatnonzero(~own & (np.arange(len(u)) * step > 0.5 * radius_px[i]))
        if past.size == 0:
            continue
        k0 = int(past[0])
        gap = int(round(1.0 / resolution / step))
        seg = dark[k0:]
        if not seg[:gap].any():
            continue
        # End: the first run of > gap non-shadow samples.
        miss = np.flatnonzero(~seg)
        end = len(seg)
        run_start, run = None, 0
        for m in miss:
            if run_start is not None and m == run_start + run:
                run += 1
            else:
                run_start, run = int(m), 1
            if run > gap and run_start > 0:
                end = run_start
                break
        out[i] = (k0 + end) * step * resolution
    return out


def detect_vegetation(image: np.ndarray, resolution: float,
                      params: CanopyParams | None = None) -> tuple[Vegetation, CanopyMasks]:
    """Trees and bushes in an orthophoto, and the masks they came from."""
    p = params or CanopyParams()
    canopy, shadow, direction = vegetation_masks(image, resolution, p)
    labels = split_crowns(canopy, resolution, p)
    n = int(labels.max())
    if n == 0:
        empty = Vegetation(np.zeros((0, 2)), np.zeros(0), np.zeros(0), np.zeros(0, bool),
                           np.zeros((0, 3), np.float32), np.zeros(0, bool))
        return empty, CanopyMasks(canopy, shadow, labels, direction, None)
    index = np.arange(1, n + 1)
    area = ndimage.sum_labels(np.ones_like(labels, np.float32), labels, index)
    vv, uu = np.mgrid[0:labels.shape[0], 0:labels.shape[1]]
    cu = ndimage.mean(uu.astype(np.float64), labels, index)
    cv = ndimage.mean(vv.astype(np.float64), labels, index)
    raw_m = np.sqrt(area / math.pi) * resolution
    is_tree = raw_m >= p.bush_radius_m
    # Only the sunward part of a crown is outside its shadow: the full crown is wider.
    radius = raw_m * p.radius_scale
    rgb = image.astype(np.float32) / 255.0
    colour = np.stack([ndimage.mean(rgb[..., c], labels, index) for c in range(3)], axis=1)
    keep = raw_m >= p.min_radius_m
    # Allometry (the height a crown of this width usually has): the fallback, and the scale
    # that turns shadow lengths into heights.
    allo = radius * np.where(is_tree, p.tree_height_per_radius, p.bush_height_per_radius)
    height = allo.copy()
    from_shadow = np.zeros(n, bool)
    tan_el = None
    if direction is not None:
        uv = np.stack([cu, cv], axis=1)
        length = _shadow_lengths(labels, shadow, uv, raw_m / resolution, direction, resolution,
                                 p.shadow_search_m)
        good = np.isfinite(length) & (length > raw_m) & keep & is_tree
        if good.sum() >= 3:
            # The shadow's far end lies (height / tan(elevation)) from the foot.
            tan_el = float(np.median(allo[good] / np.maximum(length[good], 0.3)))
            ok = np.isfinite(length) & (length > raw_m)
            height = np.where(ok, length * tan_el, allo)
            from_shadow = ok
    height = np.clip(height, p.min_height_m, p.max_height_m)
    radius = np.clip(radius, 0.0, p.max_radius_m)
    veg = Vegetation(np.stack([cu, cv], axis=1)[keep], radius[keep], height[keep],
                     is_tree[keep], colour[keep].astype(np.float32), from_shadow[keep])
    return veg, CanopyMasks(canopy, shadow, labels, direction, tan_el)
