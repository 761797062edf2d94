"""THE image decoder: ``sensor_msgs/Image`` / ``CompressedImage`` <-> numpy RGB, no cv_bridge.

Works on any object with the message's fields (rclpy messages and rosbags dataclasses alike).
Honours ``step`` (row padding), ``is_bigendian`` and the common encodings of
``sensor_msgs/image_encodings.hpp``; everything else raises :class:`ImageDecodeError` with a
message naming the field and what was expected.
"""

from __future__ import annotations

import io
from typing import Any

import cv2
import numpy as np

from bevrender_ros.errors import ImageDecodeError

#: encoding -> (channels, numpy dtype, conversion to RGB or None for already-RGB)
_ENCODINGS: dict[str, tuple[int, str, int | None]] = {
    'rgb8': (3, 'u1', None),
    'bgr8': (3, 'u1', cv2.COLOR_BGR2RGB),
    'rgba8': (4, 'u1', cv2.COLOR_RGBA2RGB),
    'bgra8': (4, 'u1', cv2.COLOR_BGRA2RGB),
    'mono8': (1, 'u1', cv2.COLOR_GRAY2RGB),
    '8UC1': (1, 'u1', cv2.COLOR_GRAY2RGB),
    '8UC3': (3, 'u1', cv2.COLOR_BGR2RGB),  # OpenCV's default channel order
    'rgb16': (3, 'u2', None),
    'bgr16': (3, 'u2', cv2.COLOR_BGR2RGB),
    'rgba16': (4, 'u2', cv2.COLOR_RGBA2RGB),
    'bgra16': (4, 'u2', cv2.COLOR_BGRA2RGB),
    'mono16': (1, 'u2', cv2.COLOR_GRAY2RGB),
    '16UC1': (1, 'u2', cv2.COLOR_GRAY2RGB),
    'bayer_rggb8': (1, 'u1', cv2.COLOR_BayerRG2RGB),
    'bayer_bggr8': (1, 'u1', cv2.COLOR_BayerBG2RGB),
    'bayer_gbrg8': (1, 'u1', cv2.COLOR_BayerGB2RGB),
    'bayer_grbg8': (1, 'u1', cv2.COLOR_BayerGR2RGB),
    'yuv422': (2, 'u1', cv2.COLOR_YUV2RGB_UYVY),  # = uyvy
    'uyvy': (2, 'u1', cv2.COLOR_YUV2RGB_UYVY),
    'yuyv': (2, 'u1', cv2.COLOR_YUV2RGB_YUYV),
}

#: RGB -> gray weights (ITU-R BT.601), the ones ``cv2.COLOR_RGB2GRAY`` uses: the matcher's gray
#: image, the training loss's gray NCC, the jitter's saturation and the simulator's luminance.
LUMA_WEIGHTS = (0.299, 0.587, 0.114)


#: Added to R + G + B before a chromaticity divides by it (gray levels): dark, noisy pixels
#: would otherwise swing between extremes.
CHROMATICITY_OFFSET = 30.0


def to_gray(rgb: np.ndarray, weights: tuple[float, float, float] = LUMA_WEIGHTS,
            chromaticity: bool = False) -> np.ndarray:
    """``(H, W, 3)`` RGB (uint8, or float in 0..255) -> ``(H, W)`` float32 ``rgb @ weights``.

    With weights that sum to 1 (as :data:`LUMA_WEIGHTS`) the result stays in 0..255.
    ``chromaticity``: ``255 (rgb @ weights) / (R + G + B + CHROMATICITY_OFFSET)`` instead, also
    in 0..255: the share of the weighted channel in the brightness, which a shadow or an
    exposure change (all channels scaled alike) leaves as it is.
    """
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f'expected an (H, W, 3) RGB image, got shape {rgb.shape}')
    rgb = rgb.astype(np.float32, copy=False)
    kernel = np.asarray(weights, np.float32).reshape(1, 3)
    gray = cv2.transform(rgb, kernel)
    if not chromaticity:
        return gray
    total = cv2.transform(rgb, np.ones((1, 3), np.float32))
    return np.float32(255.0) * gray / (total + np.float32(CHROMATICITY_OFFSET))


#: Refuse images larger than this many pixels (a garbage header must not allocate gigabytes).
MAX_PIXELS = 50_000_000


def check_image_layout(msg: Any) -> None:
    """Check a ``sensor_msgs/Image``'s encoding, size, ``step`` and data length without
    touching its pixels (cheap: the node checks every image on arrival). Raises
    :class:`ImageDecodeError` naming the field; :func:`decode_image` checks the same."""
    encoding = str(msg.encoding)
    if encoding not in _ENCODINGS:
        raise ImageDecodeError(f'unsupported encoding {encoding!r}; supported: '
                               f'{", ".join(sorted(_ENCODINGS))}')
    channels, kind, _ = _ENCODINGS[encoding]
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    if height <= 0 or width <= 0:
        raise ImageDecodeError(f'empty image: width={width}, height={height}')
    if height * width > MAX_PIXELS:
        raise ImageDecodeError(f'image of {width}x{height} px exceeds {MAX_PIXELS} pixels')
    row_bytes = width * channels * (2 if kind == 'u2' else 1)
    if step < row_bytes:
        raise ImageDecodeError(f'step {step} is smaller than width*bytes_per_pixel = {row_bytes}'
                               f' for {encoding}')
    if channels == 2 and width % 2:
        raise ImageDecodeError(f'{encoding} needs an even width, got width={width}')
    try:
        size = len(msg.data)
    except TypeError:
        raise ImageDecodeError(f'data is not a byte sequence ({type(msg.data).__name__})') \
            from None
    if size < step * (height - 1) + row_bytes:
        raise ImageDecodeError(f'data has {size} bytes, expected step*height = '
                               f'{step * height} ({width}x{height} {encoding})')


def decode_image(msg: Any) -> np.ndarray:
    """Decode a ``sensor_msgs/Image`` into an ``(H, W, 3)`` uint8 RGB array (a new array).

    16-bit encodings are scaled to 8 bits. Raises :class:`ImageDecodeError`.
    """
    check_image_layout(msg)
    encoding = str(msg.encoding)
    channels, kind, conversion = _ENCODINGS[encoding]
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    itemsize = 2 if kind == 'u2' else 1
    row_bytes = width * channels * itemsize
    data = msg.data
    buffer = np.frombuffer(data if isinstance(data, (bytes, bytearray, memoryview))
                           else np.asarray(data, dtype=np.uint8), dtype=np.uint8)
    # The last row needs only row_bytes (some drivers omit the final padding).
    needed = step * (height - 1) + row_bytes
    if buffer.size < needed:
        raise ImageDecodeError(f'data has {buffer.size} bytes, expected step*height = '
                               f'{step * height} ({width}x{height} {encoding})')
    # A strided view of the rows' pixel bytes: no padding copied, whatever ``step`` says (a
    # hostile header with a huge step and one row must not allocate step * height bytes).
    rows = np.lib.stride_tricks.as_strided(buffer, shape=(height, row_bytes), strides=(step, 1),
                                           writeable=False)
    big_endian_data = bool(msg.is_bigendian)
    dtype = np.dtype(('>' if big_endian_data else '<') + kind) if kind == 'u2' else np.uint8
    pixels = np.ascontiguousarray(rows).view(dtype).reshape(height, width, channels)
    if kind == 'u2':
        pixels = (pixels.astype(np.uint16) >> 8).astype(np.uint8)
    if conversion is None:
        return np.ascontiguousarray(pixels)
    src = pixels[:, :, 0] if channels == 1 else pixels
    try:
        return cv2.cvtColor(np.ascontiguousarray(src), conversion)
    except cv2.error as exc:  # a size the conversion cannot take: never let cv2.error out
        raise ImageDecodeError(f'{encoding} image of {width}x{height} px cannot be converted '
                               f'to RGB ({str(exc).strip().splitlines()[-1]})') from None


def _compressed_size(data: bytes, fmt: str) -> tuple[int, int]:
    """(width, height) from the header of a compressed image, without decoding its pixels."""
    from PIL import Image
    try:
        with Image.open(io.BytesIO(data)) as probe:  # reads the header only
            return int(probe.size[0]), int(probe.size[1])
    except Image.DecompressionBombError:
        raise ImageDecodeError(f'compressed image (format {fmt!r}): header says more than '
                               f'{MAX_PIXELS} pixels') from None
    except Exception as exc:  # UnidentifiedImageError, struct errors, ...
        raise ImageDecodeError(f'compressed image (format {fmt!r}, {len(data)} bytes) could not '
                               f'be decoded: no readable header, corrupt or unsupported codec '
                               f'({type(exc).__name__})') from None


def decode_compressed(msg: Any) -> np.ndarray:
    """Decode a ``sensor_msgs/CompressedImage`` (JPEG/PNG/...) into ``(H, W, 3)`` uint8 RGB."""
    raw = bytes(msg.data)
    if not raw:
        raise ImageDecodeError(f'compressed image (format {msg.format!r}) has no data')
    # Check the size in the header first: a corrupt header must not make imdecode allocate
    # gigabytes before the size check below.
    width, height = _compressed_size(raw, str(msg.format))
    if width <= 0 or height <= 0 or width * height > MAX_PIXELS:
        raise ImageDecodeError(f'compressed image header says {width}x{height} px; expected '
                               f'1..{MAX_PIXELS} pixels')
    data = np.frombuffer(raw, dtype=np.uint8)
    try:
        decoded = cv2.imdecode(data, cv2.IMREAD_COLOR)
    except cv2.error:
        decoded = None
    if decoded is None:
        raise ImageDecodeError(f'compressed image (format {msg.format!r}, {data.size} bytes) '
                               'could not be decoded: corrupt or unsupported codec')
    if decoded.shape[0] * decoded.shape[1] > MAX_PIXELS:
        raise ImageDecodeError(f'decoded image {decoded.shape[1]}x{decoded.shape[0]} px exceeds '
                               f'{MAX_PIXELS} pixels')
    # compressed_image_transport's format says e.g. "rgb8; jpeg compressed bgr8": imdecode
    # always returns BGR, whatever the original pixel format was.
    return cv2.cvtColor(decoded, cv2.COLOR_BGR2RGB)


def image_fields(rgb: np.ndarray) -> dict[str, Any]:
    """Fields of an ``rgb8`` ``sensor_msgs/Image`` for an ``(H, W, 3)`` uint8 RGB array."""
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f'expected (H, W, 3) uint8, got {rgb.dtype} {rgb.shape}')
    return {'height': int(rgb.shape[0]), 'width': int(rgb.shape[1]), 'encoding': 'rgb8',
            'is_bigendian': 0, 'step': int(rgb.shape[1] * 3),
            'data': np.ascontiguousarray(rgb).reshape(-1)}


def jpeg_bytes(rgb: np.ndarray, quality: int = 90) -> bytes:
    """Encode ``(H, W, 3)`` uint8 RGB as JPEG bytes (for ``CompressedImage``, format 'jpeg')."""
    ok, buf = cv2.imencode('.jpg', cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError('JPEG encoding failed')
    return buf.tobytes()


def decode_any(msg: Any) -> np.ndarray:
    """Decode an ``Image`` or a ``CompressedImage`` (told apart by its ``format`` field)."""
    return decode_compressed(msg) if hasattr(msg, 'format') else decode_image(msg)
