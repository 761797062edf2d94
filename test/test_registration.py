"""NCC registration against the aerial map: accuracy, frames, masking, gates, covariance."""

from dataclasses import replace
import math

import cv2
import numpy as np
import pytest

from bevrender_ros.geometry import BevGeometry, SE2
from bevrender_ros.maps import crop_heading_up, GeoMap
from bevrender_ros.match_covariance import score_variance_factor, UNMEASURED_VARIANCE
from bevrender_ros.matcher_config import MatcherConfig
from bevrender_ros.ncc import masked_ncc
from bevrender_ros.registration import MapMatcher

RES = 0.229
BEV_PX = 224


def texture(n: int, seed: int, octaves=(1, 2, 4, 8, 16, 32), blur: float = 0.0) -> np.ndarray:
    """Multi-octave blurred noise, ``(n, n)`` uint8 with std about 40 gray levels."""
    rng = np.random.default_rng(seed)
    img = np.zeros((n, n), np.float32)
    for o in octaves:
        img += o * cv2.GaussianBlur(rng.standard_normal((n, n)).astype(np.float32), (0, 0),
                                    o / 2.0)
    if blur > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur)
    img = (img - img.mean()) / img.std()
    return np.clip(128 + 40 * img, 0, 255).astype(np.uint8)


def make_map(gray: np.ndarray) -> GeoMap:
    rgb = np.ascontiguousarray(np.stack([gray, np.roll(gray, 3, axis=0), 255 - gray], axis=-1))
    return GeoMap.create(rgb, RES, (589000.0, 4477000.0), 'EPSG:32617')


@pytest.fixture(scope='module')
def geo_map() -> GeoMap:
    return make_map(texture(1200, seed=1))  # 274.8 m square, map x, y in [0, 274.8]


@pytest.fixture(scope='module')
def matcher(geo_map) -> MapMatcher:
    return MapMatcher(geo_map, MatcherConfig(search_m=100.0))


def bev_at(geo_map: GeoMap, pose: SE2, forward_offset: float = 0.0, res: float = RES,
           size: int = BEV_PX):
    return crop_heading_up(geo_map, pose, size, res, centre_offset_m=(forward_offset, 0.0))


@pytest.mark.parametrize('yaw', [0.0, 0.7, -2.0, 3.1])
@pytest.mark.parametrize('offset', [(7.3, -4.1), (-5.6, 8.25)])
def test_recovers_offset_for_several_headings(geo_map, matcher, yaw, offset):
    true = SE2(137.3, 141.1, yaw)
    bev, valid = bev_at(geo_map, true)
    prior = SE2(true.x - offset[0], true.y - offset[1], yaw)
    r = matcher.register(bev, valid, prior)
    assert r.accepted, r.reasons
    assert r.pose.distance_to(true) < 0.1
    assert r.heading == pytest.approx(yaw)
    assert r.score > 0.95
    assert r.yaw_sigma is None
    cov3 = r.covariance3()
    assert cov3[2, 2] == UNMEASURED_VARIANCE
    np.testing.assert_allclose(cov3[:2, :2], r.covariance)


def test_offset_in_vehicle_frame_sign(geo_map, matcher):
    # The truth 6 m ahead of the prior (heading north): the fix must be north, not south.
    prior = SE2(130.0, 120.0, math.pi / 2)
    true = prior @ SE2(6.0, -2.0, 0.0)
    r = matcher.register(*bev_at(geo_map, true), prior)
    assert r.accepted
    assert r.pose.y - prior.y == pytest.approx(6.0, abs=0.1)
    assert r.pose.x - prior.x == pytest.approx(2.0, abs=0.1)


def test_forward_offset_geometry(geo_map):
    geometry = BevGeometry(forward_offset_m=10.0, map_resolution=RES)
    m = MapMatcher(geo_map, MatcherConfig(search_m=100.0), geometry)
    true = SE2(140.0, 130.0, 0.4)
    bev, valid = bev_at(geo_map, true, forward_offset=10.0)
    r = m.register(bev, valid, SE2(136.0, 133.0, 0.4))
    assert r.accepted
    assert r.pose.distance_to(true) < 0.1


def test_bev_at_another_resolution_is_resampled(geo_map, matcher):
    true = SE2(150.0, 125.0, -0.9)
    bev, valid = bev_at(geo_map, true, res=2 * RES, size=BEV_PX // 2)  # same 51 m extent
    r = matcher.register(bev, valid, SE2(146.0, 129.0, -0.9), bev_res=2 * RES)
    assert r.accepted, r.reasons
    assert r.pose.distance_to(true) < 0.25


def test_noise_and_colour_change(geo_map, matcher):
    rng = np.random.default_rng(3)
    true = SE2(120.0, 150.0, 1.2)
    bev, valid = bev_at(geo_map, true)
    changed = 0.6 * bev[..., ::-1].astype(np.float32) + 40 + rng.normal(0, 12, bev.shape)
    changed = np.clip(changed, 0, 255).astype(np.uint8)
    r = matcher.register(changed, valid, SE2(125.0, 146.0, 1.2))
    assert r.accepted, r.reasons
    assert r.pose.distance_to(true) < 0.3


def test_200m_search(geo_map):
    # 874 px search; at 0 heading the 200 m square fits the 274.8 m map around its centre.
    m = MapMatcher(geo_map, MatcherConfig(search_m=200.0, max_jump_m=math.inf))  # 42 m off
    assert m.search_size_px == 873 or m.search_size_px == 874
    true = SE2(170.0, 110.0, 0.0)
    prior = SE2(137.4, 137.4, 0.0)
    r = m.register(*bev_at(geo_map, true), prior)
    assert r.accepted, r.reasons
    assert r.pose.distance_to(true) < 0.1


def test_widened_search_runs_on_a_decimated_grid_at_the_configured_cost(geo_map):
    m = MapMatcher(geo_map, MatcherConfig(search_m=100.0))
    wide = m.widened(200.0)
    assert wide.decimation == 2 and wide.resolution == pytest.approx(2 * RES)
    assert wide.search_size_px == m.search_size_px  # the same FFT size
    assert wide.config.max_jump_m == math.inf and m.config.max_jump_m == 25.0
    true = SE2(180.0, 100.0, 0.4)
    prior = SE2(137.4, 137.4, 0.4)  # 57 m off: outside the configured 100 m square
    bev = bev_at(geo_map, true)
    assert not m.register(*bev, prior).accepted
    r = wide.register(*bev, prior)
    assert r.accepted, r.reasons
    assert r.pose.distance_to(true) < 0.3  # sub-pixel on the 0.46 m grid
    assert m.widened(100.0).decimation == 1


def test_near_map_edge_still_works(geo_map, matcher):
    # Prior 25 m from the west edge: a quarter of the 100 m search region is off the map.
    true = SE2(40.0, 140.0, 0.3)
    bev, valid = bev_at(geo_map, true)
    assert valid.all()
    r = matcher.register(bev, valid, SE2(25.0, 136.0, 0.3))
    assert r.accepted, r.reasons
    assert r.pose.distance_to(true) < 0.1


def test_bev_partly_off_map(geo_map, matcher):
    # The vehicle 10 m from the edge: part of its BEV is off the map and invalid.
    true = SE2(10.0, 140.0, 0.0)
    bev, valid = bev_at(geo_map, true)
    assert not valid.all()
    r = matcher.register(bev, valid, SE2(14.0, 137.0, 0.0))
    assert r.accepted, r.reasons
    assert r.pose.distance_to(true) < 0.15  # integer precision across the map edge


@pytest.mark.parametrize('prior', [SE2(-30.0, 140.0, 0.0), SE2(300.0, 300.0, 1.0),
                                   SE2(1.0, 1.0, 0.785)])
def test_outside_map_rejects_cleanly(geo_map, matcher, prior):
    bev, valid = bev_at(geo_map, SE2(137.0, 137.0, 0.0))
    r = matcher.register(bev, valid, prior)
    assert not r.accepted
    assert r.reasons  # never an exception


def test_featureless_template_rejected(matcher):
    bev = np.full((BEV_PX, BEV_PX, 3), 120, np.uint8)
    r = matcher.register(bev, None, SE2(137.0, 137.0, 0.0))
    assert not r.accepted
    assert 'featureless' in r.reasons


def test_wrong_place_rejected(geo_map):
    other = make_map(texture(1200, seed=99))
    bev, valid = bev_at(other, SE2(137.0, 137.0, 0.5))
    for config in (MatcherConfig(search_m=100.0), MatcherConfig(search_m=100.0,
                                                                method='TM_CCORR_NORMED')):
        r = MapMatcher(geo_map, config).register(bev, valid, SE2(137.0, 137.0, 0.5))
        assert not r.accepted
        assert {'low_score', 'not_sharp'} & set(r.reasons)


def test_too_few_valid_rejected(geo_map, matcher):
    bev, valid = bev_at(geo_map, SE2(137.0, 137.0, 0.0))
    valid = np.zeros_like(valid)
    valid[:20, :20] = True
    r = matcher.register(bev, valid, SE2(137.0, 137.0, 0.0))
    assert r.reasons == ('too_few_valid',)


def test_ccorr_normed_method(geo_map):
    m = MapMatcher(geo_map, MatcherConfig(search_m=100.0, method='ccorr_normed'))
    true = SE2(137.3, 141.1, 0.7)
    r = m.register(*bev_at(geo_map, true), SE2(132.0, 145.0, 0.7))
    assert r.accepted, r.reasons
    assert r.pose.distance_to(true) < 0.1


def test_masked_pixels_do_not_count(geo_map, matcher):
    rng = np.random.default_rng(5)
    true = SE2(140.0, 135.0, 2.2)
    bev, valid = bev_at(geo_map, true)
    valid = valid.copy()
    valid[140:] = False          # behind the vehicle
    valid[:60, :50] = False      # and a corner
    garbage = bev.copy()
    garbage[~valid] = rng.integers(0, 256, (int((~valid).sum()), 3))
    zeros = bev.copy()
    zeros[~valid] = 0
    prior = SE2(136.0, 139.0, 2.2)
    for config in (MatcherConfig(search_m=100.0), MatcherConfig(search_m=100.0, backend='opencv'),
                   MatcherConfig(search_m=100.0, yaw_search_deg=2.0)):
        m = MapMatcher(geo_map, config)
        a = m.register(garbage, valid, prior)
        b = m.register(zeros, valid, prior)
        assert a.accepted
        assert a.pose.distance_to(true) < 0.1
        assert a.pose.as_tuple() == pytest.approx(b.pose.as_tuple(), abs=1e-6)
        assert a.score == pytest.approx(b.score, abs=1e-6)


def test_yaw_search_recovers_heading_error(geo_map):
    m = MapMatcher(geo_map, MatcherConfig(search_m=100.0, yaw_search_deg=3.0, yaw_step_deg=1.0))
    true = SE2(137.3, 141.1, 0.7)
    bev, valid = bev_at(geo_map, true)
    for err in (math.radians(2.0), math.radians(-2.0)):
        prior = SE2(133.0, 144.0, true.yaw - err)
        r = m.register(bev, valid, prior)
        assert r.accepted, r.reasons
        assert math.degrees(abs(r.heading - true.yaw)) < 0.3
        assert r.pose.distance_to(true) < 0.3
        assert r.yaw_sigma is not None and 0 < r.yaw_sigma < math.radians(1.0)
        assert r.covariance3()[2, 2] == pytest.approx(r.yaw_sigma ** 2)
    # Without the search the heading stays the prior's and the fix is worse.
    plain = MapMatcher(geo_map, MatcherConfig(search_m=100.0))
    r0 = plain.register(bev, valid, SE2(133.0, 144.0, true.yaw - math.radians(2.0)))
    assert r0.heading == pytest.approx(true.yaw - math.radians(2.0))


def test_covariance_grows_on_flat_surface():
    config = MatcherConfig(search_m=100.0, min_sigma_m=0.01, min_sharpness=0.0, min_score=0.0)
    sigmas = []
    for blur in (0.0, 12.0):
        gmap = make_map(texture(1000, seed=7, octaves=(1, 2, 4, 8, 16) if blur == 0 else (16, 32),
                                blur=blur))
        true = SE2(110.0, 115.0, 0.3)
        r = MapMatcher(gmap, config).register(*bev_at(gmap, true), SE2(106.0, 118.0, 0.3))
        sigmas.append(math.sqrt(np.linalg.eigvalsh(r.covariance).max()))
    assert sigmas[1] > 3 * sigmas[0]
    # The default floor applies to the sharp map.
    gmap = make_map(texture(1000, seed=7, octaves=(1, 2, 4, 8, 16)))
    r = MapMatcher(gmap, MatcherConfig(search_m=100.0)).register(
        *bev_at(gmap, SE2(110.0, 115.0, 0.3)), SE2(106.0, 118.0, 0.3))
    assert np.linalg.eigvalsh(r.covariance).min() == pytest.approx(0.25)


def test_a_weak_peak_gets_the_covariance_its_score_allows(geo_map):
    """Below score_cov_reference the covariance grows as (1 - s^2) / s^2 does; above it, and
    with the setting off, it is the softmax covariance alone."""
    assert score_variance_factor(0.6, 0.5) == 1.0 and score_variance_factor(0.3, 0.0) == 1.0
    assert score_variance_factor(0.3, 0.5) == pytest.approx((0.91 / 0.09) / (0.75 / 0.25))
    factors = [score_variance_factor(s, 0.5) for s in (0.2, 0.3, 0.4, 0.49)]
    assert factors == sorted(factors, reverse=True) and factors[-1] > 1.0
    true = SE2(137.3, 141.1, 0.7)
    bev, valid = bev_at(geo_map, true)
    rng = np.random.default_rng(5)
    noisy = np.clip(bev.astype(float) + rng.normal(0, 90, bev.shape), 0, 255).astype(np.uint8)
    base = MatcherConfig(search_m=80.0, min_sharpness=0.0, min_peak_ratio=1.0, min_score=0.0)
    off = MapMatcher(geo_map, base).register(noisy, valid, SE2(135.0, 143.0, 0.7))
    assert off.score < 0.5 and off.pose.distance_to(true) < 1.0
    on = MapMatcher(geo_map, replace(base, score_cov_reference=0.5)).register(
        noisy, valid, SE2(135.0, 143.0, 0.7))
    np.testing.assert_allclose(on.covariance,
                               off.covariance * score_variance_factor(off.score, 0.5))
    clean = MapMatcher(geo_map, replace(base, score_cov_reference=0.5)).register(
        bev, valid, SE2(135.0, 143.0, 0.7))
    assert clean.score > 0.5  # untouched
    np.testing.assert_allclose(clean.covariance, MapMatcher(geo_map, base).register(
        bev, valid, SE2(135.0, 143.0, 0.7)).covariance)


@pytest.mark.parametrize('yaw', [0.0, 0.6, -1.9])
def test_covariance_is_in_map_frame(yaw):
    # East-west stripes (texture varies along y only): position along x is unconstrained.
    rng = np.random.default_rng(11)
    profile = cv2.GaussianBlur(rng.standard_normal((1000, 1)).astype(np.float32), (0, 0), 3)
    gray = np.repeat(profile, 1000, axis=1)
    gray = np.clip(128 + 40 * gray / gray.std() + rng.normal(0, 1.0, gray.shape), 0, 255)
    gmap = make_map(gray.astype(np.uint8))
    config = MatcherConfig(search_m=60.0, min_sigma_m=0.01, temperature=0.05)
    true = SE2(110.0, 115.0, yaw)
    r = MapMatcher(gmap, config).register(*bev_at(gmap, true), SE2(108.0, 117.0, yaw))
    assert abs(r.pose.y - true.y) < 0.2
    vals, vecs = np.linalg.eigh(r.covariance)
    assert vals[1] > 10 * vals[0]
    assert abs(vecs[0, 1]) > 0.99  # major axis along map x (east)


def test_jump_and_mahalanobis_gates(geo_map):
    true = SE2(137.3, 141.1, 0.7)
    bev, valid = bev_at(geo_map, true)
    prior = SE2(130.0, 141.1, 0.7)
    r = MapMatcher(geo_map, MatcherConfig(search_m=100.0, max_jump_m=5.0)).register(
        bev, valid, prior)
    assert r.reasons == ('jump',)
    assert r.pose.distance_to(true) < 0.1  # still computed
    m = MapMatcher(geo_map, MatcherConfig(search_m=100.0))
    assert m.register(bev, valid, prior, prior_cov=np.eye(2) * 1.0).reasons == (
        'inconsistent_with_prior',)
    assert m.register(bev, valid, prior, prior_cov=np.eye(3) * 25.0).accepted


def test_peak_ratio_gate_on_repetitive_terrain():
    tile = texture(100, seed=4)
    gmap = make_map(np.tile(tile, (10, 10)))  # repeats every 22.9 m
    true = SE2(110.0, 115.0, 0.0)
    r = MapMatcher(gmap, MatcherConfig(search_m=100.0, min_peak_ratio=1.1)).register(
        *bev_at(gmap, true), SE2(108.0, 117.0, 0.0))
    assert 'ambiguous' in r.reasons
    # The default covariance is the peak's own precision (the gate flags the ambiguity);
    # over the whole surface, a competing peak far away inflates it.
    assert np.linalg.eigvalsh(r.covariance).max() < 1.0
    whole = MapMatcher(gmap, MatcherConfig(search_m=100.0, min_peak_ratio=1.1,
                                           cov_window_m=0.0)).register(
        *bev_at(gmap, true), SE2(108.0, 117.0, 0.0))
    assert np.linalg.eigvalsh(whole.covariance).max() > 10.0


def test_keep_surface(geo_map):
    m = MapMatcher(geo_map, MatcherConfig(search_m=100.0, keep_surface=True))
    true = SE2(137.3, 141.1, 0.7)
    r = m.register(*bev_at(geo_map, true), SE2(133.0, 144.0, 0.7))
    n = m.search_size_px - BEV_PX + 1
    assert r.surface.shape == (n, n)
    assert float(r.surface.max()) == pytest.approx(r.score)


@pytest.mark.parametrize('method', ['ccoeff_normed', 'ccorr_normed'])
def test_masked_ncc_matches_opencv(method):
    rng = np.random.default_rng(2)
    image = texture(200, seed=3).astype(np.float32)
    template = image[40:100, 50:130] + rng.normal(0, 5, (60, 80)).astype(np.float32)
    mask = np.ones(template.shape, bool)
    mask[30:, :25] = False
    flag = cv2.TM_CCOEFF_NORMED if method == 'ccoeff_normed' else cv2.TM_CCORR_NORMED
    for m in (None, mask):
        ref = cv2.matchTemplate(image, template, flag,
                                mask=None if m is None else m.astype(np.float32))
        ours = masked_ncc(image, template, m, method)
        assert ours.shape == ref.shape
        np.testing.assert_allclose(ours, ref, atol=2e-4)


def test_config_validation():
    with pytest.raises(ValueError, match='search_m'):
        MatcherConfig(search_m=-1.0)
    with pytest.raises(ValueError, match='method'):
        MatcherConfig(method='sqdiff')
    with pytest.raises(ValueError, match='yaw_step_deg'):
        MatcherConfig(yaw_step_deg=0.0)
    with pytest.raises(ValueError, match=r'min_score.*got 2'):
        MatcherConfig(min_score=2.0)
    with pytest.raises(ValueError, match='unknown matcher keys'):
        MatcherConfig.from_dict({'search': 3})
    with pytest.raises(ValueError, match=r'gray_weights.*got \(1, -1, 0\)'):
        MatcherConfig(gray_weights=(1, -1, 0))
    with pytest.raises(ValueError, match='gray_weights'):
        MatcherConfig(gray_weights=(1, 1))
    with pytest.raises(ValueError, match='map_blur_m'):
        MatcherConfig(map_blur_m=-1.0)
    with pytest.raises(ValueError, match='fusion_frames'):
        MatcherConfig(fusion_frames=0.5)
    assert MatcherConfig(gray_weights=[2, 0, 2]).gray_weights == (0.5, 0.0, 0.5)
    assert MatcherConfig(method='TM_CCORR_NORMED').method == 'ccorr_normed'
    assert list(np.degrees(MatcherConfig(yaw_search_deg=3).yaw_offsets_rad)) == pytest.approx(
        [-3, -2, -1, 0, 1, 2, 3])


def test_input_validation(geo_map, matcher):
    with pytest.raises(ValueError, match='square'):
        matcher.register(np.zeros((10, 20, 3), np.uint8), None, SE2(137.0, 137.0, 0.0))
    with pytest.raises(ValueError, match='mask'):
        matcher.register(np.zeros((20, 20, 3), np.uint8), np.ones((10, 10), bool),
                         SE2(137.0, 137.0, 0.0))
    with pytest.raises(ValueError, match='exceed'):
        MapMatcher(geo_map, MatcherConfig(search_m=40.0)).register(
            *bev_at(geo_map, SE2(137.0, 137.0, 0.0)), SE2(137.0, 137.0, 0.0))


def _same_result(a, b) -> None:
    assert a.accepted == b.accepted and a.reasons == b.reasons
    assert a.pose == b.pose
    for x, y in ((a.score, b.score), (a.psr, b.psr), (a.peak_ratio, b.peak_ratio)):
        assert x == y or (math.isnan(x) and math.isnan(y))
    np.testing.assert_array_equal(a.covariance, b.covariance)


@pytest.mark.parametrize('case', ['full', 'masked', 'near_edge', 'outside', 'yaw_search',
                                  'wrong_hint'])
def test_prepared_search_gives_identical_results(geo_map, case):
    """The localizer prepares the map side in a second thread: never a different answer."""
    cfg = MatcherConfig(search_m=100.0, yaw_search_deg=2.0 if case == 'yaw_search' else 0.0)
    m = MapMatcher(geo_map, cfg)
    true = SE2(40.0 if case == 'near_edge' else 137.0, 140.0, 0.4)
    prior = SE2(-30.0, 140.0, 0.0) if case == 'outside' else SE2(true.x + 3, true.y - 2, 0.4)
    bev, valid = bev_at(geo_map, true)
    if case == 'masked':
        valid = valid.copy()
        valid[:, :60] = False
    full_hint = case != 'wrong_hint' and case != 'masked'
    prepared = m.prepare(prior, full_template=full_hint if case != 'wrong_hint' else False)
    assert (prepared.search is None) == (case == 'outside')
    _same_result(m.register(bev, valid, prior, prepared=prepared), m.register(bev, valid, prior))


def test_prepared_search_for_another_prior_is_not_used(geo_map, matcher):
    true = SE2(137.0, 140.0, 0.0)
    bev, valid = bev_at(geo_map, true)
    stale = matcher.prepare(SE2(60.0, 60.0, 1.0))
    r = matcher.register(bev, valid, SE2(139.0, 138.0, 0.0), prepared=stale)
    assert r.accepted and r.pose.distance_to(true) < 0.1


def test_gray_weights_and_map_blur_define_the_matched_map(geo_map):
    red = MapMatcher(geo_map, MatcherConfig(search_m=100.0, gray_weights=(1, 0, 0)))
    np.testing.assert_array_equal(red.gray_map.image, geo_map.image[..., 0])
    blurred = MapMatcher(geo_map, MatcherConfig(search_m=100.0, gray_weights=(1, 0, 0),
                                                map_blur_m=2.0))
    expect = cv2.GaussianBlur(geo_map.image[..., 0], (0, 0), 2.0 / RES)
    assert np.abs(blurred.gray_map.image.astype(int) - expect).max() <= 1
    # Matching on red only still recovers the offset (the BEV's red channel is the map's).
    true = SE2(137.3, 141.1, 0.4)
    r = red.register(*bev_at(geo_map, true), SE2(true.x - 4.0, true.y + 3.0, true.yaw))
    assert r.accepted and r.pose.distance_to(true) < 0.1


def test_matching_on_the_channel_that_carries_the_terrain():
    """The terrain is in red; green holds texture that the BEV does not show (like a smooth
    render). Luma is led astray by the green texture, red is not."""
    terrain, clutter = texture(900, seed=5), texture(900, seed=6, octaves=(1, 2))
    rgb = np.ascontiguousarray(np.stack([terrain, clutter, np.full_like(terrain, 90)], -1))
    geo = GeoMap.create(rgb, RES, (589000.0, 4477000.0), 'EPSG:32617')
    true = SE2(103.0, 97.0, 0.2)
    bev, valid = bev_at(geo, true)
    bev[..., 1] = 128  # the render has no green texture
    prior = SE2(true.x + 6.0, true.y - 5.0, true.yaw)
    luma = MapMatcher(geo, MatcherConfig(search_m=100.0)).register(bev, valid, prior)
    red = MapMatcher(geo, MatcherConfig(search_m=100.0, gray_weights=(1, 0, 0))).register(
        bev, valid, prior)
    assert red.pose.distance_to(true) < 0.1
    assert red.score > luma.score + 0.2


def test_fusion_needs_the_odometry_and_repeats_a_steady_match(geo_map):
    from bevrender_ros.fusion import SurfaceFusion
    m = MapMatcher(geo_map, MatcherConfig(search_m=100.0, fusion_frames=5))
    true = SE2(137.3, 141.1, 0.7)
    bev, valid = bev_at(geo_map, true)
    prior = SE2(true.x + 3.0, true.y - 2.0, true.yaw)
    fusion = SurfaceFusion(5)
    with pytest.raises(ValueError, match='odom_pose'):
        m.register(bev, valid, prior, fusion=fusion)
    single = m.register(bev, valid, prior)
    for _ in range(3):  # a standing vehicle: the same frame again and again
        fused = m.register(bev, valid, prior, fusion=fusion, odom_pose=SE2(1.0, 2.0, 0.3))
        assert fused.accepted and fused.pose.distance_to(single.pose) < 0.02
        assert fused.score == pytest.approx(single.score, abs=1e-4)


def _shadowed(rgb: np.ndarray, seed: int, shift_px: tuple[int, int] = (0, 0)) -> np.ndarray:
    """``rgb`` under blobs of shadow (all channels x 0.45, like a tree's), moved by
    ``shift_px`` (rows, columns): the same trees under another sun."""
    rng = np.random.default_rng(seed)
    blobs = cv2.GaussianBlur(rng.standard_normal(rgb.shape[:2]).astype(np.float32), (0, 0), 25)
    shade = np.roll(blobs > blobs.std() * 0.5, shift_px, axis=(0, 1))
    return np.where(shade[..., None], rgb * 0.45, rgb).astype(np.uint8)


def test_a_chromaticity_match_is_not_pulled_by_shadows_of_another_sun():
    """Map and BEV of the same ground whose shadows fell 4.6 m apart (20 px): matched on luma
    the peak follows the shadows; on the chromaticity it stays on the ground."""
    # Faint brightness texture, the ground's make-up in its colour (green share), strong shadows.
    ground = 150.0 + 0.2 * (texture(900, seed=4).astype(np.float32) - 128.0)
    tint = 1.0 + 0.004 * (texture(900, seed=6).astype(np.float32) - 128.0)
    rgb = np.clip(np.stack([ground * 0.8, ground * tint, ground * 0.5], -1), 0, 255)
    aerial = GeoMap.create(_shadowed(rgb, 5), RES, (589000.0, 4477000.0), 'EPSG:32617')
    seen = GeoMap.create(_shadowed(rgb, 5, (20, 0)), RES, (589000.0, 4477000.0), 'EPSG:32617')
    true = SE2(100.0, 100.0, 0.3)
    bev, valid = bev_at(seen, true)
    errors = {}
    for chroma in (False, True):
        config = MatcherConfig(search_m=80.0, gray_weights=(0.0, 1.0, 0.0),
                               gray_chromaticity=chroma)
        match = MapMatcher(aerial, config).register(bev, valid, true)
        errors[chroma] = match.pose.distance_to(true)
    assert errors[True] < 0.5 and errors[False] > 2.0, errors


def test_the_cross_check_rejects_a_luma_peak_that_shadows_pulled_off():
    """The scene above: matched on the green channel the peak follows the shadows, 4.6 m off;
    the cross-check on the green share puts the ground elsewhere and rejects the fix. Where
    the shadows agree, both cues agree and the fix passes."""
    ground = 150.0 + 0.2 * (texture(900, seed=4).astype(np.float32) - 128.0)
    tint = 1.0 + 0.004 * (texture(900, seed=6).astype(np.float32) - 128.0)
    rgb = np.clip(np.stack([ground * 0.8, ground * tint, ground * 0.5], -1), 0, 255)
    aerial = GeoMap.create(_shadowed(rgb, 5), RES, (589000.0, 4477000.0), 'EPSG:32617')
    true = SE2(100.0, 100.0, 0.3)
    config = MatcherConfig(search_m=80.0, gray_weights=(0.0, 1.0, 0.0), cross_check_m=1.5)
    matcher = MapMatcher(aerial, config)
    for shift, ok in (((20, 0), False), ((0, 0), True)):
        seen = GeoMap.create(_shadowed(rgb, 5, shift), RES, (589000.0, 4477000.0),
                             'EPSG:32617')
        bev, valid = bev_at(seen, true)
        prepared = matcher.prepare(true, full_template=True)
        match = matcher.register(bev, valid, true, prepared=prepared)
        assert match.accepted is ok, (shift, match.reasons, match.cross_check_m)
        if ok:
            assert match.cross_check_m < 0.5
        else:
            assert match.reasons == ('cross_check',) and match.cross_check_m > 2.0
            assert match.pose.distance_to(true) > 2.0
    # Off, the shadowed fix is accepted as before; the widened matcher keeps the cross-check.
    off = MapMatcher(aerial, replace(config, cross_check_m=0.0))
    seen = GeoMap.create(_shadowed(rgb, 5, (20, 0)), RES, (589000.0, 4477000.0), 'EPSG:32617')
    bev, valid = bev_at(seen, true)
    assert off.register(bev, valid, true).accepted
    assert matcher.widened(160.0).register(bev, valid, true).reasons == ('cross_check',)


def test_a_second_renderers_bev_cross_checks_a_fused_fix():
    """``check_view``: the cross-check matches another renderer's BEV of the frame, and so
    also checks the fix of a fused surface; without it a fused fix is not cross-checked. The
    shadow scene above: the BEV matched is the shadowed one (4.6 m off on green), the second
    cue sees the ground where it is (accepted) or shadowed again (rejected)."""
    from bevrender_ros.fusion import SurfaceFusion
    ground = 150.0 + 0.2 * (texture(900, seed=4).astype(np.float32) - 128.0)
    tint = 1.0 + 0.004 * (texture(900, seed=6).astype(np.float32) - 128.0)
    rgb = np.clip(np.stack([ground * 0.8, ground * tint, ground * 0.5], -1), 0, 255)
    aerial = GeoMap.create(_shadowed(rgb, 5), RES, (589000.0, 4477000.0), 'EPSG:32617')
    true = SE2(100.0, 100.0, 0.3)
    shadowed = GeoMap.create(_shadowed(rgb, 5, (20, 0)), RES, (589000.0, 4477000.0),
                             'EPSG:32617')
    bev, valid = bev_at(shadowed, true)
    right = bev_at(aerial, true)
    config = MatcherConfig(search_m=80.0, gray_weights=(0.0, 1.0, 0.0), cross_check_m=1.5,
                           fusion_frames=5)
    matcher = MapMatcher(aerial, config)
    odom = SE2(1.0, 2.0, 0.3)
    unchecked = matcher.register(bev, valid, true, fusion=SurfaceFusion(5), odom_pose=odom)
    assert unchecked.accepted and unchecked.pose.distance_to(true) > 2.0
    assert math.isnan(unchecked.cross_check_m)
    # The second renderer puts the ground 4.6 m from the fused fix: rejected. It is asked for
    # its view at the fix it checks (where it finds the terrain to project onto).
    asked: list[SE2] = []
    vetoed = matcher.register(bev, valid, true, fusion=SurfaceFusion(5), odom_pose=odom,
                              check_view=lambda fix: (asked.append(fix), right)[1])
    assert vetoed.reasons == ('cross_check',) and vetoed.cross_check_m > 2.0
    assert len(asked) == 1 and asked[0].distance_to(vetoed.pose) < 1e-9
    # Where both see the same ground, the fused fix passes.
    agreed = matcher.register(*right, true, fusion=SurfaceFusion(5), odom_pose=odom,
                              check_view=lambda _fix: right)
    assert agreed.accepted and agreed.cross_check_m < 0.5


def test_a_refined_fix_takes_the_second_cues_peak_and_covariance():
    """``cross_check_refine``: the BEV matched is the ground 1.1 m to the side of the vehicle
    (a smooth render's bias), the second renderer's BEV shows it where it is; the fix passes
    the cross-check and takes the second cue's peak and that peak's own covariance (its scale
    and floor). Off, the fix stays where the first cue put it; a vetoed fix is not moved."""
    rgb = np.stack([texture(900, seed=s).astype(np.uint8) for s in (4, 6, 8)], -1)
    aerial = GeoMap.create(rgb, RES, (589000.0, 4477000.0), 'EPSG:32617')
    true = SE2(100.0, 100.0, 0.3)
    beside = bev_at(aerial, true @ SE2(0.0, 1.1, 0.0))
    right = bev_at(aerial, true)
    config = MatcherConfig(search_m=80.0, gray_weights=(0.0, 1.0, 0.0), cross_check_m=2.0,
                           cross_check_min_sigma_m=0.07)
    plain = MapMatcher(aerial, config).register(*beside, true, check_view=lambda _fix: right)
    assert plain.accepted and 0.9 < plain.pose.distance_to(true) < 1.3
    refined = MapMatcher(aerial, replace(config, cross_check_refine=True)).register(
        *beside, true, check_view=lambda _fix: right)
    assert refined.accepted and refined.pose.distance_to(true) < 0.15
    # A caller that says the check's BEV does not stand on the terrain keeps the fix.
    kept = MapMatcher(aerial, replace(config, cross_check_refine=True)).register(
        *beside, true, check_view=lambda _fix: right, refine=False)
    assert kept.accepted and kept.pose.distance_to(plain.pose) < 1e-9
    assert refined.pose.yaw == plain.pose.yaw
    sigmas = np.sqrt(np.linalg.eigvalsh(refined.covariance))
    assert sigmas.min() == pytest.approx(0.07, rel=1e-3), sigmas  # the check's floor
    assert np.all(sigmas < np.sqrt(np.linalg.eigvalsh(plain.covariance)))
    # Beyond cross_check_m the fix is vetoed and keeps the first cue's position.
    far = bev_at(aerial, true @ SE2(0.0, 3.0, 0.0))
    vetoed = MapMatcher(aerial, replace(config, cross_check_refine=True)).register(
        *far, true, check_view=lambda _fix: right)
    assert vetoed.reasons == ('cross_check',) and vetoed.pose.distance_to(true) > 2.5


def test_a_check_whose_luma_peak_lies_elsewhere_does_not_count():
    """``cross_check_confirm_m``: the check view is the ground where the vehicle is, but half
    of it lies in shadows cast by something 2 m to the side (brightness x 0.25). Shadows keep
    the green share, so the check's peak is right and, unconfirmed, the fix passes and is
    refined; the view's luma peak is pulled 2 m towards the shadows, so confirmed within
    0.5 m the check does not count and the fix is vetoed. Unshadowed, both cues agree and the
    fix takes the luma peak."""
    rgb = np.stack([texture(900, seed=s).astype(np.uint8) for s in (4, 6, 8)], -1)
    aerial = GeoMap.create(rgb, RES, (589000.0, 4477000.0), 'EPSG:32617')
    true = SE2(100.0, 100.0, 0.3)
    beside = bev_at(aerial, true @ SE2(0.0, 1.1, 0.0))
    right, valid = bev_at(aerial, true)
    caster, _ = bev_at(aerial, true @ SE2(0.0, 2.0, 0.0))
    caster_luma = caster.astype(np.float32) @ np.array([0.299, 0.587, 0.114], np.float32)
    shade = np.where(caster_luma > np.median(caster_luma), 1.0, 0.25)[..., None]
    shaded = (right.astype(np.float32) * shade).astype(np.uint8)
    config = MatcherConfig(search_m=80.0, gray_weights=(0.0, 1.0, 0.0), cross_check_m=2.0,
                           cross_check_cue='ipm', cross_check_refine=True)
    unconfirmed = MapMatcher(aerial, config).register(*beside, true,
                                                      check_view=lambda _fix: (shaded, valid))
    assert unconfirmed.accepted and unconfirmed.pose.distance_to(true) < 0.15
    confirming = MapMatcher(aerial, replace(config, cross_check_confirm_m=0.5))
    vetoed = confirming.register(*beside, true, check_view=lambda _fix: (shaded, valid))
    assert vetoed.reasons == ('cross_check',) and 0.9 < vetoed.pose.distance_to(true) < 1.3
    agreed = confirming.register(*beside, true, check_view=lambda _fix: (right, valid))
    assert agreed.accepted and agreed.pose.distance_to(true) < 0.15
    # Confirmed, the fix is the luma peak's, with that peak's covariance, not the green-share
    # peak that the unconfirmed check gives.
    green = MapMatcher(aerial, config).register(*beside, true,
                                                check_view=lambda _fix: (right, valid))
    luma = confirming._confirm_checker().register(right, valid, green.pose)  # as register does
    assert agreed.pose.distance_to(luma.pose) < 1e-9
    np.testing.assert_allclose(agreed.covariance, luma.covariance, rtol=1e-9)
    assert agreed.pose.distance_to(green.pose) > 1e-3  # deterministic: a seeded texture


def test_cross_check_config():
    with pytest.raises(ValueError, match='cross_check_m'):
        MatcherConfig(cross_check_m=-1.0)
    with pytest.raises(ValueError, match='cross_check_cue'):
        MatcherConfig(cross_check_cue='network')
    with pytest.raises(ValueError, match='cross_check_gray_weights'):
        MatcherConfig(cross_check_gray_weights=(0.0, 0.0, 0.0))
    assert MatcherConfig(cross_check_gray_weights=[0, 2, 2]).cross_check_gray_weights == (
        0.0, 0.5, 0.5)
    for name in ('cross_check_cov_scale', 'cross_check_min_sigma_m'):
        with pytest.raises(ValueError, match=name):
            MatcherConfig(**{name: 0.0})
    with pytest.raises(ValueError, match="cross_check_confirm_m: needs cross_check_cue 'ipm'"):
        MatcherConfig(cross_check_m=1.5, cross_check_confirm_m=0.5)
    with pytest.raises(ValueError, match='cross_check_confirm_m'):
        MatcherConfig(cross_check_cue='ipm', cross_check_confirm_m=-0.5)
