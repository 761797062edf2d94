"""The image decoder honours encodings, step padding and endianness, and names bad fields."""

from __future__ import annotations

from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from bevrender_ros.images import (decode_compressed, decode_image, image_fields,
                                  ImageDecodeError, jpeg_bytes)

RGB = np.random.default_rng(0).integers(0, 256, (6, 5, 3), dtype=np.uint8)


def msg(array: np.ndarray, encoding: str, pad: int = 0, bigendian: bool = False
        ) -> SimpleNamespace:
    h, w = array.shape[:2]
    raw = array.reshape(h, -1)
    if array.dtype == np.uint16:
        raw = array.astype('>u2' if bigendian else '<u2').reshape(h, -1).view(np.uint8)
    rows = np.concatenate([raw, np.zeros((h, pad), np.uint8)], axis=1)
    return SimpleNamespace(height=h, width=w, encoding=encoding, is_bigendian=int(bigendian),
                           step=rows.shape[1], data=rows.tobytes())


@pytest.mark.parametrize('encoding, array', [
    ('rgb8', RGB), ('bgr8', RGB[..., ::-1]), ('8UC3', RGB[..., ::-1]),
    ('rgba8', np.dstack([RGB, np.full(RGB.shape[:2], 7, np.uint8)])),
    ('bgra8', np.dstack([RGB[..., ::-1], np.zeros(RGB.shape[:2], np.uint8)])),
])
@pytest.mark.parametrize('pad', [0, 3])
def test_colour_encodings_with_and_without_row_padding(encoding: str, array: np.ndarray,
                                                       pad: int) -> None:
    out = decode_image(msg(np.ascontiguousarray(array), encoding, pad))
    np.testing.assert_array_equal(out, RGB)


@pytest.mark.parametrize('bigendian', [False, True])
def test_16_bit_images_are_scaled_and_byte_order_honoured(bigendian: bool) -> None:
    wide = RGB.astype(np.uint16) * 256 + 99
    np.testing.assert_array_equal(decode_image(msg(wide, 'rgb16', 2, bigendian)), RGB)
    mono = decode_image(msg(wide[..., :1].copy(), 'mono16', 0, bigendian))
    np.testing.assert_array_equal(mono[..., 1], RGB[..., 0])


def test_mono_and_bayer() -> None:
    gray = RGB[..., 0].copy()
    np.testing.assert_array_equal(decode_image(msg(gray[..., None], 'mono8'))[..., 2], gray)
    bayer = decode_image(msg(np.zeros((8, 8, 1), np.uint8), 'bayer_rggb8'))
    assert bayer.shape == (8, 8, 3)


def test_encode_decode_round_trip() -> None:
    fields = image_fields(RGB)
    np.testing.assert_array_equal(decode_image(SimpleNamespace(**fields)), RGB)


@pytest.mark.parametrize('change, pattern', [
    ({'encoding': 'yuv420p'}, 'unsupported encoding'),
    ({'step': 4}, 'step 4 is smaller'),
    ({'height': 0}, 'empty image'),
    ({'height': 100000, 'width': 100000}, 'exceeds'),
    ({'data': b'\x00' * 10}, 'data has 10 bytes'),
])
def test_bad_fields_are_named(change: dict[str, object], pattern: str) -> None:
    bad = msg(RGB, 'rgb8')
    for key, value in change.items():
        setattr(bad, key, value)
    with pytest.raises(ImageDecodeError, match=pattern):
        decode_image(bad)


def test_compressed_jpeg_and_png() -> None:
    smooth = cv2.resize(RGB, (64, 48), interpolation=cv2.INTER_CUBIC)
    jpeg = decode_compressed(SimpleNamespace(format='jpeg', data=jpeg_bytes(smooth, 100)))
    assert np.abs(jpeg.astype(int) - smooth).mean() < 3
    ok, png = cv2.imencode('.png', cv2.cvtColor(RGB, cv2.COLOR_RGB2BGR))
    decoded = decode_compressed(SimpleNamespace(format='rgb8; png compressed bgr8',
                                                data=png.tobytes()))
    np.testing.assert_array_equal(decoded, RGB)


def test_corrupt_compressed_data_is_an_error() -> None:
    with pytest.raises(ImageDecodeError, match='could not be decoded'):
        decode_compressed(SimpleNamespace(format='jpeg', data=b'\xff\xd8garbage'))
    with pytest.raises(ImageDecodeError, match='no data'):
        decode_compressed(SimpleNamespace(format='jpeg', data=b''))
