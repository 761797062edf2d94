"""Integrity: decorrelated fixes, sequence consistency, states, lost -> re-acquired."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bevrender_ros.filtering import CorrectionFilter, FilterConfig
from bevrender_ros.geometry import BevGeometry, SE2
from bevrender_ros.consistency import consistent_cluster, window_consistency
from bevrender_ros.integrity import FixSupervisor
from bevrender_ros.localizer import Localizer
from bevrender_ros.maps import crop_heading_up, GeoMap
from bevrender_ros.matcher_config import MatcherConfig
from bevrender_ros.supervisor_config import SupervisorConfig
from test.conftest import textured_image

FIX_COV = np.diag([1.0, 1.0])


def drive(sup: FixSupervisor, n: int, fix_of, step: SE2 = SE2(1.0, 0.0, 0.0),
          odom: SE2 = SE2(), truth: SE2 = SE2(), dt: float = 1.0 / 3.0):
    """Drive ``n`` frames; ``fix_of(k, truth)`` gives the fix (or None). Returns the states,
    the fused flags and the final (odom, truth)."""
    states, fused = [], []
    for k in range(n):
        odom, truth = odom @ step, truth @ step
        sup.predict(odom, dt)
        fix = fix_of(k, truth)
        if fix is None:
            sup.no_fix()
            fused.append(False)
        else:
            fused.append(sup.offer(fix, FIX_COV, odom))
        states.append(sup.state)
    return states, fused, odom, truth


def test_implied_correction_and_window_consistency():
    corr = SE2(5.0, -3.0, 0.2)
    odom = SE2(10.0, 4.0, 1.0)
    fix = corr @ odom
    filt = CorrectionFilter()
    filt.reset(SE2(0.0, 0.0, 0.2), np.eye(3))
    np.testing.assert_allclose(filt.implied_correction(fix, odom), [5.0, -3.0], atol=1e-12)
    pts = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    covs = np.stack([np.eye(2)] * 3)
    chi2, dof, mean, mean_cov = window_consistency(pts, covs, np.zeros(3))
    assert dof == 4
    np.testing.assert_allclose(mean, [1 / 3, 1 / 3])
    np.testing.assert_allclose(mean_cov, np.eye(2) / 3)
    assert chi2 == pytest.approx(4 / 3)
    chi2_drift, *_ = window_consistency(pts, covs, np.ones(3))
    assert chi2_drift == pytest.approx(chi2 / 2)


def test_consistent_cluster_finds_the_agreeing_fixes_among_outliers():
    rng = np.random.default_rng(4)
    good = rng.normal([50.0, -20.0], 0.5, (8, 2))
    bad = rng.uniform(-100, 100, (7, 2))
    pts = np.concatenate([good, bad])[rng.permutation(15)]
    covs = np.stack([np.eye(2) * 0.25] * 15)
    members = consistent_cluster(pts, covs, np.arange(15.0), 0.05, 0.999)
    assert len(members) == 8
    np.testing.assert_allclose(pts[members].mean(axis=0), [50.0, -20.0], atol=0.5)
    assert consistent_cluster(np.zeros((0, 2)), np.zeros((0, 2, 2)), np.zeros(0), 0.1,
                              0.99) == []


def test_consistent_fixes_are_fused_and_decorrelated():
    sup = FixSupervisor(FilterConfig(), SupervisorConfig(fusion_frames=10, correlation_m=5.0))
    sup.set_pose(SE2(), SE2(), np.diag([9.0, 9.0, 0.01]))
    assert sup.state == 'localizing'
    rng = np.random.default_rng(0)
    states, fused, *_ = drive(sup, 40, lambda k, t: t @ SE2(*rng.normal(0, 1, 2), 0.0))
    # The first fixes wait for an independent (N / 2 = 5 frames later) one to confirm them.
    assert not any(fused[:5]) and sum(fused) >= 33 and states[-1] == 'localizing'
    # Fixes every frame of surfaces fused over 10 frames: each weighs a fifth (N / 2).
    assert sup.last_inflation == pytest.approx(5.0)


def test_a_lone_fix_waits_for_an_independent_one_that_agrees_with_it():
    sup = FixSupervisor(FilterConfig(), SupervisorConfig())
    sup.set_pose(SE2(), SE2(), np.diag([400.0, 400.0, 0.01]))  # a vague prior: no gate help
    before = sup.filter.correction
    # 12 m off, alone, then one that contradicts it: neither moves the filter.
    _, fused, odom, truth = drive(sup, 2, lambda k, t: t @ SE2(12.0 if k == 0 else -3.0, 0.0,
                                                               0.0))
    assert not any(fused) and sup.last_rejection == 'inconsistent_sequence'
    assert sup.filter.correction.distance_to(before) < 1e-9
    # Two that agree: the second is fused (the first confirmed it).
    _, fused, *_ = drive(sup, 2, lambda k, t: t @ SE2(2.0, 0.0, 0.0), odom=odom, truth=truth)
    assert fused == [False, True] and sup.last_rejection == ''
    assert SupervisorConfig(confirm_fixes=1).confirm_fixes == 1
    with pytest.raises(ValueError, match='confirm_fixes'):
        SupervisorConfig(confirm_fixes=1.5)


def test_after_a_stretch_without_fixes_a_jump_needs_fresh_fixes_spread_out_to_confirm_it():
    """An old fused fix, widened by the drift model over 60 m without fixes, agrees with a
    fix 7 m off; it must not confirm it alone, nor must the next frame's fix, which sees the
    same terrain: fresh fixes spread over ``confirm_span_m`` must."""
    sup = FixSupervisor(FilterConfig(), SupervisorConfig())
    sup.set_pose(SE2(), SE2(), np.diag([1.0, 1.0, 1e-4]))
    _, fused, odom, truth = drive(sup, 30, lambda k, t: t)
    assert sum(fused) >= 28
    _, _, odom, truth = drive(sup, 60, lambda k, t: None, odom=odom, truth=truth)
    before = sup.filter.map_pose(odom)
    _, fused, odom, truth = drive(sup, 1, lambda k, t: t @ SE2(7.0, 0.0, 0.0), odom=odom,
                                  truth=truth)
    assert fused == [False] and sup.last_rejection == 'unconfirmed'
    assert sup.filter.map_pose(odom).distance_to(before @ SE2(1.0, 0.0, 0.0)) < 1e-6
    # The same offset frame after frame, 1 m apart: fused only once fresh fixes span 10 m
    # (here the old fixes and the new ones disagree by the fifth and are cleared, so the
    # span starts again from the sixth).
    assert sup.config.confirm_span_m == 10.0
    _, fused, odom, truth = drive(sup, 20, lambda k, t: t @ SE2(7.0, 0.0, 0.0), odom=odom,
                                  truth=truth)
    assert fused.index(True) >= 10 and sup.state == 'localizing'
    assert sup.filter.map_pose(odom).distance_to(truth @ SE2(7.0, 0.0, 0.0)) < 1.0


def test_neighbouring_fixes_stuck_on_one_feature_do_not_confirm_a_jump():
    """Validation long drive 142 (IPM): after 88 m without a fix, two fixes 1 m apart, both
    6.5 m off, moved the estimate from 0.3 to 6 m off; the run slid back towards the truth as
    the vehicle moved on, as fixes stuck to one feature of the terrain do. None of such a run
    may be fused; the true fixes after it are."""
    sup = FixSupervisor(FilterConfig(), SupervisorConfig())
    sup.set_pose(SE2(), SE2(), np.diag([1.0, 1.0, 1e-4]))
    _, _, odom, truth = drive(sup, 30, lambda k, t: t)
    _, _, odom, truth = drive(sup, 60, lambda k, t: None, odom=odom, truth=truth)
    before = sup.filter.map_pose(odom)
    _, fused, odom, truth = drive(sup, 10, lambda k, t: t @ SE2(7.0 - 0.2 * k, 0.0, 0.0),
                                  odom=odom, truth=truth)
    assert not any(fused)
    assert sup.filter.map_pose(odom).distance_to(before @ SE2(10.0, 0.0, 0.0)) < 1e-6
    _, fused, odom, truth = drive(sup, 30, lambda k, t: t, odom=odom, truth=truth)
    assert any(fused) and sup.filter.map_pose(odom).distance_to(truth) < 0.5


def test_the_initial_pose_counts_as_a_fused_fix_for_the_jump_test():
    """A long drive (IPM, seed 62): started at the truth with 3 m sigma, two fixes 0.6 m apart,
    both 5.3 m off with sigmas of 0.4-0.7 m, confirmed each other; the estimate stayed 4-8 m
    off for 350 m. A jump from the operator's pose needs the same spread-out confirmation as
    one from a fused fix."""
    sup = FixSupervisor(FilterConfig(), SupervisorConfig())
    sup.set_pose(SE2(), SE2(), np.diag([9.0, 9.0, 0.0025]))
    _, fused, odom, truth = drive(sup, 4, lambda k, t: t @ SE2(0.0, 5.3, 0.0),
                                  step=SE2(0.6, 0.0, 0.0))
    assert not any(fused) and sup.last_rejection == 'unconfirmed'
    _, fused, odom, truth = drive(sup, 10, lambda k, t: t, odom=odom, truth=truth)
    assert any(fused) and sup.filter.map_pose(odom).distance_to(truth) < 0.5


def drive_checked(sup: FixSupervisor, n: int, peak_of, passes, odom: SE2, truth: SE2,
                  step: SE2 = SE2(1.0, 0.0, 0.0)):
    """Drive ``n`` frames with a quality peak each, ``peak_of(k, truth)``, which the matcher's
    cross-check passes when ``passes(k)`` (and is then offered). Returns the fused flags and the
    final (odom, truth)."""
    fused = []
    for k in range(n):
        odom, truth = odom @ step, truth @ step
        sup.predict(odom, 1.0 / 3.0)
        peak = peak_of(k, truth)
        sup.note_check(peak, FIX_COV, odom, passed=passes(k))
        fused.append(sup.offer(peak, FIX_COV, odom) if passes(k) else False)
        if not passes(k):
            sup.no_fix()
    return fused, odom, truth


def test_a_jump_the_cross_check_vetoes_at_most_peaks_of_is_not_fused():
    """Fresh long drive 64 (IPM; development data): the luma peaks lay 3.5-7 m off for 100 m,
    the cross-check vetoed 95 of them, and three it let through by chance, spread over 80 m,
    confirmed each other and moved the estimate from 1.4 to 5.3 m off. Where the cross-check
    passes its usual share of the peaks that agree with the jump (there: 39-49 % of the right
    ones), the same jump is fused."""
    assert SupervisorConfig().min_check_share == 0.1
    for every, expect in ((30, False), (2, True)):
        sup = FixSupervisor(FilterConfig(), SupervisorConfig())
        sup.set_pose(SE2(), SE2(), np.diag([1.0, 1.0, 1e-4]))
        _, _, odom, truth = drive(sup, 30, lambda k, t: t)
        _, _, odom, truth = drive(sup, 60, lambda k, t: None, odom=odom, truth=truth)
        before = sup.filter.map_pose(odom)
        fused, odom, truth = drive_checked(sup, 90, lambda k, t: t @ SE2(0.0, 7.0, 0.0),
                                           lambda k: k % every == every - 1, odom, truth)
        assert any(fused) is expect, every
        moved = sup.filter.map_pose(odom).distance_to(before @ SE2(90.0, 0.0, 0.0))
        assert (moved > 5.0) if expect else (moved < 1e-6)


def test_vetoed_peaks_elsewhere_do_not_count_against_a_jump():
    """The share counts only the checked peaks that agree with the jump: vetoed noise far from
    it (most peaks of a stretch without fixes) does not hold back a right correction."""
    sup = FixSupervisor(FilterConfig(), SupervisorConfig())
    sup.set_pose(SE2(), SE2(), np.diag([1.0, 1.0, 1e-4]))
    _, _, odom, truth = drive(sup, 30, lambda k, t: t)
    rng = np.random.default_rng(3)
    _, odom, truth = drive_checked(
        sup, 60, lambda k, t: t @ SE2(*rng.uniform(-60.0, 60.0, 2), 0.0), lambda k: False,
        odom, truth)
    # VIO has drifted 7 m meanwhile: the right peaks are a jump from the estimate.
    fused, odom, truth = drive_checked(sup, 20, lambda k, t: t @ SE2(0.0, 7.0, 0.0),
                                       lambda k: k % 3 == 0, odom, truth)
    assert any(fused)
    assert sup.filter.map_pose(odom).distance_to(truth @ SE2(0.0, 7.0, 0.0)) < 1.0


def test_lost_for_want_of_fixes_a_lone_jump_the_cross_check_mostly_vetoes_stays_out():
    """Fresh long drive 64 (IPM; development data), with the share tested for confirmation
    alone: lost for want of fixes after the biased jump was held back, one fix 5.6 m off of the
    place whose peaks the cross-check had vetoed ended the state alone (max 7.0 m)."""
    for share, expect in ((SupervisorConfig().min_check_share, False), (0.001, True)):
        sup = FixSupervisor(FilterConfig(), SupervisorConfig(lost_after_m=50.0,
                                                             min_check_share=share))
        sup.set_pose(SE2(), SE2(), np.diag([1.0, 1.0, 1e-4]))
        _, _, odom, truth = drive(sup, 30, lambda k, t: t)
        fused, odom, truth = drive_checked(sup, 60, lambda k, t: t @ SE2(0.0, 7.0, 0.0),
                                           lambda k: k == 59, odom, truth)
        assert fused[:59] == [False] * 59 and fused[59] is expect, share
        assert sup.state == ('localizing' if expect else 'lost')


def test_checked_peaks_older_than_the_window_do_not_hold_back_a_later_jump():
    """Fresh long drive 62 (the network; development data): the check view's peaks, vetoed
    near the start, were still in the supervisor's record 300 m later (nothing new had been
    checked, so nothing was trimmed), and held back 50 right fixes that would have ended a
    state lost for want of fixes (max 5.64 m, 5.20 m once trimmed). Evidence older than
    ``window_m`` of travel is dropped every frame."""
    sup = FixSupervisor(FilterConfig(), SupervisorConfig())
    sup.set_pose(SE2(), SE2(), np.diag([1.0, 1.0, 1e-4]))
    _, _, odom, truth = drive(sup, 30, lambda k, t: t)
    _, odom, truth = drive_checked(sup, 60, lambda k, t: t @ SE2(0.0, 7.0, 0.0),
                                   lambda k: k % 30 == 29, odom, truth)
    states, *_, odom, truth = drive(sup, 150, lambda k, t: None, odom=odom, truth=truth)
    assert states[-1] == 'lost' and sup.lost_by_silence
    # Later fixes of the same correction, not themselves cross-checked (the network's,
    # pinned by the check view: Localizer._weighs_checks).
    _, fused, odom, truth = drive(sup, 1, lambda k, t: t @ SE2(0.0, 7.0, 0.0), odom=odom,
                                  truth=truth)
    assert fused == [True] and sup.state != 'lost'


def test_a_jump_within_the_vio_drift_over_the_span_needs_no_span():
    """Validation world 132 (IPM): right fixes 0.7 m from the estimate, outside their own
    tight covariance, waited 7 m for a span and were lost to the cross-check. A move within
    the fix's covariance plus the VIO drift over ``confirm_span_m`` (here 4.2 m: outside the
    3.7 m gate of the fix's 1 m sigma, inside the 4.7 m of both) is confirmed by the next
    fresh fix."""
    sup = FixSupervisor(FilterConfig(), SupervisorConfig())
    sup.set_pose(SE2(), SE2(), np.diag([1.0, 1.0, 1e-4]))
    _, _, odom, truth = drive(sup, 30, lambda k, t: t)
    _, _, odom, truth = drive(sup, 60, lambda k, t: None, odom=odom, truth=truth)
    _, fused, *_ = drive(sup, 2, lambda k, t: t @ SE2(4.2, 0.0, 0.0), odom=odom, truth=truth)
    assert fused == [False, True]


def test_a_fix_within_its_own_covariance_of_the_estimate_is_confirmed_by_the_window():
    """After the same stretch, a fix 1.5 m off (inside its own gate) needs no fresh one."""
    sup = FixSupervisor(FilterConfig(), SupervisorConfig())
    sup.set_pose(SE2(), SE2(), np.diag([1.0, 1.0, 1e-4]))
    _, _, odom, truth = drive(sup, 30, lambda k, t: t)
    _, _, odom, truth = drive(sup, 60, lambda k, t: None, odom=odom, truth=truth)
    _, fused, *_ = drive(sup, 1, lambda k, t: t @ SE2(1.5, 0.0, 0.0), odom=odom, truth=truth)
    assert fused == [True]


def test_fixes_that_disagree_with_vio_motion_are_rejected_as_a_whole():
    sup = FixSupervisor(FilterConfig(), SupervisorConfig(confirm_fixes=1))
    sup.set_pose(SE2(), SE2(), np.diag([400.0, 400.0, 0.01]))  # a vague prior: no gate help
    offsets = [(0.0, 0.0), (15.0, 0.0), (-15.0, 8.0), (5.0, -15.0)]
    before = sup.filter.correction
    states, fused, *_ = drive(sup, 4, lambda k, t: t @ SE2(*offsets[k], 0.0))
    assert fused[0] and not any(fused[1:])
    assert sup.n_inconsistent >= 1 and sup.last_rejection == 'inconsistent_sequence'
    assert sup.filter.correction.distance_to(before) < 1.0


def test_good_vio_is_not_dragged_by_confident_wrong_fixes():
    sup = FixSupervisor(FilterConfig(), SupervisorConfig())
    sup.set_pose(SE2(), SE2(), np.diag([1.0, 1.0, 1e-4]))
    rng = np.random.default_rng(1)

    def wrong(k, truth):  # confident (sigma 1 m) and 10-30 m off in random directions
        a, r = rng.uniform(0, 2 * math.pi), rng.uniform(10.0, 30.0)
        return SE2(truth.x + r * math.cos(a), truth.y + r * math.sin(a), truth.yaw)
    states, fused, odom, truth = drive(sup, 120, wrong)
    assert not any(fused) and sup.n_reacquired == 0
    assert sup.filter.map_pose(odom).distance_to(truth) < 0.5  # VIO alone was exact


def test_silence_degrades_then_loses_and_an_agreeing_fix_recovers():
    cfg = SupervisorConfig(degraded_after_m=20.0, lost_after_m=50.0)
    sup = FixSupervisor(FilterConfig(), cfg)
    sup.set_pose(SE2(), SE2(), np.eye(3) * 0.01)
    states, *_ = drive(sup, 60, lambda k, t: None)
    assert states[10] == 'localizing' and states[30] == 'degraded' and states[-1] == 'lost'
    assert sup.search_m == cfg.lost_search_m
    at = SE2(60.0, 0.0, 0.0)
    states, fused, odom, truth = drive(sup, 1, lambda k, t: t, odom=at, truth=at)
    # The fix agrees with the estimate, which no fix has confirmed yet: degraded, not lost.
    assert fused == [True] and states == ['degraded'] and sup.search_m is None
    assert sup.reason == '1 of 4 fixes confirm the estimate'
    states, fused, odom, truth = drive(sup, 20, lambda k, t: t, odom=odom, truth=truth)
    assert all(fused) and sup.confirmed and states[-1] == 'localizing'
    # Once confirmed, silence and one agreeing fix are enough.
    states, *_ = drive(sup, 60, lambda k, t: None, odom=odom, truth=truth)
    states, fused, *_ = drive(sup, 1, lambda k, t: t, odom=odom @ SE2(60.0, 0.0, 0.0),
                              truth=truth @ SE2(60.0, 0.0, 0.0))
    assert states == ['localizing'] and fused == [True]


@pytest.mark.parametrize('confirmed', [False, True])
def test_a_far_fix_ends_the_silence_of_an_unconfirmed_estimate_only_as_a_reacquisition(
        confirmed):
    """Development long drive 62 (IPM): started on the truth, no fix in 200 m, one fix 7.9 m
    off (a jump beyond the fix's covariance and the drift over confirm_span_m, within the
    filter's gate) ended the silence alone and held the estimate 7.5-10 m off. With no fix
    confirming the estimate it must pass the re-acquisition's test; once fixes have
    confirmed it, one such fix still ends it (the cross-check's share permitting)."""
    sup = FixSupervisor(FilterConfig(), SupervisorConfig())
    sup.set_pose(SE2(), SE2(), np.diag([9.0, 9.0, 1e-4]))
    odom = truth = SE2()
    if confirmed:
        _, _, odom, truth = drive(sup, 30, lambda k, t: t)
        assert sup.confirmed
    _, _, odom, truth = drive(sup, 220, lambda k, t: None, odom=odom, truth=truth)
    assert sup.state == 'lost' and sup.lost_by_silence
    off = SE2(8.0, 0.0, 0.0)  # along the track
    step = SE2(1.0, 0.0, 0.0)
    probe, at = truth @ step @ off, odom @ step
    assert sup.filter.within_gate(probe, FIX_COV, at) and sup._jump(probe, FIX_COV, at) == 2
    states, fused, odom, truth = drive(sup, 1, lambda k, t: t @ off, odom=odom, truth=truth)
    assert fused == [confirmed]
    if confirmed:
        return
    assert states == ['lost'] and sup.last_rejection == 'reacquiring'
    # Agreeing fixes spread over reacquire_min_distance_m re-acquire the place they say.
    states, fused, *_ = drive(sup, 20, lambda k, t: t @ off, odom=odom, truth=truth)
    assert sup.n_reacquired == 1 and states[-1] != 'lost'


@pytest.mark.parametrize('agree', ['fused', 'corroborating'])
def test_the_search_widens_while_no_fix_agrees_with_the_initial_pose(agree):
    """A start 80 m ahead on a straight drive keeps its true place beyond the 200 m search:
    after doubt_after_m with not one fix agreeing, the search widens to doubt_search_m; the
    first fix that agrees (fused, or the check view's corroborating one) ends the doubt."""
    cfg = SupervisorConfig()
    assert (cfg.doubt_after_m, cfg.doubt_search_m) == (60.0, 260.0)
    sup = FixSupervisor(FilterConfig(), cfg)
    assert sup.search_m is None  # no initial pose: nothing to doubt
    sup.set_pose(SE2(), SE2(), np.diag([9.0, 9.0, 0.0025]))
    drive(sup, 59, lambda k, t: None)
    assert sup.search_m is None
    drive(sup, 2, lambda k, t: None, odom=SE2(59.0, 0.0, 0.0), truth=SE2(59.0, 0.0, 0.0))
    assert sup.search_m == 260.0 and sup.state == 'degraded' and not sup.lost_by_silence
    at = SE2(61.0, 0.0, 0.0)
    if agree == 'fused':  # the first waits for a second to confirm it; that one is fused
        _, fused, *_ = drive(sup, 2, lambda k, t: t, odom=at, truth=at)
        assert fused == [False, True]
    else:
        at = at @ SE2(1.0, 0.0, 0.0)
        sup.predict(at, 1.0 / 3.0)
        assert sup.corroborate(at, FIX_COV, at)
    assert sup.search_m is None and not sup.confirmed


def test_only_judged_peaks_that_agree_over_a_span_keep_the_initial_pose_out_of_doubt():
    """A right start whose peaks the cross-check vetoes is not in doubt (validation world 134,
    IPM started on the truth: the coarse widened search cost it 0.07 m), once
    ``reacquire_fixes`` judged peaks that agree with it and with each other span
    ``reacquire_min_distance_m``. A few neighbouring frames that see one lookalike near a
    wrong start do not keep the doubt away (world 170 started 80 m off, the network: six
    vetoed peaks 50-59 m on, over 9 m, had kept the search narrow to the end)."""
    cfg = SupervisorConfig()

    def judged(frames: range) -> FixSupervisor:
        sup = FixSupervisor(FilterConfig(), cfg)
        sup.set_pose(SE2(), SE2(), np.diag([9.0, 9.0, 0.0025]))
        odom = SE2()
        for k in range(70):
            odom = odom @ SE2(1.0, 0.0, 0.0)
            sup.predict(odom, 1.0 / 3.0)
            if k in frames:
                sup.note_check(odom @ SE2(0.0, 0.5, 0.0), FIX_COV, odom, passed=False,
                               check_m=20.0)
            sup.no_fix()
        assert not sup.confirmed
        return sup

    assert judged(range(0, 20)).search_m is None
    assert judged(range(0, 8)).search_m == cfg.doubt_search_m  # 4 spaced 5 m apart need 16


def test_disagreeing_fixes_lose_then_reacquire_the_truth():
    """The kidnapped robot, on the supervisor alone: the estimate is 80 m off."""
    sup = FixSupervisor(FilterConfig(), SupervisorConfig())
    sup.set_pose(SE2(80.0, 0.0, 0.0), SE2(), np.diag([9.0, 9.0, 0.0025]))
    rng = np.random.default_rng(2)
    states, fused, odom, truth = drive(
        sup, 60, lambda k, t: t @ SE2(*rng.normal(0, 0.7, 2), 0.0))
    assert 'lost' in states and states[-1] == 'localizing' and sup.n_reacquired == 1
    # The agreeing fixes that declared it lost re-acquire at the next fix, where they say.
    lost = states.index('lost')
    assert states[lost + 1] == 'localizing' and 'lost' not in states[lost + 1:]
    assert sup.filter.map_pose(odom).distance_to(truth) < 2.0


@pytest.mark.parametrize('cue_m, cued', [((15.0, 31.0), False), ((0.4, 6.0), True)])
def test_a_place_whose_check_cue_lies_all_over_its_search_is_reacquired_late_and_unconfirmed(
        cue_m, cued):
    """Fresh world 71 (IPM started 80 m off; development data): luma peaks of one wrong place,
    each vetoed by the cross-check with its cue's peak 15-31 m away (chance, over the cue's
    30 m search), agreed over 25 m; counted as evidence while the estimate is unconfirmed,
    they declared it lost (right: it was 80 m off) and re-acquired there, 117 m off. The true
    place of validation world 131 is vetoed as often, but its cue's peak lies 0.4-6 m away:
    that one re-acquires at once, confirmed. One whose cue lies all over its search
    (validation world 152's true place) re-acquires only once its fixes spread over
    reacquire_uncued_m, and unconfirmed: degraded, never 'localizing' on that alone."""
    cfg = SupervisorConfig()
    assert cfg.reacquire_check_m == 10.0 and cfg.reacquire_uncued_m == 40.0
    sup = FixSupervisor(FilterConfig(), cfg)
    sup.set_pose(SE2(80.0, 0.0, 0.0), SE2(), np.diag([9.0, 9.0, 0.0025]))
    rng = np.random.default_rng(2)
    odom = truth = SE2()
    states, reacquired_at = [], None
    for k in range(90):
        odom, truth = odom @ SE2(1.0, 0.0, 0.0), truth @ SE2(1.0, 0.0, 0.0)
        sup.predict(odom, 1.0 / 3.0)
        peak = truth @ SE2(*rng.normal(0, 0.7, 2), 0.0)
        sup.note_check(peak, FIX_COV, odom, passed=False, check_m=float(rng.uniform(*cue_m)))
        # A vetoed peak is evidence only while lost, or while finding an unconfirmed estimate
        # that it contradicts (the prior's gates fail it: Localizer._is_fix).
        if sup.state == 'lost' or not (sup.confirmed or sup.filter.within_gate(
                peak, FIX_COV, odom)):
            sup.offer(peak, FIX_COV, odom, prior_ok=False)
        else:
            sup.no_fix()
        states.append(sup.state)
        if reacquired_at is None and sup.n_reacquired:
            reacquired_at = k
    lost = states.index('lost')
    assert sup.n_reacquired == 1 and sup.confirmed is cued
    assert ('localizing' in states[lost:]) is cued
    assert sup.filter.map_pose(odom).distance_to(truth) < 2.0
    if cued:
        assert reacquired_at == lost + 1  # the next fix, where the fixes that lost it say
    else:
        assert reacquired_at >= cfg.reacquire_uncued_m - 1 and states[-1] == 'degraded'
        assert sup.reason == '1 of 4 fixes confirm the estimate'


def test_an_uncued_reacquisition_is_confirmed_once_its_cue_bears_it_out():
    """Validation world 133 (IPM started 80 m off): re-acquired 0.15 m off without the cue,
    its peaks then vetoed by the cross-check, nothing fused confirmed it to the end. Peaks
    that agree with it, with the cue's peak near, confirm it as they would re-acquire it."""
    sup = FixSupervisor(FilterConfig(), SupervisorConfig())
    sup.set_pose(SE2(80.0, 0.0, 0.0), SE2(), np.diag([9.0, 9.0, 0.0025]))
    rng = np.random.default_rng(2)
    odom = truth = SE2()
    states = []
    for k in range(90):
        odom, truth = odom @ SE2(1.0, 0.0, 0.0), truth @ SE2(1.0, 0.0, 0.0)
        sup.predict(odom, 1.0 / 3.0)
        peak = truth @ SE2(*rng.normal(0, 0.7, 2), 0.0)
        cue = (0.4, 6.0) if sup.n_reacquired else (15.0, 31.0)
        sup.note_check(peak, FIX_COV, odom, passed=False, check_m=float(rng.uniform(*cue)))
        if sup.state == 'lost' or not (sup.confirmed or sup.filter.within_gate(
                peak, FIX_COV, odom)):
            sup.offer(peak, FIX_COV, odom, prior_ok=False)
        else:
            sup.no_fix()
        states.append(sup.state)
    assert sup.n_reacquired == 1 and sup.confirmed and states[-1] == 'localizing'
    back = states.index('localizing', states.index('lost'))
    assert 'degraded' in states[states.index('lost'):back]  # re-acquired, then confirmed
    assert sup.filter.map_pose(odom).distance_to(truth) < 2.0


@pytest.mark.parametrize('odom_x', [0.0, 1000.0])
def test_a_reacquired_pose_has_one_fixs_covariance_wherever_the_odom_origin_is(odom_x):
    """Re-acquisition sets the vehicle's position covariance to one fix's and keeps the heading's
    variance without turning it about the odom origin (it had: 52 m of position sigma for a
    1 m fix, 1 km from the origin)."""
    sup = FixSupervisor(FilterConfig(), SupervisorConfig())
    start = SE2(odom_x, 0.0, 0.0)
    sup.set_pose(start @ SE2(80.0, 0.0, 0.0), start, np.diag([9.0, 9.0, 0.0025]))
    rng = np.random.default_rng(2)
    odom = truth = start
    for _ in range(60):
        odom, truth = odom @ SE2(1.0, 0.0, 0.0), truth @ SE2(1.0, 0.0, 0.0)
        sup.predict(odom, 1.0 / 3.0)
        yaw_var = sup.filter.pose_covariance(odom)[2, 2]
        sup.offer(truth @ SE2(*rng.normal(0, 0.7, 2), 0.0), FIX_COV, odom)
        if sup.n_reacquired:
            break
    assert sup.n_reacquired == 1 and sup.state == 'localizing'
    cov = sup.filter.pose_covariance(odom)
    np.testing.assert_allclose(cov[:2, :2], FIX_COV, atol=1e-6)
    np.testing.assert_allclose(cov[:2, 2], 0.0, atol=1e-9)
    assert cov[2, 2] == pytest.approx(yaw_var)
    assert sup.filter.map_pose(odom).distance_to(truth) < 1.0


def test_window_fixes_are_compared_at_the_filters_scale_now():
    """A 5 % long VIO 2 km from the odom origin: as the filter learns the scale, fixes offered
    before an update and after it imply corrections metres apart at the scales of their time
    (15 of 60 windows were rejected so), the same one at today's."""
    sup = FixSupervisor(FilterConfig(scale_sigma=0.03, scale_per_sqrt_m=1e-4),
                        SupervisorConfig())
    odom = truth = SE2(2000.0, 0.0, 0.0)
    sup.set_pose(truth, odom, np.diag([0.25, 0.25, 1e-4]))
    rng = np.random.default_rng(5)
    fused = []
    for k in range(600):
        odom, truth = odom @ SE2(1.0, 0.0, 0.0), truth @ SE2(0.95, 0.0, 0.0)
        sup.predict(odom, 1.0 / 3.0)
        if k % 10:
            sup.no_fix()
            continue
        fused.append(sup.offer(truth @ SE2(*rng.normal(0, 0.5, 2), 0.0), FIX_COV, odom))
    assert sup.n_inconsistent == 0 and sum(fused) >= len(fused) - 1
    assert sup.filter.scale == pytest.approx(0.95, abs=0.005)
    assert sup.filter.map_pose(odom).distance_to(truth) < 0.5


def _kidnapped(true_every: int, seed: int, wrong_frames: int = 3):
    """A supervisor started 80 m off, and a fix source: nothing for 62 frames (1 m each: the
    state degrades), then ``wrong_frames`` frames of a wrong place 8 m from the (wrong)
    estimate, which the filter's gate passes; after them every ``true_every``-th frame the
    truth (0.5 m noise), the others a wrong peak anywhere in the 200 m search."""
    rng = np.random.default_rng(seed)
    sup = FixSupervisor(FilterConfig(), SupervisorConfig())
    start = SE2(80.0, 0.0, 0.0)
    sup.set_pose(start, SE2(), np.diag([9.0, 9.0, 0.0025]))

    def fix_of(k, truth):
        if k < 62 + wrong_frames:
            return start @ truth @ SE2(8.0, 0.0, 0.0) if k >= 62 else None
        if k % true_every == 0:
            return truth @ SE2(*rng.normal(0, 0.5, 2), 0.0)
        return truth @ SE2(*rng.uniform(-100.0, 100.0, 2), 0.0)
    return sup, fix_of


def test_a_wrong_fix_near_a_wrong_initial_pose_neither_confirms_nor_blinds_it():
    """Validation world 131 (IPM), started 80 m off: one wrong fix 16 m from the estimate was
    fused, the state went back to 'localizing' 70 m off, and the VIO bound that the fused
    fix switched on kept the true place from declaring the state lost. Fused fixes that have
    not confirmed the estimate do neither. (An 8 m move is a jump from the initial pose: the
    wrong place must hold for confirm_span_m to be fused.)"""
    sup, fix_of = _kidnapped(2, seed=3, wrong_frames=14)
    states, fused, odom, truth = drive(sup, 220, fix_of)
    assert states[61] == 'degraded' and any(fused[62:76])  # wrong fixes are fused ...
    assert not sup.confirmed or sup.n_reacquired
    first_lost = states.index('lost')
    back = first_lost + states[first_lost:].index('localizing')
    # ... but claims nothing: from then on, no 'localizing' before the re-acquisition.
    assert 'localizing' not in states[62:first_lost], states[62:first_lost]
    assert sup.n_reacquired >= 1 and back < 200
    assert sup.filter.map_pose(odom).distance_to(truth) < 2.0


def test_an_unconfirmed_estimate_is_lost_on_a_minority_that_agrees():
    """Of the rejected fixes only a fifth agree (the true place among scattered wrong peaks):
    enough to declare an unconfirmed estimate lost, not a confirmed one (min_agree_share)."""
    sup, fix_of = _kidnapped(5, seed=4)
    states, *_ = drive(sup, 180, fix_of)
    assert 'lost' in states[65:]
    # Without the VIO scale state (filter.scale_sigma): 3 % of it over the 100 m after 30 m of
    # fixes on a straight line widen the VIO bound past the wrong place, the majority inside.
    confirmed = FixSupervisor(FilterConfig(scale_sigma=0.0), SupervisorConfig())
    confirmed.set_pose(SE2(), SE2(), np.diag([9.0, 9.0, 0.0025]))
    states, _, odom, truth = drive(confirmed, 30, lambda k, t: t)
    assert confirmed.confirmed
    rng = np.random.default_rng(5)
    wrong = SE2(20.0, 10.0, 0.0)  # inside the VIO bound of a drifting filter over 100 m
    states, *_ = drive(confirmed, 100, lambda k, t: (
        wrong @ t if k % 5 == 0 else t @ SE2(*rng.uniform(-100.0, 100.0, 2), 0.0)),
        odom=odom, truth=truth)
    assert 'lost' not in states


@pytest.mark.parametrize('evidence_only', [True, False])
def test_an_evidence_only_fix_that_disagrees_stays_out_of_the_consistency_window(evidence_only):
    """Validation world 136 (the network, its check view finding): one of the check view's
    fixes that the prior's gates rejected joined the window, the network's next right fix
    failed the window's test, and the window cleared. Evidence-only fixes count towards lost
    but stay out of the window; the network's own rejected fixes still join it."""
    sup = FixSupervisor(FilterConfig(), SupervisorConfig())
    sup.set_pose(SE2(), SE2(), np.diag([9.0, 9.0, 0.0025]))
    _, fused, odom, truth = drive(sup, 30, lambda k, t: t)
    assert fused[-1]
    odom, truth = odom @ SE2(1.0, 0.0, 0.0), truth @ SE2(1.0, 0.0, 0.0)
    sup.predict(odom, 1.0 / 3.0)
    assert not sup.offer(truth @ SE2(0.0, 30.0, 0.0), FIX_COV, odom, prior_ok=False,
                         fusion_frames=1.0, evidence_only=evidence_only)
    assert sup.last_rejection == 'prior_gate' and sup.n_gated == 1
    _, fused, *_ = drive(sup, 1, lambda k, t: t, odom=odom, truth=truth)
    assert fused == [evidence_only]
    assert sup.n_inconsistent == int(not evidence_only)


def test_a_confirmed_estimate_is_not_dragged_to_a_far_place_that_agrees_with_itself():
    """Long drive 17 (IPM): six wrong fixes that agreed declared the state lost, then four
    more re-acquired a place 167 m off, over 20 sigma of the filter. Once fixes have
    confirmed the estimate, such fixes are outside the VIO bound: they neither lose nor
    re-acquire, and true fixes near the estimate keep it."""
    rng = np.random.default_rng(7)
    sup = FixSupervisor(FilterConfig(), SupervisorConfig())
    sup.set_pose(SE2(), SE2(), np.diag([9.0, 9.0, 0.0025]))
    wrong = SE2(150.0, 40.0, 0.0)
    states, fused, odom, truth = drive(sup, 30, lambda k, t: t @ SE2(*rng.normal(0, 0.5, 2), 0))
    assert sup.n_fused > 0 and states[-1] == 'localizing'
    # 60 frames of a self-consistent wrong place, each moving with VIO
    states, fused, odom, truth = drive(sup, 60, lambda k, t: wrong @ t, odom=odom, truth=truth)
    assert 'lost' not in states and not any(fused)
    assert sup.filter.map_pose(odom).distance_to(truth) < 3.0
    # lost for want of fixes (200 m of silence): the far place still cannot re-acquire it
    states, _, odom, truth = drive(sup, 220, lambda k, t: None, odom=odom, truth=truth)
    assert states[-1] == 'lost'
    states, fused, odom, truth = drive(sup, 60, lambda k, t: wrong @ t, odom=odom, truth=truth)
    assert sup.n_reacquired == 0 and not any(fused)
    assert sup.filter.map_pose(odom).distance_to(truth) < 10.0
    # ... while true fixes do
    states, fused, odom, truth = drive(sup, 30, lambda k, t: t @ SE2(*rng.normal(0, 0.5, 2), 0),
                                       odom=odom, truth=truth)
    assert states[-1] == 'localizing' and any(fused)
    assert sup.filter.map_pose(odom).distance_to(truth) < 2.0


def test_config_validation():
    with pytest.raises(ValueError, match='window_m'):
        SupervisorConfig(window_m=0.0)
    with pytest.raises(ValueError, match='lost_after'):
        SupervisorConfig(lost_after=2.5)
    with pytest.raises(ValueError, match='reacquire_fixes'):
        SupervisorConfig(reacquire_fixes=1)
    with pytest.raises(ValueError, match='vio_bound_probability'):
        SupervisorConfig(vio_bound_probability=1.0)
    for share in (0.0, 1.5):
        with pytest.raises(ValueError, match='min_check_share'):
            SupervisorConfig(min_check_share=share)
    with pytest.raises(ValueError, match='unknown supervisor keys'):
        SupervisorConfig.from_dict({'window': 3})


class NoisyCropRenderer:
    """The map crop at the true pose with sensor-like noise (set ``truth`` before each frame)."""

    name = 'noisy-crop'

    def __init__(self, geo_map: GeoMap, seed: int = 0) -> None:
        self.geo_map = geo_map
        self.geometry = BevGeometry(render_size=96, map_resolution=geo_map.resolution)
        self.truth = SE2()
        self.rng = np.random.default_rng(seed)

    def render(self, images, odom_pose=None, stamp_ns=None):
        bev, valid = crop_heading_up(self.geo_map, self.truth, self.geometry.render_size,
                                     self.geometry.map_resolution)
        noisy = bev.astype(np.float32) + self.rng.normal(0, 25, bev.shape)
        return np.clip(noisy, 0, 255).astype(np.uint8), valid

    def reset(self) -> None:
        pass


@pytest.fixture(scope='module')
def wide_map() -> GeoMap:
    """1600 x 1600 px at 0.5 m/px: 800 m square, room for the widened search."""
    return GeoMap.create(textured_image(1600, seed=5), 0.5, (589000.0, 4477000.0),
                         'EPSG:32617')


@pytest.mark.parametrize('scale_sigma', [0.0, 0.03])
def test_kidnapped_start_recovers_within_60_s_and_reports_it(wide_map, scale_sigma):
    """Start 80 m off (along the heading, outside the 200 m search's reach), 3 Hz, 3 m/s;
    without and with the VIO scale state."""
    renderer = NoisyCropRenderer(wide_map)
    loc = Localizer(wide_map, renderer, MatcherConfig(search_m=200.0),
                    FilterConfig(scale_sigma=scale_sigma, scale_per_sqrt_m=1e-4),
                    overlap_search=False)
    truth, odom = SE2(300.0, 400.0, 0.0), SE2()
    loc.set_pose(truth @ SE2(80.0, 0.0, 0.0), odom, np.diag([9.0, 9.0, 0.0025]))
    assert loc.state == 'localizing'
    states = []
    step = SE2(1.0, 0.0, 0.004)
    for k in range(180):  # 60 s
        truth, odom = truth @ step, odom @ step
        renderer.truth = truth
        result = loc.process_images([], (k + 1) * 333_333_333, odom)
        states.append(result.state)
        if result.state == "lost" and states.count("lost") == 1:
            print("lost:", loc.state_reason)
        if result.state == 'localizing' and 'lost' in states:
            break
    assert 'lost' in states, states
    assert states[-1] == 'localizing', states
    assert result.filtered.distance_to(truth) < 3.0
    assert loc.diagnostics()['reacquisitions'] == '1'
    assert ('vio_scale' in loc.diagnostics()) == (scale_sigma > 0)
    print(f'lost at frame {states.index("lost")}, localizing again at frame {len(states) - 1}')


class BlindRenderer(NoisyCropRenderer):
    """A renderer whose BEV never matches (uniform gray): all it can offer is nothing."""

    name = 'blind'

    def render(self, images, odom_pose=None, stamp_ns=None):
        size = self.geometry.render_size
        return np.full((size, size, 3), 128, np.uint8), np.ones((size, size), bool)


def _network_with_finder(wide_map: GeoMap, check: NoisyCropRenderer,
                         finds: bool = True) -> Localizer:
    """The network's case in miniature: a renderer whose own matches are never a fix, fused
    over 20 frames and cross-checked on the IPM view ``check``, and with ``finds`` that
    view's own per-frame search (``finder_config``)."""
    return Localizer(wide_map, BlindRenderer(wide_map),
                     MatcherConfig(search_m=200.0, fusion_frames=20.0, cross_check_m=2.0,
                                   cross_check_cue='ipm'),
                     FilterConfig(), overlap_search=False, check_renderer=check,
                     finder_config=MatcherConfig(search_m=200.0, cross_check_m=0.5)
                     if finds else None)


@pytest.mark.parametrize('finds', [True, False])
def test_the_check_views_own_search_finds_a_kidnapped_vehicle_the_renderer_cannot(
        wide_map, finds):
    """The network's case in miniature: its own matches give no fix, its IPM check view's
    own per-frame search (``finder_config``) re-acquires a start 80 m off within 60 s, and
    its fixes count as per-frame evidence."""
    check = NoisyCropRenderer(wide_map)
    loc = _network_with_finder(wide_map, check, finds)
    truth, odom = SE2(300.0, 400.0, 0.0), SE2()
    loc.set_pose(truth @ SE2(80.0, 0.0, 0.0), odom, np.diag([9.0, 9.0, 0.0025]))
    states, step = [], SE2(1.0, 0.0, 0.004)
    for k in range(180):  # 60 s at 3 Hz, 3 m/s
        truth, odom = truth @ step, odom @ step
        check.truth = truth
        result = loc.process_images([], (k + 1) * 333_333_333, odom)
        states.append(result.state)
        if result.state == 'localizing' and 'lost' in states:
            break
    if not finds:
        assert 'lost' not in states and result.fix is None
        assert 'fixes_fused_from_check_view' not in loc.diagnostics()
        return
    assert 'lost' in states and states[-1] == 'localizing', states
    # Per-frame evidence: lost at frame 97 here; spaced as fused fixes (10 frames), at 132.
    assert states.index('lost') < 110, states.index('lost')
    assert result.filtered.distance_to(truth) < 3.0
    assert int(loc.diagnostics()['fixes_fused_from_check_view']) >= 1


def test_the_check_views_fixes_never_move_an_estimate_they_agree_with(wide_map):
    """Started on the truth, the check view's own search finds the vehicle where the estimate
    already is: those fixes confirm it but are not fused, so the estimate stays the VIO's (a
    heading taken from a short run of them had carried the estimate off over the gap after,
    on the held-out orthophoto world 24). Once they have confirmed it the finder stops."""
    check = NoisyCropRenderer(wide_map)
    loc = _network_with_finder(wide_map, check)
    truth, odom = SE2(300.0, 400.0, 0.0), SE2()
    loc.set_pose(truth, odom, np.diag([9.0, 9.0, 0.0025]))
    step, found = SE2(1.0, 0.0, 0.004), 0
    for k in range(60):
        truth, odom = truth @ step, odom @ step
        check.truth = truth
        result = loc.process_images([], (k + 1) * 333_333_333, odom)
        found += 'find' in result.timings_ms
        assert result.fix is None and result.state != 'lost'
        assert result.filtered.distance_to(truth) < 1e-6
    # Four agreeing fixes over 15 m (reacquire_fixes, reacquire_min_distance_m) confirm it.
    assert loc.supervisor.confirmed and 16 <= found <= 20, found
    assert loc.diagnostics()['fixes_fused_from_check_view'] == '0'


def test_the_check_views_agreeing_fixes_confirm_a_start_against_a_wrong_place_found_later(
        wide_map):
    """Held-out orthophoto world 25 (development data since): the check view's fixes of the
    true start were dropped, nothing confirmed it for 190 m, and then its fixes of one wrong
    place 70 m off agreed with each other, declared the unconfirmed estimate lost (which needs
    no share of the rejected fixes) and re-acquired there. Agreeing fixes confirm the start:
    the wrong place is then the renderer's business alone (the finder stops), and the
    estimate stays."""
    check = NoisyCropRenderer(wide_map)
    loc = _network_with_finder(wide_map, check)
    truth, odom = SE2(300.0, 400.0, 0.0), SE2()
    loc.set_pose(truth, odom, np.diag([9.0, 9.0, 0.0025]))
    step = SE2(1.0, 0.0, 0.004)
    for k in range(120):
        truth, odom = truth @ step, odom @ step
        # 30 m of the true place, then a wrong place 70 m ahead that moves with the vehicle
        check.truth = truth if k < 30 else truth @ SE2(70.0, 0.0, 0.0)
        result = loc.process_images([], (k + 1) * 333_333_333, odom)
        assert result.state != 'lost', (k, loc.state_reason)
    assert loc.supervisor.confirmed and loc.diagnostics()['reacquisitions'] == '0'
    assert result.filtered.distance_to(truth) < 1e-6


class DarkCropRenderer(NoisyCropRenderer):
    """:class:`NoisyCropRenderer` that shows nothing (uniform gray) while ``dark``."""

    dark = True

    def render(self, images, odom_pose=None, stamp_ns=None):
        if not self.dark:
            return super().render(images, odom_pose, stamp_ns)
        size = self.geometry.render_size
        return np.full((size, size, 3), 128, np.uint8), np.ones((size, size), bool)


def test_the_check_views_fixes_never_end_a_state_lost_for_want_of_fixes_alone(wide_map):
    """Held-out orthophoto world 24 (development data since): the network fused no fix
    for 200 m, the state was lost for want of fixes, and one of the check view's per-frame
    peaks, 70 m off, ended it alone (the filter's gate had grown past it). Its fixes end such a
    state only as a re-acquisition: agreeing fixes spread over 15 m."""
    check = DarkCropRenderer(wide_map)
    loc = _network_with_finder(wide_map, check)
    truth, odom = SE2(300.0, 400.0, 0.0), SE2()
    loc.set_pose(truth, odom, np.diag([9.0, 9.0, 0.0025]))
    step, k = SE2(1.0, 0.0, 0.002), 0
    while loc.state != 'lost':
        truth, odom, k = truth @ step, odom @ step, k + 1
        check.truth = truth
        loc.process_images([], k * 333_333_333, odom)
        assert k < 260, loc.state_reason
    assert 'no fix' in loc.state_reason
    check.dark = False
    for seen in range(60):
        truth, odom, k = truth @ step, odom @ step, k + 1
        check.truth = truth
        result = loc.process_images([], k * 333_333_333, odom)
        if result.fix is not None:
            break
    assert result.fix is not None and loc.state == 'localizing'
    assert loc.diagnostics()['reacquisitions'] == '1' and seen >= 10, seen
    assert result.filtered.distance_to(truth) < 3.0
