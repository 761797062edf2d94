"""Position covariance of an NCC fix: the spread of the surface's evidence around its peak.

``softmax_covariance`` is the second moment of ``softmax(surface / temperature)`` about the
sub-pixel peak, in search pixels ``(u, v)``; :func:`to_map_covariance` turns it into metres in
``map``, scales it by a calibration factor and floors each principal axis. The calibration
(``cov_scale``, ``min_sigma_m`` of :class:`bevrender_ros.registration.MatcherConfig`) is fitted
on validation worlds so that the fixes' NEES against ground truth is consistent
(``bench/calibrate_covariance.py``).
"""

from __future__ import annotations

import math

import numpy as np

#: Variance (m^2 or rad^2) reported for a variable a fix does not measure: large and finite,
#: the convention state estimators such as robot_localization expect (the heading of a match
#: without a heading search; z, roll, pitch of every published fix). Consumers should not fuse
#: those axes (robot_localization: set their poseN_config entries false).
UNMEASURED_VARIANCE = 1e6


def softmax_covariance(surface: np.ndarray, peak_value: float, peak: tuple[float, float],
                       temperature: float) -> np.ndarray:
    """Second moment of ``softmax(surface / T)`` about ``peak`` (col, row); (2, 2) px^2 (u, v).

    A sharp unique peak gives a small covariance; a flat peak, a ridge or competing peaks far
    away give a large one (a far peak weighs with its squared distance). ``-inf`` cells weigh 0.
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


def to_map_covariance(cov_uv: np.ndarray, yaw: float, min_sigma: float, scale: float = 1.0
                      ) -> np.ndarray:
    """Search-axes ``(u, v)`` covariance (m^2) -> ``map`` ``(x, y)`` covariance (m^2).

    ``u`` grows to the right (-left) and ``v`` downwards (-forward) in the axes of a heading-up
    crop at ``yaw`` (rad). The covariance is multiplied by ``scale ** 2`` (a standard-deviation
    factor) and then each principal standard deviation is floored at ``min_sigma`` (m).
    """
    # (forward, left) = -(v, u): the sign flips cancel in a covariance, only the order swaps.
    cov_fl = np.array([[cov_uv[1, 1], cov_uv[0, 1]], [cov_uv[0, 1], cov_uv[0, 0]]])
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, -s], [s, c]])
    cov = (scale * scale) * (rot @ cov_fl @ rot.T)
    vals, vecs = np.linalg.eigh(0.5 * (cov + cov.T))
    vals = np.maximum(vals, min_sigma * min_sigma)
    return (vecs * vals) @ vecs.T


def score_variance_factor(score: float, reference: float) -> float:
    """Factor (>= 1) on the covariance of a peak of NCC ``score`` below ``reference``.

    The inverse signal-to-noise ratio of a correlation ``rho``, ``(1 - rho^2) / rho^2``,
    relative to its value at ``reference``; 1 at or above it, or when ``reference`` is 0.
    """
    if not (reference > 0 and score < reference):
        return 1.0
    rho = max(float(score), 1e-3)
    return ((1.0 - rho * rho) / (rho * rho)) / ((1.0 - reference ** 2) / reference ** 2)


__all__ = ['score_variance_factor', 'softmax_covariance', 'to_map_covariance']
