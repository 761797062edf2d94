"""Maps: georeferencing, THE crop function, file formats and their errors."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import tifffile

from bevrender_ros.geometry import SE2
from bevrender_ros.maps import (crop_heading_up, GeoMap, load_map, MapError, save_geotiff,
                                save_image_yaml)


def blob_map() -> GeoMap:
    img = np.zeros((400, 300, 3), np.uint8)
    img[100:104, 200:204] = 255  # a 2 x 2 m white square, centre at pixel (201.5, 101.5)
    return GeoMap.create(img, 0.5, (500000.0, 4000000.0), 'EPSG:32617')


def blob_centre(crop: np.ndarray) -> np.ndarray:
    return np.argwhere(crop[..., 0] > 128).mean(axis=0)[::-1]  # (u, v)


def test_pixel_map_transforms_round_trip_and_origin_is_south_west() -> None:
    m = blob_map()
    assert m.bounds_map == (0.0, 0.0, 150.0, 200.0)
    np.testing.assert_allclose(m.pixel_to_map(np.array([0.0, 399.0])), [0.25, 0.25])
    uv = np.array([[12.3, 45.6], [299.0, 0.0]])
    np.testing.assert_allclose(m.map_to_pixel(m.pixel_to_map(uv)), uv)
    np.testing.assert_allclose(m.map_to_utm(np.array([1.0, 2.0])), [500001.0, 3999802.0])


@pytest.mark.parametrize('yaw_deg, expected_uv', [
    (90.0, (10.0, 20.0)),    # heading north: the blob 5 m west is on the left
    (-90.0, (30.0, 20.0)),   # heading south: west is on the right
    (0.0, (20.0, 30.0)),     # heading east: west is behind (below the centre)
    (180.0, (20.0, 10.0)),   # heading west: ahead (above the centre)
])
def test_crop_is_heading_up_around_the_pose(yaw_deg: float, expected_uv: tuple[float, float]
                                            ) -> None:
    m = blob_map()
    blob = m.pixel_to_map(np.array([201.5, 101.5]))
    pose = SE2(blob[0] + 5.0, blob[1], math.radians(yaw_deg))
    crop, valid = crop_heading_up(m, pose, 41, 0.5)
    assert valid.all()
    np.testing.assert_allclose(blob_centre(crop), expected_uv, atol=0.05)


def test_crop_resamples_to_another_resolution_and_offset() -> None:
    m = blob_map()
    blob = m.pixel_to_map(np.array([201.5, 101.5]))
    crop, _ = crop_heading_up(m, SE2(blob[0], blob[1] - 4.0, math.pi / 2), 81, 0.25,
                              centre_offset_m=(4.0, 0.0))
    np.testing.assert_allclose(blob_centre(crop), (40.0, 40.0), atol=0.05)


def test_crop_marks_pixels_beyond_the_raster_invalid_and_black() -> None:
    m = blob_map()
    crop, valid = crop_heading_up(m, SE2(2.0, 100.0, 0.0), 41, 0.5)
    # Heading east at x = 2 m: the 8 m behind the vehicle (rows below ~24) are off the map.
    assert valid[:, 20].sum() == pytest.approx(25, abs=1)
    assert not valid[-1].any() and valid[0].all()
    assert (crop[~valid] == 0).all()


def test_crop_outside_the_map_names_the_problem() -> None:
    with pytest.raises(MapError, match='outside the map'):
        crop_heading_up(blob_map(), SE2(-10.0, 5.0, 0.0), 41, 0.5)


def test_crop_never_copies_the_raster(small_map: GeoMap) -> None:
    before = small_map.image.ctypes.data
    crop_heading_up(small_map, SE2(200.0, 250.0, 0.3), 100, 0.5)
    assert small_map.image.ctypes.data == before


def test_geotiff_and_png_yaml_round_trip(tmp_path: Path) -> None:
    m = blob_map()
    save_geotiff(tmp_path / 'm.tif', m)
    tif = load_map(tmp_path / 'm.tif')
    assert tif.corner_utm == m.corner_utm and tif.crs == 'EPSG:32617'
    assert tif.resolution == 0.5 and np.array_equal(tif.image, m.image)
    save_image_yaml(tmp_path / 'm.yaml', m)
    png = load_map(tmp_path / 'm.yaml')
    assert png.origin_utm == m.origin_utm and np.array_equal(png.image, m.image)
    moved = load_map(tmp_path / 'm.tif', origin_utm=(500010.0, 3999900.0))
    assert moved.bounds_map == (-10.0, -100.0, 140.0, 100.0)


def test_missing_and_unknown_files(tmp_path: Path) -> None:
    with pytest.raises(MapError, match='does not exist'):
        load_map(tmp_path / 'nope.tif')
    (tmp_path / 'map.bmp').write_bytes(b'BM')
    with pytest.raises(MapError, match='unsupported map format'):
        load_map(tmp_path / 'map.bmp')


def test_corrupt_and_truncated_geotiff(tmp_path: Path) -> None:
    (tmp_path / 'junk.tif').write_bytes(b'not a tiff at all')
    with pytest.raises(MapError, match='not a readable TIFF'):
        load_map(tmp_path / 'junk.tif')
    save_geotiff(tmp_path / 'm.tif', blob_map())
    data = (tmp_path / 'm.tif').read_bytes()
    (tmp_path / 'cut.tif').write_bytes(data[:len(data) // 3])
    with pytest.raises(MapError, match='cut.tif'):
        load_map(tmp_path / 'cut.tif')


def test_plain_tiff_without_georeference_is_refused(tmp_path: Path) -> None:
    tifffile.imwrite(tmp_path / 'plain.tif', np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(MapError, match='GeoKeyDirectory|georeference'):
        load_map(tmp_path / 'plain.tif')


def _geotiff(path: Path, keys: tuple[int, ...], transform: tuple[float, ...] | None = None
             ) -> None:
    extratags = [(34735, 'H', len(keys), keys, True)]
    if transform is None:
        extratags += [(33550, 'd', 3, (0.5, 0.5, 0.0), True),
                      (33922, 'd', 6, (0, 0, 0, 500000.0, 4000000.0, 0), True)]
    else:
        extratags.append((34264, 'd', 16, transform, True))
    tifffile.imwrite(path, np.zeros((10, 10, 3), np.uint8), photometric='rgb',
                     extratags=extratags)


def test_geographic_crs_is_refused(tmp_path: Path) -> None:
    _geotiff(tmp_path / 'geo.tif', (1, 1, 0, 2, 1024, 0, 1, 2, 2048, 0, 1, 4326))
    with pytest.raises(MapError, match='not projected'):
        load_map(tmp_path / 'geo.tif')


def test_rotated_geotransform_is_refused(tmp_path: Path) -> None:
    c, s = math.cos(0.1) * 0.5, math.sin(0.1) * 0.5
    _geotiff(tmp_path / 'rot.tif', (1, 1, 0, 2, 1024, 0, 1, 1, 3072, 0, 1, 32617),
             (c, -s, 0, 500000.0, -s, -c, 0, 4000000.0, 0, 0, 0, 0, 0, 0, 0, 1))
    with pytest.raises(MapError, match='rotated'):
        load_map(tmp_path / 'rot.tif')


def test_axis_aligned_transformation_tag_is_accepted(tmp_path: Path) -> None:
    _geotiff(tmp_path / 'ok.tif', (1, 1, 0, 2, 1024, 0, 1, 1, 3072, 0, 1, 32617),
             (0.5, 0, 0, 500000.0, 0, -0.5, 0, 4000000.0, 0, 0, 0, 0, 0, 0, 0, 1))
    assert load_map(tmp_path / 'ok.tif').corner_utm == (500000.0, 4000000.0)


def test_oversized_map_is_refused_before_decoding(tmp_path: Path) -> None:
    save_geotiff(tmp_path / 'm.tif', blob_map())
    with pytest.raises(MapError, match='exceeds the limit'):
        load_map(tmp_path / 'm.tif', max_pixels=1000)
    save_image_yaml(tmp_path / 'm.yaml', blob_map())
    with pytest.raises(MapError, match='exceeds the limit'):
        load_map(tmp_path / 'm.yaml', max_pixels=1000)


def test_yaml_map_errors_name_the_field(tmp_path: Path) -> None:
    (tmp_path / 'a.yaml').write_text('image: a.png\nresolution: 0.2\n')
    with pytest.raises(MapError, match=r"missing keys \['corner_utm', 'crs'\]"):
        load_map(tmp_path / 'a.yaml')
    (tmp_path / 'b.yaml').write_text('image: b.png\nresolution: 0.2\ncorner_utm: [0, 0]\n'
                                     'crs: EPSG:32617\n')
    with pytest.raises(MapError, match='does not exist'):
        load_map(tmp_path / 'b.yaml')
    (tmp_path / 'b.png').write_bytes(b'\x89PNG\r\n\x1a\n garbage')
    with pytest.raises(MapError, match='b.png'):
        load_map(tmp_path / 'b.yaml')
    save_image_yaml(tmp_path / 'c.yaml', blob_map(), 'c.png')
    text = (tmp_path / 'c.yaml').read_text().replace('EPSG:32617', 'EPSG:4326')
    (tmp_path / 'c.yaml').write_text(text)
    with pytest.raises(MapError, match='not projected'):
        load_map(tmp_path / 'c.yaml')
