"""Registration of a heading-up BEV image against the aerial map by normalised cross-correlation.

One frame: the rendered BEV (heading-up at the vehicle's *true* heading, vehicle at the centre,
row 0 farthest ahead, column 0 on the left; see :mod:`bevrender_ros.geometry`) is matched,
unrotated, inside a heading-up search region cut around the *prior* pose (the VIO- or
filter-predicted ``T_map_base``) with :func:`bevrender_ros.maps.crop_heading_up`. Both rasters are
then in the prior's vehicle axes, so the NCC peak is the offset of the BEV centre from the prior
in metres, which is turned back into a pose in ``map``.

Steps and choices (costs: ``bench/bench_registration.py``; 200 m search, 224 px BEV, 2 cores:
about 15 ms, 27 ms with a non-rectangular mask, 49 ms with a 7-step yaw search):

* Single-channel matching on a copy of the map (:func:`bevrender_ros.maps.matching_map`; made
  once per :class:`MapMatcher`, or tile by tile for a windowed map): the RGB
  channels weighted by ``gray_weights`` (luma by default; the same weights for the BEV), then
  optionally low-passed (``map_blur_m``) to the level of detail of a smooth render.
* Optional temporal fusion (``fusion_frames``, :mod:`bevrender_ros.fusion`): the best
  candidate's surface is averaged with the earlier frames' surfaces, carried by the VIO motion,
  before the peak is found; everything below then applies to the fused surface.
* The template is resampled to the map's resolution (and rotated by a candidate yaw offset when
  the yaw search is on) in one affine warp; its invalid pixels are filled with the valid mean
  *before* any interpolation, so nothing from them leaks into valid pixels.
* Masked NCC: exact, computed with FFT correlations (``backend='fft'``, default): numerator
  ``corr(I, m * (T - mean_m T))`` and the image window statistics ``corr(I, m)``,
  ``corr(I^2, m)``; when the mask is a full rectangle, the window statistics come from box
  filters instead. The template is first cut to the bounding box of its valid pixels. The
  search image's spectra and window statistics are computed once per frame and shared by the
  yaw candidates, which all use the pixels valid at every rotation (like-for-like scores).
  ``backend='opencv'`` runs ``cv2.matchTemplate`` (with its ``mask`` argument when needed; 2-4x
  slower masked) and serves as the reference. ``method``: ``'ccoeff_normed'`` (zero-mean NCC,
  ``TM_CCOEFF_NORMED``, default) or ``'ccorr_normed'`` (``TM_CCORR_NORMED``, the paper's).
* Search pixels outside the map are filled with the valid mean, and any placement whose template
  bounding box touches them is excluded, so an edge of the map never produces a peak.
* Sub-pixel peak: least-squares quadratic on the 3x3 neighbourhood, 1D parabolas as fallback.
* Quality: peak score, peak-to-sidelobe ratio (PSR) and the ratio of the peak to the best score
  outside an exclusion radius; covariance: second moment of ``softmax(surface / temperature)``
  about the peak, rotated into ``map`` and floored at ``min_sigma_m``.
* Gates: template (valid share, texture), score, PSR, peak ratio, peak on the search border,
  jump from the prior, Mahalanobis distance to the prior given its covariance.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field, fields
import math
import time
from typing import Any

import cv2
import numpy as np
import scipy.fft

from bevrender_ros.fusion import SurfaceFusion
from bevrender_ros.geometry import BevGeometry, SE2
from bevrender_ros.images import LUMA_WEIGHTS, to_gray
from bevrender_ros.maps import crop_heading_up, GeoMap, MapError, matching_map

#: Matching methods: the zero-mean NCC (``TM_CCOEFF_NORMED``) and the paper's ``TM_CCORR_NORMED``.
METHODS = ('ccoeff_normed', 'ccorr_normed')
#: NCC implementations: own masked FFT correlation, or ``cv2.matchTemplate``.
BACKENDS = ('fft', 'opencv')
#: Default ``min_score`` per method: ``ccorr_normed`` of non-negative images is rarely below 0.9.
DEFAULT_MIN_SCORE = {'ccoeff_normed': 0.3, 'ccorr_normed': 0.95}
#: Heading variance (rad^2) reported by :meth:`MatchResult.covariance3` when the heading was not
#: searched (it is then the prior's): large and finite, the convention state estimators such as
#: robot_localization expect for an unmeasured variable.
UNMEASURED_YAW_VARIANCE = 1e6

_CV_METHOD = {'ccoeff_normed': cv2.TM_CCOEFF_NORMED, 'ccorr_normed': cv2.TM_CCORR_NORMED}


@dataclass(frozen=True)
class MatcherConfig:
    """Configuration of :class:`MapMatcher`. Lengths in metres, angles in degrees.

    Attributes:
        search_m: side of the square, heading-up search region around the prior (m); 200 m is
            874 px at 0.229 m/px (the paper), 100 m its cross-sequence setting.
        method: ``'ccoeff_normed'`` (zero-mean NCC) or ``'ccorr_normed'`` (the paper's); the
            OpenCV names ``'TM_CCOEFF_NORMED'``/``'TM_CCORR_NORMED'`` are accepted too.
        backend: ``'fft'`` (own masked NCC, default) or ``'opencv'`` (``cv2.matchTemplate``).
        yaw_search_deg: half-range of the heading search around the prior's yaw (deg); 0 = off.
        yaw_step_deg: step of the heading search (deg).
        min_score: reject peaks below this NCC; ``None`` = :data:`DEFAULT_MIN_SCORE` of the method.
        min_sharpness: reject when the peak-to-sidelobe ratio (peak - mean) / std of the surface
            outside the exclusion radius is below this (dimensionless).
        min_peak_ratio: reject when peak / best score outside the exclusion radius is below this
            (>= 1; 1 disables the test). Catches repetitive terrain.
        exclusion_radius_m: half-side of the square around the peak left out of the sidelobe
            statistics and the second-peak search (m).
        max_jump_m: reject fixes farther than this from the prior (m); ``inf`` disables.
        max_mahalanobis_sq: reject when the squared Mahalanobis distance of the fix from the
            prior, under prior covariance + fix covariance, exceeds this (chi-square, 2 dof;
            13.8 = 99.9 %); used only when :meth:`MapMatcher.register` gets ``prior_cov``.
        temperature: softmax temperature of the covariance, in NCC units (dimensionless).
        min_sigma_m: floor of the standard deviation along each principal axis of the
            position covariance (m).
        min_valid_fraction: reject templates with a smaller share of valid pixels (0..1].
        min_template_std: reject templates whose valid gray values have a smaller standard
            deviation (gray levels, 0..255): nothing to match on.
        gray_weights: weights of (R, G, B) in the single-channel image that is matched, for
            the map and the BEV alike; non-negative, normalised to sum 1. Default: luma. A
            renderer whose colours carry the terrain in one channel matches better on it (the
            offroad network on red: ``models/bevrender_offroad.md``).
        map_blur_m: standard deviation (m) of a Gaussian low-pass applied to the map (not the
            BEV) before matching; 0 = none. Matches a smooth render against map content of its
            own bandwidth: fine texture it cannot show otherwise raises the NCC's window
            variance where it is and biases the peak towards featureless ground.
        fusion_frames: average each frame's NCC surface with the earlier frames' (carried by
            the VIO motion; :mod:`bevrender_ros.fusion`) over this effective number of frames
            before the peak is found and gated; 1 = each frame alone (the paper). Applies when
            the caller keeps the fusion state (the localizer does).
        keep_surface: return the NCC surface of the best yaw candidate in the result (plots).
        fft_workers: threads for the FFTs (``scipy.fft`` ``workers``; -1 = all cores). 1 by
            default: the localizer already runs the map side in a thread of its own beside the
            network, and more FFT threads only contend with it (network path 48.4 vs 50.3 ms,
            IPM path unchanged; paired A/B, 2026-12-14).
    """

    search_m: float = 200.0
    method: str = 'ccoeff_normed'
    backend: str = 'fft'
    yaw_search_deg: float = 0.0
    yaw_step_deg: float = 1.0
    min_score: float | None = None
    min_sharpness: float = 3.0
    min_peak_ratio: float = 1.0
    exclusion_radius_m: float = 5.0
    max_jump_m: float = 25.0
    max_mahalanobis_sq: float = 13.8
    temperature: float = 0.02
    min_sigma_m: float = 0.5
    min_valid_fraction: float = 0.2
    min_template_std: float = 2.0
    gray_weights: tuple[float, float, float] = LUMA_WEIGHTS
    map_blur_m: float = 0.0
    fusion_frames: float = 1.0
    keep_surface: bool = False
    fft_workers: int = 1

    def __post_init__(self) -> None:
        method = str(self.method).lower().removeprefix('tm_')
        if method not in METHODS:
            raise ValueError(f'MatcherConfig.method: expected one of {list(METHODS)}, '
                             f'got {self.method!r}')
        object.__setattr__(self, 'method', method)  # normalised spelling of a frozen field
        if self.backend not in BACKENDS:
            raise ValueError(f'MatcherConfig.backend: expected one of {list(BACKENDS)}, '
                             f'got {self.backend!r}')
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
        _check(self, 'min_valid_fraction', lambda v: 0 < v <= 1, 'a number in (0, 1]')
        _check(self, 'min_template_std', lambda v: v >= 0 and math.isfinite(v),
               'a non-negative number')
        weights = tuple(self.gray_weights) if isinstance(self.gray_weights, (list, tuple)) else ()
        try:
            weights = tuple(float(w) for w in weights)
        except (TypeError, ValueError):
            weights = ()
        if not (len(weights) == 3 and all(w >= 0 and math.isfinite(w) for w in weights)
                and sum(weights) > 0):
            raise ValueError(f'MatcherConfig.gray_weights: expected three non-negative numbers '
                             f'(R, G, B) with a positive sum, got {self.gray_weights!r}')
        total = sum(weights)
        if abs(total - 1.0) > 1e-9:  # weights that already sum to 1 are kept as written
            weights = tuple(w / total for w in weights)
        object.__setattr__(self, 'gray_weights', weights)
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
        known = {f.name for f in fields(MatcherConfig)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f'unknown matcher keys {unknown}; expected some of {sorted(known)}')
        return MatcherConfig(**values)


def _check(cfg: Any, name: str, ok: Any, expected: str) -> None:
    value = getattr(cfg, name)
    try:
        good = bool(ok(float(value)))
    except (TypeError, ValueError):
        good = False
    if not good:
        raise ValueError(f'{type(cfg).__name__}.{name}: expected {expected}, got {value!r}')


@dataclass(frozen=True, eq=False)
class MatchResult:
    """The outcome of one registration.

    Attributes:
        accepted: whether every gate passed.
        pose: the fix, ``T_map_base`` (x, y in m; ROS yaw in rad). The yaw is the prior's unless
            the yaw search ran. When no match could be computed at all (``reasons`` contains
            ``'outside_map'``, ``'too_few_valid'`` or ``'featureless'``) it echoes the prior.
        prior: the prior pose the search was centred on.
        score: NCC at the peak (nan when not computed).
        psr: peak-to-sidelobe ratio (dimensionless; nan when not computed).
        peak_ratio: peak / best score outside the exclusion radius (inf when that is <= 0).
        covariance: ``(2, 2)`` position covariance in ``map`` (m^2); nan when not computed.
        yaw_sigma: standard deviation of the heading (rad), or ``None`` without yaw search.
        reasons: names of the failed gates, empty when accepted: ``'outside_map'``,
            ``'too_few_valid'``, ``'featureless'``, ``'low_score'``, ``'not_sharp'``,
            ``'ambiguous'``, ``'peak_on_border'``, ``'jump'``, ``'inconsistent_with_prior'``.
        surface: the NCC surface (float32, rows = search rows) of the best yaw candidate when
            ``keep_surface``; cell ``[r, c]`` places the template centre ``surface_offset_px``
            + (c, r) pixels into the search crop.
        surface_offset_px: see ``surface``: (u, v) of cell (0, 0)'s template centre.
        elapsed_s: wall time of the registration (s).
    """

    accepted: bool
    pose: SE2
    prior: SE2
    score: float
    psr: float
    peak_ratio: float
    covariance: np.ndarray
    yaw_sigma: float | None = None
    reasons: tuple[str, ...] = ()
    surface: np.ndarray | None = field(default=None, repr=False)
    surface_offset_px: tuple[float, float] = (0.0, 0.0)
    elapsed_s: float = 0.0

    @property
    def position(self) -> tuple[float, float]:
        """(x, y) of the fix in ``map`` (m)."""
        return (self.pose.x, self.pose.y)

    @property
    def heading(self) -> float:
        """ROS yaw of the fix (rad)."""
        return self.pose.yaw

    @property
    def reason(self) -> str:
        """The failed gates joined by ``','``; empty when accepted."""
        return ','.join(self.reasons)

    def covariance3(self) -> np.ndarray:
        """Return the ``(3, 3)`` covariance of (x, y, yaw) in ``map`` (m^2, rad^2).

        The heading variance is ``yaw_sigma^2`` after a yaw search, otherwise
        :data:`UNMEASURED_YAW_VARIANCE` (position and heading are taken as uncorrelated).
        """
        cov = np.zeros((3, 3))
        cov[:2, :2] = self.covariance
        cov[2, 2] = UNMEASURED_YAW_VARIANCE if self.yaw_sigma is None else self.yaw_sigma ** 2
        return cov


class MapMatcher:
    """Registers heading-up BEV images against one map.

    Args:
        geo_map: the aerial map; a grayscale copy is made once here.
        config: matcher settings.
        geometry: the BEV geometry; only ``forward_offset_m`` (BEV centre ahead of the vehicle)
            and ``map_resolution`` (default BEV resolution) are used. ``None``: centred BEV at
            the map's resolution.
    """

    def __init__(self, geo_map: GeoMap, config: MatcherConfig | None = None,
                 geometry: BevGeometry | None = None) -> None:
        self.geo_map = geo_map
        self.config = config or MatcherConfig()
        self.geometry = geometry if geometry is not None else BevGeometry(
            map_resolution=geo_map.resolution)
        # Same georeference, one channel: goes through the one crop function unchanged (a
        # windowed map is converted tile by tile as the crops need it).
        self.gray_map = matching_map(geo_map, self.config.gray_weights, self.config.map_blur_m)
        self._mask_cache: OrderedDict[tuple, tuple[np.ndarray, float]] = OrderedDict()
        self._mask_cache_size = 4  # BEV masks rarely change; the yaw candidates share one

    @property
    def search_size_px(self) -> int:
        """Side of the search crop in map pixels."""
        return max(1, int(round(self.config.search_m / self.geo_map.resolution)))

    def prepare(self, prior: SE2, full_template: bool = True) -> PreparedSearch:
        """The map side of a registration around ``prior``, before the BEV exists.

        Crops the search region, computes its spectrum and (``full_template``: for an all-valid
        BEV at the geometry's resolution, like the network's) the window statistics, else the
        spectrum of the squared image for masked templates. None of it depends on the BEV, so
        the localizer runs it in a second thread while the BEV is rendered and passes it to
        :meth:`register`, which then does only the template side. Results are identical.
        Thread-safe against a concurrent :meth:`register` (touches no shared cache).
        """
        t0 = time.perf_counter()
        search = self._search_image(prior)
        if search is not None:
            search.precompute(self.template_size_px() if full_template else None)
        return PreparedSearch(prior, search, time.perf_counter() - t0)

    def template_size_px(self, bev_size_px: int | None = None, bev_res: float | None = None
                         ) -> int:
        """Side in map pixels of a BEV of ``bev_size_px`` (default the render size) at
        ``bev_res`` m/px (default the geometry's) once resampled to the map's resolution."""
        n = self.geometry.render_size if bev_size_px is None else int(bev_size_px)
        res = self.geometry.map_resolution if bev_res is None else float(bev_res)
        return max(1, int(round(n * res / self.geo_map.resolution)))

    def _search_image(self, prior: SE2) -> _SearchImage | None:
        """The prepared heading-up search crop around ``prior``; None when outside the map."""
        try:
            search_u8, search_valid = crop_heading_up(
                self.gray_map, prior, self.search_size_px, self.geo_map.resolution,
                centre_offset_m=(float(self.geometry.forward_offset_m), 0.0))
        except MapError:
            return None
        search = _SearchImage(search_u8, search_valid, self.config)
        return None if search.empty else search

    def register(self, bev: np.ndarray, valid: np.ndarray | None, prior: SE2,
                 bev_res: float | None = None, prior_cov: np.ndarray | None = None,
                 prepared: PreparedSearch | None = None, fusion: SurfaceFusion | None = None,
                 odom_pose: SE2 | None = None) -> MatchResult:
        """Match one BEV image around ``prior`` and return the fix with its quality.

        Args:
            bev: ``(N, N, 3)`` RGB or ``(N, N)`` gray BEV (uint8 or float in 0..255),
                heading-up at the vehicle's heading.
            valid: ``(N, N)`` bool, True where the BEV holds data; ``None`` = all valid.
            prior: prior ``T_map_base`` (m, rad) the search is centred on.
            bev_res: BEV resolution (m/px); default ``geometry.map_resolution``.
            prior_cov: optional ``(2, 2)`` (or ``(3, 3)``, position block used) covariance of the
                prior position in ``map`` (m^2) for the Mahalanobis gate.
            prepared: :meth:`prepare` output for this ``prior`` (ignored for another prior).
            fusion: temporal fusion state: the best candidate's surface is averaged with the
                earlier frames' (moved by the VIO motion) before the peak is analysed, so the
                score, sharpness and covariance are the fused surface's.
            odom_pose: ``T_odom_base`` of this frame; required with ``fusion``.

        Raises:
            ValueError: malformed inputs (shapes, non-finite prior) or a search region not
                larger than the template (a configuration error).
        """
        t0 = time.perf_counter()
        cfg = self.config
        res_map = self.geo_map.resolution
        res_bev = float(self.geometry.map_resolution if bev_res is None else bev_res)
        gray, mask = _template_gray(bev, valid, cfg.gray_weights)
        if not (res_bev > 0 and math.isfinite(res_bev)):
            raise ValueError(f'bev_res must be a positive number, got {bev_res!r}')
        if not all(math.isfinite(v) for v in prior.as_tuple()):
            raise ValueError(f'prior pose must be finite, got {prior}')
        n = gray.shape[0]
        size_t = self.template_size_px(n, res_bev)
        size_s = self.search_size_px
        if size_s < size_t + 2:
            raise ValueError(f'search region of {cfg.search_m} m ({size_s} px) must exceed the '
                             f'template ({size_t} px at {res_map} m/px) by at least 2 px')

        def failed(*reasons: str) -> MatchResult:
            nan_cov = np.full((2, 2), math.nan)
            return MatchResult(False, prior, prior, math.nan, math.nan, math.nan, nan_cov,
                               None, reasons, elapsed_s=time.perf_counter() - t0)

        share = float(mask.mean())
        if share < cfg.min_valid_fraction:
            return failed('too_few_valid')
        vals = gray[mask]
        if float(vals.std()) < cfg.min_template_std:
            return failed('featureless')
        # Fill invalid pixels with the valid mean before any interpolation (no leaking).
        gray = np.where(mask, gray, np.float32(vals.mean())).astype(np.float32)

        if prepared is not None and prepared.prior == prior:
            search = prepared.search
        else:
            search = self._search_image(prior)
        if search is None:
            return failed('outside_map')

        warped = [_warp_template(gray, mask, res_bev, res_map, size_t, float(dyaw))
                  for dyaw in cfg.yaw_offsets_rad]
        # One mask for every yaw candidate: the pixels valid at all rotations. Scores then
        # compare like with like, and the window statistics are computed once per frame.
        common = np.logical_and.reduce([m for _, m in warped])
        if not common.any():
            return failed('too_few_valid')
        best: _Candidate | None = None
        yaw_scores = []
        for dyaw, (tmpl, _) in zip(cfg.yaw_offsets_rad, warped):
            cand = self._match(search, tmpl, common, float(dyaw))
            yaw_scores.append(cand.score)
            if cand.score > -math.inf and (best is None or cand.score > best.score):
                best = cand
        if best is None:
            return failed('outside_map')
        if fusion is not None:
            if odom_pose is None:
                raise ValueError('register: fusion needs the odom_pose of the frame')
            best = self._fused(best, fusion, prior, size_t, odom_pose)
        peak = self._analyse(best, search.all_valid)

        # --- heading: sub-step parabola over the yaw candidates' peak scores ---
        yaw_sigma = None
        dyaw = best.dyaw
        if len(yaw_scores) > 1:
            step = math.radians(cfg.yaw_step_deg)
            i = int(np.argmax(yaw_scores))
            if 0 < i < len(yaw_scores) - 1 and all(map(math.isfinite, yaw_scores[i - 1:i + 2])):
                dyaw += step * _parabola_offset(*yaw_scores[i - 1:i + 2])
            scores = np.asarray(yaw_scores, float)
            w = np.exp(np.where(np.isfinite(scores), scores - scores.max(), -np.inf)
                       / cfg.temperature)
            offs = cfg.yaw_offsets_rad
            var = float(np.sum(w * (offs - dyaw) ** 2) / np.sum(w))
            yaw_sigma = math.sqrt(max(var, step * step / 12.0))

        pose = self._cell_pose(peak.peak, best.offset, dyaw, prior, size_t)

        cov = _rotate_cov(peak.cov_px * res_map ** 2, prior.yaw, cfg.min_sigma_m)

        reasons = list(peak.reasons)
        if best.score < cfg.score_threshold:
            reasons.append('low_score')
        if not peak.psr >= cfg.min_sharpness:
            reasons.append('not_sharp')
        if peak.peak_ratio < cfg.min_peak_ratio:
            reasons.append('ambiguous')
        jump = pose.distance_to(prior)
        if jump > cfg.max_jump_m:
            reasons.append('jump')
        if prior_cov is not None:
            pc = np.asarray(prior_cov, float)[:2, :2]
            d = np.array([pose.x - prior.x, pose.y - prior.y])
            try:
                m2 = float(d @ np.linalg.solve(pc + cov, d))
            except np.linalg.LinAlgError:
                m2 = math.inf
            if not m2 <= cfg.max_mahalanobis_sq:
                reasons.append('inconsistent_with_prior')
        surf = best.surface if cfg.keep_surface else None
        c_t = (size_t - 1) / 2.0
        offset_px = (best.offset[0] + c_t, best.offset[1] + c_t)
        return MatchResult(not reasons, pose, prior, best.score, peak.psr, peak.peak_ratio,
                           cov, yaw_sigma, tuple(reasons), surf, offset_px,
                           time.perf_counter() - t0)

    def _cell_pose(self, cell: tuple[float, float], offset: tuple[float, float], dyaw: float,
                   prior: SE2, size_t: int) -> SE2:
        """``T_map_base`` of the placement at surface ``cell`` ``(col, row)`` (sub-pixel):
        template centre in the search crop -> the prior's vehicle frame -> ``map``."""
        c_t = (size_t - 1) / 2.0
        u_s = cell[0] + offset[0] + c_t
        v_s = cell[1] + offset[1] + c_t
        p = self.geometry.bev_pixel_to_vehicle(np.array([u_s, v_s]), size=self.search_size_px,
                                               resolution=self.geo_map.resolution)
        # p is where the BEV centre (vehicle-frame (fwd, 0)) lies in the prior's frame.
        fwd = float(self.geometry.forward_offset_m)
        c, s = math.cos(dyaw), math.sin(dyaw)
        return prior @ SE2(float(p[0]) - c * fwd, float(p[1]) - s * fwd, dyaw)

    def _fused(self, cand: _Candidate, fusion: SurfaceFusion, prior: SE2, size_t: int,
               odom_pose: SE2) -> _Candidate:
        """The candidate with its surface replaced by the temporally fused one."""
        corners = [self._cell_pose(cell, cand.offset, cand.dyaw, prior, size_t)
                   for cell in ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0))]
        origin = np.array([corners[0].x, corners[0].y])
        cell_to_map = np.column_stack([np.array([corners[1].x, corners[1].y]) - origin,
                                       np.array([corners[2].x, corners[2].y]) - origin,
                                       origin])
        fused = fusion.fuse(cand.surface, cell_to_map, prior.yaw + cand.dyaw, odom_pose)
        idx = int(np.argmax(fused))
        iy, ix = divmod(idx, fused.shape[1])
        return _Candidate(cand.dyaw, float(fused[iy, ix]), iy, ix, cand.offset, fused)

    # --- one template against the prepared search image ----------------------------------------
    def _match(self, search: _SearchImage, tmpl: np.ndarray, tmask: np.ndarray,
               dyaw: float) -> _Candidate:
        """NCC surface and integer peak of one (warped) template."""
        rows = np.flatnonzero(tmask.any(axis=1))
        cols = np.flatnonzero(tmask.any(axis=0))
        r0, r1, c0, c1 = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
        # Matching only the bounding box of the valid pixels: smaller and often a full mask.
        surface = search.surface(tmpl[r0:r1, c0:c1], tmask[r0:r1, c0:c1], self._mask_spectrum)
        idx = int(np.argmax(surface))
        iy, ix = divmod(idx, surface.shape[1])
        return _Candidate(dyaw, float(surface[iy, ix]), iy, ix, (-float(c0), -float(r0)),
                          surface)

    def _analyse(self, cand: _Candidate, all_valid: bool) -> _Peak:
        """Sub-pixel peak, sharpness and covariance of the chosen candidate's surface."""
        cfg = self.config
        excl = max(1, int(round(cfg.exclusion_radius_m / self.geo_map.resolution)))
        psr, second = _sidelobes(cand.surface, cand.iy, cand.ix, excl, all_valid)
        ratio = cand.score / second if second > 0 else math.inf
        reasons: tuple[str, ...] = ()
        sub = _subpixel(cand.surface, cand.iy, cand.ix)
        if sub is None:
            reasons = ('peak_on_border',)
            sub = (0.0, 0.0)
        peak = (cand.ix + sub[0], cand.iy + sub[1])
        cov_px = _softmax_cov(cand.surface, cand.score, peak, cfg.temperature)
        return _Peak(peak, psr, ratio, cov_px, reasons)

    def _mask_spectrum(self, mask: np.ndarray, fft_shape: tuple[int, int]
                       ) -> tuple[np.ndarray, float]:
        """Return the conjugate spectrum of a mask and its pixel count.

        LRU-cached: the BEV mask rarely changes between frames, and the yaw candidates repeat.
        """
        key = (fft_shape, mask.shape, np.packbits(mask).tobytes())
        hit = self._mask_cache.get(key)
        if hit is not None:
            self._mask_cache.move_to_end(key)
            return hit
        spec = np.conj(scipy.fft.rfft2(mask.astype(np.float32), s=fft_shape,
                                       workers=self.config.fft_workers))
        value = (spec, float(mask.sum()))
        self._mask_cache[key] = value
        while len(self._mask_cache) > self._mask_cache_size:
            self._mask_cache.popitem(last=False)
        return value


@dataclass(frozen=True, eq=False)
class _Candidate:
    dyaw: float                      # heading offset from the prior (rad)
    score: float                     # NCC at the integer peak (-inf: no valid placement)
    iy: int                          # integer peak row in the surface
    ix: int                          # integer peak column
    offset: tuple[float, float]      # (u, v) of the full template's top-left minus the bbox's
    surface: np.ndarray


@dataclass(frozen=True, eq=False)
class _Peak:
    peak: tuple[float, float]        # sub-pixel (col, row) in the surface
    psr: float
    peak_ratio: float
    cov_px: np.ndarray               # (2, 2) in (u, v) search pixels^2
    reasons: tuple[str, ...]


@dataclass(frozen=True, eq=False)
class PreparedSearch:
    """:meth:`MapMatcher.prepare`'s result: the search crop around ``prior`` with its spectra.

    ``search`` is None when the region lies outside the map; ``elapsed_s`` is the time it took.
    """

    prior: SE2
    search: _SearchImage | None
    elapsed_s: float


class _SearchImage:
    """The search crop prepared once per frame; its spectra are reused for every template."""

    def __init__(self, image: np.ndarray, valid: np.ndarray, cfg: MatcherConfig) -> None:
        self.cfg = cfg
        self.all_valid = bool(valid.all())
        self.empty = not valid.any()
        if self.empty:
            return
        h, w = image.shape
        # Valid-mode correlation never wraps when the FFT is at least the image size.
        self.fft_shape = (scipy.fft.next_fast_len(h), scipy.fft.next_fast_len(w, real=True))
        # The image lives in the top-left of a zero-padded FFT buffer (scipy's own padding is
        # slower than this copy).
        self._buf = np.zeros(self.fft_shape, np.float32)
        view = self._buf[:h, :w]
        view[...] = image
        if self.all_valid:
            mean = cv2.mean(view)[0]
        else:
            mean = cv2.mean(view, mask=valid.astype(np.uint8))[0]
            view[~valid] = mean
            # Integral image of the invalid pixels: placements touching them are excluded.
            self._invalid_sum = cv2.integral((~valid).astype(np.uint8))
        if cfg.method == 'ccoeff_normed':
            # Shift-invariant for the zero-mean NCC; smaller magnitudes keep float32 sums exact.
            view -= np.float32(mean)
        self.image = view
        self._spec: np.ndarray | None = None
        self._spec2: np.ndarray | None = None
        self._moments: dict[tuple, tuple[np.ndarray, np.ndarray, float]] = {}
        self._std: dict[tuple, np.ndarray] = {}

    def precompute(self, full_template_px: int | None) -> None:
        """Compute now what :meth:`surface` would compute lazily: the image spectrum and the
        window moments of an all-valid ``full_template_px`` square template (None: the
        spectrum of the squared image, which masked templates need, instead)."""
        if self.empty:
            return
        self._image_spectrum()
        h, w = self.image.shape
        size = full_template_px
        if size is not None and size <= min(h, w):
            self._window_std(np.ones((size, size), bool), (h - size + 1, w - size + 1), None)
        elif self._spec2 is None:
            self._spec2 = scipy.fft.rfft2(self._buf * self._buf, workers=self.cfg.fft_workers)

    def _image_spectrum(self) -> np.ndarray:
        if self._spec is None:
            self._spec = scipy.fft.rfft2(self._buf, workers=self.cfg.fft_workers)
        return self._spec

    def _rfft(self, a: np.ndarray) -> np.ndarray:
        """Return the spectrum of a small kernel at the FFT size.

        Rows first, then the zero-padded columns: skips the transforms of the all-zero rows.
        """
        rows = scipy.fft.rfft(a, n=self.fft_shape[1], axis=1, workers=self.cfg.fft_workers)
        return scipy.fft.fft(rows, n=self.fft_shape[0], axis=0, workers=self.cfg.fft_workers)

    def _corr(self, prod: np.ndarray, out: tuple[int, int]) -> np.ndarray:
        """Inverse of a (scratch) product spectrum, cropped to the valid placements."""
        full = scipy.fft.irfft2(prod, s=self.fft_shape, workers=self.cfg.fft_workers,
                                overwrite_x=True)
        return full[:out[0], :out[1]]

    def _window_moments(self, mask: np.ndarray, out: tuple[int, int], mask_spectrum: Any
                        ) -> tuple[np.ndarray, np.ndarray, float]:
        """Mean of I and of I^2 under the mask at every placement, and the mask's pixel count.

        Both ``out``-shaped float32, cached per mask (the yaw candidates share one mask); the
        caller must not modify them.
        """
        h, w = mask.shape
        full = bool(mask.all())
        key = _mask_key(mask)
        if key in self._moments:
            return self._moments[key]
        if full:
            # Box filters (OpenCV sums float input in double precision) instead of FFTs.
            kw = {'ksize': (w, h), 'anchor': (0, 0), 'normalize': True,
                  'borderType': cv2.BORDER_REPLICATE}
            moments = (cv2.boxFilter(self.image, -1, **kw)[:out[0], :out[1]],
                       cv2.sqrBoxFilter(self.image, -1, **kw)[:out[0], :out[1]], float(h * w))
        else:
            spec = self._image_spectrum()
            if self._spec2 is None:
                self._spec2 = scipy.fft.rfft2(self._buf * self._buf,
                                              workers=self.cfg.fft_workers)
            m_conj, count = mask_spectrum(mask, self.fft_shape)
            mean = self._corr(spec * m_conj, out)
            sqm = self._corr(self._spec2 * m_conj, out)
            mean *= np.float32(1.0 / count)
            sqm *= np.float32(1.0 / count)
            moments = (mean, sqm, count)
        self._moments[key] = moments
        return moments

    def _window_std(self, mask: np.ndarray, out: tuple[int, int], mask_spectrum: Any
                    ) -> tuple[np.ndarray, float]:
        """Standard deviation (zero-mean NCC; else root mean square) of I under the mask at
        every placement, floored at 0.1 gray, and the mask's pixel count; cached per mask."""
        mean, sqm, count = self._window_moments(mask, out, mask_spectrum)
        key = _mask_key(mask)
        if key not in self._std:
            if self.cfg.method == 'ccoeff_normed':
                var = np.multiply(mean, mean)
                np.subtract(sqm, var, out=var)
                np.maximum(var, np.float32(1e-2), out=var)
            else:
                var = np.maximum(sqm, np.float32(1e-2))
            self._std[key] = np.sqrt(var, out=var)
        return self._std[key], count

    def surface(self, tmpl: np.ndarray, mask: np.ndarray, mask_spectrum: Any) -> np.ndarray:
        """NCC for every placement of ``tmpl`` (h, w) fully inside the search image.

        Returns ``(H - h + 1, W - w + 1)`` float32; ``-inf`` where the placement touches search
        pixels outside the map. Windows of (almost) constant image get a score near 0: their
        variance is floored at 0.01 gray^2, which bounds ``|NCC|`` by ``sqrt(var / 0.01)``.
        """
        h, w = tmpl.shape
        out = (self.image.shape[0] - h + 1, self.image.shape[1] - w + 1)
        zero_mean = self.cfg.method == 'ccoeff_normed'
        if self.cfg.backend == 'opencv':
            full = bool(mask.all())
            surf = cv2.matchTemplate(self.image, np.ascontiguousarray(tmpl, np.float32),
                                     _CV_METHOD[self.cfg.method],
                                     mask=None if full else mask.astype(np.float32))
            surf = np.nan_to_num(surf, nan=0.0, posinf=0.0, neginf=0.0)
        else:
            tv = tmpl[mask]
            t = np.where(mask, tmpl - np.float32(tv.mean()) if zero_mean else tmpl, 0.0)
            t = t.astype(np.float32)
            t_norm = float(np.sqrt(np.sum(t.astype(np.float64) ** 2)))
            prod = self._rfft(t)
            np.conj(prod, out=prod)
            np.multiply(prod, self._image_spectrum(), out=prod)
            num = self._corr(prod, out)
            std, count = self._window_std(mask, out, mask_spectrum)
            # NCC = num / (|t| * sqrt(count * var)).
            surf = cv2.divide(num, std,
                              scale=1.0 / (t_norm * math.sqrt(count) + 1e-30))
        np.clip(surf, -1.0, 1.0, out=surf)
        if not self.all_valid:
            surf[_box(self._invalid_sum, h, w) > 0] = -np.inf
        return surf


def _mask_key(mask: np.ndarray) -> tuple:
    """Cache key of a template mask: its shape, plus its bits unless it is all True."""
    h, w = mask.shape
    return (h, w, None if mask.all() else np.packbits(mask).tobytes())


def masked_ncc(image: np.ndarray, template: np.ndarray, mask: np.ndarray | None = None,
               method: str = 'ccoeff_normed', backend: str = 'fft') -> np.ndarray:
    """Masked NCC of a template over an image, valid placements only.

    The same numbers as ``cv2.matchTemplate(image, template, TM_..._NORMED, mask=mask)`` for a
    binary mask (up to float32 rounding), with an FFT implementation that is several times faster
    for masked templates.

    Args:
        image: ``(H, W)`` gray image.
        template: ``(h, w)`` gray template, ``h <= H``, ``w <= W``.
        mask: ``(h, w)`` bool, True where the template counts; ``None`` = all.
        method: one of :data:`METHODS`.
        backend: one of :data:`BACKENDS`.

    Returns:
        ``(H - h + 1, W - w + 1)`` float32 surface; entry ``[y, x]`` places the template's top-left
        pixel on image pixel ``(x, y)``.
    """
    cfg = MatcherConfig(method=method, backend=backend)
    mask = np.ones(template.shape, bool) if mask is None else np.asarray(mask, bool)
    img = np.asarray(image, np.float32)
    search = _SearchImage(img, np.ones(img.shape, bool), cfg)
    cache: dict[tuple, tuple[np.ndarray, float]] = {}

    def spectrum(m: np.ndarray, shape: tuple[int, int]) -> tuple[np.ndarray, float]:
        if shape not in cache:
            cache[shape] = (np.conj(scipy.fft.rfft2(m.astype(np.float32), s=shape)),
                            float(m.sum()))
        return cache[shape]
    return search.surface(np.asarray(template, np.float32), mask, spectrum)


# --- template preparation ----------------------------------------------------------------------
def _template_gray(bev: np.ndarray, valid: np.ndarray | None,
                   weights: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    """Validate the BEV and return its gray ``(N, N)`` float32 version and bool mask."""
    bev = np.asarray(bev)
    if bev.ndim == 3 and bev.shape[2] == 3:
        gray = to_gray(bev, weights)
    elif bev.ndim == 2:
        gray = bev.astype(np.float32)
    else:
        raise ValueError(f'BEV image must be (N, N, 3) RGB or (N, N) gray, got {bev.shape}')
    if gray.shape[0] != gray.shape[1] or gray.shape[0] < 3:
        raise ValueError(f'BEV image must be square and at least 3 px, got {bev.shape}')
    if valid is None:
        mask = np.ones(gray.shape, bool)
    else:
        mask = np.asarray(valid, bool)
        if mask.shape != gray.shape:
            raise ValueError(f'BEV validity mask must be {gray.shape}, got {mask.shape}')
    mask = mask & np.isfinite(gray)
    return gray, mask


def _warp_template(gray: np.ndarray, mask: np.ndarray, res_bev: float, res_map: float,
                   size: int, dyaw: float) -> tuple[np.ndarray, np.ndarray]:
    """Resample the ``(N, N)`` template to ``size`` px at the map resolution, rotated by ``dyaw``.

    Output pixel ``(u', v')`` at prior-axes offset ``q'`` from the BEV centre shows the BEV at
    true-vehicle offset ``q = R(-dyaw) q'`` (a point at ``q`` lies at ``R(dyaw) q`` in the prior's
    axes when the true heading is the prior's plus ``dyaw``).
    """
    n = gray.shape[0]
    if size == n and dyaw == 0.0 and res_bev == res_map:
        return gray, mask
    k = res_map / res_bev  # input pixels per output pixel
    c, s = math.cos(dyaw), math.sin(dyaw)
    cn, cm = (n - 1) / 2.0, (size - 1) / 2.0
    # Derived from q'_f = (cm - v') r_m, q'_l = (cm - u') r_m, q = R(-dyaw) q',
    # u = cn - q_l / r_b, v = cn - q_f / r_b.
    a = np.array([[c * k, -s * k, cn + k * (s * cm - c * cm)],
                  [s * k, c * k, cn - k * (c * cm + s * cm)]])
    src = gray
    if k > 1.0:
        # Anti-alias before downsampling (fill already removed the invalid values).
        src = cv2.GaussianBlur(gray, (0, 0), 0.5 * math.sqrt(k * k - 1.0))
    fill = float(gray[mask].mean())
    out = cv2.warpAffine(src, a, (size, size), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=fill)
    # A pixel is valid only when its whole bilinear footprint is valid.
    m = cv2.warpAffine(mask.astype(np.float32), a, (size, size),
                       flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                       borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    return out, m > 1.0 - 1e-4


# --- surface analysis --------------------------------------------------------------------------
def _sidelobes(surface: np.ndarray, iy: int, ix: int, excl: int, all_finite: bool
               ) -> tuple[float, float]:
    """PSR and the best score outside the square of half-side ``excl`` around the peak."""
    h, w = surface.shape
    y0, y1 = max(0, iy - excl), min(h, iy + excl + 1)
    x0, x1 = max(0, ix - excl), min(w, ix + excl + 1)
    win = surface[y0:y1, x0:x1]
    if all_finite:
        flat = surface.reshape(-1)
        wv = win.astype(np.float64)
        n = flat.size - win.size
        s1 = float(flat.sum(dtype=np.float64)) - float(wv.sum())
        s2 = float(np.dot(flat, flat)) - float(np.sum(wv * wv))
    else:
        fin = np.isfinite(surface)
        vals = np.where(fin, surface, np.float32(0.0)).reshape(-1)
        wfin = fin[y0:y1, x0:x1]
        wv = np.where(wfin, win, 0.0).astype(np.float64)
        n = int(np.count_nonzero(fin)) - int(np.count_nonzero(wfin))
        s1 = float(vals.sum(dtype=np.float64)) - float(wv.sum())
        s2 = float(np.dot(vals, vals)) - float(np.sum(wv * wv))
    # Best score outside the window, from the four slabs around it (no copy of the surface).
    parts = [surface[:y0], surface[y1:], surface[y0:y1, :x0], surface[y0:y1, x1:]]
    second = max((float(p.max()) for p in parts if p.size), default=-math.inf)
    if n < 2:
        return math.nan, second
    mean = s1 / n
    std = math.sqrt(max(s2 / n - mean * mean, 0.0))
    peak = float(surface[iy, ix])
    return ((peak - mean) / std if std > 0 else math.inf), second


# Least-squares quadratic f = a + b x + c y + d x^2 + e x y + g y^2 on the 3x3 grid.
_GRID = np.array([(x, y) for y in (-1, 0, 1) for x in (-1, 0, 1)], float)
_DESIGN_PINV = np.linalg.pinv(np.column_stack([
    np.ones(9), _GRID[:, 0], _GRID[:, 1], _GRID[:, 0] ** 2, _GRID[:, 0] * _GRID[:, 1],
    _GRID[:, 1] ** 2]))


def _box(integral: np.ndarray, h: int, w: int) -> np.ndarray:
    """Return the sums over every ``h`` x ``w`` window (valid placements) of an integral image."""
    out = integral[h:, w:] - integral[:-h, w:]
    out -= integral[h:, :-w]
    out += integral[:-h, :-w]
    return out


def _parabola_offset(fm: float, f0: float, fp: float) -> float:
    """Vertex offset of the parabola through (-1, fm), (0, f0), (1, fp), clipped to +-0.5."""
    den = fm - 2.0 * f0 + fp
    if den >= 0:
        return 0.0
    return float(np.clip(0.5 * (fm - fp) / den, -0.5, 0.5))


def _subpixel(surface: np.ndarray, iy: int, ix: int) -> tuple[float, float] | None:
    """Sub-pixel (dx, dy) of the peak; ``None`` when the peak lies on the surface's border.

    Next to excluded (off-map, ``-inf``) placements the offset along that axis stays 0: the map
    has no data beyond, so the integer peak is the best estimate there.
    """
    h, w = surface.shape
    if not (0 < iy < h - 1 and 0 < ix < w - 1):
        return None
    nb = surface[iy - 1:iy + 2, ix - 1:ix + 2].astype(np.float64)
    if np.isfinite(nb).all():
        _, b, c, d, e, g = _DESIGN_PINV @ nb.reshape(-1)
        hess = np.array([[2 * d, e], [e, 2 * g]])
        if hess[0, 0] < 0 and np.linalg.det(hess) > 0:
            dx, dy = np.linalg.solve(hess, [-b, -c])
            if abs(dx) <= 1.0 and abs(dy) <= 1.0:
                return float(dx), float(dy)
    # Not a clean 2D maximum (a ridge, a missing corner): parabolas through the centre row/column.
    row, col = nb[1], nb[:, 1]
    dx = _parabola_offset(*row) if np.isfinite(row).all() else 0.0
    dy = _parabola_offset(*col) if np.isfinite(col).all() else 0.0
    return dx, dy


def _softmax_cov(surface: np.ndarray, peak_value: float, peak: tuple[float, float],
                 temperature: float) -> np.ndarray:
    """Second moment of ``softmax(surface / T)`` about ``peak`` (col, row); (2, 2) in px^2, (u, v).

    A sharp unique peak gives a small covariance; a flat peak, a ridge or competing peaks far
    away give a large one (a far peak weighs with its squared distance).
    """
    w = surface - np.float32(peak_value)
    w *= np.float32(1.0 / temperature)
    np.exp(w, out=w)
    # float32 sums are ample for a covariance and avoid float64 copies of the surface.
    wc = w.sum(axis=0)  # per column
    wr = w.sum(axis=1)  # per row
    total = float(wc.sum(dtype=np.float64))
    x = np.arange(surface.shape[1], dtype=np.float32) - np.float32(peak[0])
    y = np.arange(surface.shape[0], dtype=np.float32) - np.float32(peak[1])
    sxx = float(wc @ (x * x)) / total
    syy = float(wr @ (y * y)) / total
    sxy = float(y @ (w @ x)) / total
    return np.array([[sxx, sxy], [sxy, syy]])


def _rotate_cov(cov_uv: np.ndarray, yaw: float, min_sigma: float) -> np.ndarray:
    """(u, v) search-pixel covariance in m^2 -> ``map`` (x, y) covariance, eigenvalue-floored.

    ``u`` grows to the right (-left) and ``v`` downwards (-forward) in the prior's axes.
    """
    # (forward, left) = -(v, u): the sign flips cancel in a covariance, only the order swaps.
    cov_fl = np.array([[cov_uv[1, 1], cov_uv[0, 1]], [cov_uv[0, 1], cov_uv[0, 0]]])
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, -s], [s, c]])
    cov = rot @ cov_fl @ rot.T
    vals, vecs = np.linalg.eigh(0.5 * (cov + cov.T))
    vals = np.maximum(vals, min_sigma * min_sigma)
    return (vecs * vals) @ vecs.T


#: Alias of :class:`MapMatcher` (an earlier name used by callers).
Matcher = MapMatcher

__all__ = ['BACKENDS', 'DEFAULT_MIN_SCORE', 'METHODS', 'MapMatcher', 'Matcher', 'MatchResult',
           'MatcherConfig', 'UNMEASURED_YAW_VARIANCE', 'masked_ncc']
