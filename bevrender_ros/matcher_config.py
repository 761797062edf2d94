"""Settings of the map matcher (:class:`bevrender_ros.registration.MapMatcher`): the NCC
search, its gates and the fixes' covariance. Lengths in metres, angles in degrees.

Every field describes itself (:func:`bevrender_ros.config_fields.setting`): the node parameter
of the same name (``ncc_method`` for ``method``; the expert settings under ``matcher.``), its
range and description, from which the parameter table, the YAML files, the README and
``bevrender evaluate``'s flags are generated. The reasons behind the calibrated values are in
the comments above their fields.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Any

import numpy as np

from bevrender_ros.config_fields import from_known_keys, setting
from bevrender_ros.images import LUMA_WEIGHTS
from bevrender_ros.ncc import BACKENDS, METHODS

#: Default ``min_score`` per method: ``ccorr_normed`` of non-negative images is rarely below 0.9.
DEFAULT_MIN_SCORE = {'ccoeff_normed': 0.3, 'ccorr_normed': 0.95}
#: What the cross-check matches (``cross_check_cue``): the renderer's BEV or an IPM one.
CROSS_CHECK_CUES = ('render', 'ipm')


@dataclass(frozen=True)
class MatcherConfig:
    """Configuration of :class:`~bevrender_ros.registration.MapMatcher`; each field's text is
    its :func:`~bevrender_ros.config_fields.setting` description. ``min_score`` ``None``: the
    method's :data:`DEFAULT_MIN_SCORE`; ``max_jump_m`` and ``max_mahalanobis_sq`` may be
    ``inf`` from code (off)."""

    # 200 m is 874 px at 0.229 m/px (the paper), 100 m its cross-sequence setting.
    search_m: float = setting(
        200.0, 'Side of the square, heading-up search region around the prior (m).',
        min_value=10.0, max_value=2000.0, live=True)
    method: str = setting(
        'ccoeff_normed', "NCC variant: 'ccoeff_normed' (zero-mean, default) or 'ccorr_normed' "
        "(the paper's); the OpenCV names TM_CCOEFF_NORMED / TM_CCORR_NORMED are accepted in "
        'code.', choices=('ccoeff_normed', 'ccorr_normed'), param='ncc_method')
    backend: str = setting(
        'fft', "NCC implementation: 'fft' (the package's masked NCC) or 'opencv' "
        '(cv2.matchTemplate, the reference; 2-4x slower with a mask).',
        choices=BACKENDS, param='matcher.backend')
    yaw_search_deg: float = setting(
        0.0, 'Half-range of a heading search around the prior (deg); 0 disables it.',
        min_value=0.0, max_value=45.0)
    yaw_step_deg: float = setting(
        1.0, 'Step of the heading search (deg).', min_value=0.1, max_value=45.0,
        param='matcher.yaw_step_deg')
    min_score: float | None = setting(
        None, "Reject matches whose peak NCC is below this (default 0.3 for ccoeff_normed, "
        '0.95 for ccorr_normed).', min_value=-1.0, max_value=1.0, live=True,
        node_default=DEFAULT_MIN_SCORE['ccoeff_normed'])
    min_sharpness: float = setting(
        3.0, 'Reject matches whose peak-to-sidelobe ratio, (peak - mean) / std of the NCC '
        'surface outside the exclusion radius, is below this.', min_value=0.0, live=True)
    min_peak_ratio: float = setting(
        1.0, 'Reject matches whose peak / best score outside the exclusion radius is below '
        'this (catches repetitive terrain); 1 disables the test.', min_value=1.0,
        max_value=10.0, param='matcher.min_peak_ratio')
    exclusion_radius_m: float = setting(
        5.0, 'Half-side of the square around the peak left out of the sidelobe statistics and '
        'the second-peak search (m).', min_value=0.5, max_value=100.0,
        param='matcher.exclusion_radius_m')
    max_jump_m: float = setting(
        25.0, "Reject fixes farther than this from the prior (m); the filter's Mahalanobis gate "
        'usually decides first.', min_value=0.0, max_value=10_000.0, live=True)
    # 13.8 = chi-square 99.9 % for 2 dof.
    max_mahalanobis_sq: float = setting(
        13.8, 'Reject a fix whose squared Mahalanobis distance from the prior, under prior '
        'plus fix covariance, exceeds this (chi-square, 2 dof).', min_value=1.0,
        max_value=1000.0, param='matcher.max_mahalanobis_sq')
    temperature: float = setting(
        0.02, 'Softmax temperature of the fix covariance, in NCC units.', min_value=0.001,
        max_value=1.0, param='matcher.temperature')
    min_sigma_m: float = setting(
        0.5, 'Floor of the standard deviation along each principal axis of the fix position '
        'covariance (m).', min_value=0.01, max_value=100.0, param='matcher.min_sigma_m')
    min_valid_fraction: float = setting(
        0.2, 'Reject BEV templates with a smaller share of valid pixels.', min_value=0.01,
        max_value=1.0, param='matcher.min_valid_fraction')
    min_template_std: float = setting(
        2.0, 'Reject BEV templates whose valid gray values have a smaller standard deviation '
        '(gray levels, 0..255): nothing to match on.', min_value=0.0, max_value=255.0,
        param='matcher.min_template_std')
    # A renderer whose colours carry the terrain in one channel matches better on it (the
    # offroad network on red: models/bevrender_offroad.md).
    gray_weights: tuple[float, float, float] = setting(
        LUMA_WEIGHTS, 'Weights of red, green, blue in the single-channel image that is matched '
        '(map and BEV alike; normalised to sum 1): luma by default, red for the shipped '
        'network, whose renders carry the terrain in red.')
    # The aerial map's shadows were cast by another sun than the one the cameras see: under
    # trees the shadow pattern, displaced by metres, pulls a luma match off together over long
    # stretches (README "Terrain and shadows"); an option, not the default: IPM matches luma
    # and uses the green share as its cross-check (cross_check_m) instead.
    gray_chromaticity: bool = setting(
        False, 'Match the weighted channel divided by the brightness (R + G + B): a '
        'chromaticity that shadows and exposure do not change (map and BEV alike; e.g. '
        'gray_weights [0, 1, 0]: the green share).')
    # Luma and the green share fail differently: shadows of another sun than the map's pull a
    # luma peak off by metres over long stretches, the green share scatters where the ground
    # has no colour contrast. On the validation worlds 131-136 (IPM on the terrain) no luma fix
    # whose green-share peak lay within 1.5 m was more than 2 m off (15-65 % of all luma fixes
    # were), and the closed loop (replayed) went from 1.32 m (max 7.0) to 0.70 m (max 2.6);
    # 1.0-2.0 m gave the same, 3.0 m let one biased run through. On a real orthophoto both cues
    # are pulled by its shadows where they disagree by 0.5-1.5 m, so IPM ships 0.5 m
    # (cross_check_confirm_m's comment). The second cue is searched around the fix
    # (registration.CROSS_CHECK_RADIUS_M): README "Cross-check".
    cross_check_m: float = setting(
        0.0, "Also match the BEV on a second cue, the chromaticity of cross_check_gray_weights, "
        "and reject a fix whose peak there lies farther than this from the matched one (m; "
        "gate 'cross_check'); 0 = off. Per-frame peaks: with fusion_frames > 1 only with "
        "cross_check_cue 'ipm'.",
        min_value=0.0, max_value=100.0, live=True, param='matcher.cross_check_m')
    cross_check_gray_weights: tuple[float, float, float] = setting(
        (0.0, 1.0, 0.0), 'Weights of red, green, blue of the cross-check cue (matched as a '
        'chromaticity, see gray_chromaticity; default the green share).',
        param='matcher.cross_check_gray_weights')
    # The network's fused peaks carry region-wise biases of 2-4 m that its own renders share
    # in every channel; an IPM projection of the same images fails differently. Validation
    # worlds 131-136, README "Cross-check".
    cross_check_cue: str = setting(
        'render', "The BEV that the cross-check matches: 'render', the renderer's own (its "
        "per-frame peaks, so not with fusion_frames > 1); 'ipm', a ground-plane projection "
        "of the same frame's images, which also checks the fixes of fused surfaces frame by "
        "frame (the network's).", choices=CROSS_CHECK_CUES, param='matcher.cross_check_cue')
    # The network finds the place (robust to appearance over a 200 m search), but its smooth
    # renders locate it to about a metre; the IPM cue's per-frame peak, searched around the
    # fix, locates it to a fifth of that where it agrees (validation worlds 131 and 134,
    # network fixes that passed the cross-check: median error 0.98 / 0.77 m, their IPM
    # green-share peaks 0.23 / 0.21 m).
    cross_check_refine: bool = setting(
        False, "A fix that passes the cross-check takes the cross-check cue's peak as its "
        'position, with that peak\'s own covariance (cross_check_cov_scale, '
        'cross_check_min_sigma_m): the first cue finds the place, the second pins it. Only '
        'where the BEVs stand on the terrain (dem_path): on the plane of base_link that peak '
        'is biased on hilly ground.',
        param='matcher.cross_check_refine')
    # Where the IPM cue's two channels disagree, both are often wrong: on the validation
    # worlds on a real orthophoto (ortho-541 131-133, IPM, searches on VIO), IPM fixes whose
    # luma and green-share peaks lay 0.5-1.5 m apart were 1.8-3.9 m off (median), those within
    # 0.5 m 0.2-0.5 m; on the procedural worlds 131-136 both groups were right. The image's
    # shadows, cast by another sun than the ground's, move both peaks. So the network's IPM
    # check asks of its own peak what IPM's config asks of its fixes (cross_check_m 0.5), and
    # a refined fix then is what an IPM fix is: the luma peak with IPM's calibration (on the
    # validation long drives 141-143 fix NEES 1.3-1.8 against 0.8-1.0 with the green-share
    # peak, filtered APE the same or better; README "Where the two IPM cues disagree").
    cross_check_confirm_m: float = setting(
        0.0, "With cross_check_cue 'ipm': the check counts only if the IPM view's luma peak, "
        "searched around the check cue's peak, lies within this of it (m; else gate "
        "'cross_check'): the check's two IPM cues agree. With cross_check_refine the fix then "
        'takes that luma peak and its covariance. 0 = off.',
        min_value=0.0, max_value=100.0, live=True, param='matcher.cross_check_confirm_m')
    # The network's fused peaks cannot find a vehicle whose initial pose is 80 m off (its
    # all-valid 51 m template reaches 74 m from the search centre of a 200 m search, and its
    # fused evidence is N / 2 frames a fix): validation 131-136, 0 of 6 kidnapped starts
    # re-acquired within 60 s; the IPM view's per-frame peaks find it as IPM's config does
    # (6 of 6). Evidence only: fused near a right but unconfirmed start, a short run of them
    # set a heading that made two held-out worlds worse than VIO alone. Those that agree with
    # the estimate confirm it: on the held-out orthophoto world 25 (development data since)
    # nothing else confirmed a right start, and a run of its fixes of a wrong place 70 m off
    # re-acquired there (on 24 one ended a state lost for want of fixes alone, now closed;
    # README "The check view finds"). The network's default (params.NETWORK_CROSS_CHECK).
    cross_check_finds: bool = setting(
        False, "With cross_check_cue 'ipm': while the estimate is unconfirmed (or lost by "
        'fixes that disagree with it), a frame whose own match is no fix is also searched on '
        "the IPM view with IPM's matching (luma, per frame, its green-share check). Its fixes "
        'are evidence only: one that disagrees with the estimate counts towards lost, and '
        'while lost they re-acquire as IPM\'s would (they do not end a state lost for want '
        'of fixes alone); one that agrees with it confirms the estimate but is not fused.',
        param='matcher.cross_check_finds')
    cross_check_cov_scale: float = setting(
        0.5, "Factor on the standard deviations of the cross-check peak's softmax covariance, "
        'before the cross_check_min_sigma_m floor (used with cross_check_refine).',
        min_value=0.01, max_value=100.0, param='matcher.cross_check_cov_scale')
    cross_check_min_sigma_m: float = setting(
        0.1, "Floor of the standard deviation along each principal axis of the cross-check "
        'peak\'s covariance (m; used with cross_check_refine).', min_value=0.01,
        max_value=100.0, param='matcher.cross_check_min_sigma_m')
    # A smooth render against map content of its own bandwidth: fine texture the render cannot
    # show otherwise raises the NCC's window variance where it is and biases the peak towards
    # featureless ground.
    map_blur_m: float = setting(
        0.0, "Gaussian low-pass of the map before matching, sigma (m): brings the map to a "
        "smooth render's level of detail; 0 = none.", min_value=0.0, max_value=50.0)
    # The surfaces are carried by the VIO motion (bevrender_ros.fusion); applies when the caller
    # keeps the fusion state (the localizer does).
    fusion_frames: float = setting(
        1.0, 'Average the NCC surfaces over this effective number of frames, each carried by '
        'the VIO motion, before the peak is found and gated; 1 = every frame alone (the '
        'paper).', min_value=1.0, max_value=1000.0, live=True)
    keep_surface: bool = setting(
        False, 'Return the NCC surface of the best yaw candidate in the result (plots).',
        node=False)
    # 1 by default: the localizer already runs the map side in a thread of its own beside the
    # network, and more FFT threads only contend with it (network path 48.4 vs 50.3 ms, IPM
    # path unchanged; paired A/B, 2026-12-14).
    fft_workers: int = setting(
        1, 'Threads for the FFTs of the NCC (-1 = all cores).', min_value=-1, max_value=64,
        param='matcher.fft_workers')
    # The calibration that makes the fixes' NEES consistent (bench/calibrate_covariance.py):
    # with 1.5, published IPM fixes on the validation worlds offroad 107 and 130 have a pooled
    # NEES mean of 1.8, 93 % inside the 95 % bound.
    cov_scale: float = setting(
        1.5, 'Factor on the standard deviations of the softmax covariance, before the '
        'min_sigma_m floor (calibrated: bench/calibrate_covariance.py).', min_value=0.01,
        max_value=100.0, param='matcher.cov_scale')
    # The softmax width sees the shape of the peak, not how much of the template agrees with
    # the map: the position variance of a correlation peak grows like (1 - rho^2) / rho^2 for
    # a correlation rho (the inverse signal-to-noise ratio of correlation registration). IPM
    # uses 0.5 (params.IPM_MATCHING); the network's fused scores did not predict its NEES on
    # the validation long drives 141-142, so it stays off there.
    score_cov_reference: float = setting(
        0.0, 'Peak NCC below which the covariance grows as (1 - s^2) / s^2 does from this '
        'score to the peak score s (0 = off).', min_value=0.0, max_value=0.99,
        param='matcher.score_cov_reference')
    # A window gives the precision of the peak *if it is the right one*; competing peaks
    # elsewhere are the gates' and the integrity supervisor's business, not a wide Gaussian's
    # (over the whole surface, the covariance of right IPM fixes on the validation world
    # offroad 107 was about 30 times too large).
    cov_window_m: float = setting(
        5.0, 'Half-side of the square around the peak over which the softmax covariance is '
        'taken (m); 0 = the whole surface.', min_value=0.0, max_value=100.0,
        param='matcher.cov_window_m')
    # 0.47, i.e. 0.7 in all with cov_scale 1.5: the network's fixes fused over 20 frames on
    # the validation worlds offroad 107 and 130 have a pooled NEES mean of 1.5, 97 % inside the
    # 95 % bound (bench/calibrate_covariance.py).
    fused_cov_scale: float = setting(
        0.47, 'A further factor on the standard deviations when the surface was fused over '
        'frames (fusion_frames > 1): the mean of the surfaces locates the peak better than its '
        'width says.', min_value=0.01, max_value=100.0, param='matcher.fused_cov_scale')

    def __post_init__(self) -> None:
        method = str(self.method).lower().removeprefix('tm_')
        if method not in METHODS:
            raise ValueError(f'MatcherConfig.method: expected one of {list(METHODS)}, '
                             f'got {self.method!r}')
        object.__setattr__(self, 'method', method)  # normalised spelling of a frozen field
        if self.backend not in BACKENDS:
            raise ValueError(f'MatcherConfig.backend: expected one of {list(BACKENDS)}, '
                             f'got {self.backend!r}')
        if self.cross_check_cue not in CROSS_CHECK_CUES:
            raise ValueError(f'MatcherConfig.cross_check_cue: expected one of '
                             f'{list(CROSS_CHECK_CUES)}, got {self.cross_check_cue!r}')
        _check(self, 'search_m', lambda v: v > 0 and math.isfinite(v), 'a positive number')
        _check(self, 'yaw_search_deg', lambda v: 0 <= v <= 45, 'a number in [0, 45]')
        _check(self, 'yaw_step_deg', lambda v: 0 < v <= 45, 'a number in (0, 45]')
        if self.min_score is not None:
            _check(self, 'min_score', lambda v: -1 <= v <= 1, 'None or a number in [-1, 1]')
        _check(self, 'min_sharpness', lambda v: v >= 0 and math.isfinite(v),
               'a non-negative number')
        _check(self, 'min_peak_ratio', lambda v: v >= 1 and math.isfinite(v), 'a number >= 1')
        _check(self, 'exclusion_radius_m', lambda v: v > 0 and math.isfinite(v),
               'a positive number')
        _check(self, 'max_jump_m', lambda v: v > 0, 'a positive number or inf')
        _check(self, 'max_mahalanobis_sq', lambda v: v > 0, 'a positive number or inf')
        _check(self, 'temperature', lambda v: v > 0 and math.isfinite(v), 'a positive number')
        _check(self, 'min_sigma_m', lambda v: v > 0 and math.isfinite(v), 'a positive number')
        _check(self, 'cov_scale', lambda v: v > 0 and math.isfinite(v), 'a positive number')
        _check(self, 'cov_window_m', lambda v: v >= 0 and math.isfinite(v),
               'a non-negative number')
        _check(self, 'fused_cov_scale', lambda v: v > 0 and math.isfinite(v), 'a positive number')
        for name in ('cross_check_cov_scale', 'cross_check_min_sigma_m'):
            _check(self, name, lambda v: v > 0 and math.isfinite(v), 'a positive number')
        _check(self, 'min_valid_fraction', lambda v: 0 < v <= 1, 'a number in (0, 1]')
        _check(self, 'min_template_std', lambda v: v >= 0 and math.isfinite(v),
               'a non-negative number')
        for name in ('gray_weights', 'cross_check_gray_weights'):
            object.__setattr__(self, name, _channel_weights(self, name))
        _check(self, 'cross_check_m', lambda v: v >= 0 and math.isfinite(v),
               'a non-negative number')
        _check(self, 'cross_check_confirm_m', lambda v: v >= 0 and math.isfinite(v),
               'a non-negative number')
        if self.cross_check_confirm_m > 0 and self.cross_check_cue != 'ipm':
            raise ValueError(f"MatcherConfig.cross_check_confirm_m: needs cross_check_cue "
                             f"'ipm' (the IPM view's luma confirms its green share), got "
                             f"cross_check_cue {self.cross_check_cue!r}")
        _check(self, 'map_blur_m', lambda v: 0 <= v <= 50, 'a number in [0, 50]')
        _check(self, 'fusion_frames', lambda v: 1 <= v <= 1000, 'a number in [1, 1000]')
        if not isinstance(self.fft_workers, int) or not (self.fft_workers == -1
                                                         or self.fft_workers >= 1):
            raise ValueError(f'MatcherConfig.fft_workers: expected -1 or a positive integer, '
                             f'got {self.fft_workers!r}')

    @property
    def score_threshold(self) -> float:
        """The effective ``min_score``."""
        return DEFAULT_MIN_SCORE[self.method] if self.min_score is None else float(self.min_score)

    @property
    def yaw_offsets_rad(self) -> np.ndarray:
        """Candidate heading offsets from the prior's yaw (rad), ascending, 0 included."""
        k = int(math.floor(self.yaw_search_deg / self.yaw_step_deg + 1e-9))
        return np.radians(np.arange(-k, k + 1) * self.yaw_step_deg)

    @staticmethod
    def from_dict(values: dict[str, Any]) -> MatcherConfig:
        """Build from a plain dict (YAML, ROS parameters); unknown keys raise ``ValueError``."""
        return from_known_keys(MatcherConfig, values, 'matcher')


def _channel_weights(cfg: Any, name: str) -> tuple[float, float, float]:
    """The R, G, B weights of field ``name``, normalised to sum 1 (kept as written when they
    already do); ValueError unless three non-negative numbers with a positive sum."""
    value = getattr(cfg, name)
    weights: tuple[float, ...] = tuple(value) if isinstance(value, (list, tuple)) else ()
    try:
        weights = tuple(float(w) for w in weights)
    except (TypeError, ValueError):
        weights = ()
    if not (len(weights) == 3 and all(w >= 0 and math.isfinite(w) for w in weights)
            and sum(weights) > 0):
        raise ValueError(f'{type(cfg).__name__}.{name}: expected three non-negative numbers '
                         f'(R, G, B) with a positive sum, got {value!r}')
    total = sum(weights)
    if abs(total - 1.0) > 1e-9:
        weights = tuple(w / total for w in weights)
    return (weights[0], weights[1], weights[2])


def _check(cfg: Any, name: str, ok: Any, expected: str) -> None:
    value = getattr(cfg, name)
    try:
        good = bool(ok(float(value)))
    except (TypeError, ValueError):
        good = False
    if not good:
        raise ValueError(f'{type(cfg).__name__}.{name}: expected {expected}, got {value!r}')
