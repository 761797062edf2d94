"""Plausibility limits of every input and the entry-point catch-all, without DDS."""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any

from hypothesis import given, HealthCheck, settings, strategies as st
import numpy as np
import pytest

from bevrender_ros.filtering import CorrectionFilter
from bevrender_ros.geometry import PinholeCamera, SE2
from bevrender_ros.input_guard import (check_image_header, checked_covariance6,
                                       checked_initialpose, checked_pose, checked_stamp,
                                       EntryGuard, InputLimits, InputRejected, SpeedGate,
                                       Throttle, VIO_JUMP_CONFIRMATIONS)
from bevrender_ros.pipeline import Counters

LIMITS = InputLimits(max_position_m=1e5, max_speed_mps=40.0, quaternion_tolerance=0.1)
MS = 1_000_000
SIGMAS = np.array([3.0, 3.0, 0.05])


def pose(x: float = 0.0, y: float = 0.0, z: float = 0.0,
         q: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)) -> SimpleNamespace:
    return SimpleNamespace(position=SimpleNamespace(x=x, y=y, z=z),
                           orientation=SimpleNamespace(x=q[0], y=q[1], z=q[2], w=q[3]))


def cov6(diag: list[float] | None = None) -> list[float]:
    c = np.diag(diag if diag is not None else [1.0, 1.0, 1.0, 0.1, 0.1, 0.1])
    return list(c.reshape(-1))


@pytest.mark.parametrize('msg, counter, match', [
    (pose(x=math.nan), 'bad_odom', 'non-finite'),
    (pose(q=(0.0, 0.0, 0.0, 0.0)), 'bad_odom', 'norm 0.000'),
    (pose(q=(0.0, 0.0, 0.0, 1.2)), 'bad_odom', 'norm 1.200'),
    (pose(x=1e300), 'odometry_out_of_bounds', 'beyond max_position_m'),
    (pose(z=-2e5), 'odometry_out_of_bounds', 'beyond max_position_m'),
])
def test_implausible_poses_name_the_field_and_the_counter(msg: Any, counter: str,
                                                          match: str) -> None:
    with pytest.raises(InputRejected, match=match) as info:
        checked_pose(msg, 'vio/odom', LIMITS, 'bad_odom', 'odometry_out_of_bounds')
    assert info.value.counter == counter and 'vio/odom' in str(info.value)
    assert hasattr(Counters(), counter)


def test_quaternion_tolerance_is_configurable() -> None:
    q = (0.0, 0.0, 0.0, 1.05)
    assert checked_pose(pose(q=q), 'p', LIMITS, 'bad_odom').yaw == 0.0
    with pytest.raises(InputRejected, match='norm 1.050'):
        checked_pose(pose(q=q), 'p', InputLimits(quaternion_tolerance=0.01), 'bad_odom')


@pytest.mark.parametrize('values, match', [
    ([math.nan] + [0.0] * 35, 'non-finite'),
    (cov6([-1.0, 1, 1, 1, 1, 1]), 'diagonal'),
    (cov6([1e300, 1, 1, 1, 1, 1]), 'diagonal'),
    ([1.0] * 35, '35 values'),
])
def test_bad_covariances_are_refused(values: list[float], match: str) -> None:
    with pytest.raises(InputRejected, match=match):
        checked_covariance6(values, 'vio/odom', 'odometry_bad_covariance')


def test_non_psd_and_asymmetric_covariances_are_refused_zero_is_accepted() -> None:
    c = np.eye(6)
    c[0, 1] = c[1, 0] = 2.0                        # eigenvalue -1
    with pytest.raises(InputRejected, match='positive semi-definite'):
        checked_covariance6(c.reshape(-1), 'x', 'odometry_bad_covariance')
    c = np.eye(6)
    c[0, 1] = 0.5
    with pytest.raises(InputRejected, match='symmetric'):
        checked_covariance6(c.reshape(-1), 'x', 'odometry_bad_covariance')
    assert not checked_covariance6([0.0] * 36, 'x', 'c').any()


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(values=st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=36,
                       max_size=36))
def test_an_accepted_covariance_is_usable_by_the_filter(values: list[float]) -> None:
    """Whatever passes can initialise the filter without overflow (the issue's crash)."""
    try:
        cov = checked_covariance6(values, 'x', 'c')
    except InputRejected:
        return
    sub = cov[np.ix_([0, 1, 5], [0, 1, 5])] + np.eye(3) * 1e-3
    f = CorrectionFilter()
    f.reset_from_pose(SE2(1e5, -1e5, 1.0), sub, SE2(-1e5, 1e5, -2.0))
    assert np.all(np.isfinite(f.covariance))


def test_stamps_with_nanosec_beyond_a_second_are_refused() -> None:
    assert checked_stamp(SimpleNamespace(sec=3, nanosec=5), 'x', 'c') == 3_000_000_005
    with pytest.raises(InputRejected, match='nanosec'):
        checked_stamp(SimpleNamespace(sec=3, nanosec=2_000_000_000), 'x', 'c')


def raw(cam: PinholeCamera, **fields: Any) -> SimpleNamespace:
    base = {'height': cam.height, 'width': cam.width, 'encoding': 'rgb8', 'is_bigendian': 0,
            'step': cam.width * 3, 'data': bytes(cam.width * cam.height * 3)}
    return SimpleNamespace(**{**base, **fields})


def test_images_must_have_the_calibrated_size(rig: list[PinholeCamera]) -> None:
    cam = rig[0]
    check_image_header(raw(cam), cam, 'cam')
    for h, w in ((cam.height * 10, cam.width), (0, 0), (cam.height, cam.width + 1)):
        with pytest.raises(InputRejected, match='calibrated for') as info:
            check_image_header(raw(cam, height=h, width=w), cam, 'cam')
        assert info.value.counter == 'images_rejected'
    check_image_header(SimpleNamespace(format='jpeg', data=b''), cam, 'cam')  # after decoding


@pytest.mark.parametrize('fields, match', [
    ({'encoding': '32FC1'}, 'unsupported encoding'), ({'step': 0}, 'step 0 is smaller'),
    ({'data': b''}, 'data has 0 bytes'), ({'encoding': 'yuv422', 'width': 321}, 'calibrated'),
])
def test_an_image_its_data_cannot_hold_is_refused_on_arrival(
        rig: list[PinholeCamera], fields: dict[str, Any], match: str) -> None:
    with pytest.raises(InputRejected, match=match) as info:
        check_image_header(raw(rig[0], **fields), rig[0], 'cam')
    assert info.value.counter == 'images_rejected'


def test_speed_gate_refuses_teleports_and_accepts_a_real_vio_jump() -> None:
    gate = SpeedGate(40.0)
    for k in range(20):                                  # 2 m/s
        assert not gate.check(k * 50 * MS, SE2(0.1 * k, 0.0, 0.0), 'odom')
    with pytest.raises(InputRejected, match='faster than') as info:
        gate.check(20 * 50 * MS, SE2(500.0, 0.0, 0.0), 'odom')
    assert info.value.counter == 'odometry_too_fast'
    assert not gate.check(21 * 50 * MS, SE2(2.1, 0.0, 0.0), 'odom')  # the track goes on
    # Scattered teleports never become a track...
    for k in range(22, 40):
        with pytest.raises(InputRejected):
            gate.check(k * 50 * MS, SE2(1000.0 * (k % 2 * 2 - 1) * k, 0.0, 0.0), 'odom')
    # ...but consistent poses far away are a VIO re-initialisation.
    results = []
    for k in range(40, 40 + VIO_JUMP_CONFIRMATIONS):
        try:
            results.append(gate.check(k * 50 * MS, SE2(-300.0 + 0.1 * k, 0.0, 0.0), 'odom'))
        except InputRejected:
            results.append(None)
    assert results == [None] * (VIO_JUMP_CONFIRMATIONS - 1) + [True]
    assert not gate.check(46 * 50 * MS, SE2(-300.0 + 4.6, 0.0, 0.0), 'odom')


def initialpose(x: float = 100.0, y: float = 100.0, frame: str = 'map',
                q: tuple[float, ...] = (0.0, 0.0, 0.0, 1.0),
                cov: list[float] | None = None) -> SimpleNamespace:
    return SimpleNamespace(header=SimpleNamespace(frame_id=frame,
                                                  stamp=SimpleNamespace(sec=5, nanosec=0)),
                           pose=SimpleNamespace(pose=pose(x, y, q=q),  # type: ignore[arg-type]
                                                covariance=cov if cov is not None else cov6()))


def inside(xy: np.ndarray) -> bool:
    return bool(0 <= xy[0] <= 400 and 0 <= xy[1] <= 400)


@pytest.mark.parametrize('msg, field', [
    (initialpose(x=math.nan), 'position/orientation'),
    (initialpose(y=math.inf), 'position/orientation'),
    (initialpose(q=(0.0, 0.0, 0.0, 0.0)), 'orientation'),
    (initialpose(frame='odom'), 'header.frame_id'),
    (initialpose(x=1000.0), 'pose.pose.position'),
    (initialpose(cov=[math.nan] * 36), 'covariance'),
    (initialpose(cov=cov6([-4.0, 1, 1, 1, 1, 1])), 'covariance'),
])
def test_bad_initial_poses_are_refused_naming_the_field(msg: Any, field: str) -> None:
    with pytest.raises(InputRejected) as info:
        checked_initialpose(msg, 'map', inside, LIMITS, SIGMAS)
    assert info.value.counter == 'initialpose_rejected' and info.value.field == field


def test_a_good_initial_pose_and_one_without_covariance() -> None:
    p, c, stamp = checked_initialpose(initialpose(frame=''), 'map', inside, LIMITS, SIGMAS)
    assert (p.x, p.y, stamp) == (100.0, 100.0, 5_000_000_000)
    np.testing.assert_allclose(np.diag(c), [1.0, 1.0, 0.1])
    _, c, _ = checked_initialpose(initialpose(cov=[0.0] * 36), 'map', inside, LIMITS, SIGMAS)
    np.testing.assert_allclose(np.diag(c), SIGMAS ** 2)


def test_entry_guard_counts_and_throttles_and_never_raises() -> None:
    counters = Counters()
    lines: list[str] = []
    now = [0.0]
    guard = EntryGuard(counters, lines.append, lines.append, Throttle(5.0, lambda: now[0]))
    for _ in range(3):
        with guard.entry('cam_front/image_raw'):
            raise KeyError('boom')
    with guard.entry('vio/odom'):
        raise InputRejected('odometry_too_fast', 'pose.pose.position', 'too fast')
    assert counters.callback_errors == 3 and counters.odometry_too_fast == 1
    assert counters.callback_error_sources == {'cam_front/image_raw': 3}
    assert len(lines) == 2                              # throttled per entry and kind
    assert 'cam_front/image_raw: KeyError' in lines[0] and 'test_input_guard.py' in lines[0]
    assert '(pose.pose.position)' in lines[1] and '[odometry_too_fast]' in lines[1]
    now[0] = 6.0
    with guard.entry('cam_front/image_raw'):
        raise KeyError('again')
    assert len(lines) == 3 and guard.throttle.suppressed == {'cam_front/image_raw:KeyError': 2}
    with pytest.raises(KeyboardInterrupt):
        with guard.entry('x'):
            raise KeyboardInterrupt


def test_a_failing_logger_does_not_take_the_guard_down() -> None:
    def failing(_line: str) -> None:
        raise ValueError('Logger severity cannot be changed between calls.')
    counters = Counters()
    guard = EntryGuard(counters, failing, failing)
    with guard.entry('initialpose'):
        raise InputRejected('initialpose_rejected', 'header.frame_id', 'wrong frame')
    with guard.entry('vio/odom'):
        raise RuntimeError('x')
    assert counters.initialpose_rejected == 1 and counters.callback_errors == 1


def test_a_pose_the_filter_refuses_leaves_the_localizer_as_it_was(small_map: Any,
                                                                  rig: list[Any]) -> None:
    """The issue's crash: set_pose raising from the filter must not half-apply the pose."""
    from bevrender_ros.geometry import BevGeometry
    from bevrender_ros.ipm import IpmRenderer
    from bevrender_ros.localizer import Localizer
    loc = Localizer(small_map, IpmRenderer(BevGeometry(), rig))
    loc.set_pose(SE2(200.0, 250.0, 0.3), SE2(), np.diag([9.0, 9.0, 0.0025]))
    before = loc.prior(SE2(1.0, 2.0, 0.0))
    with pytest.raises(ValueError, match='non-finite'):
        loc.set_pose(SE2(10.0, 10.0, 0.0), SE2(1e300, 1e300, 0.0), np.diag([9.0, 9.0, 1.0]))
    assert loc.prior(SE2(1.0, 2.0, 0.0)) == before
    fresh = Localizer(small_map, IpmRenderer(BevGeometry(), rig))
    with pytest.raises(ValueError):
        fresh.set_pose(SE2(10.0, 10.0, 0.0), SE2(), np.diag([math.inf, 9.0, 1.0]))
    assert not fresh.initialized
