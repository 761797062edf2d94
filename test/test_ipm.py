"""IPM: ground points take the colour of the camera pixel they see; the warp follows motion."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bevrender_ros.geometry import BevGeometry, PinholeCamera, SE2
from bevrender_ros.ipm import AccumulatingIpm, IpmRenderer, warp_bev

GEOM = BevGeometry(render_size=101, map_resolution=0.4)


def coded_images(rig: list[PinholeCamera]) -> list[np.ndarray]:
    """Images whose pixels encode (camera index, column, row)."""
    images = []
    for i, cam in enumerate(rig):
        v, u = np.mgrid[0:cam.height, 0:cam.width]
        images.append(np.dstack([np.full_like(u, 80 * i + 10), u * 255 // cam.width,
                                 v * 255 // cam.height]).astype(np.uint8))
    return images


def test_bev_pixels_sample_the_camera_that_sees_them(rig: list[PinholeCamera]) -> None:
    renderer = IpmRenderer(GEOM, rig)
    bev, valid = renderer.render(coded_images(rig))
    ahead = GEOM.vehicle_to_bev_pixel(np.array([10.0, 0.0])).round().astype(int)
    left = GEOM.vehicle_to_bev_pixel(np.array([3.0, 8.0])).round().astype(int)
    assert valid[ahead[1], ahead[0]] and bev[ahead[1], ahead[0], 0] == 90  # front camera
    assert valid[left[1], left[0]] and bev[left[1], left[0], 0] == 10  # left camera
    # The ground point 10 m ahead lies on the front camera's centre column.
    uv, _, _ = rig[1].project(np.array([GEOM.bev_pixel_to_vehicle(ahead.astype(float)).tolist()
                                        + [0.0]]))
    assert bev[ahead[1], ahead[0], 1] == pytest.approx(uv[0, 0] * 255 / 320, abs=1.5)
    # Directly behind the vehicle nothing is seen.
    behind = GEOM.vehicle_to_bev_pixel(np.array([-15.0, 0.0])).round().astype(int)
    assert not valid[behind[1], behind[0]]


def test_wrong_image_size_is_named(rig: list[PinholeCamera]) -> None:
    images = coded_images(rig)
    images[2] = images[2][:100]
    with pytest.raises(ValueError, match='camera right: image is 320x100'):
        IpmRenderer(GEOM, rig).render(images)


@pytest.mark.parametrize('motion, shift_uv', [
    (SE2(2.0, 0.0, 0.0), (0, 5)),    # 2 m forward: content moves 5 rows down
    (SE2(-2.0, 0.0, 0.0), (0, -5)),
    (SE2(0.0, 2.0, 0.0), (5, 0)),    # 2 m left: content moves 5 columns right
    (SE2(0.0, -2.0, 0.0), (-5, 0)),
])
def test_warp_moves_content_against_the_motion(motion: SE2, shift_uv: tuple[int, int]) -> None:
    img = np.zeros((101, 101, 1), np.uint8)
    img[30, 40] = 255
    warped, valid = warp_bev(img, np.ones((101, 101), bool), motion, 0.4)
    v, u = np.argwhere(warped > 128)[0][:2]
    assert (u - 40, v - 30) == shift_uv
    assert not valid.all()


def test_warp_rotation_direction() -> None:
    # A point 10 m ahead; after turning left by 90 deg it lies 10 m to the right.
    img = np.zeros((101, 101, 1), np.uint8)
    img[50 - 25, 50] = 255
    warped, _ = warp_bev(img, np.ones((101, 101), bool), SE2(0, 0, math.pi / 2), 0.4)
    v, u = np.argwhere(warped > 128)[0][:2]
    assert (u, v) == (75, 50)


def test_accumulation_fills_what_the_cameras_no_longer_see(rig: list[PinholeCamera]) -> None:
    acc = AccumulatingIpm(IpmRenderer(GEOM, rig), frames=5)
    images = coded_images(rig)
    _, valid_first = acc.render(images, SE2(0.0, 0.0, 0.0))
    _, valid_later = acc.render(images, SE2(6.0, 0.0, 0.0))
    assert valid_later.sum() > valid_first.sum()
    acc.reset()
    _, valid_reset = acc.render(images, SE2(12.0, 0.0, 0.0))
    assert valid_reset.sum() == valid_first.sum()
