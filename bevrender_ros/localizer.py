"""The ROS-free localizer core: one frame in, one (gated) pose fix and a filtered pose out.

Per frame: decode the camera images, render a heading-up BEV (network or IPM), search the map
around the prior with NCC, gate the match, update the ``map <- odom`` correction filter. The
node and ``bevrender evaluate`` both call :meth:`Localizer.process`, so their outputs agree.

The map side of the search (crop around the prior, its FFT and window statistics) does not
depend on the BEV: it runs in a second thread while the BEV is rendered, which hides most of
the matcher's cost behind the network's (results are identical; ``overlap_search=False`` runs
it in line).

Frames: the prior, fixes and filtered poses are ``T_map_base`` (``map``); the VIO pose is
``T_odom_base`` (``odom``). Before an initial pose is known the localizer only reports that.
"""

from __future__ import annotations

from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field, replace
import math
import time
from typing import Protocol

import numpy as np

from bevrender_ros.errors import NotInitialized
from bevrender_ros.filtering import FilterConfig
from bevrender_ros.frames import Frame
from bevrender_ros.fusion import SurfaceFusion
from bevrender_ros.gates import passes_quality, PRIOR_GATES
from bevrender_ros.geometry import BevGeometry, SE2, Tilt
from bevrender_ros.images import decode_any
from bevrender_ros.integrity import FixSupervisor
from bevrender_ros.maps import GeoMap
from bevrender_ros.matcher_config import MatcherConfig
from bevrender_ros.registration import MapMatcher, MatchResult, PreparedSearch
from bevrender_ros.supervisor_config import SupervisorConfig
from bevrender_ros.terrain import ElevationModel, TerrainGround


#: Default standard deviations of an initial pose: x, y (m), yaw (rad).
DEFAULT_INITIAL_SIGMAS = (3.0, 3.0, 0.05)


class BevRenderer(Protocol):
    """What the localizer needs from a BEV renderer (network, IPM, accumulating IPM)."""

    name: str
    #: Whether :meth:`render` projects onto the ``ground`` points it is given (the IPMs); the
    #: localizer computes and passes them only to such renderers (a renderer without the
    #: attribute is taken as not using them).
    uses_ground: bool

    @property
    def geometry(self) -> BevGeometry:
        """The output raster: ``render_size`` px at ``map_resolution`` m/px (read-only)."""

    def render(self, images: list[np.ndarray], odom_pose: SE2 | None = None,
               stamp_ns: int | None = None, ground: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
        """Return a heading-up ``(N, N, 3)`` uint8 BEV and its ``(N, N)`` bool validity.

        ``odom_pose`` (``T_odom_base``) and ``stamp_ns`` let temporal renderers move their state
        and age out frames older than their window. ``ground``: ``(N, N, 3)`` ``base_link``
        points of the BEV pixels' ground on the terrain (:mod:`bevrender_ros.terrain`); None =
        the plane ``z = 0`` of ``base_link``.
        """

    def reset(self) -> None:
        """Forget any temporal state (window, history)."""


@dataclass
class FrameResult:
    """Everything the localizer computed for one frame.

    Attributes:
        stamp_ns: the frame's stamp (ns).
        odom_pose: ``T_odom_base`` at the stamp.
        prior: ``T_map_base`` the search was centred on.
        match: the matcher's result (also for rejected matches), or None if it failed.
        fix: the accepted per-frame fix (``T_map_base``), None when gated.
        fix_covariance: 3x3 covariance of (x, y, yaw) of the fix (m^2, rad^2).
        filtered: ``T_map_base`` from the correction filter after this frame.
        filtered_covariance: 3x3 covariance of the filtered pose.
        bev: the rendered BEV ``(N, N, 3)`` uint8, and ``bev_valid`` ``(N, N)`` bool.
        timings_ms: wall time per stage (decode, render, match, filter; ``search_prep``: the
            map side of the match, run during ``render``).
        state: the integrity state after this frame (:attr:`Localizer.state`).
        rejection: why the frame gave no fix: the matcher's failed gates
            (:attr:`MatchResult.reason`), else the supervisor's
            (:attr:`FixSupervisor.last_rejection`), ``'no match'`` without a match; ``''``
            with a fix.

    ``fix`` is a fix the supervisor fused into the filter (with the filter on), so a published
    fix has passed the per-frame gates, the sequence-consistency test and the innovation gate;
    ``fix_covariance`` is its honest covariance (the filter fuses it inflated for the evidence
    it shares with earlier fixes, :mod:`bevrender_ros.integrity`).
    """

    stamp_ns: int
    odom_pose: SE2
    prior: SE2
    match: MatchResult | None
    fix: SE2 | None
    fix_covariance: np.ndarray | None
    filtered: SE2
    filtered_covariance: np.ndarray
    bev: np.ndarray
    bev_valid: np.ndarray
    timings_ms: dict[str, float] = field(default_factory=dict)
    state: str = 'localizing'
    rejection: str = ''

    @property
    def score(self) -> float:
        """Peak NCC of the match (NaN without a match)."""
        return float(self.match.score) if self.match is not None else float('nan')


class Localizer:
    """Render -> match -> gate -> filter, for one vehicle on one map.

    Args:
        geo_map: the aerial map (loaded once).
        renderer: produces the BEV from the decoded images; its ``geometry`` describes it.
        matcher_config: NCC search settings and gates.
        filter_config: correction-filter settings; ``None`` disables the filter, so every
            search is centred on the VIO prior alone (the paper's setting) and the "filtered"
            pose is the VIO-propagated initial pose.
        overlap_search: prepare the map side of the search in a second thread while the BEV is
            rendered (see the module docstring).
        supervisor_config: which fixes reach the filter, and when the localizer is lost
            (:mod:`bevrender_ros.integrity`); default settings with the matcher's
            ``fusion_frames``. Used only with the filter.
        terrain: the DEM of the map area (:mod:`bevrender_ros.terrain`): renderers that use it
            (``renderer.uses_ground``) project onto the terrain under the search centre, with
            the frame's VIO tilt; None = the plane of ``base_link``.
        check_renderer: a second renderer of the same geometry whose BEV of each frame the
            cross-check matches (``cross_check_cue: ipm``; used while ``cross_check_m`` > 0);
            None: the cross-check matches the renderer's own BEV.
        finder_config: with ``check_renderer``, the matching of that renderer's own search
            (IPM's; ``matcher.cross_check_finds``), run while the estimate is unconfirmed or
            lost by disagreeing fixes, on frames whose own match gave no fix. Its fixes are
            evidence only: offered in their place where they disagree with the estimate
            (towards lost) or while lost (re-acquisition, not the one fix that ends a state
            lost for want of fixes); where they agree with it they confirm it, unfused
            (:meth:`FixSupervisor.corroborate`). None: no such search.
    """

    def __init__(self, geo_map: GeoMap, renderer: BevRenderer,
                 matcher_config: MatcherConfig | None = None,
                 filter_config: FilterConfig | None = None,
                 overlap_search: bool = True,
                 supervisor_config: SupervisorConfig | None = None,
                 terrain: ElevationModel | None = None,
                 check_renderer: BevRenderer | None = None,
                 finder_config: MatcherConfig | None = None) -> None:
        self.geo_map = geo_map
        self.geometry = renderer.geometry
        self.renderer = renderer
        if check_renderer is not None and check_renderer.geometry != self.geometry:
            raise ValueError('check_renderer must render the geometry of the renderer')
        self.check_renderer = check_renderer
        self.terrain = (TerrainGround(self.geometry, terrain) if terrain is not None and any(
            getattr(r, 'uses_ground', False) for r in (renderer, check_renderer)) else None)
        #: Frames rendered on the terrain, and frames that had to use the plane of
        #: ``base_link`` although a DEM is loaded (no VIO tilt, or off the DEM).
        self.terrain_frames = 0
        self.flat_frames = 0
        self.matcher = MapMatcher(geo_map, matcher_config or MatcherConfig(), self.geometry)
        fusion_frames = self.matcher.config.fusion_frames
        self.supervisor = FixSupervisor(filter_config or FilterConfig(), supervisor_config
                                        or SupervisorConfig(fusion_frames=fusion_frames))
        self.filter = self.supervisor.filter
        self.use_filter = filter_config is not None
        self._wide: MapMatcher | None = None  # the matcher of the widened search while lost
        self._vio_correction: SE2 | None = None  # T_map_odom at initialisation
        self._last_stamp_ns: int | None = None
        self._search_pool = (ThreadPoolExecutor(1, thread_name_prefix='map-search')
                             if overlap_search else None)
        self._full_bev = True  # whether the last BEV was all valid (the network's always is)
        self.fusion = SurfaceFusion(fusion_frames) if fusion_frames > 1 else None
        #: The check view's own matcher (``finder_config``), its widened copy while lost, and
        #: the fixes of it that were fused.
        self.finder = (MapMatcher(geo_map, finder_config, self.geometry)
                       if finder_config is not None and check_renderer is not None else None)
        self._wide_finder: MapMatcher | None = None
        self.finder_fixes = 0

    #: Matcher settings baked into the map copy made at start-up: they cannot change later.
    FIXED_MATCHER_FIELDS = ('gray_weights', 'gray_chromaticity', 'map_blur_m',
                            'cross_check_gray_weights')

    def check_matcher_update(self, config: MatcherConfig) -> None:
        """Raise ValueError if ``config`` changes a setting that :meth:`update_matcher` cannot."""
        fixed = [name for name in self.FIXED_MATCHER_FIELDS
                 if getattr(config, name) != getattr(self.matcher.config, name)]
        if fixed:
            raise ValueError(f'{", ".join(fixed)} cannot change while running (the map copy '
                             'is made at start-up)')

    def update_matcher(self, config: MatcherConfig,
                       finder_config: MatcherConfig | None = None) -> None:
        """Use new matcher settings (gates, search size, fusion window) from the next frame on,
        and ``finder_config`` for the check view's own search where there is one.

        Call between frames. A new ``fusion_frames`` starts the surface fusion afresh.
        """
        self.check_matcher_update(config)
        old = self.matcher.config
        self.matcher.config = config
        self._wide = None  # the widened matcher copies the settings: made afresh when needed
        if self.finder is not None and finder_config is not None:
            self.finder.config = finder_config
            self._wide_finder = None
        if config.fusion_frames != old.fusion_frames:
            self.fusion = SurfaceFusion(config.fusion_frames) if config.fusion_frames > 1 else None
            # The supervisor discounts fused fixes by the frames they share.
            self.supervisor.config = replace(self.supervisor.config,
                                             fusion_frames=config.fusion_frames)

    @property
    def _weighs_checks(self) -> bool:
        """Whether the cross-check's verdicts go to the supervisor (``min_check_share``): where
        the fix is the first cue's own peak. With ``cross_check_refine`` it is the second cue's,
        and the first cue's vetoed peaks near it say nothing of it (validation world 135, the
        network: its fused peaks, 4-6 m off and vetoed for 100 m, had held back the IPM-pinned
        right fix that ended a state lost for want of fixes)."""
        config = self.matcher.config
        return config.cross_check_m > 0 and not config.cross_check_refine

    @property
    def initialized(self) -> bool:
        """Whether an initial pose is known."""
        return self._vio_correction is not None

    @property
    def state(self) -> str:
        """Integrity state: ``'localizing'``, ``'degraded'`` or ``'lost'``
        (:data:`bevrender_ros.integrity.STATES`); ``'degraded'`` before an initial pose and
        without the filter (VIO alone, nothing checks it)."""
        if not self.initialized:
            return 'degraded'
        return self.supervisor.state if self.use_filter else 'degraded'

    @property
    def state_reason(self) -> str:
        """Why :attr:`state` is what it is, in a few words."""
        if not self.initialized:
            return 'no initial pose'
        return self.supervisor.reason if self.use_filter else 'filter off: VIO alone'

    def diagnostics(self) -> dict[str, str]:
        """Key/values for the node's /diagnostics status (the one-line hook:
        ``values.update(localizer.diagnostics())``)."""
        sup = self.supervisor
        return {'state': self.state, 'state_reason': self.state_reason,
                'fixes_fused': str(sup.n_fused), 'fixes_gated': str(sup.n_gated),
                'fixes_inconsistent': str(sup.n_inconsistent),
                'reacquisitions': str(sup.n_reacquired),
                **({'cross_check_passed': f'{sup.n_check_passed} of {sup.n_checked}'}
                   if self._weighs_checks else {}),
                **({'fixes_fused_from_check_view': str(self.finder_fixes)}
                   if self.finder is not None else {}),
                **({'terrain_frames': str(self.terrain_frames),
                    'flat_ground_frames': str(self.flat_frames)}
                   if self.terrain is not None else {}),
                **({'vio_scale': f'{self.filter.scale:.4f}',
                    'vio_scale_sigma': f'{self.filter.scale_sigma:.4f}'}
                   if self.use_filter and self.filter.config.scale_sigma > 0 else {})}

    def set_pose(self, map_pose: SE2, odom_pose: SE2, covariance: np.ndarray) -> None:
        """Initialise (or re-initialise) with ``T_map_base`` known at ``T_odom_base``.

        Args:
            map_pose: the vehicle pose in ``map`` (e.g. rviz's 2D Pose Estimate).
            odom_pose: the VIO pose at the same instant.
            covariance: 3x3 covariance of (x, y, yaw) of ``map_pose``.
        """
        # The filter validates first (ValueError for a non-finite result): nothing is changed
        # when it refuses, so a bad pose is never half-applied.
        self.supervisor.set_pose(map_pose, odom_pose, np.asarray(covariance, dtype=float))
        self._vio_correction = map_pose @ odom_pose.inverse()
        self._last_stamp_ns = None
        self.finder_fixes = 0  # counted since the initial pose, as the supervisor's are
        self._forget_history()
        self.warm_up(map_pose)

    def warm_up(self, map_pose: SE2) -> None:
        """Decode the map tiles under the search region around ``map_pose`` in the background
        (a windowed map decodes them on first use, ~0.3 s), so that the first frame after an
        initial pose does not pay for it; without the search thread, nothing."""
        if self._search_pool is not None:
            self._search_pool.submit(self.matcher.prepare, map_pose)  # result not needed

    def reset(self) -> None:
        """Forget the initial pose, the filter (its scale estimate too) and the renderer's
        window (time jump)."""
        self._vio_correction = None
        self.filter.reset_scale()
        self._forget_history()

    def _forget_history(self) -> None:
        self.renderer.reset()
        if self.check_renderer is not None:
            self.check_renderer.reset()
        if self.fusion is not None:
            self.fusion.reset()

    def _ground(self, prior: SE2, tilt: Tilt | None) -> np.ndarray | None:
        """The terrain points under the BEV at ``prior`` (None: the plane of ``base_link``)."""
        if self.terrain is None:
            return None
        ground = self.terrain.points(prior, tilt) if tilt is not None else None
        if ground is None:
            self.flat_frames += 1
        else:
            self.terrain_frames += 1
        return ground

    def prior(self, odom_pose: SE2) -> SE2:
        """The pose the next search is centred on: filtered, or VIO alone without the filter."""
        if self._vio_correction is None:
            raise NotInitialized('no initial pose: set one with set_pose() / initialpose')
        if self.use_filter:
            return self.filter.map_pose(odom_pose)
        return self._vio_correction @ odom_pose

    def process(self, frame: Frame) -> FrameResult:
        """Localize one frame. Raises :class:`NotInitialized` or an image decoding error."""
        timings: dict[str, float] = {}
        t0 = time.perf_counter()
        images = [decode_any(msg) for msg in frame.images]
        t1 = time.perf_counter()
        timings['decode'] = 1e3 * (t1 - t0)
        return self.process_images(images, frame.stamp_ns, frame.odom_pose, timings,
                                   frame.odom_tilt)

    def process_images(self, images: list[np.ndarray], stamp_ns: int, odom_pose: SE2,
                       timings: dict[str, float] | None = None,
                       tilt: Tilt | None = None) -> FrameResult:
        """Localize one frame of already-decoded ``(H, W, 3)`` uint8 RGB images (rig order);
        ``tilt``: the VIO's roll and pitch at the frame (used with a DEM)."""
        timings = {} if timings is None else timings
        prior = self.prior(odom_pose)
        prior_cov = None
        if self.use_filter:
            dt = 0.0 if self._last_stamp_ns is None else max(
                0.0, (stamp_ns - self._last_stamp_ns) * 1e-9)
            self.supervisor.predict(odom_pose, dt)
            prior_cov = self.filter.pose_covariance(odom_pose)
        self._last_stamp_ns = stamp_ns
        matcher = self._matcher_now()
        widened = matcher is not self.matcher  # lost, or the initial pose in doubt
        t0 = time.perf_counter()
        pending: Future[PreparedSearch] | None = None
        if self._search_pool is not None:
            pending = self._search_pool.submit(matcher.prepare, prior, self._full_bev)
        ground = self._ground(prior, tilt)
        try:
            bev, valid = _render(self.renderer, images, odom_pose, stamp_ns, ground)
        finally:
            # Never leave the search running into the next frame, whatever the renderer did.
            prepared = pending.result() if pending is not None else None
        t1 = time.perf_counter()
        self._full_bev = bool(np.all(valid))
        gate_cov = None if (prior_cov is None or (widened and self.supervisor.state == 'lost')) \
            else prior_cov[:2, :2]  # in doubt the prior's gates stay on
        check = self.check_renderer

        def check_view(at: SE2) -> tuple[np.ndarray, np.ndarray]:
            # Rendered only when the cross-check runs (the match passed the quality gates), on
            # the terrain under the fix it checks (a kidnapped start's search centre lies 80 m
            # from the place its fixes claim: its terrain is not theirs).
            assert check is not None
            t_check = time.perf_counter()
            on = ground
            if ground is not None and self.terrain is not None and tilt is not None:
                on = self.terrain.points(at, tilt)
                on = ground if on is None else on
            view = _render(check, images, odom_pose, stamp_ns, on)
            timings['check_render'] = 1e3 * (time.perf_counter() - t_check)
            return view

        if self.fusion is not None and self.use_filter:
            self.fusion.scale = self.filter.scale  # carry old evidence by map distances
        match = matcher.register(bev, valid, prior, self.geometry.map_resolution,
                                 prior_cov=gate_cov, prepared=prepared, fusion=self.fusion,
                                 odom_pose=odom_pose,
                                 check_view=check_view if check is not None else None,
                                 refine=ground is not None)
        t2 = time.perf_counter()
        if prepared is not None:
            timings['search_prep'] = 1e3 * prepared.elapsed_s
        fix, fix_cov = None, None
        if self.use_filter:
            sup = self.supervisor
            if self._weighs_checks:
                self._note_check(match, odom_pose)
            offered: MatchResult | None = match if self._is_fix(match, check is None) else None
            offered_frames: float | None = None  # the supervisor's default: the matcher's
            prior_ok = offered is not None and offered.accepted
            if offered is None and self.finder is not None and (
                    not sup.confirmed or (sup.state == 'lost' and not sup.lost_by_silence)):
                # The IPM view's own per-frame peaks find a vehicle that the renderer's fused
                # ones cannot (a kidnapped start 80 m off); once confirmed, only its own count.
                t_find = time.perf_counter()
                view, view_valid = check_view(prior)
                found = self._finder_now(matcher).register(
                    view, view_valid, prior, self.geometry.map_resolution, prior_cov=gate_cov,
                    odom_pose=odom_pose, refine=ground is not None)
                timings['find'] = 1e3 * (time.perf_counter() - t_find)
                self._note_check(found, odom_pose)  # its fix is the peak its check judged
                # Evidence only: outside a lost state the finder's fixes say that the estimate
                # is wrong or that it is right; one that agrees with it is not fused (a
                # heading taken from a short run of them carried the estimate off over the
                # gap after). While lost they re-acquire, but never end a state lost for want
                # of fixes alone: after 200 m without a fix the filter's gate passes peaks
                # 70 m off (held-out orthophoto world 24, development data since).
                if self._is_fix(found, True) and (sup.state == 'lost' or not found.accepted):
                    offered, offered_frames = found, self.finder.config.fusion_frames
                    prior_ok = found.accepted and not sup.lost_by_silence
                elif found.accepted:
                    # ... but it confirms the estimate (turning the VIO bound on): else
                    # nothing confirmed a right start for 190 m, and wrong finder fixes that
                    # agreed declared it lost (orthophoto world 25, development data since).
                    sup.corroborate(found.pose, found.covariance, odom_pose)
            if offered is not None:
                cov = self._fix_covariance(offered, prior_cov)
                # Without a yaw search the fix's heading is the prior's: fuse position only.
                if sup.offer(offered.pose, cov[:2, :2], odom_pose, prior_ok=prior_ok,
                             fusion_frames=offered_frames, evidence_only=offered is not match):
                    fix, fix_cov = offered.pose, cov
                    self.finder_fixes += int(offered is not match)
            else:
                sup.no_fix()
            if self._matcher_now() is not matcher and self.fusion is not None:
                self.fusion.reset()  # the search grid changes size: start the fusion afresh
        elif match.accepted:
            fix, fix_cov = match.pose, self._fix_covariance(match, prior_cov)
        t3 = time.perf_counter()
        timings.update(render=1e3 * (t1 - t0), match=1e3 * (t2 - t1), filter=1e3 * (t3 - t2))
        filtered = self.prior(odom_pose)
        filtered_cov = (self.filter.pose_covariance(odom_pose) if self.use_filter
                        else np.diag([np.inf, np.inf, np.inf]))
        rejection = '' if fix is not None else (
            match.reason or (self.supervisor.last_rejection if self.use_filter else '')
            or 'no match')
        return FrameResult(stamp_ns, odom_pose, prior, match, fix, fix_cov, filtered,
                           filtered_cov, bev, valid, timings, self.state, rejection)

    def _note_check(self, judged: MatchResult, odom_pose: SE2) -> None:
        """Give the supervisor the cross-check's verdict on ``judged`` and how far its cue's
        peak lay, where the check ran (it runs on peaks that passed the quality gates)."""
        if not math.isnan(judged.cross_check_m):
            self.supervisor.note_check(judged.pose, judged.covariance, odom_pose,
                                       passed='cross_check' not in judged.reasons,
                                       check_m=judged.cross_check_m)

    def _is_fix(self, match: MatchResult, own_cue_check: bool) -> bool:
        """Whether ``match`` goes to the supervisor: accepted, or failed only the prior's gates
        (or, while the estimate is unconfirmed or contradicted, ``own_cue_check``: a
        cross-check on the same renderer's BEV, too) and so is evidence of where the vehicle
        is (the comment below says which vetoed fixes are not)."""
        if match.accepted:
            return True
        # A fix that failed only the prior's gates (or, while the estimate is unconfirmed
        # or contradicted, the cross-check on the renderer's own BEV too) is not fused but
        # is evidence of where the vehicle is: a wrong initial pose is found by the luma
        # peaks that the cross-check would veto. A vetoed fix that the prior's gates let
        # through is no evidence against the estimate (the network's biased fused peaks
        # near a right one declared it lost), nor is one while the state is lost only for
        # want of fixes (validation long drive 143, IPM: lost after 200 m without a fix
        # 1.3 m off, it re-acquired a run of vetoed peaks 11-13 m off), nor a network peak
        # that the IPM view of its frame does not confirm (the held-out orthophoto, worlds
        # 19, 21 and 22, development data since: fused network peaks that agreed with each
        # other declared a right, unconfirmed estimate lost and re-acquired 13-17 m off).
        sup = self.supervisor
        finding = (sup.state == 'lost' and not sup.lost_by_silence) or (
            not sup.confirmed and any(r in PRIOR_GATES for r in match.reasons))
        relaxed = ('cross_check',) if finding and own_cue_check else ()
        return bool(match.reasons) and passes_quality(match.reasons, relaxed)

    def _finder_now(self, matcher: MapMatcher) -> MapMatcher:
        """The check view's own matcher, widened as the renderer's ``matcher`` of this frame
        is."""
        assert self.finder is not None
        if matcher is self.matcher:
            return self.finder
        self._wide_finder = _widened(self.finder, self._wide_finder, matcher.config.search_m)
        return self._wide_finder

    def _matcher_now(self) -> MapMatcher:
        """The matcher of this frame: the widened one while lost or in doubt
        (:attr:`FixSupervisor.search_m`), else the configured one."""
        wide_m = self.supervisor.search_m if self.use_filter else None
        if wide_m is None or wide_m <= self.matcher.config.search_m:
            return self.matcher
        self._wide = _widened(self.matcher, self._wide, wide_m)
        return self._wide

    @staticmethod
    def _fix_covariance(match: MatchResult, prior_cov: np.ndarray | None) -> np.ndarray:
        """(x, y, yaw) covariance of a fix: the match's position block; the heading's from the
        yaw search, else the prior's heading variance (the fix copies the prior's heading)."""
        cov = np.zeros((3, 3))
        cov[:2, :2] = match.covariance
        if match.yaw_sigma is not None:
            cov[2, 2] = match.yaw_sigma ** 2
        elif prior_cov is not None:
            cov[2, 2] = prior_cov[2, 2]
        else:
            cov[2, 2] = math.radians(1.0) ** 2  # VIO heading, which the paper takes as exact
        return cov


def _widened(base: MapMatcher, cached: MapMatcher | None, search_m: float) -> MapMatcher:
    """``base`` widened to ``search_m`` (:meth:`MapMatcher.widened`): ``cached`` if it is that
    already, else made anew."""
    if cached is None or cached.config.search_m != search_m:
        return base.widened(search_m)
    return cached


def _render(renderer: BevRenderer, images: list[np.ndarray], odom_pose: SE2, stamp_ns: int,
            ground: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """``renderer``'s BEV of the frame, on the terrain ``ground`` where it uses one."""
    if ground is None or not getattr(renderer, 'uses_ground', False):
        return renderer.render(images, odom_pose, stamp_ns)
    return renderer.render(images, odom_pose, stamp_ns, ground=ground)
