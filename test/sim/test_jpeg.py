"""JPEG camera messages of ``simulate --image-format jpeg``: through the one image decoder."""

from __future__ import annotations

import numpy as np
import pytest

from bevrender_ros.images import decode_any
from bevrender_ros.recording import recorded_camera_topic
from bevrender_ros.sim import bagwriter as bw
from bevrender_ros.sim.simulate import build_cameras
from bevrender_ros.sim.presets import RigParams


def _textured(h: int = 400, w: int = 640) -> np.ndarray:
    """Blocky gray texture on distinct channel levels (red > green > blue: a swapped channel
    order would show)."""
    rng = np.random.default_rng(1)
    small = rng.integers(0, 100, (h // 8, w // 8, 1))
    luma = np.kron(small, np.ones((8, 8, 1), int))
    return (luma + np.array([150, 60, 10])).astype(np.uint8)


def test_jpeg_message_round_trip_through_the_decoder():
    image = _textured()
    msg, msgtype = bw.camera_msg(123_456_789, 'cam_front_optical', image, 'jpeg')
    assert msgtype == bw.COMPRESSED_IMAGE and 'jpeg' in msg.format
    back = bw.TYPESTORE.deserialize_cdr(bw.serialize(msg, msgtype), msgtype)
    assert back.header.frame_id == 'cam_front_optical' and back.header.stamp.nanosec == 123456789
    decoded = decode_any(back)  # CompressedImage: told apart by its format field
    assert decoded.shape == image.shape and decoded.dtype == np.uint8
    assert np.abs(decoded.astype(int) - image).mean() < 4.0
    np.testing.assert_allclose(decoded.mean(axis=(0, 1)), image.mean(axis=(0, 1)), atol=2.0)
    assert len(back.data) < image.nbytes / 4
    raw, raw_type = bw.camera_msg(1, 'f', image, 'raw')
    assert raw_type == bw.IMAGE and np.array_equal(decode_any(raw), image)


def test_recorded_topics_of_each_format():
    cam = build_cameras(RigParams())[1]
    assert bw.recorded_image_topic(cam, 'raw') == '/cam_front/image_raw'
    assert bw.recorded_image_topic(cam, 'jpeg') == '/cam_front/image_raw/compressed'
    with pytest.raises(ValueError, match='unknown image format'):
        bw.recorded_image_topic(cam, 'png')
    # The readers find a camera's images on either topic, raw first.
    both = {'/cam_front/image_raw', '/cam_front/image_raw/compressed'}
    assert recorded_camera_topic(both, '/cam_front/image_raw') == '/cam_front/image_raw'
    assert recorded_camera_topic({'/cam_front/image_raw/compressed'}, '/cam_front/image_raw') \
        == '/cam_front/image_raw/compressed'
    assert recorded_camera_topic(set(), '/x') == '/x'
