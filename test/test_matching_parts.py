"""The registration's parts on their own: NCC core, peak analysis, covariance, gates."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from bevrender_ros.gates import mahalanobis_sq, peak_reasons, prior_reasons, template_reasons
from bevrender_ros.geometry import SE2
from bevrender_ros.match_covariance import softmax_covariance, to_map_covariance
from bevrender_ros.ncc import box_sums, MaskSpectra, mask_key, masked_ncc, SearchImage
from bevrender_ros.peaks import (integer_peak, parabola_offset, peak_ratio, sidelobes,
                                 subpixel_peak, yaw_refinement)


def gaussian_surface(h: int, w: int, cx: float, cy: float, sx: float, sy: float,
                     base: float = 0.0) -> np.ndarray:
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    return (base + np.exp(-0.5 * (((x - cx) / sx) ** 2 + ((y - cy) / sy) ** 2))).astype(
        np.float32)


# --- ncc ---------------------------------------------------------------------------------------
def test_search_image_finds_the_template_and_excludes_off_map_placements():
    rng = np.random.default_rng(3)
    img = cv2.GaussianBlur(rng.normal(128, 40, (120, 140)).astype(np.float32), (0, 0), 1.5)
    valid = np.ones(img.shape, bool)
    valid[:, :10] = False  # off the map
    search = SearchImage(img, valid, 'ccoeff_normed')
    tmpl = img[40:72, 60:92].copy()
    surf = search.surface(tmpl, np.ones(tmpl.shape, bool), MaskSpectra())
    iy, ix, score = integer_peak(surf)
    assert (iy, ix) == (40, 60) and score == pytest.approx(1.0, abs=1e-4)
    assert np.all(np.isneginf(surf[:, :10]))  # every placement touching column < 10
    assert np.isfinite(surf[:, 10:]).all()


def test_masked_ncc_accepts_opencv_method_names_and_checks_them():
    img = np.random.default_rng(0).normal(100, 30, (40, 40)).astype(np.float32)
    a = masked_ncc(img, img[5:20, 5:20], method='TM_CCOEFF_NORMED')
    b = masked_ncc(img, img[5:20, 5:20], method='ccoeff_normed')
    np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match='method'):
        SearchImage(img, np.ones(img.shape, bool), 'sqdiff')
    with pytest.raises(ValueError, match='backend'):
        SearchImage(img, np.ones(img.shape, bool), 'ccoeff_normed', 'cuda')


def test_box_sums_and_mask_cache():
    a = np.arange(20, dtype=np.uint8).reshape(4, 5)
    sums = box_sums(cv2.integral(a), 2, 3)
    assert sums.shape == (3, 3)
    assert sums[1, 2] == a[1:3, 2:5].sum()
    spectra = MaskSpectra(size=1)
    m = np.ones((4, 4), bool)
    m[0, 0] = False
    first = spectra(m, (8, 8))
    assert spectra(m, (8, 8)) is first and first[1] == 15.0
    spectra(np.ones((4, 4), bool), (8, 8))
    assert spectra(m, (8, 8)) is not first  # evicted (size 1)
    assert mask_key(np.ones((3, 3), bool))[2] is None and mask_key(m)[2] is not None


# --- peaks -------------------------------------------------------------------------------------
@pytest.mark.parametrize('cx, cy', [(20.3, 15.8), (19.6, 16.2)])
def test_subpixel_peak_of_a_smooth_peak(cx, cy):
    surf = gaussian_surface(32, 40, cx, cy, 3.0, 2.0)
    iy, ix, _ = integer_peak(surf)
    dx, dy = subpixel_peak(surf, iy, ix)
    assert ix + dx == pytest.approx(cx, abs=0.05) and iy + dy == pytest.approx(cy, abs=0.05)


def test_subpixel_peak_on_border_and_next_to_excluded_cells():
    surf = gaussian_surface(10, 10, 0.0, 5.0, 2.0, 2.0)
    assert subpixel_peak(surf, 5, 0) is None
    surf = gaussian_surface(10, 10, 4.3, 5.0, 2.0, 2.0)
    surf[:, 5:] = -np.inf
    dx, dy = subpixel_peak(surf, 5, 4)
    assert dx == 0.0 and dy == pytest.approx(0.0, abs=1e-6)


def test_parabola_offset():
    assert parabola_offset(0.0, 1.0, 0.0) == 0.0
    assert parabola_offset(0.5, 1.0, 0.9) == pytest.approx(0.5 * (0.5 - 0.9) / (0.5 - 2 + 0.9))
    assert parabola_offset(1.0, 0.0, 1.0) == 0.0  # a minimum
    assert parabola_offset(0.0, 1.0, 1.5) == 0.5  # clipped


def test_sidelobes_psr_and_second_peak():
    rng = np.random.default_rng(1)
    surf = rng.normal(0.0, 0.05, (60, 60)).astype(np.float32)
    surf[30, 30] = 0.9
    surf[5, 50] = 0.6
    psr, second = sidelobes(surf, 30, 30, 3, True)
    assert second == pytest.approx(0.6)
    assert psr == pytest.approx(0.9 / 0.05 - 0.1, rel=0.15)
    surf_inf = surf.copy()
    surf_inf[:, :5] = -np.inf
    psr2, second2 = sidelobes(surf_inf, 30, 30, 3, False)
    assert second2 == pytest.approx(0.6) and math.isfinite(psr2)
    assert peak_ratio(0.9, 0.6) == pytest.approx(1.5) and peak_ratio(0.9, -0.1) == math.inf


def test_yaw_refinement_centres_on_the_best_heading():
    offs = np.radians(np.arange(-3, 4))
    scores = [0.2, 0.3, 0.5, 0.8, 0.6, 0.3, 0.2]
    dyaw, sigma = yaw_refinement(scores, offs, math.radians(1), 0.0, 0.02)
    assert 0.0 < dyaw < math.radians(0.5)
    assert sigma >= 0.999 * math.radians(1) / math.sqrt(12)  # the floor: a uniform step


# --- covariance --------------------------------------------------------------------------------
def test_softmax_covariance_follows_the_peak_shape():
    surf = gaussian_surface(80, 80, 40.0, 40.0, 6.0, 2.0)
    cov = softmax_covariance(surf, float(surf.max()), (40.0, 40.0), 0.05)
    assert cov[0, 0] > 4 * cov[1, 1] > 0  # wider along u (columns)
    assert abs(cov[0, 1]) < 1e-3 * cov[0, 0]


def test_to_map_covariance_rotates_scales_and_floors():
    cov_uv = np.diag([4.0, 1.0])  # wide across (u = right), narrow along the heading
    north = to_map_covariance(cov_uv, math.pi / 2, min_sigma=0.1)
    np.testing.assert_allclose(north, np.diag([4.0, 1.0]), atol=1e-12)  # heading north: u = x
    east = to_map_covariance(cov_uv, 0.0, min_sigma=0.1, scale=2.0)
    np.testing.assert_allclose(east, np.diag([4.0, 16.0]), atol=1e-12)
    floored = to_map_covariance(np.diag([1e-6, 1e-6]), 0.3, min_sigma=0.5)
    np.testing.assert_allclose(np.linalg.eigvalsh(floored), [0.25, 0.25])


# --- gates -------------------------------------------------------------------------------------
def test_template_and_peak_gates():
    assert template_reasons(0.1, 50.0, 0.2, 2.0) == ('too_few_valid',)
    assert template_reasons(0.5, 1.0, 0.2, 2.0) == ('featureless',)
    assert template_reasons(0.5, 10.0, 0.2, 2.0) == ()
    assert peak_reasons(0.2, 2.0, 1.0, 0.3, 3.0, 1.1) == ['low_score', 'not_sharp', 'ambiguous']
    assert peak_reasons(0.5, math.nan, 2.0, 0.3, 3.0, 1.1) == ['not_sharp']
    assert peak_reasons(0.5, 5.0, 2.0, 0.3, 3.0, 1.1) == []


def test_prior_gates_and_mahalanobis():
    prior = SE2(10.0, 20.0, 0.0)
    cov = np.eye(2)
    assert prior_reasons(SE2(13.0, 20.0, 0.0), prior, cov, None, 25.0, 13.8) == []
    assert prior_reasons(SE2(40.0, 20.0, 0.0), prior, cov, None, 25.0, 13.8) == ['jump']
    # 6 m off under 1 + 1 m^2: d^2 = 18 > 13.8.
    assert prior_reasons(SE2(16.0, 20.0, 0.0), prior, cov, np.eye(3), 25.0, 13.8) == [
        'inconsistent_with_prior']
    assert mahalanobis_sq(np.array([3.0, 4.0]), np.diag([9.0, 16.0])) == pytest.approx(2.0)
    assert mahalanobis_sq(np.array([1.0, 0.0]), np.zeros((2, 2))) == math.inf
