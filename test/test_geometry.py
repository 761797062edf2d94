"""Geometry: hand-computed projections, round trips and the BEV pixel <-> frame conventions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bevrender_ros.geometry import (BevGeometry, camera_mount, interpolate_se2, PinholeCamera,
                                    quaternion_from_rotation, quaternion_from_yaw,
                                    rotation_from_rpy, SE2, se3_inverse, wrap_angle,
                                    yaw_from_quaternion)

K = np.array([[400.0, 0.0, 319.5], [0.0, 400.0, 199.5], [0.0, 0.0, 1.0]])


def test_ground_point_ahead_projects_below_the_principal_point() -> None:
    cam = PinholeCamera('front', 640, 400, K, camera_mount([0.0, 0.0, 1.5], 0.0))
    uv, depth, valid = cam.project(np.array([[10.0, 0.0, 0.0]]))
    # 10 m ahead, 1.5 m below the camera: v = cy + f * 1.5 / 10.
    np.testing.assert_allclose(uv[0], [319.5, 199.5 + 400 * 0.15])
    assert depth[0] == pytest.approx(10.0) and valid[0]


def test_point_to_the_left_lands_left_of_centre_and_behind_is_invalid() -> None:
    cam = PinholeCamera('front', 640, 400, K, camera_mount([0.0, 0.0, 1.5], 0.0))
    uv, _, valid = cam.project(np.array([[10.0, 2.0, 1.5], [-5.0, 0.0, 0.0]]))
    assert uv[0, 0] == pytest.approx(319.5 - 400 * 0.2)
    assert uv[0, 1] == pytest.approx(199.5)
    assert valid.tolist() == [True, False]


def test_pitched_left_camera_matches_hand_arithmetic() -> None:
    pitch = 0.2
    cam = PinholeCamera('left', 640, 400, K, camera_mount([0.0, 0.0, 1.5], math.pi / 2, pitch))
    uv, depth, valid = cam.project(np.array([[0.0, 10.0, 0.0]]))
    assert uv[0, 0] == pytest.approx(319.5)
    assert uv[0, 1] == pytest.approx(199.5 + 400 * math.tan(math.atan2(1.5, 10.0) - pitch))
    assert depth[0] == pytest.approx(math.hypot(10, 1.5) * math.cos(math.atan2(1.5, 10) - pitch))
    assert valid[0]


def test_pixel_rays_hit_the_projected_point() -> None:
    cam = PinholeCamera('front', 640, 400, K, camera_mount([0.3, -0.2, 1.5], 0.4, 0.15, 0.05))
    point = np.array([12.0, 3.0, 0.2])
    uv, _, _ = cam.project(point[None])
    ray = cam.pixel_rays(uv)[0]
    expected = (point - cam.centre_base) / np.linalg.norm(point - cam.centre_base)
    np.testing.assert_allclose(ray, expected, atol=1e-9)


def test_scaled_camera_keeps_projections_consistent() -> None:
    cam = PinholeCamera('front', 640, 400, K, camera_mount([0.0, 0.0, 1.5], 0.0))
    small = cam.scaled(224, 224)
    p = np.array([[8.0, 1.0, 0.0]])
    uv, _, _ = cam.project(p)
    uv_s, _, _ = small.project(p)
    # Pixel-centre-correct scaling: (u + 0.5) * s - 0.5.
    np.testing.assert_allclose(uv_s[0], (uv[0] + 0.5) * [224 / 640, 224 / 400] - 0.5)


@pytest.mark.parametrize('pose', [SE2(1.0, 2.0, 0.3), SE2(-5.0, 0.5, -2.9), SE2(0, 0, math.pi)])
def test_se2_compose_inverse_round_trip(pose: SE2) -> None:
    other = SE2(0.7, -1.2, 1.1)
    ident = pose @ pose.inverse()
    assert ident.as_tuple() == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    back = pose @ pose.between(other)
    assert back.as_tuple() == pytest.approx(other.as_tuple(), abs=1e-12)
    np.testing.assert_allclose(pose.matrix() @ pose.inverse().matrix(), np.eye(3), atol=1e-12)
    assert SE2.from_matrix(pose.matrix() @ other.matrix()).as_tuple() == pytest.approx(
        (pose @ other).as_tuple())


def test_se2_apply_rotates_ccw() -> None:
    # Heading north (yaw = +90 deg, ROS), a point 1 m ahead lies 1 m north.
    np.testing.assert_allclose(SE2(10.0, 0.0, math.pi / 2).apply(np.array([1.0, 0.0])),
                               [10.0, 1.0], atol=1e-12)


def test_se3_inverse_and_rotations() -> None:
    t = camera_mount([1.0, 2.0, 3.0], 0.3, 0.2, 0.1)
    np.testing.assert_allclose(t @ se3_inverse(t), np.eye(4), atol=1e-12)
    rot = rotation_from_rpy(0.0, 0.0, 0.7)
    q = quaternion_from_rotation(rot)
    assert q == pytest.approx(quaternion_from_yaw(0.7))
    assert yaw_from_quaternion(*q) == pytest.approx(0.7)
    # Non-unit quaternions are normalised; a zero one is an error.
    assert yaw_from_quaternion(0.0, 0.0, 2 * math.sin(0.35), 2 * math.cos(0.35)) == \
        pytest.approx(0.7)
    with pytest.raises(ValueError):
        yaw_from_quaternion(0.0, 0.0, 0.0, 0.0)


def test_wrap_and_interpolate_take_the_short_way() -> None:
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    mid = interpolate_se2(SE2(0, 0, math.radians(170)), SE2(2, 0, math.radians(-170)), 0.5)
    assert abs(wrap_angle(mid.yaw - math.pi)) < 1e-9 and mid.x == pytest.approx(1.0)


def test_bev_defaults_follow_the_paper() -> None:
    g = BevGeometry()
    assert g.grid_extent_m == pytest.approx((25.648, 25.648))
    assert g.render_extent_m == pytest.approx(51.296)
    assert g.height_range_m[1] - g.height_range_m[0] == pytest.approx(2.0)
    centres = g.cell_centres()
    assert centres.shape == (28, 28, 5, 3)
    # Row 0 is farthest ahead, column 0 leftmost, slice 0 lowest.
    assert centres[0, 0, 0, 0] > 0 and centres[0, 0, 0, 1] > 0
    assert centres[-1, -1, -1, 0] < 0 and centres[-1, -1, -1, 1] < 0
    assert centres[0, 0, 0, 2] < centres[0, 0, -1, 2]


def test_bev_pixel_vehicle_map_round_trip() -> None:
    g = BevGeometry(render_size=224, map_resolution=0.229, forward_offset_m=3.0)
    centre = (224 - 1) / 2
    # Top-left pixel: ahead and to the left.
    x, y = g.bev_pixel_to_vehicle(np.array([0.0, 0.0]))
    assert x == pytest.approx(3.0 + centre * 0.229) and y == pytest.approx(centre * 0.229)
    uv = np.array([[10.0, 200.0], [111.5, 111.5]])
    np.testing.assert_allclose(g.vehicle_to_bev_pixel(g.bev_pixel_to_vehicle(uv)), uv)
    pose = SE2(100.0, 50.0, math.radians(30))
    xy_map = g.bev_pixel_to_map(uv, pose)
    np.testing.assert_allclose(g.map_to_bev_pixel(xy_map, pose), uv)
    # The image centre is the offset point ahead of the vehicle along its heading.
    np.testing.assert_allclose(xy_map[1], [100 + 3 * math.cos(math.radians(30)),
                                           50 + 3 * math.sin(math.radians(30))])


def test_bev_geometry_dict_round_trip_and_differences() -> None:
    g = BevGeometry(cells_l=32)
    assert BevGeometry.from_dict(g.to_dict()) == g
    assert BevGeometry().differences(g) == ['cells_l: 28 != 32']
    with pytest.raises(ValueError, match='unknown'):
        BevGeometry.from_dict({'cells': 3})
    with pytest.raises(ValueError, match='cell_size_m'):
        BevGeometry(cell_size_m=0.0)
