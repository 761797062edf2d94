"""Gates of one registration: is the template worth matching, is the peak worth trusting.

Pure functions returning the names of the failed gates (see
:attr:`bevrender_ros.registration.MatchResult.reasons`); thresholds come from
:class:`bevrender_ros.registration.MatcherConfig`. Sequence-level integrity (a run of fixes
against the VIO motion) lives in :mod:`bevrender_ros.integrity`.
"""

from __future__ import annotations

import math

import numpy as np

from bevrender_ros.geometry import SE2

#: The gates that judge a fix against the prior, not the peak's quality: a fix failing only
#: these is still evidence of where the vehicle is (the integrity supervisor's "quality fix").
PRIOR_GATES = ('jump', 'inconsistent_with_prior')


def passes_quality(reasons: tuple[str, ...] | list[str], also: tuple[str, ...] = ()) -> bool:
    """Whether a match that failed ``reasons`` passed every gate but the prior's (and those
    named in ``also``)."""
    return not set(reasons) - set(PRIOR_GATES) - set(also)


def template_reasons(valid_share: float, valid_std: float, min_valid_fraction: float,
                     min_template_std: float) -> tuple[str, ...]:
    """``'too_few_valid'`` when less than ``min_valid_fraction`` of the BEV holds data;
    ``'featureless'`` when its valid gray values vary less than ``min_template_std``."""
    if valid_share < min_valid_fraction:
        return ('too_few_valid',)
    if valid_std < min_template_std:
        return ('featureless',)
    return ()


def peak_reasons(score: float, psr: float, ratio: float, min_score: float,
                 min_sharpness: float, min_peak_ratio: float) -> list[str]:
    """``'low_score'`` (NCC below ``min_score``), ``'not_sharp'`` (peak-to-sidelobe ratio
    below ``min_sharpness``, or nan), ``'ambiguous'`` (peak / second peak below
    ``min_peak_ratio``)."""
    reasons = []
    if score < min_score:
        reasons.append('low_score')
    if not psr >= min_sharpness:
        reasons.append('not_sharp')
    if ratio < min_peak_ratio:
        reasons.append('ambiguous')
    return reasons


def mahalanobis_sq(delta: np.ndarray, cov: np.ndarray) -> float:
    """``delta^T cov^-1 delta`` for an ``(n,)`` difference; inf when ``cov`` is singular."""
    delta = np.asarray(delta, float)
    try:
        return float(delta @ np.linalg.solve(np.asarray(cov, float), delta))
    except np.linalg.LinAlgError:
        return math.inf


def cross_check_reasons(fix: SE2, check: SE2 | None, max_distance_m: float) -> list[str]:
    """``'cross_check'`` when the second cue's peak ``check`` (None: it could not be
    computed) lies farther than ``max_distance_m`` from ``fix``."""
    if check is None or not fix.distance_to(check) <= max_distance_m:
        return ['cross_check']
    return []


def prior_reasons(fix: SE2, prior: SE2, fix_cov: np.ndarray, prior_cov: np.ndarray | None,
                  max_jump_m: float, max_mahalanobis_sq: float) -> list[str]:
    """``'jump'`` (fix farther than ``max_jump_m`` from the prior) and
    ``'inconsistent_with_prior'`` (squared Mahalanobis distance under prior + fix position
    covariance above ``max_mahalanobis_sq``; only with a ``prior_cov``, (2, 2) or (3, 3))."""
    reasons = []
    if fix.distance_to(prior) > max_jump_m:
        reasons.append('jump')
    if prior_cov is not None:
        pc = np.asarray(prior_cov, float)[:2, :2]
        d = np.array([fix.x - prior.x, fix.y - prior.y])
        if not mahalanobis_sq(d, pc + fix_cov) <= max_mahalanobis_sq:
            reasons.append('inconsistent_with_prior')
    return reasons


__all__ = ['cross_check_reasons', 'mahalanobis_sq', 'passes_quality', 'peak_reasons',
           'PRIOR_GATES', 'prior_reasons', 'template_reasons']
