"""The VIO drift model: drift grows with distance, heading stays nearly exact and unbiased."""

from __future__ import annotations

import math

import numpy as np

from bevrender_ros.sim.presets import VioParams
from bevrender_ros.sim.trajectory import DT, Trajectory
from bevrender_ros.sim.vio import simulate_vio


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
