"""The orthophoto vegetation detector on a synthetic image whose trees are known."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from scipy.spatial import cKDTree

from bevrender_ros.canopy import detect_vegetation, estimate_shadow_direction

RES = 0.229
TAN_EL = math.tan(math.radians(55.0))
ANTI_SUN = (math.cos(math.radians(-30.0)), math.sin(math.radians(-30.0)))  # sun yaw 150 deg


def _noise(rng: np.random.Generator, shape: tuple[int, int], cell_px: float) -> np.ndarray:
    """Unit-std smooth noise with cells of about ``cell_px``."""
    small = rng.standard_normal((max(2, int(shape[0] / cell_px)), max(2, int(shape[1] / cell_px))))
    big = cv2.resize(small.astype(np.float32), (shape[1], shape[0]),
                     interpolation=cv2.INTER_CUBIC)
    return big / max(float(big.std()), 1e-6)


def synthetic_orthophoto(seed: int = 0, size_m: float = 120.0
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A meadow with trees and their shadows, as a camera from above sees them.

    Returns:
        image ``(N, N, 3)`` uint8 RGB, tree centres ``(T, 2)`` in pixels, crown radii ``(T,)``
        and top heights ``(T,)`` in metres.
    """
    rng = np.random.default_rng(seed)
    n = int(size_m / RES)
    meadow = np.array([0.52, 0.58, 0.33], np.float32)
    img = meadow * (1.0 + 0.06 * _noise(rng, (n, n), 2.0 / RES)
                    + 0.04 * _noise(rng, (n, n), 0.4 / RES))[..., None]
    # Trees on a jittered grid (no overlaps), 1.2-3.0 m crowns, 4-16 m tall.
    centres, radii, heights = [], [], []
    step = 11.0
    for gy in np.arange(8.0, size_m - 8.0, step):
        for gx in np.arange(8.0, size_m - 16.0, step):
            if rng.random() < 0.25:
                continue
            centres.append((gx + rng.uniform(-2, 2), gy + rng.uniform(-2, 2)))
            radii.append(rng.uniform(1.2, 3.0))
            heights.append(rng.uniform(4.0, 16.0))
    centres_m = np.array(centres)
    radii_m, heights_m = np.array(radii), np.array(heights)
    shadow = np.zeros((n, n), np.uint8)
    du, dv = ANTI_SUN[0], -ANTI_SUN[1]   # image rows grow southwards
    for (x, y), r, h in zip(centres_m, radii_m, heights_m):
        length = h / TAN_EL
        # The shadow of the crown: an ellipse from the foot to the far end, crown-wide.
        cx, cy = x / RES + du * 0.5 * length / RES, y / RES + dv * 0.5 * length / RES
        cv2.ellipse(shadow, (int(cx), int(cy)), (int(0.5 * length / RES + r / RES), int(r / RES)),
                    math.degrees(math.atan2(dv, du)), 0, 360, 1, -1)
    sky_lit = np.array([0.16, 0.25, 0.33], np.float32)
    shade = sky_lit * (1.0 + 0.05 * _noise(rng, (n, n), 3.0))[..., None]
    img = np.where(shadow[..., None] > 0, shade, img)
    leaves = _noise(rng, (n, n), 0.5 / RES)
    vv, uu = np.mgrid[0:n, 0:n]
    for (x, y), r in zip(centres_m, radii_m):
        inside = (uu - x / RES) ** 2 + (vv - y / RES) ** 2 <= (r / RES) ** 2
        crown = np.array([0.30, 0.42, 0.18], np.float32) * (1.0 + 0.25 * leaves[inside])[:, None]
        img[inside] = crown
    image = np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)
    return image, centres_m / RES, radii_m, heights_m


@pytest.fixture(scope='module')
def detected():
    image, uv, radius, height = synthetic_orthophoto()
    veg, masks = detect_vegetation(image, RES)
    return image, uv, radius, height, veg, masks


def test_finds_the_trees_where_they_are(detected):
    _, uv, radius, _, veg, _ = detected
    trees = veg.uv[veg.is_tree]
    assert len(trees) > 0
    dist_truth, _ = cKDTree(trees).query(uv)
    recall = float(np.mean(dist_truth * RES < 1.5))
    dist_det, _ = cKDTree(uv).query(trees)
    precision = float(np.mean(dist_det * RES < 1.5))
    assert recall >= 0.8, recall
    assert precision >= 0.8, precision


def test_crown_sizes_and_heights_follow_the_truth(detected):
    _, uv, radius, height, veg, _ = detected
    trees = veg.is_tree
    dist, j = cKDTree(uv).query(veg.uv[trees])
    ok = dist * RES < 1.5
    r_ratio = veg.radius_m[trees][ok] / radius[j[ok]]
    assert 0.6 < float(np.median(r_ratio)) < 1.5
    # Heights come from the shadows: their ranking follows the true heights.
    h_det, h_true = veg.height_m[trees][ok], height[j[ok]]
    assert float(np.corrcoef(np.argsort(np.argsort(h_det)),
                             np.argsort(np.argsort(h_true)))[0, 1]) > 0.6
    assert float(np.mean(veg.from_shadow[trees][ok])) > 0.7


def test_estimates_the_shadow_direction(detected):
    _, _, _, _, _, masks = detected
    assert masks.anti_sun is not None
    cos = masks.anti_sun[0] * ANTI_SUN[0] + masks.anti_sun[1] * ANTI_SUN[1]
    assert cos > math.cos(math.radians(15.0))


def test_an_open_meadow_has_no_trees():
    rng = np.random.default_rng(3)
    n = 400
    meadow = np.array([0.52, 0.58, 0.33], np.float32)
    img = meadow * (1.0 + 0.06 * _noise(rng, (n, n), 9.0) + 0.04 * _noise(rng, (n, n), 2.0)
                    )[..., None]
    veg, masks = detect_vegetation(np.clip(img * 255, 0, 255).astype(np.uint8), RES)
    assert int(np.count_nonzero(veg.is_tree)) == 0
    assert masks.anti_sun is None
    assert estimate_shadow_direction(masks.canopy, masks.shadow, RES) is None
