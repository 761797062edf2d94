"""Bad input, tried systematically: every garbage value ends in a clear error or a counted drop.

ROS-free (the node's handling of the same errors over DDS is in ``test_faults.py``). Property
based where the input space is large (image headers, stamps, parameter values).
"""

from __future__ import annotations

import ast
import math
from pathlib import Path
import struct
from types import SimpleNamespace
from typing import Any
import zlib

import cv2
from hypothesis import given, HealthCheck, settings, strategies as st
import numpy as np
import pytest

from bevrender_ros import images as images_mod
from bevrender_ros.frames import FrameAssembler
from bevrender_ros.geometry import BevGeometry, SE2
from bevrender_ros.images import (decode_any, decode_compressed, decode_image, ImageDecodeError,
                                  jpeg_bytes, MAX_PIXELS)
from bevrender_ros.ipm import IpmRenderer
from bevrender_ros.localizer import Localizer
from bevrender_ros.map_loading import load_map
from bevrender_ros.map_writers import save_geotiff, save_image_yaml
from bevrender_ros.maps import GeoMap, MapError
from bevrender_ros.messages import MessageError, pose_to_se2
from bevrender_ros.params import ConfigError, PARAMS, settings_from_values
from bevrender_ros.sync import ApproximateSync, PoseBuffer

MS = 1_000_000
ENCODINGS = sorted(images_mod._ENCODINGS) + ['', 'rgb', 'RGB8', '32FC1', 'jpeg', 'bgr8 ']
FAST = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def image_msg(**fields: Any) -> SimpleNamespace:
    base = {'height': 4, 'width': 6, 'encoding': 'rgb8', 'is_bigendian': 0, 'step': 18,
            'data': bytes(72)}
    base.update(fields)
    return SimpleNamespace(**base)


def check_decoded_or_error(msg: Any) -> None:
    """The decoder's contract: (H, W, 3) uint8 of the message's size, or ImageDecodeError."""
    try:
        out = decode_any(msg)
    except ImageDecodeError as exc:
        assert str(exc)
        return
    assert isinstance(out, np.ndarray) and out.dtype == np.uint8 and out.ndim == 3
    assert out.shape[2] == 3 and out.shape[0] * out.shape[1] <= MAX_PIXELS
    if not hasattr(msg, 'format'):
        assert out.shape[:2] == (msg.height, msg.width)


# --- sensor_msgs/Image ---------------------------------------------------------------------------
@FAST
@given(encoding=st.sampled_from(ENCODINGS), height=st.integers(-3, 40),
       width=st.integers(-3, 40), step_delta=st.integers(-9, 9),
       bigendian=st.integers(0, 255), length_delta=st.integers(-50, 50), seed=st.integers(0, 99))
def test_random_image_headers_decode_or_raise_image_decode_error(
        encoding: str, height: int, width: int, step_delta: int, bigendian: int,
        length_delta: int, seed: int) -> None:
    channels, kind, _ = images_mod._ENCODINGS.get(encoding, (3, 'u1', None))
    step = max(width, 0) * channels * (2 if kind == 'u2' else 1) + step_delta
    size = max(0, max(step, 0) * max(height, 0) + length_delta)
    data = np.random.default_rng(seed).integers(0, 256, size, dtype=np.uint8).tobytes()
    check_decoded_or_error(image_msg(encoding=encoding, height=height, width=width, step=step,
                                     is_bigendian=bigendian, data=data))


@FAST
@given(height=st.integers(0, 2**31), width=st.integers(0, 2**31), step=st.integers(-2**40, 2**40))
def test_huge_headers_are_refused_without_allocating(height: int, width: int, step: int) -> None:
    # A garbage header with a few bytes of data: never an allocation of height*step bytes.
    msg = image_msg(height=height, width=width, step=step, data=bytes(64))
    check_decoded_or_error(msg)
    if height * width > MAX_PIXELS:
        with pytest.raises(ImageDecodeError, match='exceeds'):
            decode_image(msg)


@pytest.mark.parametrize('step', [28_991_029_247, 2**40])
def test_one_row_with_a_huge_step_decodes_without_allocating_the_padding(step: int) -> None:
    # Found by Hypothesis above: height 1, width 1 and a step of 27 GiB; the decoder once padded
    # the buffer to step * height bytes (MemoryError, or the OOM killer).
    msg = image_msg(height=1, width=1, step=step, data=bytes([10, 20, 30]))
    assert decode_image(msg).tolist() == [[[10, 20, 30]]]


def test_huge_image_is_refused_before_the_data_is_touched() -> None:
    class Untouchable:
        def __getattr__(self, name: str) -> Any:
            raise AssertionError('data read for a refused image')
    msg = image_msg(height=100_000, width=100_000, step=300_000, data=Untouchable())
    with pytest.raises(ImageDecodeError, match=f'exceeds {MAX_PIXELS} pixels'):
        decode_image(msg)


@pytest.mark.parametrize('fields, message', [
    ({'height': 0}, 'empty image'), ({'width': 0}, 'empty image'),
    ({'encoding': 'yuv422', 'width': 5, 'step': 10, 'data': bytes(40)}, 'even width'),
    ({'step': 17}, 'step 17 is smaller'),
    ({'data': bytes(71 - 18)}, 'data has 53 bytes'),
    ({'data': b''}, 'data has 0 bytes'),
    ({'encoding': '32FC1'}, 'unsupported encoding'),
])
def test_each_bad_field_is_named(fields: dict[str, Any], message: str) -> None:
    with pytest.raises(ImageDecodeError, match=message):
        decode_image(image_msg(**fields))


def test_odd_width_yuv_is_an_error_not_a_cv2_error() -> None:
    for encoding in ('yuv422', 'uyvy', 'yuyv'):
        with pytest.raises(ImageDecodeError):
            decode_image(image_msg(encoding=encoding, width=3, step=6, data=bytes(24)))


def test_missing_final_row_padding_is_accepted_but_a_short_last_row_is_not() -> None:
    rgb = np.arange(4 * 6 * 3, dtype=np.uint8).reshape(4, 6, 3)
    padded = np.concatenate([rgb.reshape(4, 18), np.zeros((4, 2), np.uint8)], 1).reshape(-1)
    out = decode_image(image_msg(step=20, data=padded[:-2].tobytes()))
    np.testing.assert_array_equal(out, rgb)
    with pytest.raises(ImageDecodeError):
        decode_image(image_msg(step=20, data=padded[:-3].tobytes()))


# --- sensor_msgs/CompressedImage -----------------------------------------------------------------
@FAST
@given(data=st.binary(max_size=600), fmt=st.sampled_from(['jpeg', 'png', 'rgb8; jpeg', '']))
def test_random_compressed_bytes_decode_or_raise(data: bytes, fmt: str) -> None:
    check_decoded_or_error(SimpleNamespace(format=fmt, data=data))


RGB = np.random.default_rng(1).integers(0, 256, (24, 32, 3), dtype=np.uint8)
JPEG = jpeg_bytes(RGB, 90)
_, PNG_BUF = cv2.imencode('.png', RGB)
PNG = PNG_BUF.tobytes()


@FAST
@given(which=st.sampled_from(['jpeg', 'png']), cut=st.floats(0.0, 1.0),
       flips=st.lists(st.tuples(st.integers(0, 10**6), st.integers(1, 255)), max_size=8))
def test_truncated_and_bit_flipped_compressed_images(which: str, cut: float,
                                                     flips: list[tuple[int, int]]) -> None:
    raw = bytearray(JPEG if which == 'jpeg' else PNG)
    for pos, mask in flips:
        raw[pos % len(raw)] ^= mask
    check_decoded_or_error(SimpleNamespace(format=which, data=bytes(raw[:int(len(raw) * cut)])))


def _png_claiming(width: int, height: int) -> bytes:
    """A real PNG whose IHDR is rewritten to claim another size (valid CRC)."""
    raw = bytearray(PNG)
    ihdr = raw[12:29]                        # b'IHDR' + 13 bytes of header
    ihdr[4:12] = struct.pack('>II', width, height)
    raw[12:29] = ihdr
    raw[29:33] = struct.pack('>I', zlib.crc32(bytes(ihdr)) & 0xFFFFFFFF)
    return bytes(raw)


def test_compressed_image_with_a_huge_header_is_refused_before_decoding(
        monkeypatch: pytest.MonkeyPatch) -> None:
    def no_decode(*_a: Any) -> None:
        raise AssertionError('imdecode called for an image the header says is too large')
    monkeypatch.setattr(images_mod.cv2, 'imdecode', no_decode)
    for side in (8_000, 20_000, 60_000):     # 64 M px (over MAX_PIXELS), 400 M px, 3.6 G px
        with pytest.raises(ImageDecodeError, match=f'header says .*{MAX_PIXELS} pixels'):
            decode_compressed(SimpleNamespace(format='png', data=_png_claiming(side, side)))


def test_compressed_image_with_a_lying_small_header_is_an_error() -> None:
    # Header says 32x24 -> 64x64; the data does not fit: an error or an image, never a crash.
    check_decoded_or_error(SimpleNamespace(format='png', data=_png_claiming(64, 64)))


# --- cameras of different sizes: the renderer names the camera, the node counts the frame -------
def test_mismatched_camera_sizes_raise_value_error_naming_the_camera(
        small_map: GeoMap, rig: list[Any]) -> None:
    localizer = Localizer(small_map, IpmRenderer(BevGeometry(), rig))
    localizer.set_pose(SE2(200.0, 250.0, 0.0), SE2(), np.diag([9.0, 9.0, 0.0025]))
    good = np.zeros((rig[0].height, rig[0].width, 3), np.uint8)
    bad = np.zeros((rig[1].height + 10, rig[1].width, 3), np.uint8)
    with pytest.raises(ValueError, match=f'camera {rig[1].name}'):
        localizer.process_images([good, bad, good], 0, SE2())
    # Too few images, too.
    with pytest.raises(ValueError, match='expected 3 images'):
        localizer.process_images([good, good], 0, SE2())


def test_a_prior_outside_the_map_gives_no_fix(small_map: GeoMap, rig: list[Any]) -> None:
    from test.conftest import textured_image
    x0, y0, x1, y1 = small_map.bounds_map
    images = [np.ascontiguousarray(textured_image(c.width, seed)[:c.height])
              for seed, c in enumerate(rig)]
    for outside_m in (20.0, 500.0):
        localizer = Localizer(small_map, IpmRenderer(BevGeometry(), rig))
        localizer.set_pose(SE2(x1 + outside_m, y1 + outside_m, 0.0), SE2(),
                           np.diag([9.0, 9.0, 0.0025]))
        result = localizer.process_images(images, 0, SE2())
        assert result.fix is None and result.fix_covariance is None
        assert result.match is not None and 'outside_map' in result.match.reason


def test_cameras_that_never_synchronise_give_no_frames_and_count_every_image() -> None:
    asm = FrameAssembler(3, slop_ns=20 * MS)
    for k in range(50):
        asm.add_odom(k * 100 * MS, SE2())
        for cam in range(3):            # the cameras are 40 ms apart: never within the slop
            assert asm.add_image(cam, k * 100 * MS + cam * 40 * MS, k) == []
    s = asm.sync.stats
    assert s.matched_sets == 0 and asm.stats.frames == 0
    assert s.received == 150 == s.dropped_unmatched + asm.sync.queued
    assert asm.sync.queued <= 3 * asm.sync.queue_size


def test_node_catches_what_localizer_process_raises() -> None:
    """``Localizer.process`` raises ImageDecodeError (decode) or ValueError (renderer, matcher):
    the node's worker counts both (dropped_decode, dropped_error), and anything else too."""
    assert issubclass(ImageDecodeError, ValueError) and issubclass(MapError, ValueError)
    tree = ast.parse((Path(__file__).parents[1] / 'bevrender_ros' / 'node.py').read_text())
    process = next(n for n in ast.walk(tree)
                   if isinstance(n, ast.FunctionDef) and n.name == '_process')
    caught: list[str] = []
    for handler in (n for n in ast.walk(process) if isinstance(n, ast.ExceptHandler)):
        types = handler.type.elts if isinstance(handler.type, ast.Tuple) else [handler.type]
        caught += [t.id for t in types if isinstance(t, ast.Name)]
    assert caught[0] == 'ImageDecodeError' and 'ValueError' in caught and 'Exception' in caught


# --- odometry / poses ----------------------------------------------------------------------------
def pose(x: float = 0.0, y: float = 0.0, z: float = 0.0,
         q: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)) -> SimpleNamespace:
    return SimpleNamespace(position=SimpleNamespace(x=x, y=y, z=z),
                           orientation=SimpleNamespace(x=q[0], y=q[1], z=q[2], w=q[3]))


ANY_FLOAT = st.floats(allow_nan=True, allow_infinity=True)


@FAST
@given(values=st.lists(ANY_FLOAT, min_size=7, max_size=7))
def test_pose_to_se2_returns_a_finite_pose_or_raises_message_error(values: list[float]) -> None:
    msg = pose(*values[:3], q=tuple(values[3:]))  # type: ignore[arg-type]
    try:
        out = pose_to_se2(msg, 'vio/odom')
    except MessageError as exc:
        assert 'vio/odom' in str(exc)
        return
    assert all(math.isfinite(v) for v in out.as_tuple())
    norm = math.sqrt(sum(v * v for v in values[3:]))
    assert abs(norm - 1.0) <= 0.1


@pytest.mark.parametrize('msg, message', [
    (pose(x=math.nan), 'non-finite'), (pose(y=math.inf), 'non-finite'),
    (pose(z=-math.inf), 'non-finite'), (pose(q=(0.0, 0.0, 0.0, math.nan)), 'non-finite'),
    (pose(q=(0.0, 0.0, 0.0, 0.0)), 'norm 0.000'), (pose(q=(0.0, 0.0, 1.0, 1.0)), 'norm 1.414'),
])
def test_bad_odometry_values_are_message_errors(msg: Any, message: str) -> None:
    with pytest.raises(MessageError, match=message):
        pose_to_se2(msg)


STAMPS = st.one_of(st.integers(0, 2000 * MS), st.just(10**18), st.integers(-10**12, 10**19))


@FAST
@given(events=st.lists(st.tuples(st.integers(0, 2), STAMPS), max_size=80),
       slop=st.integers(0, 50 * MS), queue=st.integers(1, 6), resets=st.sets(st.integers(0, 80)))
def test_sync_accounts_for_every_message(events: list[tuple[int, int]], slop: int, queue: int,
                                         resets: set[int]) -> None:
    """Out of order, duplicate, far-future stamps: received = matched * n + dropped + queued."""
    sync: ApproximateSync[int] = ApproximateSync(3, slop, queue)
    for i, (cam, stamp) in enumerate(events):
        if i in resets:
            sync.reset()
        out = sync.add(cam, stamp, i)
        if out is not None:
            set_stamp, items = out
            assert len(items) == 3
            assert set_stamp == max(events[j][1] for j in items)
            assert max(events[j][1] for j in items) - min(events[j][1] for j in items) <= slop
        queued = sum(len(q) for q in sync._queues)
        assert all(len(q) <= queue for q in sync._queues)
        s = sync.stats
        assert s.received == s.matched_sets * 3 + s.dropped_unmatched + queued


@FAST
@given(events=st.lists(st.tuples(st.sampled_from(['cam', 'odom']), STAMPS), max_size=120),
       max_pending=st.integers(1, 4))
def test_frame_assembler_accounts_for_every_synchronised_set(
        events: list[tuple[str, int]], max_pending: int) -> None:
    """Odometry and camera stamps in any order, including far-future ones: every synchronised
    set becomes a frame or is counted in dropped_no_odom (or still waits, bounded)."""
    asm = FrameAssembler(3, 20 * MS, max_pending=max_pending)
    frames = []
    for kind, stamp in events:
        if kind == 'odom':
            frames += asm.add_odom(stamp, SE2(stamp * 1e-9, 0.0, 0.0))
        else:
            for cam in range(3):
                frames += asm.add_image(cam, stamp + cam * MS, stamp)
        pending = len(asm._pending)
        assert pending <= max_pending
        assert asm.sync.stats.matched_sets == (asm.stats.frames + asm.stats.dropped_no_odom
                                               + pending)
        assert len(asm.odom) <= 10_000
    for frame in frames:
        # Released only between two VIO poses (or on one): never extrapolated.
        assert asm.odom.max_extrapolation_ns == 0
        assert math.isfinite(frame.odom_pose.x)


def test_a_far_future_stamp_does_not_poison_the_pose_buffer_lookup() -> None:
    buf = PoseBuffer()
    buf.add(0, SE2())
    buf.add(50 * MS, SE2(1.0, 0.0, 0.0))
    assert buf.add(10**18, SE2(5.0, 0.0, 0.0))      # accepted: it is newer...
    assert buf.lookup(10**17) is None               # ...but never interpolated across the gap
    assert not buf.add(100 * MS, SE2())             # older poses are then rejected (counted by
    assert buf.lookup(25 * MS) is None              # the assembler; the node resets on the jump)


# --- parameters ----------------------------------------------------------------------------------
WRONG_VALUES = st.one_of(
    st.none(), st.booleans(), st.integers(-2**63, 2**63 - 1), ANY_FLOAT, st.text(max_size=8),
    st.lists(st.one_of(st.integers(-2**63, 2**63 - 1), ANY_FLOAT, st.text(max_size=3)),
             max_size=4), st.binary(max_size=4))
REQUIRED = {'map_path': 'map.tif', 'cameras_file': 'cameras.yaml'}


@FAST
@given(name=st.sampled_from([p.name for p in PARAMS]), value=WRONG_VALUES)
def test_any_parameter_value_is_accepted_or_named_in_a_config_error(name: str,
                                                                    value: Any) -> None:
    try:
        settings = settings_from_values({**REQUIRED, name: value})
    except ConfigError as exc:
        assert name in str(exc) or 'model_path' in str(exc), str(exc)
        return
    got = settings[name]
    default = next(p.default for p in PARAMS if p.name == name)
    assert type(got) is type(default) or (isinstance(default, float) and type(got) is float)


@pytest.mark.parametrize('name, value, message', [
    ('search_m', 'far', 'expected a number'), ('search_m', 5.0, 'must be >= 10'),
    ('sync_queue_size', 2.5, 'expected an integer'), ('sync_queue_size', True, 'integer'),
    ('vio_timeout_s', math.nan, 'finite'), ('initial_pose', [1.0, 2.0], '3 finite numbers'),
    ('initial_pose_sigma', [1.0, 0.0, 1.0], 'must be > 0'), ('renderer', 'nerf', 'one of'),
    ('set_initial_pose', 'yes', 'expected a bool'), ('map_max_pixels', 0, '>= 1'),
])
def test_wrong_parameters_name_the_parameter(name: str, value: Any, message: str) -> None:
    with pytest.raises(ConfigError, match=message) as info:
        settings_from_values({**REQUIRED, name: value})
    assert name in str(info.value)


def test_unknown_and_missing_parameters() -> None:
    with pytest.raises(ConfigError, match='search_meters'):
        settings_from_values({**REQUIRED, 'search_meters': 100.0})
    with pytest.raises(ConfigError, match='map_path is required'):
        settings_from_values({'cameras_file': 'c.yaml'})


# --- map files -----------------------------------------------------------------------------------
@pytest.fixture(scope='module')
def map_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp('maps')
    img = np.random.default_rng(2).integers(0, 256, (120, 100, 3), dtype=np.uint8)
    geo = GeoMap.create(img, 0.5, (500000.0, 4000000.0), 'EPSG:32617')
    save_geotiff(out / 'map.tif', geo)
    save_image_yaml(out / 'map.yaml', geo)
    return {'tif': out / 'map.tif', 'yaml': out / 'map.yaml', 'png': out / 'map.png'}


@FAST
@given(cut=st.floats(0.0, 0.999), flips=st.lists(
    st.tuples(st.integers(0, 10**6), st.integers(1, 255)), max_size=6))
def test_corrupt_or_truncated_geotiff_is_a_map_error(map_files: dict[str, Path], tmp_path_factory:
                                                     pytest.TempPathFactory, cut: float,
                                                     flips: list[tuple[int, int]]) -> None:
    raw = bytearray(map_files['tif'].read_bytes())
    for pos, mask in flips:
        raw[pos % len(raw)] ^= mask
    bad = tmp_path_factory.mktemp('bad') / 'map.tif'
    bad.write_bytes(bytes(raw[:int(len(raw) * cut)]) if cut else bytes(raw))
    try:
        geo = load_map(bad)
    except MapError as exc:
        assert str(bad) in str(exc)
        return
    assert geo.image.dtype == np.uint8 and geo.image.ndim == 3   # flips that changed pixels only


@pytest.mark.parametrize('cut', [0, 10, 60, 200, -40])
def test_truncated_png_of_a_yaml_map_is_a_map_error(map_files: dict[str, Path], tmp_path: Path,
                                                    cut: int) -> None:
    (tmp_path / 'map.yaml').write_text(map_files['yaml'].read_text())
    png = map_files['png'].read_bytes()
    (tmp_path / 'map.png').write_bytes(png[:cut] if cut >= 0 else png[:cut])
    with pytest.raises(MapError):
        load_map(tmp_path / 'map.yaml')


@pytest.mark.parametrize('text, message', [
    ('image: map.png\nresolution: 0.5\n', 'missing keys'),
    ('[1, 2', 'invalid YAML'), ('just a string', 'expected a mapping'),
    ('image: map.png\nresolution: -1\ncorner_utm: [0, 0]\ncrs: EPSG:32617\n', 'resolution'),
    ('image: map.png\nresolution: x\ncorner_utm: [0, 0]\ncrs: EPSG:32617\n', 'bad resolution'),
    ('image: map.png\nresolution: 0.5\ncorner_utm: [0]\ncrs: EPSG:32617\n', 'corner_utm'),
    ('image: map.png\nresolution: 0.5\ncorner_utm: [0, 0]\ncrs: EPSG:4326\n', 'not projected'),
    ('image: map.png\nresolution: 0.5\ncorner_utm: [0, 0]\ncrs: EPSG:999999\n', 'unknown CRS'),
    ('image: none.png\nresolution: 0.5\ncorner_utm: [0, 0]\ncrs: EPSG:32617\n', 'does not exist'),
])
def test_bad_yaml_sidecars_are_map_errors(map_files: dict[str, Path], tmp_path: Path, text: str,
                                          message: str) -> None:
    (tmp_path / 'map.png').write_bytes(map_files['png'].read_bytes())
    (tmp_path / 'map.yaml').write_text(text)
    with pytest.raises(MapError, match=message):
        load_map(tmp_path / 'map.yaml')


def test_garbage_and_unsupported_map_files(tmp_path: Path) -> None:
    (tmp_path / 'map.tif').write_bytes(b'II*\x00' + bytes(100))
    with pytest.raises(MapError, match='not a readable TIFF'):
        load_map(tmp_path / 'map.tif')
    (tmp_path / 'plain.tif').write_bytes(b'')
    with pytest.raises(MapError):
        load_map(tmp_path / 'plain.tif')
    (tmp_path / 'map.jp2').write_bytes(b'x')
    with pytest.raises(MapError, match='unsupported map format'):
        load_map(tmp_path / 'map.jp2')
    with pytest.raises(MapError, match='does not exist'):
        load_map(tmp_path / 'none.tif')


def test_geotiff_without_georeference_or_with_a_rotated_one(tmp_path: Path) -> None:
    import tifffile
    img = np.zeros((10, 10, 3), np.uint8)
    tifffile.imwrite(tmp_path / 'plain.tif', img, photometric='rgb')
    with pytest.raises(MapError, match='GeoKeyDirectory|georeference'):
        load_map(tmp_path / 'plain.tif')
    geokeys = (1, 1, 0, 2, 1024, 0, 1, 1, 3072, 0, 1, 32617)
    rotated = (0.5, 0.1, 0, 500000, 0.1, -0.5, 0, 4000000, 0, 0, 0, 0, 0, 0, 0, 1)
    tifffile.imwrite(tmp_path / 'rot.tif', img, photometric='rgb', extratags=[
        (34264, 'd', 16, rotated, True), (34735, 'H', len(geokeys), geokeys, True)])
    with pytest.raises(MapError, match='rotated or sheared'):
        load_map(tmp_path / 'rot.tif')
    broken_keys = (1, 1, 0, 9, 1024, 0, 1, 1)            # says 9 keys, holds 1
    tifffile.imwrite(tmp_path / 'keys.tif', img, photometric='rgb', extratags=[
        (33550, 'd', 3, (0.5, 0.5, 0.0), True), (33922, 'd', 6, (0, 0, 0, 5e5, 4e6, 0), True),
        (34735, 'H', len(broken_keys), broken_keys, True)])
    with pytest.raises(MapError):
        load_map(tmp_path / 'keys.tif')
    short_scale = (0.5,)
    tifffile.imwrite(tmp_path / 'scale.tif', img, photometric='rgb', extratags=[
        (33550, 'd', 1, short_scale, True), (33922, 'd', 6, (0, 0, 0, 5e5, 4e6, 0), True),
        (34735, 'H', len(geokeys), geokeys, True)])
    with pytest.raises(MapError):
        load_map(tmp_path / 'scale.tif')


# --- model files ---------------------------------------------------------------------------------
@pytest.fixture(scope='module')
def exported_model(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Any, Any]:
    torch = pytest.importorskip('torch')
    from bevrender_ros.model import BevRenderNet, export_torchscript
    from bevrender_ros.model.rig import trinocular_rig
    from test.model.modeltest_utils import small_config, SMALL_GEOMETRY
    torch.manual_seed(0)
    rig = trinocular_rig()
    path = tmp_path_factory.mktemp('model') / 'model.ts'
    export_torchscript(BevRenderNet(SMALL_GEOMETRY, rig, small_config('global')), path)
    return path, SMALL_GEOMETRY, rig


def test_model_files_missing_truncated_foreign_or_of_another_geometry(
        exported_model: tuple[Path, Any, Any], tmp_path: Path) -> None:
    from dataclasses import replace
    import torch
    from bevrender_ros.model.export import load_exported, ModelLoadError
    from bevrender_ros.model.renderer import ModelRenderer
    path, geometry, rig = exported_model
    load_exported(path, geometry, rig)                                 # the good one loads
    with pytest.raises(ModelLoadError, match='does not exist'):
        ModelRenderer.load(tmp_path / 'missing.ts', rig)
    raw = path.read_bytes()
    for cut in (0, 100, len(raw) // 2, len(raw) - 30):
        (tmp_path / 'cut.ts').write_bytes(raw[:cut])
        with pytest.raises(ModelLoadError):
            ModelRenderer.load(tmp_path / 'cut.ts', rig)
    (tmp_path / 'text.ts').write_text('not a model\n')
    with pytest.raises(ModelLoadError, match='not a zip'):
        load_exported(tmp_path / 'text.ts')
    torch.save({'model': {'w': torch.zeros(2)}}, tmp_path / 'ckpt.pt')
    with pytest.raises(ModelLoadError, match='not a loadable TorchScript'):
        load_exported(tmp_path / 'ckpt.pt')
    bare = torch.jit.script(torch.nn.Linear(2, 2))
    bare.save(str(tmp_path / 'bare.ts'))
    with pytest.raises(ModelLoadError, match='no metadata.json'):
        load_exported(tmp_path / 'bare.ts')
    with pytest.raises(ModelLoadError, match='geometry'):
        ModelRenderer.load(path, rig, expected_geometry=replace(geometry, cell_size_m=1.0))
    with pytest.raises(ModelLoadError, match='camera'):
        ModelRenderer.load(path, [replace(rig[0], width=800)] + rig[1:])
