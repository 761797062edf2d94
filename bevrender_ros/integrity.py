"""Integrity of the closed loop: which fixes reach the filter, and whether the localizer is lost.

Between the matcher's per-frame gates and the correction filter sits a :class:`FixSupervisor`.
It owns the :class:`~bevrender_ros.filtering.CorrectionFilter` and decides, per frame:

* **Decorrelation.** Consecutive fixes share most of their evidence: a BEV of ~51 m moves about
  1 m per frame, and a fused NCC surface (``fusion_frames`` N) holds the last N frames. The
  filter treats its measurements as independent, so each fix's covariance is inflated, for the
  update only, by ``max(N / 2 / frames since the last used fix, correlation_m / metres since
  the last used fix)``, at least 1, at most ``max_inflation`` (fused surfaces N / 2 frames
  apart count as independent, as below): over one correlation length the filter receives
  about one fix's worth of information, however many frames repeat it. The gate still uses
  the honest (uninflated) covariance.
* **Sequence consistency.** Each fix that passed the per-frame gates implies a correction
  ``T_map_odom``; with a good VIO, the fixes of the last ``window_m`` metres imply the same one
  up to their covariance and the VIO drift between them. The window's chi-square spread about
  its weighted mean is tested (probability ``consistency_probability``; each fix's implied
  correction is taken at the filter's heading and scale at the time of the test, so that an
  update of either between two fixes does not move them apart); a window that fails
  is rejected as a whole and cleared (reason ``'inconsistent_sequence'``). A fix is fused only
  when the window holds at least ``confirm_fixes`` independent fixes (as below) once it has
  passed: the first fix after a cleared window or a stretch without fixes waits for one that
  agrees with it (reason ``'unconfirmed'``), so a single confident wrong fix cannot move the
  filter by itself. A fix that would move the estimate further than its own covariance
  allows (its innovation outside the filter's gate under that covariance alone; a *jump*) is
  confirmed only by fixes offered since the last fused one, and one that would move it
  further than that covariance plus the VIO drift over ``confirm_span_m`` allows only by such
  fixes spread over ``confirm_span_m``. The operator's initial pose counts as a fused fix
  here (long drive of seed 62, IPM: started at the truth with 3 m sigma, two fixes 0.6 m
  apart, both 5.3 m off, confirmed each other and held the estimate 4-8 m off for 350 m).
  After a stretch without fixes the drift model widens an old fused fix until it agrees with
  almost anything (validation long drive 143, the network: one fused peak 8.7 m off, after
  60 frames of vetoed fixes, moved the estimate from 3 to 8 m off; it drifted on to 18.6 m,
  beyond VIO alone's 13 m), and two neighbouring frames see the same terrain and share its
  error (validation long drive 142, IPM: after 88 m without a fix, two fixes 1 m apart, both
  6.5 m off, moved the estimate from 0.3 to 6 m off; it stayed there for 55 m). The drift
  allowance spares small moves the span (validation world 132, IPM: a span for every move
  outside the fix's covariance had kept eight right fixes over 7 m, 0.7 m from the estimate,
  from being fused). Such a jump also needs the matcher's cross-check to have passed at least
  ``min_check_share`` of the peaks it judged since the last fused fix that agree with it
  (:meth:`FixSupervisor.note_check`): a map-to-world disagreement held over a stretch
  looks like VIO drift, but the second cue disagrees with it nearly everywhere (fresh long
  drive 64, IPM: the luma peaks lay 3.5-7 m off for 100 m, the cross-check vetoed 95 of
  them, and three it passed by chance over 80 m confirmed each other and moved the estimate
  from 1.4 to 5.3 m off; on that drive and 62 it passed 39-49 % of the peaks within 1.5 m
  of the truth, 2-3 % of those 3-8 m off). The localizer reports the verdicts only where the
  fix is the peak the cross-check judged (not with ``cross_check_refine``, where it is the
  second cue's own: ``Localizer._weighs_checks``). Those verdicts, like the window and the
  rejected fixes, cover the last ``window_m`` of travel, trimmed every frame: kept until
  the next verdict came, the check view's vetoed peaks of the start of fresh long drive 62
  (the network; development data) still counted 300 m on and held back 50 right fixes that
  would have ended a state lost for want of fixes (max 5.64 m; 5.20 m trimmed).
* **Innovation gate.** A fix is fused only when it is within the filter's Mahalanobis gate
  under the honest covariance (``FilterConfig.gate_probability``).
* **Confirmation.** An initial pose is the operator's word, and it may be wrong (the kidnapped
  robot). The estimate counts as *confirmed* once ``reacquire_fixes`` fixes spread over
  ``reacquire_min_distance_m`` have been fused since the initial pose, or after a
  re-acquisition (which needs as many agreeing fixes). Fixes that agree with the estimate but
  are not to be fused (the check view finder's, ``matcher.cross_check_finds``;
  :meth:`FixSupervisor.corroborate`) count too, each within the filter's gate: on the held-out
  orthophoto world 25 (development data since) nothing else confirmed a right start for 190 m,
  and the finder's fixes of a wrong place 70 m off then declared it lost and re-acquired there.
  The finder's fixes that disagree with the estimate count towards lost but stay out of the
  consistency window (validation world 136: one of them failed the network's next right fix in
  the window's test, the window was cleared, and its right fixes waited 10 frames each to be
  confirmed again; 0.48 -> 0.55 m). Until the estimate is confirmed, fused fixes do not turn
  ``degraded`` into ``localizing`` (one wrong fix near a wrong initial pose must not claim it),
  the VIO bound is off, and the rejected fixes that agree with each other declare the state
  lost without the ``min_agree_share`` test: a correct initial pose is confirmed within metres,
  a wrong one sees the true place among many scattered wrong peaks (on validation world 131
  with IPM, 8 of some 45 rejected fixes, 18 %).
* **States.** ``localizing``: a fix was fused within the last ``degraded_after_m`` metres and
  the filtered position's standard deviation is below ``degraded_sigma_m`` (and the estimate
  is confirmed, or is the initial pose). ``degraded``: no recent fused fix, an uncertain
  filter or an unconfirmed estimate; the pose is VIO carried by the last correction.
  ``lost``: ``lost_after`` quality fixes rejected since the last fused one agree with each
  other (:func:`consistent_cluster`, at least ``min_agree_share`` of the rejected ones once
  the estimate is confirmed, spread over ``lost_min_distance_m``): the map consistently says
  the vehicle is elsewhere; or ``lost_after_m`` without a fused fix; or the filtered
  position's standard deviation exceeds ``lost_sigma_m``. While lost, no fix reaches the
  filter (a run of confident wrong fixes cannot drag it), the localizer widens the search
  (``lost_search_m``) and restarts the surface fusion, and ``reacquire_fixes`` mutually
  consistent fixes (a share of the window as above), spread over
  ``reacquire_min_distance_m`` and each at least N / 2 frames after the previous one (N of
  its own surface: a per-frame peak counts as 1; mostly independent evidence, not one fused
  peak repeated: the exponential fusion weighs frames N / 2 back by about 0.6), reset the
  filter to their correction: ``lost -> localizing``.
  When agreeing rejected fixes declared the state lost, they stay in the window: the next
  fix re-acquires where they say when they pass that test (starting the widened search from
  nothing had, on validation world 135 with the network started 80 m off, lost the true
  place that declared it and re-acquired a fused wrong peak 118 m off). Lost only for want
  of fixes, a fix that passes the filter's gate also ends it, unless it is a jump beyond
  the drift over ``confirm_span_m`` that the cross-check's share (above) does not support
  (fresh long drive 64, IPM, with that share for confirmation alone: the jump above was
  held back, the state was lost after 200 m without a fused fix, and a fix 5.6 m off, of
  the place whose peaks the cross-check had vetoed, ended it alone; max 7.0 m). Such a
  jump of an estimate that fixes have not confirmed (an initial pose, an uncued
  re-acquisition) ends it only as a re-acquisition does, whatever that share: nothing
  anchors the estimate it would move (development long drive 62, IPM, started on the
  truth: lost after 200 m without a fix, one fix 7.9 m off, of a place whose peaks lay 5-8 m
  along the track for 40 m, passed with 5 of the 41 judged peaks that agreed with it, ended
  it alone and turned the heading by 2 deg; the estimate, 7.5 m off with a 1.3 m sigma,
  held right fixes out as inconsistent for 130 m and reached 10.3 m, where VIO alone was
  at most 5.6 m off). A
  re-acquisition needs the cross-check's cue near the place it would move to: of the judged
  peaks that agree with it, at least half must have that cue's peak within
  ``reacquire_check_m``, where chance puts it all over the cue's search (fresh world 71,
  IPM started 80 m off: 21 luma peaks of one wrong place, their cue's peaks 15-31 m away,
  agreed over 25 m and re-acquired 117 m off). Its pass/fail verdict is too strict for
  this: validation world 131's true place had its cue's peak within the check's 0.5 m on 1
  of 33 peaks, within 10 m on 28. Where the cue does not bear the place out, agreeing
  fixes spread over ``reacquire_uncued_m`` re-acquire it all the same, but *unconfirmed*:
  ``degraded``, the VIO bound off, until fused fixes confirm it as they confirm an initial
  pose, or its cue bears it out after all (``reacquire_fixes`` cross-checked peaks that
  agree with it, spread over ``reacquire_min_distance_m``, as a re-acquisition needs them),
  so that true fixes elsewhere can still declare it lost (validation world 152: the true
  place's cue lay 19-41 m away over 50 m of its best peaks; 157: a place 11.7 m off
  re-acquired that way, and then, confirmed, held the true place out with the VIO bound;
  133: re-acquired 0.15 m off, its fixes then vetoed, it stayed unconfirmed to the end).
* **Doubt.** A kidnapped start 80 m ahead on a straight drive keeps its true place beyond
  what the heading-up search reaches (a 51 m BEV within a 200 m square: +-74 m), so no fix
  can contradict it. Once ``doubt_after_m`` has passed since the initial pose without a
  single fix agreeing with it, nor ``reacquire_fixes`` peaks the cross-check judged that
  agree with it and with each other, spread over ``reacquire_min_distance_m`` (a right
  start whose peaks it vetoes: validation world 134 started on the truth, IPM, 0.60 ->
  0.67 m in the coarse widened search without this; a single judged peak had been enough,
  and on world 170 started 80 m off six vetoed peaks of one lookalike near the wrong start,
  over 9 m, kept the search narrow to the end, where the widened one has the network find
  the true place from 24 s on), the search widens to ``doubt_search_m``
  (:attr:`FixSupervisor.search_m`), the prior's gates still on, until one agrees.
* **VIO bound.** VIO does not jump; a wrong match does. Once fixes have confirmed the estimate
  (as above), a fix that would move the vehicle further than the filter's covariance allows
  (grown by the VIO drift model since the last fused fix; chi-square
  ``vio_bound_probability``) counts neither among the rejected fixes that declare the state
  lost nor among those that re-acquire it. On the long drive of seed 17
  IPM had declared itself lost on six wrong fixes that agreed, then re-acquired a place 167 m
  off (over 20 times the filter's position sigma), and followed it for 2 km. Before the
  estimate is confirmed the bound is off: the initial pose may be the wrong one (a kidnapped
  start; on validation world 131 one wrong fix 16 m from a pose 80 m off was fused, and the
  bound it switched on then kept the true place from ever declaring the state lost).

ROS-free; :class:`bevrender_ros.localizer.Localizer` uses one, ``bench/calibrate_covariance.py``
replays one over recorded fixes. Poses: fixes ``T_map_base``, odometry ``T_odom_base``.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
import math

import numpy as np

from bevrender_ros.consistency import consistent_cluster, window_consistency
from bevrender_ros.filtering import chi2_quantile, CorrectionFilter, FilterConfig
from bevrender_ros.geometry import SE2
from bevrender_ros.supervisor_config import SupervisorConfig

#: Localizer states, from best to worst.
STATES = ('localizing', 'degraded', 'lost')


@dataclass(frozen=True)
class _Evidence:
    """One quality fix in the consistency window."""

    fix: SE2                    # the fix, T_map_base
    odom: SE2                   # T_odom_base at the fix
    cov: np.ndarray             # (2, 2) honest fix covariance (m^2)
    travel_m: float             # odometer reading at the fix (m)
    frame: int                  # frame counter at the fix
    fusion_frames: float        # effective frames of the NCC surface it came from
    passed: bool = True         # the cross-check's verdict (:meth:`FixSupervisor.note_check`)
    check_m: float = math.nan   # distance of the cross-check cue's peak from the fix (m)


class FixSupervisor:
    """Decides which fixes reach the correction filter and reports the localizer's state.

    Args:
        filter_config: the correction filter's settings (its drift model also spreads the
            consistency window).
        config: the supervisor's settings.
    """

    def __init__(self, filter_config: FilterConfig | None = None,
                 config: SupervisorConfig | None = None) -> None:
        self.config = config or SupervisorConfig()
        self.filter = CorrectionFilter(filter_config or FilterConfig())
        self._window: deque[_Evidence] = deque()
        self._state = 'degraded'
        self._reason = 'no initial pose'
        self._lost_by_silence = False
        self.reset_counts()

    def reset_counts(self) -> None:
        """Clear the travel, frame and rejection bookkeeping (new initial pose)."""
        self._travel_m = 0.0
        self._frame = 0
        self._last_used_travel: float | None = None
        self._last_used_frame: int | None = None
        #: Frame of the initial pose (None without one): it counts as a fused fix for the
        #: jump test until a fix is fused.
        self._pose_frame: int | None = None
        self._rejected: deque[_Evidence] = deque()  # quality fixes rejected since the last used
        #: Quality peaks the matcher's cross-check judged, each with its verdict.
        self._checks: deque[_Evidence] = deque()
        self._last_odom: SE2 | None = None
        self._window.clear()
        #: Counts since the last initial pose: fused, rejected by the gate, rejected as part
        #: of an inconsistent sequence, re-acquisitions.
        self.n_fused = 0
        self.n_gated = 0
        self.n_inconsistent = 0
        self.n_reacquired = 0
        #: Peaks the matcher's cross-check judged, and those it passed.
        self.n_checked = 0
        self.n_check_passed = 0
        #: Fixes fused since the initial pose while it was unconfirmed, and the odometer at
        #: the first of them (m).
        self._confirming = 0
        self._confirm_from_m = 0.0
        #: Whether fixes have confirmed the estimate (module docstring, "Confirmation").
        self.confirmed = False
        #: Whether the estimate is an unconfirmed re-acquisition that the cross-check's cue
        #: did not bear out (module docstring, "States").
        self._uncued = False
        #: Peaks the cross-check judged, passed or vetoed, that agreed with the unconfirmed
        #: estimate since the initial pose (over the last ``window_m``), and whether
        #: ``reacquire_fixes`` of them that agree with each other spread over
        #: ``reacquire_min_distance_m`` (no doubt then: module docstring, "Doubt").
        self._agreed_peaks: deque[_Evidence] = deque()
        self._peak_agreed = False
        #: Inflation factor applied to the last fused fix (nan before).
        self.last_inflation = math.nan
        #: Why the last offered fix was not fused ('' when it was, or before any):
        #: ``'prior_gate'``, ``'inconsistent_sequence'``, ``'unconfirmed'``, ``'gate'``,
        #: ``'reacquiring'`` (lost, too few agreeing fixes) or ``'lost'``.
        self.last_rejection = ''

    # --- state -----------------------------------------------------------------------------
    @property
    def state(self) -> str:
        """``'localizing'``, ``'degraded'`` or ``'lost'`` (:data:`STATES`)."""
        return self._state

    @property
    def reason(self) -> str:
        """Why the state is what it is, in a few words (for /diagnostics)."""
        return self._reason

    @property
    def lost_by_silence(self) -> bool:
        """Whether the state is lost for want of fixes (travel, uncertainty), not because
        agreeing fixes contradicted the estimate."""
        return self._state == 'lost' and self._lost_by_silence

    @property
    def search_m(self) -> float | None:
        """The search side the localizer should use now (m): ``lost_search_m`` while lost,
        ``doubt_search_m`` while no fix has agreed with the initial pose over
        ``doubt_after_m``, else None (the matcher's own; module docstring, "States", "Doubt")."""
        cfg = self.config
        if self._state == 'lost':
            return cfg.lost_search_m
        if (not self.confirmed and self._pose_frame is not None and self._confirming == 0
                and not self._peak_agreed and self._travel_m >= cfg.doubt_after_m):
            return cfg.doubt_search_m
        return None

    def set_pose(self, map_pose: SE2, odom_pose: SE2, covariance: np.ndarray) -> None:
        """Initialise from a known pose (operator, or test); the state becomes localizing."""
        self.filter.reset_from_pose(map_pose, covariance, odom_pose)
        self.reset_counts()
        self._last_odom = odom_pose
        self._last_used_travel = 0.0  # the operator's pose counts as a fix for the state
        self._pose_frame = self._frame  # ... and for the jump test
        self._set('localizing', 'initial pose')

    def declare_lost(self, reason: str, silence: bool = False) -> None:
        """Enter the lost state; ``silence``: for want of fixes, not because they disagreed."""
        self._window.clear()
        self._rejected.clear()
        self._lost_by_silence = silence
        self._set('lost', reason)

    # --- per frame ---------------------------------------------------------------------------
    def predict(self, odom_pose: SE2, dt: float) -> None:
        """Advance to a new frame: VIO motion grows the filter's covariance, the odometer runs."""
        if self._last_odom is not None:
            self._travel_m += odom_pose.distance_to(self._last_odom)
        self._last_odom = odom_pose
        self._frame += 1
        # Evidence older than window_m of travel says nothing of where the vehicle is now,
        # also through stretches without fixes or checks (nothing appended, nothing trimmed).
        for buf in (self._window, self._rejected, self._checks):
            self._trim(buf)
        self.filter.predict(odom_pose, dt=dt)

    def no_fix(self) -> None:
        """The frame gave no quality fix: only the state is re-evaluated."""
        self._update_state()

    def note_check(self, fix: SE2, cov: np.ndarray, odom_pose: SE2, passed: bool,
                   check_m: float = math.nan) -> None:
        """Record the matcher's cross-check verdict on a peak that passed its quality gates
        (before :meth:`offer`, which a peak that passed goes on to): module docstring,
        "Sequence consistency".

        Args:
            fix: ``T_map_base`` of the peak.
            cov: ``(2, 2)`` its position covariance (m^2).
            odom_pose: ``T_odom_base`` at the peak.
            passed: whether the second cue agreed with it.
            check_m: distance of the second cue's peak from it (m; nan: not known).
        """
        ev = _Evidence(fix, odom_pose, np.asarray(cov, float)[:2, :2], self._travel_m,
                       self._frame, 1.0, passed, check_m)
        self._checks.append(ev)
        self._trim(self._checks)
        self.n_checked += 1
        self.n_check_passed += int(passed)
        if self.confirmed:
            return
        agrees = self.filter.within_gate(ev.fix, ev.cov, odom_pose)
        if agrees and not self._peak_agreed:
            self._agreed_peaks.append(ev)
            self._trim(self._agreed_peaks)
            self._peak_agreed = bool(self._reacquiring_cluster(list(self._agreed_peaks),
                                                               share=False))
        if agrees and self._uncued and self._state != 'lost' and self._cue_confirms(ev):
            self._uncued = False
            self.confirmed = True
            self._set('localizing', 're-acquisition confirmed by the cross-check cue')

    def offer(self, fix: SE2, cov: np.ndarray, odom_pose: SE2, prior_ok: bool = True,
              fusion_frames: float | None = None, evidence_only: bool = False) -> bool:
        """Offer a fix that passed the per-frame quality gates; returns whether it was fused.

        Args:
            fix: ``T_map_base`` of the fix.
            cov: ``(2, 2)`` honest position covariance of the fix (m^2).
            odom_pose: ``T_odom_base`` at the fix.
            prior_ok: False when the matcher's prior gates (jump, Mahalanobis against the
                prior; or the cross-check, while the estimate is unconfirmed or lost by
                disagreeing fixes) rejected it: it still counts as evidence that the estimate
                is wrong (towards lost) and joins the window, but is not fused.
            fusion_frames: effective frames of the NCC surface the fix came from (default
                the config's ``fusion_frames``; 1 for a per-frame peak): a fix is independent
                of an earlier one half that many frames back.
            evidence_only: the fix comes from a source whose fixes are not fused outside the
                lost state (the check view finder's): there, rejected by the prior's gates, it
                counts towards lost but stays out of the consistency window the fused
                fixes are tested in (module docstring, "Confirmation").
        """
        cov = np.asarray(cov, float)[:2, :2]
        ev = _Evidence(fix, odom_pose, cov, self._travel_m, self._frame,
                       self.config.fusion_frames if fusion_frames is None else fusion_frames)
        if evidence_only and not prior_ok and self._state != 'lost':
            return self._reject(ev, 'prior_gate')
        self._window.append(ev)
        self._trim(self._window)
        if self._state == 'lost':
            fused = self._try_reacquire()
            inflation = self._inflation()
            if not fused and self._lost_by_silence and prior_ok and self._ends_silence(
                    fix, cov, odom_pose) and self.filter.update(
                    fix, cov, odom_pose, inflation=inflation):
                # Lost only for want of fixes, and this one agrees with the estimate.
                self._used(inflation)
                self._set('localizing', 'fix agrees with the estimate')
                if not self.confirmed:
                    self._set('degraded', self._confirm_reason())
                fused = True
            elif not fused and self.last_rejection != 'reacquiring':
                self.last_rejection = 'lost'  # agreed, but outside the filter's gate
            return fused
        if not prior_ok:
            return self._reject(ev, 'prior_gate')
        if not self._window_consistent():
            # The recent fixes disagree with the VIO motion between them: all are dropped.
            self._window.clear()
            self.n_inconsistent += 1
            return self._reject(ev, 'inconsistent_sequence')
        if not self._confirmed_by_window(fix, cov, odom_pose):
            return self._reject(ev, 'unconfirmed')  # stays in the window, to be confirmed
        # Gate with the honest covariance, update with the inflated one.
        inflation = self._inflation()
        if not self.filter.update(fix, cov, odom_pose, inflation=inflation):
            return self._reject(ev, 'gate')
        self._used(inflation)
        self._update_state()
        return True

    def corroborate(self, fix: SE2, cov: np.ndarray, odom_pose: SE2) -> bool:
        """Take a fix that agrees with the estimate but is not to be fused (the check view
        finder's: module docstring, "Confirmation") as confirmation; returns whether it
        counted.

        While the estimate is unconfirmed and not lost, a fix within the filter's gate under
        ``cov`` (``(2, 2)``, m^2) at ``odom_pose`` counts towards confirmation as a fused one
        does; nothing else changes: the estimate, its covariance and the age of the last
        fused fix stay as they were.
        """
        if self.confirmed or self._state == 'lost' or not self.filter.within_gate(
                fix, cov, odom_pose):
            return False
        self._count_confirming()
        return True

    # --- internals ---------------------------------------------------------------------------
    def _set(self, state: str, reason: str) -> None:
        self._state, self._reason = state, reason

    def _trim(self, buf: deque[_Evidence]) -> None:
        cfg = self.config
        while buf and (self._travel_m - buf[0].travel_m > cfg.window_m
                       or len(buf) > cfg.window_fixes):
            buf.popleft()

    def _reject(self, ev: _Evidence, why: str) -> bool:
        if why not in ('inconsistent_sequence', 'unconfirmed'):
            self.n_gated += 1
        self.last_rejection = why
        self._rejected.append(ev)
        self._trim(self._rejected)
        self._update_state()
        return False

    def _used(self, inflation: float) -> None:
        self._lost_by_silence = False
        self._last_used_travel = self._travel_m
        self._last_used_frame = self._frame
        self._rejected.clear()
        self.n_fused += 1
        self.last_inflation = inflation
        self.last_rejection = ''
        self._count_confirming()

    def _count_confirming(self) -> None:
        """One more fix agreed with the unconfirmed estimate (fused, or corroborating)."""
        if self.confirmed:
            return
        if self._confirming == 0:
            self._confirm_from_m = self._travel_m
        self._confirming += 1
        cfg = self.config
        self.confirmed = (self._confirming >= cfg.reacquire_fixes and self._travel_m
                          - self._confirm_from_m >= cfg.reacquire_min_distance_m)

    def _inflation(self) -> float:
        cfg = self.config
        if self._last_used_frame is None or self._last_used_travel is None:
            return 1.0
        frames = max(1, self._frame - self._last_used_frame)
        dist = self._travel_m - self._last_used_travel
        k = max(1.0, 0.5 * cfg.fusion_frames / frames,
                cfg.correlation_m / dist if dist > 1e-6 else cfg.max_inflation)
        return float(min(k, cfg.max_inflation))

    def _drift_var(self, travel_from: float) -> float:
        fc = self.filter.config
        return fc.drift_xy_per_sqrt_m ** 2 * max(0.0, self._travel_m - travel_from)

    def _corrections(self, evidence: list[_Evidence]) -> np.ndarray:
        """``(K, 2)`` translations of the corrections the fixes of ``evidence`` imply at the
        filter's heading and scale now (m). Computed when tested, not when offered: a heading
        or scale update between two fixes moves both implied corrections by the same amount
        only when both are taken at the same heading and scale (a change of ``d lam`` shifts
        one by ``d lam R p_o``, metres for an odom position ``p_o`` a kilometre out)."""
        if not evidence:
            return np.zeros((0, 2))
        return self.filter.implied_corrections(np.array([(e.fix.x, e.fix.y) for e in evidence]),
                                               np.array([(e.odom.x, e.odom.y) for e in evidence]))

    def _confirmed_by_window(self, fix: SE2, cov: np.ndarray, odom_pose: SE2) -> bool:
        """Whether the window holds ``confirm_fixes`` independent fixes that confirm ``fix``
        (module docstring, "Sequence consistency"): any of them, unless ``fix`` would move the
        estimate further than its own covariance allows (its innovation outside the filter's
        gate under ``cov`` alone): then only those offered since the last fused fix, and, when
        it is also outside the gate under ``cov`` plus the VIO drift over ``confirm_span_m``,
        only those spread over ``confirm_span_m``."""
        cfg = self.config
        evidence, spacing_m = list(self._window), 0.0
        jump = self._jump(fix, cov, odom_pose)
        if jump:
            last_frame = self._last_fused_frame()
            evidence = [e for e in evidence if last_frame is None or e.frame > last_frame]
        if jump == 2:
            # Beyond what the VIO may drift over the span too: to be confirmed by fixes of
            # other terrain, and by the cross-check's verdicts on the peaks that agree.
            if not self._checks_agree(fix, cov, odom_pose):
                return False
            spacing_m = cfg.confirm_span_m / max(1, cfg.confirm_fixes - 1)
        return len(self._independent(spacing_m, evidence)) >= cfg.confirm_fixes

    def _last_fused_frame(self) -> int | None:
        """Frame of the last fused fix, or of the initial pose before one (None: neither)."""
        return self._pose_frame if self._last_used_frame is None else self._last_used_frame

    def _jump(self, fix: SE2, cov: np.ndarray, odom_pose: SE2) -> int:
        """How far ``fix`` would move the estimate: 0 within the filter's gate under ``cov``
        alone, 1 outside it (a jump), 2 outside it under ``cov`` plus the VIO drift over
        ``confirm_span_m`` too (0 before a fused fix or an initial pose)."""
        if self._last_fused_frame() is None or not self.filter.initialized:
            return 0
        pred = self.filter.map_pose(odom_pose)
        d = np.array([fix.x - pred.x, fix.y - pred.y])
        gate = self.filter.gate(2)
        if float(d @ np.linalg.solve(cov, d)) <= gate:
            return 0
        span_var = self.filter.config.drift_xy_per_sqrt_m ** 2 * self.config.confirm_span_m
        return 2 if float(d @ np.linalg.solve(cov + span_var * np.eye(2), d)) > gate else 1

    def _ends_silence(self, fix: SE2, cov: np.ndarray, odom_pose: SE2) -> bool:
        """Whether ``fix`` may end a state lost for want of fixes by itself, within the
        filter's gate (module docstring, "States"): unless it is a jump beyond the VIO drift
        over ``confirm_span_m`` (:meth:`_jump` 2), which needs a confirmed estimate and the
        cross-check's share (:meth:`_checks_agree`); an unconfirmed estimate is left to
        :meth:`_try_reacquire`."""
        if self._jump(fix, cov, odom_pose) < 2:
            return True
        return self.confirmed and self._checks_agree(fix, cov, odom_pose)

    def _agreeing_checks(self, fix: SE2, cov: np.ndarray, odom_pose: SE2) -> list[_Evidence]:
        """The cross-checked peaks since the last fused fix whose implied corrections agree
        with ``fix``'s (pairwise chi-square test under both covariances and the VIO drift
        between them)."""
        last_frame = self._last_fused_frame()
        checks = [e for e in self._checks if last_frame is None or e.frame > last_frame]
        if not checks:
            return []
        here = _Evidence(fix, odom_pose, cov, self._travel_m, self._frame, 1.0)
        pts = self._corrections(checks + [here])
        d = pts[:-1] - pts[-1]
        drift = np.array([self._drift_var(e.travel_m) for e in checks])
        pair = np.array([e.cov for e in checks]) + cov + drift[:, None, None] * np.eye(2)
        m2 = np.einsum('ki,ki->k', d, np.linalg.solve(pair, d[..., None])[..., 0])
        agree = m2 <= chi2_quantile(self.config.consistency_probability, 2)
        return [e for e, a in zip(checks, agree) if a]

    def _checks_agree(self, fix: SE2, cov: np.ndarray, odom_pose: SE2) -> bool:
        """Whether at least ``min_check_share`` of the cross-checked peaks that agree with
        ``fix`` (:meth:`_agreeing_checks`) passed the cross-check (True when none agrees)."""
        agree = self._agreeing_checks(fix, cov, odom_pose)
        return sum(e.passed for e in agree) >= self.config.min_check_share * len(agree)

    def _check_cue_near(self, ev: _Evidence) -> bool:
        """Whether at least half of the cross-checked peaks that agree with ``ev``
        (:meth:`_agreeing_checks`) had the cross-check cue's peak within
        ``reacquire_check_m`` (True when none was checked, or none says how far)."""
        dist = [e.check_m for e in self._agreeing_checks(ev.fix, ev.cov, ev.odom)
                if not math.isnan(e.check_m)]
        return not dist or 2 * sum(d <= self.config.reacquire_check_m for d in dist) >= len(dist)

    def _cue_confirms(self, ev: _Evidence) -> bool:
        """Whether the cross-checked peaks since the last fused fix that agree with ``ev`` (a
        peak within the filter's gate) would re-acquire the estimate with the cue near
        (:meth:`_check_cue_near`): ``reacquire_fixes`` of them spread over
        ``reacquire_min_distance_m``."""
        cfg = self.config
        agree = self._agreeing_checks(ev.fix, ev.cov, ev.odom)
        return (len(agree) >= cfg.reacquire_fixes
                and agree[-1].travel_m - agree[0].travel_m >= cfg.reacquire_min_distance_m
                and self._check_cue_near(ev))

    def _window_consistent(self) -> bool:
        if len(self._window) < 2:
            return True
        ind = self._independent()
        if len(ind) < 2:
            return True
        pts = self._corrections(ind)
        covs = np.array([e.cov for e in ind])
        drift = np.array([self._drift_var(e.travel_m) for e in ind])
        chi2, dof, _, _ = window_consistency(pts, covs, drift)
        return chi2 <= chi2_quantile(self.config.consistency_probability, dof)

    def _independent(self, spacing_m: float = 0.0, evidence: list[_Evidence] | None = None
                     ) -> list[_Evidence]:
        """Of ``evidence`` (default: the window; oldest first), the fixes at least
        ``spacing_m`` metres and half the newer one's ``fusion_frames`` frames apart, newest
        first."""
        out: list[_Evidence] = []
        for ev in reversed(list(self._window) if evidence is None else evidence):
            if not out or (out[-1].frame - ev.frame >= max(1, math.ceil(out[-1].fusion_frames
                                                                        / 2))
                           and out[-1].travel_m - ev.travel_m >= spacing_m):
                out.append(ev)
        return out

    def _agreeing(self, evidence: list[_Evidence], count: int, spacing_m: float,
                  share: bool = True) -> list[_Evidence]:
        """The newest ``count`` fixes of the largest mutually consistent cluster among the
        independent, ``spacing_m``-spaced fixes of ``evidence`` (empty when there are fewer, or,
        with ``share``, when the cluster holds less than ``min_agree_share`` of them). Thinning
        first bounds the pairwise test to ``window_m / spacing_m`` fixes."""
        return self._cluster(evidence, count, spacing_m, share)[:count]

    def _cluster(self, evidence: list[_Evidence], count: int, spacing_m: float,
                 share: bool = True) -> list[_Evidence]:
        """Every member of :meth:`_agreeing`'s cluster (not only the newest ``count``),
        newest first."""
        cand = self._independent(spacing_m, evidence)  # newest first
        if len(cand) < count:
            return []
        pts = self._corrections(cand)
        covs = np.array([e.cov for e in cand])
        travel = np.array([e.travel_m for e in cand])
        members = consistent_cluster(pts, covs, travel, self.filter.config.drift_xy_per_sqrt_m,
                                     self.config.consistency_probability)
        if len(members) < max(count, self.config.min_agree_share * len(cand) if share else 0):
            return []
        return [cand[k] for k in members]

    def _reacquiring_cluster(self, evidence: list[_Evidence], share: bool = True
                             ) -> list[_Evidence]:
        """:meth:`_cluster` of ``evidence`` as a re-acquisition asks for it: ``reacquire_fixes``
        agreeing fixes spaced to span ``reacquire_min_distance_m``."""
        cfg = self.config
        return self._cluster(evidence, cfg.reacquire_fixes,
                             cfg.reacquire_min_distance_m / (cfg.reacquire_fixes - 1), share)

    def _within_vio_bound(self, evidence: list[_Evidence]) -> list[_Evidence]:
        """The fixes of ``evidence`` that the VIO bound allows (all of them while fixes have
        not confirmed the estimate since the initial pose, which may be wrong: a kidnapped
        start).

        A fix's implied correction minus the filter's is how far it would move the vehicle;
        under the vehicle's position covariance now (grown by the drift model since the last
        fused fix) plus the fix's own, its squared Mahalanobis distance must be within the
        chi-square(2) quantile of ``vio_bound_probability``.
        """
        if not self.confirmed or not evidence:
            return evidence
        limit = chi2_quantile(self.config.vio_bound_probability, 2)
        here = np.array([self.filter.correction.x, self.filter.correction.y])
        pose_cov = self.filter.pose_covariance(self._last_odom or SE2())[:2, :2]
        kept = []
        for ev, correction in zip(evidence, self._corrections(evidence)):
            d = correction - here
            if float(d @ np.linalg.solve(pose_cov + ev.cov, d)) <= limit:
                kept.append(ev)
        return kept

    def _try_reacquire(self) -> bool:
        cfg = self.config
        cluster = self._reacquiring_cluster(self._within_vio_bound(list(self._window)))
        ind = cluster[:cfg.reacquire_fixes]  # the newest
        cued = bool(ind) and self._check_cue_near(ind[0])
        if not ind or not (cued or cluster[0].travel_m - cluster[-1].travel_m
                           >= cfg.reacquire_uncued_m):
            self.last_rejection = 'reacquiring'
            return False
        pts = self._corrections(ind)
        covs = np.array([e.cov for e in ind])
        drift = np.array([self._drift_var(e.travel_m) for e in ind])
        _, _, mean, _ = window_consistency(pts, covs, drift)
        # The new correction: the window's mean translation at the current heading and scale.
        # The vehicle's position gets the covariance of one fix (the fixes share the terrain's
        # errors), its heading keeps its variance, uncorrelated with the position at the
        # vehicle: set in the correction's own coordinates, the heading's variance would turn
        # the vehicle about the odom origin, metres of position a kilometre out.
        odom = self._last_odom or SE2()
        filt = self.filter
        now = filt.map_pose(odom)
        pose_cov = np.zeros((3, 3))
        pose_cov[:2, :2] = covs[0] + drift[0] * np.eye(2)
        pose_cov[2, 2] = filt.pose_covariance(odom)[2, 2]
        # The vehicle moves by the difference of the window's correction and the filter's.
        shift = mean - np.array([filt.correction.x, filt.correction.y])
        filt.reset_from_pose(SE2(now.x + float(shift[0]), now.y + float(shift[1]), now.yaw),
                             pose_cov, odom)
        self._window.clear()
        self.n_reacquired += 1
        self._uncued = not cued
        if not cued:  # to be confirmed, as an initial pose is, or by the cue
            self.confirmed, self._confirming = False, 0
        self._used(1.0)
        if cued:
            self.confirmed = True  # as many agreeing fixes as confirmation needs
            self._set('localizing', 're-acquired')
        else:
            self._set('degraded', 're-acquired without the cross-check cue; '
                      + self._confirm_reason())
        return True

    def _update_state(self) -> None:
        cfg = self.config
        if self._state == 'lost':
            return  # only a re-acquisition, an agreeing fix or a new initial pose leaves it
        sigma = math.sqrt(max(float(np.linalg.eigvalsh(
            self.filter.pose_covariance(self._last_odom or SE2())[:2, :2]).max()), 0.0))
        rej = self._agreeing(self._within_vio_bound(list(self._rejected)), cfg.lost_after,
                             cfg.lost_min_distance_m / (cfg.lost_after - 1),
                             share=self.confirmed)
        since = (math.inf if self._last_used_travel is None
                 else self._travel_m - self._last_used_travel)
        if sigma > cfg.lost_sigma_m:
            self.declare_lost(f'position uncertainty {sigma:.0f} m', silence=True)
        elif rej:
            evidence = list(self._rejected)
            self.declare_lost(f'{len(rej)} agreeing fixes over '
                              f'{rej[0].travel_m - rej[-1].travel_m:.0f} m disagree with the '
                              'estimate')
            # Those fixes say where the vehicle is: they stay in the window, so the next fix
            # re-acquires there when they pass the re-acquisition test (share, VIO bound),
            # rather than the widened search starting from nothing.
            self._window.extend(evidence)
        elif since > cfg.lost_after_m:
            self.declare_lost(f'no fix for {since:.0f} m', silence=True)
        elif since > cfg.degraded_after_m:
            self._set('degraded', f'no fix for {since:.0f} m')
        elif sigma > cfg.degraded_sigma_m:
            self._set('degraded', f'position uncertainty {sigma:.1f} m')
        elif self.confirmed or (self.n_fused and self._state == 'localizing'):
            # Unconfirmed fixes keep the initial pose's 'localizing' but cannot restore it.
            self._set('localizing', 'fixes agree with VIO')
        elif self.n_fused:
            self._set('degraded', self._confirm_reason())

    def _confirm_reason(self) -> str:
        return (f'{self._confirming} of {self.config.reacquire_fixes} fixes confirm the '
                'estimate')


__all__ = ['FixSupervisor', 'STATES']
