"""The map <- odom correction filter: math, convergence under drift and outliers, gating."""

import math

import numpy as np
import pytest

from bevrender_ros.filtering import chi2_quantile, CorrectionFilter, FilterConfig
from bevrender_ros.filtering import UNMEASURED_YAW_ABOVE
from bevrender_ros.geometry import SE2


def drive(n: int = 400, seed: int = 0, outlier_rate: float = 0.2):
    """Simulate a drive: truth in map, drifting odometry, fixes with outliers.

    Returns lists ``truth`` (T_map_base), ``odom`` (T_odom_base), ``fixes`` (T_map_base),
    ``is_outlier`` (bool), all of length ``n``; one step = 1 s, about 3 m.
    """
    rng = np.random.default_rng(seed)
    c_true = SE2(50.0, -30.0, 0.3)  # T_map_odom at the start
    truth = [SE2(100.0, 200.0, 0.2)]
    odom = [c_true.inverse() @ truth[0]]
    for k in range(1, n):
        step = SE2(3.0, 0.0, 0.25 * math.sin(k / 25.0))  # a wavy, looping drive
        truth.append(truth[-1] @ step)
        # VIO: 1 % scale error, a gyro bias and random walk in position and heading.
        noisy = SE2(1.01 * step.x + rng.normal(0, 0.05), step.y + rng.normal(0, 0.05),
                    step.yaw + 3e-4 + rng.normal(0, 0.003))
        odom.append(odom[-1] @ noisy)
    fixes, is_outlier = [], []
    for t in truth:
        if rng.random() < outlier_rate:
            ang, dist = rng.uniform(0, 2 * math.pi), rng.uniform(15.0, 60.0)
            fixes.append(SE2(t.x + dist * math.cos(ang), t.y + dist * math.sin(ang), t.yaw))
            is_outlier.append(True)
        else:
            fixes.append(SE2(t.x + rng.normal(0, 1.0), t.y + rng.normal(0, 1.0), t.yaw))
            is_outlier.append(False)
    return truth, odom, fixes, is_outlier


def test_converges_with_drift_and_outliers():
    truth, odom, fixes, is_outlier = drive()
    f = CorrectionFilter()
    # Start from a rough initial pose, as rviz's 2D Pose Estimate would give.
    f.reset_from_pose(SE2(truth[0].x + 3.0, truth[0].y - 2.0, truth[0].yaw + 0.02),
                      np.diag([25.0, 25.0, 0.01]), odom[0])
    c0 = f.correction
    errors, vio_errors, accepted = [], [], []
    for t, o, z in zip(truth, odom, fixes):
        f.predict(o, dt=1.0)
        accepted.append(f.update(z, np.eye(2), o))
        errors.append(f.map_pose(o).distance_to(t))
        vio_errors.append((c0 @ o).distance_to(t))
    errors = np.array(errors[50:])
    assert np.mean(errors) < 0.8
    assert np.max(errors) < 3.0
    assert np.max(vio_errors) > 10.0  # the drift is real: VIO alone is far off
    accepted, is_outlier = np.array(accepted), np.array(is_outlier)
    assert np.mean(~accepted[is_outlier]) > 0.95   # outliers rejected
    assert np.mean(accepted[~is_outlier]) > 0.95   # inliers kept
    assert f.n_accepted + f.n_rejected == len(truth)


def test_rejects_a_confident_outlier():
    f = CorrectionFilter()
    f.reset(SE2(10.0, 5.0, 0.1), np.diag([1.0, 1.0, 1e-4]))
    odom = SE2(20.0, 0.0, 0.0)
    before = f.correction
    assert not f.update(f.map_pose(odom) @ SE2(30.0, 0.0, 0.0), np.eye(2), odom)
    assert f.correction == before
    assert f.last_mahalanobis_sq > chi2_quantile(0.999, 2)
    assert f.update(f.map_pose(odom) @ SE2(1.0, 0.0, 0.0), np.eye(2), odom)


def test_covariance_shrinks_with_consistent_fixes():
    rng = np.random.default_rng(1)
    f = CorrectionFilter()
    odom = SE2(0.0, 0.0, 0.0)
    f.reset(SE2(0.0, 0.0, 0.0), np.diag([100.0, 100.0, 0.04]))
    traces = [np.trace(f.pose_covariance(odom)[:2, :2])]
    for _ in range(20):
        z = SE2(rng.normal(0, 1.0), rng.normal(0, 1.0), 0.0)
        assert f.update(z, np.eye(2), odom)
        traces.append(np.trace(f.pose_covariance(odom)[:2, :2]))
    assert all(b < a for a, b in zip(traces, traces[1:]))
    assert traces[-1] == pytest.approx(2.0 / 21, rel=0.2)  # ~ sigma^2 / n per axis


def test_position_fixes_far_from_odom_origin_observe_yaw():
    # Correction yaw error of 0.02 rad: the position fixes along a drive reveal it.
    f = CorrectionFilter(FilterConfig(drift_xy_per_sqrt_m=0.0, drift_yaw_per_sqrt_m=0.0,
                                      drift_xy_per_sqrt_s=0.0, drift_yaw_per_sqrt_s=0.0))
    c_true = SE2(5.0, -3.0, 0.02)
    f.reset(SE2(5.0, -3.0, 0.0), np.diag([4.0, 4.0, 0.01]))
    for k in range(60):
        o = SE2(10.0 * k, 3.0 * math.sin(k / 5.0), 0.0)
        assert f.update(c_true @ o, np.eye(2) * 0.25, o)
    assert f.correction.yaw == pytest.approx(0.02, abs=1e-3)
    assert math.sqrt(f.covariance[2, 2]) < 0.002


def test_yaw_fix_with_3x3_covariance():
    f = CorrectionFilter()
    f.reset(SE2(0.0, 0.0, 0.05), np.diag([1.0, 1.0, 0.01]))
    odom = SE2(0.0, 0.0, 1.0)  # at the odom origin: positions cannot tell the yaw
    for _ in range(30):
        f.update(SE2(0.0, 0.0, 1.0), np.diag([1.0, 1.0, 1e-4]), odom)
    assert f.correction.yaw == pytest.approx(0.0, abs=2e-3)


def test_unmeasured_heading_counts_as_position_only():
    odom = SE2(200.0, 50.0, 0.3)
    fix = SE2(12.0, 8.0, 2.0)  # a heading far off: must be ignored
    a, b = CorrectionFilter(), CorrectionFilter()
    for f in (a, b):
        f.reset(SE2(-190.0, -40.0, 0.01), np.diag([9.0, 9.0, 1e-3]))
    cov3 = np.diag([1.0, 2.0, 1e6])
    assert cov3[2, 2] > UNMEASURED_YAW_ABOVE
    assert a.update(fix, cov3, odom)
    assert b.update(fix, cov3[:2, :2], odom)
    assert a.correction.as_tuple() == pytest.approx(b.correction.as_tuple())
    np.testing.assert_allclose(a.covariance, b.covariance)
    c = CorrectionFilter()
    c.update(fix, np.diag([1.0, 1.0, np.inf]), odom)  # first fix: yaw from the config
    assert c.pose_covariance(odom)[2, 2] == pytest.approx(0.1 ** 2)


@pytest.mark.parametrize('scale_sigma', [0.0, 0.02])
def test_jacobians_match_finite_differences(scale_sigma):
    f = CorrectionFilter(FilterConfig(scale_sigma=scale_sigma))
    c = SE2(12.0, -7.0, 0.4)
    f.reset(c, np.eye(3))
    f._c[3] = 1.0 + 0.5 * scale_sigma  # a scale estimate away from 1 (when there is one)
    odom = SE2(300.0, 150.0, -1.1)
    h = f._jacobian(odom)
    num = np.zeros((3, 4))
    eps = 1e-6
    state = f._c.copy()
    for i in range(4):
        poses = []
        for sign in (1.0, -1.0):
            f._c = state.copy()
            f._c[i] += sign * eps
            poses.append(np.array(f.map_pose(odom).as_tuple()))
        num[:, i] = (poses[0] - poses[1]) / (2 * eps)
    f._c = state
    np.testing.assert_allclose(h, num, atol=1e-5)
    c = f.map_pose(odom) @ odom.inverse()  # the rigid transform that puts odom there now
    # reset_from_pose propagates the pose covariance through the inverse of that map.
    pose_cov = np.diag([2.0, 3.0, 0.01])
    f.reset_from_pose(c @ odom, pose_cov, odom)
    np.testing.assert_allclose(f.pose_covariance(odom), pose_cov, atol=1e-9)
    assert f.map_pose(odom).as_tuple() == pytest.approx((c @ odom).as_tuple())
    assert f.scale == pytest.approx(1.0 + 0.5 * scale_sigma)  # kept: it belongs to the VIO
    assert f.scale_sigma == pytest.approx(scale_sigma)


def test_yaw_drift_turns_the_correction_about_the_vehicle():
    # Pure heading drift must not make the current map position more uncertain.
    f = CorrectionFilter(FilterConfig(drift_xy_per_sqrt_m=0.0, drift_xy_per_sqrt_s=0.0,
                                      drift_yaw_per_sqrt_m=0.01))
    f.reset(SE2(1.0, 2.0, 0.1), np.diag([1.0, 1.0, 1e-4]))
    odom0 = SE2(500.0, -200.0, 0.3)
    f.predict(odom0)
    before = f.pose_covariance(odom0)
    odom1 = odom0 @ SE2(0.0, 0.0, 0.0)
    f.predict(odom1, distance_m=100.0)
    after = f.pose_covariance(odom1)
    np.testing.assert_allclose(after[:2, :2], before[:2, :2], atol=1e-9)
    assert after[2, 2] == pytest.approx(before[2, 2] + 0.01 ** 2 * 100.0)
    # Position drift grows with distance travelled.
    g = CorrectionFilter(FilterConfig(scale_sigma=0.0))  # the scale state adds its own
    g.reset(SE2(), np.eye(3) * 1e-6)
    g.predict(SE2(0.0, 0.0, 0.0))
    g.predict(SE2(100.0, 0.0, 0.0))
    assert g.pose_covariance(SE2(100.0, 0.0, 0.0))[0, 0] == pytest.approx(
        1e-6 + FilterConfig().drift_xy_per_sqrt_m ** 2 * 100.0, rel=1e-3)


def test_scale_drift_stretches_the_odometry_about_the_vehicle():
    # Like heading drift: a scale random walk leaves the current position's uncertainty as it is.
    f = CorrectionFilter(FilterConfig(drift_xy_per_sqrt_m=0.0, drift_xy_per_sqrt_s=0.0,
                                      drift_yaw_per_sqrt_m=0.0, drift_yaw_per_sqrt_s=0.0,
                                      scale_sigma=0.02, scale_per_sqrt_m=1e-3))
    odom0 = SE2(800.0, 300.0, 0.3)
    f.reset_from_pose(SE2(10.0, 20.0, 0.5), np.diag([1.0, 1.0, 1e-4]), odom0)
    before = f.pose_covariance(odom0)
    f.predict(odom0, distance_m=400.0)
    np.testing.assert_allclose(f.pose_covariance(odom0), before, atol=1e-9)
    assert f.scale_sigma ** 2 == pytest.approx(0.02 ** 2 + 1e-3 ** 2 * 400.0)
    # ... but makes the motion ahead less certain, by the scale's share of its length.
    ahead = odom0 @ SE2(100.0, 0.0, 0.0)
    grown = f.pose_covariance(ahead)[:2, :2]
    assert np.trace(grown) - np.trace(before[:2, :2]) == pytest.approx(
        100.0 ** 2 * f.scale_sigma ** 2 + 100.0 ** 2 * 1e-4, rel=1e-6)


def test_scale_estimate_bridges_a_gap_in_the_fixes():
    """A VIO 1.5 % too long: fixes along 1.5 km teach the scale, so that across the 600 m that
    follow without a fix the filtered pose stays far closer than the rigid correction's."""
    rng = np.random.default_rng(3)
    truth = [SE2(0.0, 0.0, 0.0)]
    odom = [SE2(0.0, 0.0, 0.0)]
    for k in range(1, 700):
        step = SE2(3.0, 0.0, 0.02 * math.sin(k / 40.0))
        truth.append(truth[-1] @ step)
        odom.append(odom[-1] @ SE2(1.015 * step.x, 0.0, step.yaw))
    errors = {}
    for sigma in (0.0, 0.03):
        # A position random walk the size of this VIO's (the default's 0.25 m / sqrt(m) would
        # explain the scale error as a random walk and learn the scale slowly).
        f = CorrectionFilter(FilterConfig(scale_sigma=sigma, scale_per_sqrt_m=2e-5,
                                          drift_xy_per_sqrt_m=0.05))
        f.reset_from_pose(truth[0], np.diag([1.0, 1.0, 1e-4]), odom[0])
        err = []
        for k, (t, o) in enumerate(zip(truth, odom)):
            f.predict(o, dt=1.0)
            if k < 500:  # fixes along the first 1.5 km, none for the last 600 m
                fix = SE2(t.x + rng.normal(0, 1.0), t.y + rng.normal(0, 1.0), t.yaw)
                f.update(fix, np.eye(2), o)
            err.append(f.map_pose(o).distance_to(t))
        errors[sigma] = np.array(err)
        assert f.n_accepted >= 495
        if sigma > 0:
            assert f.scale == pytest.approx(1 / 1.015, abs=0.001)
            assert f.scale_sigma < 0.002
    assert errors[0.0][-1] > 7.0   # 1.5 % of 600 m
    assert errors[0.03][-1] < 2.0
    assert np.mean(errors[0.03][:500]) <= np.mean(errors[0.0][:500]) + 0.1


def test_reset_scale_forgets_the_learnt_scale_and_keeps_the_pose():
    """A time jump (a replayed recording) forgets the scale learnt on the first pass, so the
    second pass gives the same fixes; the correction itself is untouched."""
    f = CorrectionFilter(FilterConfig(scale_sigma=0.03))
    f.reset_from_pose(SE2(), np.diag([1.0, 1.0, 1e-4]), SE2())
    for k in range(1, 300):
        odom = SE2(3.0 * 1.02 * k, 0.0, 0.0)
        f.predict(odom, dt=1.0)
        f.update(SE2(3.0 * k, 0.0, 0.0), np.eye(2) * 0.25, odom)
    assert f.scale == pytest.approx(1 / 1.02, abs=0.002)
    correction = f.correction
    f.reset_scale()
    assert f.scale == 1.0 and f.scale_sigma == pytest.approx(0.03)
    assert f.correction.distance_to(correction) == 0.0


def test_first_fix_initialises():
    f = CorrectionFilter()
    assert not f.initialized
    f.predict(SE2(1.0, 1.0, 0.0))  # no-op before initialisation
    odom = SE2(30.0, 40.0, 0.5)
    fix = SE2(130.0, -20.0, 1.0)
    assert f.update(fix, np.eye(2) * 4.0, odom)
    assert f.initialized
    assert f.map_pose(odom).as_tuple() == pytest.approx(fix.as_tuple())
    cov = f.pose_covariance(odom)
    assert cov[:2, :2] == pytest.approx(np.eye(2) * 4.0)
    assert cov[2, 2] == pytest.approx(0.1 ** 2)


@pytest.mark.parametrize('robust', ['none', 'huber', 'cauchy'])
def test_robust_losses_converge(robust):
    truth, odom, fixes, _ = drive(n=200, seed=3)
    f = CorrectionFilter(FilterConfig(robust=robust))
    f.reset_from_pose(truth[0], np.diag([4.0, 4.0, 0.01]), odom[0])
    errs = []
    for t, o, z in zip(truth, odom, fixes):
        f.predict(o, dt=1.0)
        f.update(z, np.eye(2), o)
        errs.append(f.map_pose(o).distance_to(t))
    assert np.mean(errs[30:]) < 1.0


def test_validation():
    with pytest.raises(ValueError, match='gate_probability'):
        FilterConfig(gate_probability=1.0)
    with pytest.raises(ValueError, match='robust'):
        FilterConfig(robust='tukey')
    with pytest.raises(ValueError, match='drift_xy_per_sqrt_m'):
        FilterConfig(drift_xy_per_sqrt_m=-1.0)
    with pytest.raises(ValueError, match='unknown filter keys'):
        FilterConfig.from_dict({'gate': 0.9})
    f = CorrectionFilter()
    with pytest.raises(ValueError, match='covariance'):
        f.update(SE2(), np.eye(4), SE2())
    assert chi2_quantile(0.999, 2) == pytest.approx(-2 * math.log(0.001))
    assert chi2_quantile(0.95, 3) == pytest.approx(7.8147, abs=1e-3)


def test_inflation_weakens_the_update_not_the_gate():
    odom = SE2(0.0, 0.0, 0.0)
    plain, inflated = CorrectionFilter(FilterConfig(robust='none')), CorrectionFilter(
        FilterConfig(robust='none'))
    for f in (plain, inflated):
        f.reset(SE2(), np.diag([4.0, 4.0, 1e-4]))
    z = SE2(2.0, 0.0, 0.0)
    assert plain.update(z, np.eye(2), odom)
    assert inflated.update(z, np.eye(2), odom, inflation=4.0)
    assert plain.correction.x == pytest.approx(2.0 * 4 / 5)   # K = P / (P + R)
    assert inflated.correction.x == pytest.approx(2.0 * 4 / 8)
    assert inflated.last_mahalanobis_sq == pytest.approx(plain.last_mahalanobis_sq)
    far = SE2(9.0, 0.0, 0.0)  # d^2 = 81 / 5 > 13.8 with the honest covariance, 81 / 8 is not
    f = CorrectionFilter()
    f.reset(SE2(), np.diag([4.0, 4.0, 1e-4]))
    assert not f.update(far, np.eye(2), odom, inflation=4.0)
    with pytest.raises(ValueError, match='inflation'):
        f.update(z, np.eye(2), odom, inflation=0.5)
