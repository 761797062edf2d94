"""Settings of the integrity supervisor (:class:`bevrender_ros.integrity.FixSupervisor`).

Each field describes itself (:func:`bevrender_ros.config_fields.setting`): the node parameter
``supervisor.<field>``, its description, range and default; ``config/localizer*.yaml`` and the
README's parameter table are generated from them. What the settings do: the module docstring of
:mod:`bevrender_ros.integrity`.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
import math
from typing import Any

from bevrender_ros.config_fields import from_known_keys, setting


@dataclass(frozen=True)
class SupervisorConfig:
    """Settings of :class:`~bevrender_ros.integrity.FixSupervisor` (lengths in m; what they do:
    the docstring of :mod:`bevrender_ros.integrity`); each
    field's text is its :func:`~bevrender_ros.config_fields.setting` description (node
    parameters ``supervisor.*``)."""

    fusion_frames: float = setting(
        1.0, "Effective frames in each fused NCC surface (the matcher's; 1 = none).",
        node=False)
    correlation_m: float = setting(
        20.0, 'Travel over which fixes of the same terrain count as one (m).', min_value=0.1,
        max_value=10_000.0)
    max_inflation: float = setting(
        100.0, 'Cap of the covariance inflation factor for correlated fixes.', min_value=1.0,
        max_value=1e6)
    window_m: float = setting(
        100.0, 'Travel covered by the sequence-consistency window, the rejected fixes and '
        "the cross-check's verdicts the supervisor keeps (m).", min_value=1.0,
        max_value=10_000.0)
    window_fixes: int = setting(
        400, 'Fixes kept in the sequence-consistency window at most.', min_value=2,
        max_value=100_000)
    consistency_probability: float = setting(
        0.999, "Chi-square probability of the window's consistency test.", min_value=0.5,
        max_value=0.999999)
    confirm_fixes: int = setting(
        2, 'Independent, mutually consistent fixes the window must hold before its newest is '
        'fused (1: every fix that passes the tests alone).', min_value=1, max_value=100)
    # Below lost_min_distance_m, so that fixes which agree on a true jump confirm it before
    # they could declare the state lost; above the few metres over which a run of fixes stuck
    # on one feature of the terrain agrees with itself.
    confirm_span_m: float = setting(
        10.0, 'Travel the fixes confirming a jump must span (m): a fix that would move the '
        'estimate further than its own covariance and the VIO drift over this travel allow '
        'is fused only when confirm_fixes fixes offered since the last fused one, this far '
        'apart, agree with it.',
        min_value=0.1, max_value=10_000.0)
    degraded_after_m: float = setting(
        60.0, 'Travel without a fused fix after which the state is degraded (m).',
        min_value=1.0, max_value=100_000.0)
    degraded_sigma_m: float = setting(
        10.0, 'Filtered position standard deviation (largest axis) above which the state is '
        'degraded (m).', min_value=0.1, max_value=10_000.0)
    lost_after: int = setting(
        6, "Consecutive quality fixes rejected by the filter's gate before the state is lost.",
        min_value=1, max_value=10_000)
    lost_min_distance_m: float = setting(
        15.0, 'Travel those rejections must span (m).', min_value=0.1, max_value=10_000.0)
    lost_sigma_m: float = setting(
        40.0, 'Filtered position standard deviation above which the state is lost (m).',
        min_value=0.1, max_value=100_000.0)
    lost_after_m: float = setting(
        200.0, 'Travel without a fused fix after which the state is lost (m): the estimate may '
        'have left the search region, so the search widens.', min_value=1.0,
        max_value=100_000.0)
    lost_search_m: float = setting(
        400.0, 'Side of the search region while lost (m).', min_value=10.0, max_value=5000.0)
    # A kidnapped start 80 m ahead on a straight drive keeps its true place 80 m behind the
    # heading-up search's centre, beyond the +-74 m a 200 m search places a 51 m BEV in: no
    # fix can then contradict the estimate, and it was lost only after lost_after_m (fresh
    # worlds 95, 99, 101 never were). 260 m reaches 104 m (validation world 158 re-acquired
    # at 35 s for both configs; 137-142 unchanged).
    doubt_after_m: float = setting(
        60.0, 'Travel from the initial pose without a single fix agreeing with it (nor '
        'reacquire_fixes peaks the cross-check judged that agree with it and with each other '
        'over reacquire_min_distance_m) after which the search widens to doubt_search_m '
        'until one agrees (m).', min_value=1.0,
        max_value=100_000.0)
    doubt_search_m: float = setting(
        260.0, 'Side of the search region while no fix has agreed with the initial pose (m).',
        min_value=10.0, max_value=5000.0)
    reacquire_fixes: int = setting(
        4, 'Mutually consistent fixes needed to re-acquire.', min_value=2, max_value=1000)
    reacquire_min_distance_m: float = setting(
        15.0, 'Travel the re-acquiring fixes must span (m).', min_value=0.1,
        max_value=10_000.0)
    # The cross-check searches its cue 30 m around the peak (registration.CROSS_CHECK_RADIUS_M):
    # a chance peak there lies within 10 m of the centre 9 % of the time, 24 m off in median.
    # Fresh world 71 (IPM started 80 m off; development data): 21 luma peaks of one wrong place
    # re-acquired 117 m off, their green-share peaks 15-31 m from them (median 24 m);
    # validation world 131's true place: 0.4-36 m, median 2.6 m, only one within the
    # check's 0.5 m.
    reacquire_check_m: float = setting(
        10.0, "Of the peaks the matcher's cross-check judged since the last fused fix that "
        "agree with a re-acquisition's place, at least half must have the cross-check cue's "
        'peak within this (m) for it to re-acquire: its cue then bears out the place, where a '
        "wrong place's peaks see noise all over the cue's search.", min_value=0.1,
        max_value=1000.0)
    # Validation worlds 151-158 (IPM started 80 m off): on 152 the true place was the best
    # peak over 50 m of a 60 s drive, its cue's peak 19-41 m away; across 131-142 and 71 the
    # cue lay within 10 m on 69 % of the true places' peaks but also on 16 % of wrong ones
    # (138: 6 in a row, 135 m off). A re-acquisition without the cue stays unconfirmed, so
    # that true fixes elsewhere can still declare it lost (157: one re-acquired 11.7 m off,
    # then the VIO bound kept the true place out, 65 frames 'localizing' > 10 m off).
    reacquire_uncued_m: float = setting(
        40.0, 'Travel over which the agreeing fixes must spread to re-acquire where the '
        "cross-check cue does not bear the place out (reacquire_check_m); such a "
        're-acquisition is unconfirmed (degraded) until fused fixes or the cue confirm it (m).',
        min_value=1.0, max_value=100_000.0)
    # chi-square(2) 0.999999 = 27.6, i.e. 5.3 sigma: long-17 (IPM) re-acquired a place 167 m
    # off, over 20 sigma, then followed it for 2 km.
    vio_bound_probability: float = setting(
        0.999999, "Chi-square probability of the VIO bound: once fixes have confirmed the "
        "estimate, a fix whose position the filter's covariance (grown by the VIO drift model "
        'since the last fused fix) puts outside it counts neither towards lost nor towards '
        're-acquisition: VIO does not jump, a wrong match does.', min_value=0.5,
        max_value=0.9999999999)
    # Random wrong fixes also form small clusters by chance (a few of a hundred), a real place
    # most of them.
    min_agree_share: float = setting(
        0.34, "Share of the candidate fixes (rejected ones for lost, the window's for "
        're-acquisition) that the agreeing cluster must hold.', min_value=0.01,
        max_value=1.0)

    # Development data (fresh long drives 62 and 64, IPM): the cross-check passed 39-49 % of
    # the luma peaks within 1.5 m of the truth, 2-3 % of those 3-8 m off that a map-to-world
    # disagreement held over 100 m; the threshold sits between the two (geometric mean).
    min_check_share: float = setting(
        0.1, "Of the peaks the matcher's cross-check judged since the last fused fix, the "
        'share of those that agree with a jump beyond the VIO drift over confirm_span_m that '
        'must have passed it for the jump to be fused (and to end a state lost for want of '
        'fixes): a few chance passes among many vetoed peaks of one biased place do not move '
        'the estimate. Not with matcher.cross_check_refine, whose fix is the second cue\'s '
        'peak.', min_value=0.001,
        max_value=1.0)

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
                    value > 0 and math.isfinite(value)):
                raise ValueError(f'SupervisorConfig.{f.name}: expected a positive number, '
                                 f'got {value!r}')
        for name in ('min_agree_share', 'min_check_share'):
            if not getattr(self, name) <= 1.0:
                raise ValueError(f'SupervisorConfig.{name}: expected a number in (0, 1], '
                                 f'got {getattr(self, name)!r}')
        for name in ('consistency_probability', 'vio_bound_probability'):
            if not getattr(self, name) < 1.0:
                raise ValueError(f'SupervisorConfig.{name}: expected a number in (0, 1), '
                                 f'got {getattr(self, name)!r}')
        for name in ('window_fixes', 'confirm_fixes', 'lost_after', 'reacquire_fixes'):
            if not isinstance(getattr(self, name), int):
                raise ValueError(f'SupervisorConfig.{name}: expected an integer, '
                                 f'got {getattr(self, name)!r}')
        if self.fusion_frames < 1 or self.max_inflation < 1:
            raise ValueError('SupervisorConfig.fusion_frames and max_inflation must be >= 1')
        if self.reacquire_fixes < 2:
            raise ValueError('SupervisorConfig.reacquire_fixes: expected at least 2')

    @staticmethod
    def from_dict(values: dict[str, Any]) -> SupervisorConfig:
        """Build from a plain dict; unknown keys raise ``ValueError``."""
        return from_known_keys(SupervisorConfig, values, 'supervisor')


__all__ = ['SupervisorConfig']
