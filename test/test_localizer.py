"""The ROS-free localizer core with temporal fusion: fixes follow the truth, history resets."""

from __future__ import annotations

import math
from typing import Iterator

import numpy as np
import pytest

from bevrender_ros.geometry import BevGeometry, SE2
from bevrender_ros.localizer import FrameResult, Localizer
from bevrender_ros.maps import crop_heading_up, GeoMap
from bevrender_ros.matcher_config import MatcherConfig


class MapCropRenderer:
    """A perfect renderer: the map crop at the true pose (set before each frame)."""

    name = 'map-crop'

    def __init__(self, geo_map: GeoMap) -> None:
        self.geo_map = geo_map
        self.geometry = BevGeometry(render_size=96, map_resolution=geo_map.resolution)
        self.truth = SE2()
        self.resets = 0

    def render(self, images, odom_pose=None, stamp_ns=None):
        return crop_heading_up(self.geo_map, self.truth, self.geometry.render_size,
                               self.geometry.map_resolution)

    def reset(self) -> None:
        self.resets += 1


def _drive(loc: Localizer, renderer: MapCropRenderer, truth: SE2, odom: SE2,
           frames: int) -> Iterator[tuple[SE2, SE2, FrameResult]]:
    """Drive 2 m and 0.05 rad a frame from ``truth`` / ``odom``, one frame a second; yields
    ``(truth, odom, result)`` of each frame, the first at the start pose."""
    for k in range(frames):
        if k:
            step = SE2(2.0, 0.0, 0.05)
            truth, odom = truth @ step, odom @ step
        renderer.truth = truth
        yield truth, odom, loc.process_images([], 1_000_000_000 * (k + 1), odom)


def test_fused_fixes_follow_the_truth_and_history_resets(small_map: GeoMap) -> None:
    renderer = MapCropRenderer(small_map)
    loc = Localizer(small_map, renderer, MatcherConfig(search_m=120.0, fusion_frames=5), None)
    assert loc.fusion is not None and loc.fusion.empty
    truth, odom = SE2(200.0, 250.0, 0.5), SE2(10.0, -4.0, 1.0)
    vio_error = SE2(3.0, -2.0, 0.0)  # VIO is 3.6 m off: the search must find the truth
    loc.set_pose(truth @ vio_error, odom, np.diag([9.0, 9.0, 0.01]))
    for truth, odom, result in _drive(loc, renderer, truth, odom, 6):
        assert result.fix is not None, result.match.reasons
        assert result.fix.distance_to(truth) < 0.3
    assert not loc.fusion.empty
    loc.set_pose(truth, odom, np.eye(3))
    assert loc.fusion.empty
    loc.process_images([], 10_000_000_000, odom)
    loc.reset()
    assert loc.fusion.empty and renderer.resets == 3  # two set_pose, one reset


def test_no_fusion_state_when_each_frame_is_alone(small_map: GeoMap) -> None:
    loc = Localizer(small_map, MapCropRenderer(small_map), MatcherConfig(search_m=120.0), None)
    assert loc.fusion is None


def test_update_matcher_switches_gates_and_fusion_but_not_the_map_copy(small_map: GeoMap) -> None:
    from dataclasses import replace
    loc = Localizer(small_map, MapCropRenderer(small_map), MatcherConfig(search_m=120.0), None)
    assert loc.fusion is None
    loc.update_matcher(replace(loc.matcher.config, search_m=80.0, fusion_frames=5.0))
    assert loc.matcher.config.search_m == 80.0 and loc.fusion.frames == 5.0
    loc.update_matcher(replace(loc.matcher.config, fusion_frames=1.0))
    assert loc.fusion is None
    with pytest.raises(ValueError, match='gray_weights cannot change while running'):
        loc.update_matcher(replace(loc.matcher.config, gray_weights=(1.0, 0.0, 0.0)))
    assert loc.matcher.config.gray_weights != (1.0, 0.0, 0.0)


def test_every_frame_without_a_fix_says_why(small_map: GeoMap) -> None:
    """The supervisor's reasons reach the frame result (the node counts them by name)."""
    from bevrender_ros.filtering import FilterConfig
    from bevrender_ros.supervisor_config import SupervisorConfig
    renderer = MapCropRenderer(small_map)
    loc = Localizer(small_map, renderer, MatcherConfig(search_m=120.0), FilterConfig(),
                    supervisor_config=SupervisorConfig(confirm_fixes=2, fusion_frames=1.0))
    truth, odom = SE2(200.0, 250.0, 0.5), SE2(10.0, -4.0, 1.0)
    loc.set_pose(truth, odom, np.diag([9.0, 9.0, 0.01]))
    reasons = []
    for truth, odom, result in _drive(loc, renderer, truth, odom, 4):
        assert (result.fix is None) == bool(result.rejection)
        reasons.append(result.rejection)
    # The first fix waits for a second that agrees with it; then every frame gives a fix.
    assert reasons == ['unconfirmed', '', '', '']
    renderer.truth = SE2(0.0, 0.0, 0.0)  # a blank corner: the matcher's gates say why
    result = loc.process_images([], 9_000_000_000, odom)
    assert result.fix is None and result.rejection == result.match.reason != ''


class OffsetCropRenderer(MapCropRenderer):
    """A renderer whose BEV is the map crop ``offset`` away from the truth (a biased render)."""

    def __init__(self, geo_map: GeoMap, truth_of: MapCropRenderer, offset: SE2) -> None:
        super().__init__(geo_map)
        self.truth_of, self.offset = truth_of, offset

    def render(self, images, odom_pose=None, stamp_ns=None):
        self.truth = self.truth_of.truth @ self.offset
        return super().render(images, odom_pose, stamp_ns)


def _biased_run(geo_map: GeoMap, offset_m: float, checked: bool = True,
                lost_by_silence: bool | None = None) -> list:
    """40 frames of a render biased ``offset_m`` ahead, its fused fixes cross-checked (with
    ``checked``) against an exact second renderer; ``lost_by_silence`` (True / False):
    declared lost first, for want of fixes / by disagreeing fixes."""
    loc, check, truth0, odom0 = _biased_localizer(geo_map, offset_m, checked)
    if lost_by_silence is not None:
        loc.supervisor.declare_lost('test', silence=lost_by_silence)
    return list(_drive(loc, check, truth0, odom0, 40))


def _biased_localizer(geo_map: GeoMap, offset_m: float, checked: bool
                      ) -> tuple[Localizer, MapCropRenderer, SE2, SE2]:
    """The localizer of :func:`_biased_run` at its initial pose, the exact renderer, and the
    start's truth and odom poses."""
    from bevrender_ros.filtering import FilterConfig
    truth0, odom0 = SE2(200.0, 250.0, 0.5), SE2(10.0, -4.0, 1.0)
    config = MatcherConfig(search_m=120.0, fusion_frames=5, cross_check_m=1.5,
                           gray_weights=(0.0, 1.0, 0.0))
    check = MapCropRenderer(geo_map)
    biased = OffsetCropRenderer(geo_map, check, SE2(offset_m, 0.0, 0.0))
    loc = Localizer(geo_map, biased, config, FilterConfig(),
                    check_renderer=check if checked else None)
    loc.set_pose(truth0, odom0, np.diag([9.0, 9.0, 0.01]))
    return loc, check, truth0, odom0


def test_every_cross_check_verdict_reaches_the_supervisor(small_map: GeoMap) -> None:
    """The supervisor weighs a jump by the share of its peaks that passed the cross-check
    (``supervisor.min_check_share``): each verdict reaches it, and /diagnostics counts them."""
    from bevrender_ros.filtering import FilterConfig
    for offset_m in (0.0, 3.0):
        loc, check, truth0, odom0 = _biased_localizer(small_map, offset_m, True)
        run = [r for _, _, r in _drive(loc, check, truth0, odom0, 20)]
        judged = [r for r in run if not math.isnan(r.match.cross_check_m)]
        passed = sum('cross_check' not in r.match.reasons for r in judged)
        assert len(judged) >= 15 and (passed >= 15 if offset_m == 0 else passed == 0)
        assert loc.diagnostics()['cross_check_passed'] == f'{passed} of {len(judged)}'
    loc, *_ = _biased_localizer(small_map, 0.0, False)
    assert 'cross_check_passed' in loc.diagnostics()
    # None without a cross-check, nor where the fix takes the second cue's peak (refine).
    for config in (MatcherConfig(search_m=120.0),
                   MatcherConfig(search_m=120.0, cross_check_m=1.5, cross_check_refine=True)):
        renderer = MapCropRenderer(small_map)
        other = Localizer(small_map, renderer, config, FilterConfig())
        renderer.truth = SE2(200.0, 250.0, 0.5)
        other.set_pose(renderer.truth, SE2(), np.diag([9.0, 9.0, 0.01]))
        result = other.process_images([], 1_000_000_000, SE2())
        assert math.isnan(result.match.cross_check_m) != (config.cross_check_m > 0)
        assert 'cross_check_passed' not in other.diagnostics()
        assert other.supervisor.n_checked == 0


def test_a_second_renderer_vetoes_biased_fused_fixes_without_declaring_lost(
        small_map: GeoMap) -> None:
    """``check_renderer``: fused fixes of a render biased 3 m are cross-checked against a
    second renderer's BEV of each frame and rejected; being near the estimate (they pass the
    prior's gates), they are no evidence that it is wrong: the state is never 'lost' and the
    filtered pose stays with VIO. Without the second renderer they are fused."""
    runs = {checked: _biased_run(small_map, 3.0, checked) for checked in (True, False)}
    checked_run = runs[True]
    assert {r.state for _, _, r in checked_run} <= {'localizing', 'degraded'}
    assert all(r.fix is None for _, _, r in checked_run)
    assert sum(r.match.reasons == ('cross_check',) for _, _, r in checked_run) >= 35
    assert max(r.filtered.distance_to(t) for t, _, r in checked_run) < 0.5  # VIO is exact
    assert sum(r.fix is not None for _, _, r in runs[False]) >= 20
    assert runs[False][-1][2].filtered.distance_to(runs[False][-1][0]) > 1.5


def test_fixes_the_second_renderer_vetoes_never_re_acquire(small_map: GeoMap) -> None:
    """With a second renderer (the network's IPM check), a fix it vetoes is no evidence of
    where the vehicle is, neither while lost for want of fixes nor while lost because agreeing
    fixes contradicted the estimate: a run of the render's own peaks 8 m off, all agreeing,
    must not replace a right estimate (on the held-out orthophoto, fused network peaks did
    that, 13-17 m off). The filtered pose stays with VIO."""
    for silence in (True, False):
        run = _biased_run(small_map, 8.0, lost_by_silence=silence)
        assert {r.state for _, _, r in run} == {'lost'}, silence
        assert all(r.fix is None for _, _, r in run)
        assert max(r.filtered.distance_to(t) for t, _, r in run) < 0.5  # VIO is exact


def test_the_check_view_stands_on_the_terrain_under_the_fix_it_checks(
        small_map: GeoMap) -> None:
    """The second renderer's BEV is projected onto the terrain under the fix being checked,
    not under the search centre: on a kidnapped start the two lie 80 m apart."""
    from bevrender_ros.geometry import Tilt

    class Terrain:
        def __init__(self) -> None:
            self.asked: list[SE2] = []

        def points(self, pose: SE2, tilt: Tilt) -> np.ndarray:
            self.asked.append(pose)
            return np.zeros((4, 4, 3))

    truth, odom = SE2(200.0, 250.0, 0.5), SE2(10.0, -4.0, 1.0)
    check = MapCropRenderer(small_map)
    biased = OffsetCropRenderer(small_map, check, SE2(1.0, 0.0, 0.0))
    loc = Localizer(small_map, biased, MatcherConfig(search_m=120.0, cross_check_m=1.5,
                                                     gray_weights=(0.0, 1.0, 0.0)),
                    None, check_renderer=check)
    loc.terrain = terrain = Terrain()
    prior = truth @ SE2(0.0, 20.0, 0.0)   # the search centre 20 m beside the vehicle
    loc.set_pose(prior, odom, np.diag([400.0, 400.0, 0.01]))
    check.truth = truth
    result = loc.process_images([], 1_000_000_000, odom, tilt=Tilt(0.0, 0.0))
    assert result.match.pose.distance_to(truth) < 1.5, result.match.reasons
    assert terrain.asked[0].distance_to(prior) < 1e-9             # the search's own BEV
    assert terrain.asked[-1].distance_to(result.match.pose) < 2.0  # the check's, at the fix
    assert len(terrain.asked) == 2


def test_fixes_are_refined_by_the_check_only_on_the_terrain(small_map: GeoMap) -> None:
    """``cross_check_refine``: a render biased 1 m ahead, cross-checked (1.5 m) against an
    exact second renderer, without the filter. Where the frame's BEVs stand on the terrain
    (a DEM under the search centre), each fix takes the check's peak; on the plane of
    ``base_link`` (no DEM) the check still vetoes, but the fix keeps its own peak."""
    truth0, odom0 = SE2(200.0, 250.0, 0.5), SE2(10.0, -4.0, 1.0)
    config = MatcherConfig(search_m=120.0, cross_check_m=1.5, cross_check_refine=True,
                           gray_weights=(0.0, 1.0, 0.0))
    errors = {}
    for on_terrain in (False, True):
        check = MapCropRenderer(small_map)
        biased = OffsetCropRenderer(small_map, check, SE2(1.0, 0.0, 0.0))
        loc = Localizer(small_map, biased, config, None, check_renderer=check)
        if on_terrain:
            # A ground under the search, as with a DEM (the crop renderers ignore it).
            loc._ground = lambda prior, tilt: np.zeros((4, 4))
        loc.set_pose(truth0, odom0, np.diag([9.0, 9.0, 0.01]))
        runs = [(t, r) for t, _, r in _drive(loc, check, truth0, odom0, 8)]
        assert all(r.fix is not None for _, r in runs), [r.match.reasons for _, r in runs]
        errors[on_terrain] = [r.fix.distance_to(t) for t, r in runs]
    assert min(errors[False]) > 0.8 and max(errors[True]) < 0.3, errors


def test_the_check_renderer_must_render_the_same_geometry(small_map: GeoMap) -> None:
    other = MapCropRenderer(small_map)
    other.geometry = BevGeometry(render_size=64, map_resolution=small_map.resolution)
    with pytest.raises(ValueError, match='geometry'):
        Localizer(small_map, MapCropRenderer(small_map), MatcherConfig(), None,
                  check_renderer=other)
