"""Registration of a heading-up BEV image against the aerial map by normalised cross-correlation.

One frame: the rendered BEV (heading-up at the vehicle's *true* heading, vehicle at the centre,
row 0 farthest ahead, column 0 on the left; see :mod:`bevrender_ros.geometry`) is matched,
unrotated, inside a heading-up search region cut around the *prior* pose (the VIO- or
filter-predicted ``T_map_base``) with :func:`bevrender_ros.maps.crop_heading_up`. Both rasters are
then in the prior's vehicle axes, so the NCC peak is the offset of the BEV centre from the prior
in metres, which is turned back into a pose in ``map``.

This module orchestrates; each job has a module of its own with public, separately tested
functions: the NCC core :mod:`bevrender_ros.ncc`, peak analysis :mod:`bevrender_ros.peaks`
(sub-pixel peak, sharpness, second peak, heading refinement), the covariance
:mod:`bevrender_ros.match_covariance` and the per-frame gates :mod:`bevrender_ros.gates`.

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
  about the peak, rotated into ``map``, scaled by the calibrated ``cov_scale``, floored at
  ``min_sigma_m``, and grown for a peak score below ``score_cov_reference``
  (:func:`~bevrender_ros.match_covariance.score_variance_factor`).
* Gates: template (valid share, texture), score, PSR, peak ratio, peak on the search border,
  jump from the prior, Mahalanobis distance to the prior given its covariance.
* Optional cross-check (``cross_check_m``): a fix that passed the quality gates is matched
  again on a second cue (the chromaticity of ``cross_check_gray_weights``, by a second
  matcher on its own copy of the map), searched :data:`CROSS_CHECK_RADIUS_M` around the fix,
  and rejected (``'cross_check'``) unless that peak lies within ``cross_check_m`` of it: luma
  and a chromaticity fail in different places. The search is local because the question is
  whether the second cue puts the vehicle where the first does, not where else the second
  cue's best place in the whole region lies (a second cue that is weaker over 200 m would
  otherwise veto right fixes: on a kidnapped start it vetoed the true place). The cue is the
  same BEV, or (``check_view``, ``cross_check_cue: ipm``) another renderer's BEV of the same
  frame, which also checks a fused surface's fix frame by frame. With ``cross_check_refine``
  a fix that passes takes the second cue's peak as its position, with that peak's covariance
  (``cross_check_cov_scale``, ``cross_check_min_sigma_m``): the network's smooth renders find
  the place, the IPM's sharper per-frame peak pins it. With ``cross_check_confirm_m`` an IPM
  check counts only where the IPM view's luma peak, searched around the check cue's peak,
  agrees with it (the image's shadows move both IPM cues together where they disagree), and
  a refined fix takes that luma peak and its covariance.
"""

from __future__ import annotations

from collections.abc import Callable
import copy
from dataclasses import dataclass, field, replace
import math
import time

import cv2
import numpy as np

from bevrender_ros.fusion import SurfaceFusion
from bevrender_ros.gates import (cross_check_reasons, peak_reasons, prior_reasons,
                                 template_reasons)
from bevrender_ros.geometry import BevGeometry, SE2
from bevrender_ros.images import LUMA_WEIGHTS, to_gray
from bevrender_ros.maps import crop_heading_up, decimated_map, GeoMap, MapError, matching_map
from bevrender_ros.match_covariance import (score_variance_factor, softmax_covariance,
                                            to_map_covariance, UNMEASURED_VARIANCE)
from bevrender_ros.matcher_config import MatcherConfig
from bevrender_ros.ncc import MaskSpectra, SearchImage
from bevrender_ros.peaks import (integer_peak, peak_ratio, sidelobes, subpixel_peak,
                                 yaw_refinement)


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
            ``'ambiguous'``, ``'peak_on_border'``, ``'cross_check'``, ``'jump'``,
            ``'inconsistent_with_prior'``.
        cross_check_m: distance of the cross-check cue's peak from ``pose`` (m); nan when
            the cross-check did not run (off, or an earlier quality gate failed), inf when
            its peak could not be computed.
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
    cross_check_m: float = math.nan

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
        :data:`~bevrender_ros.match_covariance.UNMEASURED_VARIANCE` (position and heading are
        taken as uncorrelated).
        """
        cov = np.zeros((3, 3))
        cov[:2, :2] = self.covariance
        cov[2, 2] = UNMEASURED_VARIANCE if self.yaw_sigma is None else self.yaw_sigma ** 2
        return cov


#: Half-width of the margin around the BEV that the cross-check cue is searched in, centred
#: on the fix (m): a shadow-pulled luma peak lies 2-5 m from where the chromaticity puts the
#: ground, and a chance peak within ``cross_check_m`` of the fix in it is rare (validation
#: world 135: 10 m let a biased run through, 2.44 m filtered; 30 m 0.67 m).
CROSS_CHECK_RADIUS_M = 30.0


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
                 geometry: BevGeometry | None = None, decimation: int = 1) -> None:
        if isinstance(decimation, bool) or not isinstance(decimation, int) or decimation < 1:
            raise ValueError(f'decimation must be a positive integer, got {decimation!r}')
        self.geo_map = geo_map
        self.config = config or MatcherConfig()
        self.geometry = geometry if geometry is not None else BevGeometry(
            map_resolution=geo_map.resolution)
        #: Metres per pixel of the matching grid: the map's, times ``decimation``.
        self.resolution = geo_map.resolution * decimation
        self.decimation = decimation
        # Same georeference, one channel: goes through the one crop function unchanged (a
        # windowed map is converted tile by tile as the crops need it), decimated by block
        # means when the grid is coarser than the map.
        self.gray_map = decimated_map(
            matching_map(geo_map, self.config.gray_weights, self.config.map_blur_m,
                         self.config.gray_chromaticity), decimation)
        # BEV masks rarely change; the yaw candidates share one.
        self._mask_spectrum = MaskSpectra(4, self.config.fft_workers)
        self._check: MapMatcher | None = None
        self._confirm: MapMatcher | None = None
        if self.config.cross_check_m > 0:
            self._cross_checker()
            if self.config.cross_check_confirm_m > 0:
                self._confirm_checker()

    def _cross_checker(self) -> MapMatcher:
        """The matcher of the cross-check cue (made on first use): these settings on the
        chromaticity of ``cross_check_gray_weights``, without prior gates, on a search region
        :data:`CROSS_CHECK_RADIUS_M` wider than the BEV on every side."""
        if self._check is None:
            g = self.geometry
            c = self.config
            cfg = replace(c, gray_weights=c.cross_check_gray_weights, gray_chromaticity=True,
                          cross_check_m=0.0, cross_check_refine=False,
                          cross_check_confirm_m=0.0, max_jump_m=math.inf,
                          search_m=g.render_size * g.map_resolution + 2 * CROSS_CHECK_RADIUS_M,
                          cov_scale=c.cross_check_cov_scale,
                          min_sigma_m=c.cross_check_min_sigma_m)
            self._check = MapMatcher(self.geo_map, cfg, self.geometry, self.decimation)
        return self._check

    def _confirm_checker(self) -> MapMatcher:
        """The matcher of ``cross_check_confirm_m`` (made on first use): the cross-check's
        settings on luma."""
        if self._confirm is None:
            cfg = replace(self._cross_checker().config, gray_weights=LUMA_WEIGHTS,
                          gray_chromaticity=False)
            self._confirm = MapMatcher(self.geo_map, cfg, self.geometry, self.decimation)
        return self._confirm

    def _confirmation(self, cue: np.ndarray, cue_valid: np.ndarray | None, check_pose: SE2,
                      bev_res: float | None) -> MatchResult | None:
        """The check view's luma peak, searched :data:`CROSS_CHECK_RADIUS_M` around the check
        cue's peak ``check_pose`` (the matcher: :meth:`_confirm_checker`), if it lies within
        ``cross_check_confirm_m`` of it; else None."""
        confirm = self._confirm_checker().register(cue, cue_valid, check_pose, bev_res)
        if (math.isfinite(confirm.score)
                and check_pose.distance_to(confirm.pose) <= self.config.cross_check_confirm_m):
            return confirm
        return None

    def widened(self, search_m: float) -> MapMatcher:
        """A matcher for a larger search region (re-acquisition when lost): the same settings
        with ``search_m`` and no jump gate, on a grid decimated by ``ceil(search_m /
        config.search_m)``, so that a search of twice the side costs what the configured one
        does (the fixes are coarser; the re-acquired filter refines them with the configured
        matcher). Shares this matcher's gray map when no decimation is needed."""
        config = replace(self.config, search_m=float(search_m), max_jump_m=math.inf)
        factor = max(1, math.ceil(float(search_m) / self.config.search_m - 1e-9))
        if factor > 1:
            return MapMatcher(self.geo_map, config, self.geometry, self.decimation * factor)
        wide = copy.copy(self)
        wide.config = config
        wide._mask_spectrum = MaskSpectra(4, self.config.fft_workers)
        return wide

    @property
    def search_size_px(self) -> int:
        """Side of the search crop in matching-grid pixels (``resolution``)."""
        return max(1, int(round(self.config.search_m / self.resolution)))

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
        ``bev_res`` m/px (default the geometry's) once resampled to the matching grid."""
        n = self.geometry.render_size if bev_size_px is None else int(bev_size_px)
        res = self.geometry.map_resolution if bev_res is None else float(bev_res)
        return max(1, int(round(n * res / self.resolution)))

    def _search_image(self, prior: SE2) -> SearchImage | None:
        """The prepared heading-up search crop around ``prior``; None when outside the map."""
        try:
            search_u8, search_valid = crop_heading_up(
                self.gray_map, prior, self.search_size_px, self.gray_map.resolution,
                centre_offset_m=(float(self.geometry.forward_offset_m), 0.0))
        except MapError:
            return None
        search = SearchImage(search_u8, search_valid, self.config.method, self.config.backend,
                             self.config.fft_workers)
        return None if search.empty else search

    def register(self, bev: np.ndarray, valid: np.ndarray | None, prior: SE2,
                 bev_res: float | None = None, prior_cov: np.ndarray | None = None,
                 prepared: PreparedSearch | None = None, fusion: SurfaceFusion | None = None,
                 odom_pose: SE2 | None = None,
                 check_view: Callable[[SE2], tuple[np.ndarray, np.ndarray | None]] | None = None,
                 refine: bool = True) -> MatchResult:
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
            check_view: returns ``(bev, valid)`` of this frame from another renderer, of the
                same geometry, for the cross-check (``cross_check_m``; with ``fusion`` too),
                given the fix ``T_map_base`` it checks (the renderer may project onto the
                terrain there); called only when the cross-check runs (a fix that passed the
                quality gates).
                None: the cross-check matches ``bev`` itself, and only without ``fusion``.
            refine: whether a fix that passes the cross-check may take the check's peak
                (``cross_check_refine``); the localizer says False for a frame whose BEVs lie
                on the plane of ``base_link`` (no DEM under them): on hills that projection's
                peak is biased and its covariance too tight.

        Raises:
            ValueError: malformed inputs (shapes, non-finite prior) or a search region not
                larger than the template (a configuration error).
        """
        t0 = time.perf_counter()
        cfg = self.config
        res_map = self.resolution
        res_bev = float(self.geometry.map_resolution if bev_res is None else bev_res)
        gray, mask = _template_gray(bev, valid, cfg.gray_weights, cfg.gray_chromaticity)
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

        vals = gray[mask]
        bad = template_reasons(float(mask.mean()), float(vals.std()) if vals.size else 0.0,
                               cfg.min_valid_fraction, cfg.min_template_std)
        if bad:
            return failed(*bad)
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
            dyaw, yaw_sigma = yaw_refinement(yaw_scores, cfg.yaw_offsets_rad,
                                             math.radians(cfg.yaw_step_deg), best.dyaw,
                                             cfg.temperature)

        pose = self._cell_pose(peak.peak, best.offset, dyaw, prior, size_t)

        scale = cfg.cov_scale * (cfg.fused_cov_scale if fusion is not None else 1.0)
        cov = to_map_covariance(peak.cov_px * res_map ** 2, prior.yaw, cfg.min_sigma_m, scale)
        cov = cov * score_variance_factor(best.score, cfg.score_cov_reference)

        reasons = list(peak.reasons)
        reasons += peak_reasons(best.score, peak.psr, peak.peak_ratio, cfg.score_threshold,
                                cfg.min_sharpness, cfg.min_peak_ratio)
        check_m = math.nan
        if cfg.cross_check_m > 0 and (fusion is None or check_view is not None) and not reasons:
            cue, cue_valid = check_view(pose) if check_view is not None else (bev, valid)
            check = self._cross_checker().register(cue, cue_valid, pose, bev_res)
            computed = math.isfinite(check.score)
            check_m = pose.distance_to(check.pose) if computed else math.inf
            if computed and check_m <= cfg.cross_check_m and cfg.cross_check_confirm_m > 0:
                confirmation = self._confirmation(cue, cue_valid, check.pose, bev_res)
                computed = confirmation is not None
                if confirmation is not None:  # the sharper luma peak pins the place; it too
                    check = confirmation          # must lie within cross_check_m of the fix
            reasons += cross_check_reasons(pose, check.pose if computed else None,
                                           cfg.cross_check_m)
            if cfg.cross_check_refine and refine and computed and check_m <= cfg.cross_check_m:
                pose = SE2(check.pose.x, check.pose.y, pose.yaw)
                cov = check.covariance
        reasons += prior_reasons(pose, prior, cov, prior_cov, cfg.max_jump_m,
                                 cfg.max_mahalanobis_sq)
        surf = best.surface if cfg.keep_surface else None
        c_t = (size_t - 1) / 2.0
        offset_px = (best.offset[0] + c_t, best.offset[1] + c_t)
        return MatchResult(not reasons, pose, prior, best.score, peak.psr, peak.peak_ratio,
                           cov, yaw_sigma, tuple(reasons), surf, offset_px,
                           time.perf_counter() - t0, check_m)

    def _cell_pose(self, cell: tuple[float, float], offset: tuple[float, float], dyaw: float,
                   prior: SE2, size_t: int) -> SE2:
        """``T_map_base`` of the placement at surface ``cell`` ``(col, row)`` (sub-pixel):
        template centre in the search crop -> the prior's vehicle frame -> ``map``."""
        c_t = (size_t - 1) / 2.0
        u_s = cell[0] + offset[0] + c_t
        v_s = cell[1] + offset[1] + c_t
        p = self.geometry.bev_pixel_to_vehicle(np.array([u_s, v_s]), size=self.search_size_px,
                                               resolution=self.resolution)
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
        iy, ix, score = integer_peak(fused)
        return _Candidate(cand.dyaw, score, iy, ix, cand.offset, fused)

    # --- one template against the prepared search image ----------------------------------------
    def _match(self, search: SearchImage, tmpl: np.ndarray, tmask: np.ndarray,
               dyaw: float) -> _Candidate:
        """NCC surface and integer peak of one (warped) template."""
        rows = np.flatnonzero(tmask.any(axis=1))
        cols = np.flatnonzero(tmask.any(axis=0))
        r0, r1, c0, c1 = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
        # Matching only the bounding box of the valid pixels: smaller and often a full mask.
        surface = search.surface(tmpl[r0:r1, c0:c1], tmask[r0:r1, c0:c1], self._mask_spectrum)
        iy, ix, score = integer_peak(surface)
        return _Candidate(dyaw, score, iy, ix, (-float(c0), -float(r0)), surface)

    def _analyse(self, cand: _Candidate, all_valid: bool) -> _Peak:
        """Sub-pixel peak, sharpness and covariance of the chosen candidate's surface."""
        cfg = self.config
        excl = max(1, int(round(cfg.exclusion_radius_m / self.resolution)))
        psr, second = sidelobes(cand.surface, cand.iy, cand.ix, excl, all_valid)
        ratio = peak_ratio(cand.score, second)
        reasons: tuple[str, ...] = ()
        sub = subpixel_peak(cand.surface, cand.iy, cand.ix)
        if sub is None:
            reasons = ('peak_on_border',)
            sub = (0.0, 0.0)
        peak = (cand.ix + sub[0], cand.iy + sub[1])
        if cfg.cov_window_m > 0:
            # The precision of this peak: the softmax over the cells around it only.
            r = max(1, int(round(cfg.cov_window_m / self.resolution)))
            y0, x0 = max(0, cand.iy - r), max(0, cand.ix - r)
            win = cand.surface[y0:cand.iy + r + 1, x0:cand.ix + r + 1]
            cov_px = softmax_covariance(np.ascontiguousarray(win), cand.score,
                                        (peak[0] - x0, peak[1] - y0), cfg.temperature)
        else:
            cov_px = softmax_covariance(cand.surface, cand.score, peak, cfg.temperature)
        return _Peak(peak, psr, ratio, cov_px, reasons)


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
    search: SearchImage | None
    elapsed_s: float


# --- template preparation ----------------------------------------------------------------------
def _template_gray(bev: np.ndarray, valid: np.ndarray | None,
                   weights: tuple[float, float, float], chromaticity: bool = False
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Validate the BEV and return its gray ``(N, N)`` float32 version (a chromaticity if
    asked, as the map's) and bool mask."""
    bev = np.asarray(bev)
    if bev.ndim == 3 and bev.shape[2] == 3:
        gray = to_gray(bev, weights, chromaticity)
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


#: Alias of :class:`MapMatcher` (an earlier name used by callers).
Matcher = MapMatcher

__all__ = ['MapMatcher', 'Matcher', 'MatchResult', 'PreparedSearch']
