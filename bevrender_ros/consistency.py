"""Chi-square consistency of the corrections that fixes imply (``T_map_odom`` translations).

With a good VIO, every fix of a stretch implies the same ``map <- odom`` correction up to the
fix's covariance and the VIO drift between the fixes. :func:`window_consistency` tests a set of
them as a whole; :func:`consistent_cluster` finds the largest subset that agrees. The integrity
supervisor (:mod:`bevrender_ros.integrity`) uses both: the first for its sequence-consistency
window, the second for the fixes that declare the state lost or re-acquire it. Pure numpy.
"""

from __future__ import annotations

import numpy as np

from bevrender_ros.filtering import chi2_quantile


def window_consistency(points: np.ndarray, covs: np.ndarray, drift_var: np.ndarray
                       ) -> tuple[float, int, np.ndarray, np.ndarray]:
    """Chi-square spread of implied corrections about their weighted mean.

    Args:
        points: ``(K, 2)`` implied correction translations (m).
        covs: ``(K, 2, 2)`` their covariances (m^2).
        drift_var: ``(K,)`` isotropic VIO drift variance between each fix and the newest (m^2),
            added to its covariance.

    Returns:
        ``(chi2, dof, mean, mean_cov)``: the statistic (``sum (p - m)^T C^-1 (p - m)``),
        its degrees of freedom ``2 (K - 1)``, the information-weighted mean ``(2,)`` and its
        covariance ``(2, 2)``.
    """
    points = np.asarray(points, float)
    c = np.asarray(covs, float) + np.asarray(drift_var, float)[:, None, None] * np.eye(2)
    info = np.linalg.inv(c)
    mean_cov = np.linalg.inv(info.sum(axis=0))
    mean = mean_cov @ np.einsum('kij,kj->i', info, points)
    d = points - mean
    chi2 = float(np.einsum('ki,kij,kj->', d, info, d))
    return chi2, 2 * (len(points) - 1), mean, mean_cov


def consistent_cluster(points: np.ndarray, covs: np.ndarray, travel_m: np.ndarray,
                       drift_per_sqrt_m: float, probability: float) -> list[int]:
    """Indices (ascending) of the largest set of implied corrections that agree with each other.

    Args:
        points: ``(K, 2)`` implied correction translations (m).
        covs: ``(K, 2, 2)`` their covariances (m^2).
        travel_m: ``(K,)`` odometer readings of the fixes (m); the VIO drift between two fixes
            (``drift_per_sqrt_m^2`` times the distance between them) widens their agreement.
        probability: chi-square probability of the pairwise and joint tests.

    Greedy: every fix seeds the set of fixes within the pairwise 2-DoF gate of it; the largest
    set is then thinned, worst first, until its joint spread passes
    :func:`window_consistency`'s test.
    """
    points = np.asarray(points, float)
    covs = np.asarray(covs, float)
    travel_m = np.asarray(travel_m, float)
    k = len(points)
    if k == 0:
        return []
    d = points[:, None, :] - points[None, :, :]
    gap = np.abs(travel_m[:, None] - travel_m[None, :])
    drift = (drift_per_sqrt_m ** 2 * gap)[..., None, None] * np.eye(2)
    pair = covs[:, None] + covs[None, :] + drift
    m2 = np.einsum('ijk,ijk->ij', d, np.linalg.solve(pair, d[..., None])[..., 0])
    near = m2 <= chi2_quantile(probability, 2)
    members = list(np.flatnonzero(near[int(np.argmax(near.sum(axis=1)))]))
    while len(members) > 1:
        sub = np.array(members)
        drift = drift_per_sqrt_m ** 2 * (travel_m[sub].max() - travel_m[sub])
        chi2, dof, mean, _ = window_consistency(points[sub], covs[sub], drift)
        if chi2 <= chi2_quantile(probability, dof):
            break
        r = points[sub] - mean
        c = covs[sub] + drift[:, None, None] * np.eye(2)
        worst = int(np.argmax(np.einsum('ki,ki->k', r, np.linalg.solve(c, r[..., None])[..., 0])))
        members.pop(worst)
    return [int(m) for m in members]


__all__ = ['consistent_cluster', 'window_consistency']
