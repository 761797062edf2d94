"""Evaluation metrics: APE statistics, time under thresholds, 2-DoF NEES, sigma radii."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bevrender_ros.evaluation.metrics import (CHI2_2DOF_95, error_stats, nees_2d, nees_stats,
                                              share_under, sigma_radius)


def test_error_stats_max_and_time_under_thresholds():
    s = error_stats([1.0, 3.0, None, 6.0, 12.0])
    assert s.frames == 5 and s.estimates == 4
    assert s.max_m == 12.0 and s.median_m == 4.5
    assert (s.under_2m, s.under_5m, s.under_10m) == (0.25, 0.5, 0.75)
    assert s.match_rate == 3 / 5  # gated frames count as misses here only
    d = error_stats([None, None]).to_dict()
    assert d['estimates'] == 0 and d['max_m'] is None and d['under_2m'] is None


def test_share_under_is_strict():
    assert share_under(np.array([2.0, 1.99, 5.0]), 2.0) == pytest.approx(1 / 3)
    assert math.isnan(share_under(np.zeros(0), 2.0))


def test_nees_of_a_known_case():
    cov = np.array([[[4.0, 0.0], [0.0, 1.0]], [[2.0, 1.0], [1.0, 2.0]]])
    err = np.array([[2.0, 1.0], [1.0, -1.0]])
    # (2^2/4 + 1^2/1) = 2; [1,-1] C^-1 [1,-1] with C^-1 = [[2,-1],[-1,2]]/3 -> 6/3 = 2
    np.testing.assert_allclose(nees_2d(err, cov), [2.0, 2.0])


def test_nees_of_consistent_gaussian_errors_is_chi_square_2():
    rng = np.random.default_rng(0)
    n = 20000
    a = rng.normal(size=(n, 2, 2))
    cov = a @ np.transpose(a, (0, 2, 1)) + 0.1 * np.eye(2)  # random SPD covariances
    err = np.einsum('nij,nj->ni', np.linalg.cholesky(cov), rng.normal(size=(n, 2)))
    stats = nees_stats(nees_2d(err, cov))
    assert stats.count == n
    assert stats.nees_mean == pytest.approx(2.0, abs=0.06)
    assert stats.inside_95 == pytest.approx(0.95, abs=0.006)
    assert stats.nees_median == pytest.approx(2 * math.log(2), abs=0.05)
    # Covariances four times too small: NEES x4, far fewer inside the bound.
    over = nees_stats(nees_2d(err, cov / 4.0))
    assert over.nees_mean == pytest.approx(8.0, rel=0.05) and over.inside_95 < 0.6


def test_nees_skips_unusable_covariances():
    cov = np.array([np.eye(2), np.full((2, 2), np.nan), np.zeros((2, 2)),
                    [[1.0, 2.0], [2.0, 1.0]]])
    values = nees_2d(np.ones((4, 2)), cov)
    assert values[0] == 2.0 and np.isnan(values[1:]).all()
    assert nees_stats(values).count == 1
    empty = nees_stats([])
    assert empty.count == 0 and empty.to_dict()['nees_mean'] is None
    with pytest.raises(ValueError, match='2 errors but 1 covariances'):
        nees_2d(np.zeros((2, 2)), np.eye(2)[None])


def test_chi_square_bound():
    assert CHI2_2DOF_95 == pytest.approx(-2 * math.log(0.05), abs=1e-3)


def test_sigma_radius_is_the_semi_major_axis():
    cov = np.array([[[9.0, 0.0], [0.0, 1.0]], [[2.0, 1.0], [1.0, 2.0]]])
    np.testing.assert_allclose(sigma_radius(cov), [6.0, 2.0 * math.sqrt(3.0)])
    assert np.isnan(sigma_radius(np.full((1, 2, 2), np.inf)))[0]
