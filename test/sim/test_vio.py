"""The VIO drift model: drift grows with distance, heading stays nearly exact and unbiased."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bevrender_ros.sim.presets import VioParams
from bevrender_ros.sim.trajectory import DT, Trajectory
from bevrender_ros.sim.vio import drift_heading_sigma, simulate_vio


def _loop_trajectory(duration: float = 300.0, speed: float = 4.0) -> Trajectory:
    t = np.arange(0.0, duration, DT)
    yaw = 0.01 * t + 0.3 * np.sin(0.05 * t)
    dist = speed * t
    x = np.cumsum(speed * DT * np.cos(yaw))
    y = np.cumsum(speed * DT * np.sin(yaw))
    zero = np.zeros_like(t)
    return Trajectory(t, x, y, zero + 1.0, zero, zero, yaw, zero + speed, dist)


def test_drift_grows_with_distance():
    truth = _loop_trajectory()
    times = np.arange(0.0, 299.0, 0.05)
    errors = []
    for seed in range(8):
        vio = simulate_vio(truth, times, VioParams(), np.random.default_rng(seed))
        errors.append(vio.position_error(truth))
        assert 0.01 <= abs(vio.scale_error) <= 0.03
        # The odom frame starts at the vehicle: T_map_odom is the start position.
        np.testing.assert_allclose(vio.position[0], 0.0, atol=1e-12)
        np.testing.assert_allclose(vio.origin_map[:2], [truth.x[0], truth.y[0]], atol=1e-6)
    err = np.mean(errors, axis=0)
    n = len(times)
    assert err[n // 10] < err[n // 2] < err[-1]
    travelled = 4.0 * times[-1]
    assert 0.005 * travelled < err[-1] < 0.05 * travelled


def test_heading_nearly_exact_and_zero_mean():
    truth = _loop_trajectory(duration=120.0)
    times = np.arange(0.0, 119.0, 0.05)
    finals = []
    for seed in range(40):
        vio = simulate_vio(truth, times, VioParams(), np.random.default_rng(seed))
        finals.append(vio.yaw_error[-1])
        assert np.max(np.abs(vio.yaw_error)) < math.radians(1.0)
        np.testing.assert_allclose(vio.rpy[:, 2] - truth.sample(times)['yaw'], vio.yaw_error,
                                   atol=1e-9)
    finals = np.degrees(finals)
    # Two minutes of a 0.1 deg/sqrt(min) random walk: std ~0.14 deg, mean ~0.
    assert 0.05 < finals.std() < 0.3
    assert abs(finals.mean()) < 3 * finals.std() / math.sqrt(len(finals))


# --- realistic drift (--vio-drift P) ------------------------------------------------------------
def _digest(vio) -> str:
    import hashlib
    h = hashlib.sha256()
    for a in (vio.position, vio.rpy, vio.linear, vio.angular, vio.pose_cov, vio.twist_cov,
              vio.origin_map, vio.yaw_error, np.array([vio.scale_error])):
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return h.hexdigest()


def test_default_drift_is_the_preset_model_bit_for_bit():
    # Digest of simulate_vio's output before --vio-drift existed (commit 7f487ff), same inputs:
    # the default must not change any existing seed's odometry.
    truth = _loop_trajectory()
    times = np.arange(0.0, 299.0, 0.05)
    vio = simulate_vio(truth, times, VioParams(), np.random.default_rng(5))
    assert _digest(vio) == '9ff1551b30b882ffcf5f29c213c2fc6ec78e5b40b2853094b7fa97b07737f752'
    again = simulate_vio(truth, times, VioParams(), np.random.default_rng(5), drift_percent=None)
    assert _digest(again) == _digest(vio)


def _straight_trajectory(duration: float, speed: float = 4.0) -> Trajectory:
    t = np.arange(0.0, duration, DT)
    yaw = 0.3 * np.sin(0.02 * t)  # gentle bends, no loop that would cancel the scale error
    x = np.cumsum(speed * DT * np.cos(yaw))
    y = np.cumsum(speed * DT * np.sin(yaw))
    zero = np.zeros_like(t)
    return Trajectory(t, x, y, zero + 1.0, zero, zero, yaw, zero + speed, speed * t)


def test_drift_grows_with_distance_as_configured():
    truth = _straight_trajectory(520.0)  # 2 km
    times = np.arange(0.0, 519.0, 0.05)
    travelled = 4.0 * times
    at_1km = int(np.searchsorted(travelled, 1000.0))
    rms = {}
    for percent in (0.0, 1.0, 3.0):
        errors = np.array([simulate_vio(truth, times, VioParams(), np.random.default_rng(seed),
                                        drift_percent=percent).position_error(truth)
                           for seed in range(16)])
        rms[percent] = np.sqrt(np.mean(errors ** 2, axis=0))
    for percent in (1.0, 3.0):
        share = 100.0 * rms[percent][at_1km] / 1000.0
        assert 0.6 * percent < share < 1.5 * percent, (percent, share)
        assert rms[percent][at_1km // 4] < rms[percent][at_1km // 2] < rms[percent][at_1km]
    # No drift: only the preset's small random walks remain (well under 1 % at 1 km).
    assert 100.0 * rms[0.0][at_1km] / 1000.0 < 0.6
    assert rms[3.0][at_1km] > 2.0 * rms[1.0][at_1km]


def test_drift_scale_and_heading_walk():
    truth = _straight_trajectory(520.0)
    times = np.arange(0.0, 519.0, 0.05)
    finals, scales = [], []
    for seed in range(30):
        vio = simulate_vio(truth, times, VioParams(), np.random.default_rng(seed),
                           drift_percent=2.0)
        scales.append(vio.scale_error)
        finals.append(vio.yaw_error[-1])
        np.testing.assert_allclose(vio.rpy[:, 2] - truth.sample(times)['yaw'], vio.yaw_error,
                                   atol=1e-9)
        assert vio.pose_cov[-1, 0] > vio.pose_cov[len(times) // 2, 0]  # covariance grows
    np.testing.assert_allclose(np.abs(scales), 0.02 / math.sqrt(2.0))
    # Heading walk of sigma_psi * sqrt(2 km): 2 deg at P = 2 (plus the preset's tiny one).
    expected = math.degrees(drift_heading_sigma(2.0) * math.sqrt(4.0 * times[-1]))
    assert 1.9 < expected < 2.1
    assert 0.6 * expected < np.degrees(np.std(finals)) < 1.5 * expected


def test_drift_must_be_a_finite_non_negative_percentage():
    truth = _straight_trajectory(10.0)
    for bad in (-1.0, float('nan'), float('inf')):
        with pytest.raises(ValueError, match='VIO drift'):
            simulate_vio(truth, np.arange(0.0, 9.0, 0.05), VioParams(),
                         np.random.default_rng(0), drift_percent=bad)
