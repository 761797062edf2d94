"""Maps: georeferencing, THE crop function, file formats and their errors, windowed reading
(tiles, mosaics, VRT, masks, resampling)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import tifffile

from bevrender_ros.geometry import SE2
from bevrender_ros.map_loading import load_map
from bevrender_ros.map_writers import (save_geotiff, save_image_yaml, split_into_tiles,
                                       write_geotiff_tiles)
from bevrender_ros.maps import crop_heading_up, decimated_map, GeoMap, MapError, matching_map
from test.conftest import textured_image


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
    # A GeoTIFF is read window by window, so only turning it into one array hits the limit.
    save_geotiff(tmp_path / 'm.tif', blob_map())
    windowed = load_map(tmp_path / 'm.tif', max_pixels=1000)
    assert windowed.windowed and windowed.image[:10, :10].shape == (10, 10, 3)
    with pytest.raises(MapError, match='exceeds the limit'):
        np.asarray(windowed.image)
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


# --- windowed maps: tiles, mosaics, masks, resampling ------------------------------------------
def textured_map(height: int = 900, width: int = 700, res: float = 0.5) -> GeoMap:
    """A textured map whose size is not a multiple of the 256 px cache tiles."""
    img = textured_image(max(height, width), seed=3)[:height, :width].copy()
    return GeoMap.create(img, res, (500000.0, 4000000.0), 'EPSG:32617')


def crop_poses(geo_map: GeoMap, n: int = 12) -> list[SE2]:
    """Random poses, some near the edges of the map (partly invalid crops)."""
    rng = np.random.default_rng(4)
    x0, y0, x1, y1 = geo_map.bounds_map
    return [SE2(float(rng.uniform(x0 + 1, x1 - 1)), float(rng.uniform(y0 + 1, y1 - 1)),
                float(rng.uniform(-math.pi, math.pi))) for _ in range(n)]


def assert_same_crops(a: GeoMap, b: GeoMap, size: int = 120, res: float | None = None) -> None:
    for pose in crop_poses(a):
        img_a, valid_a = crop_heading_up(a, pose, size, res or a.resolution)
        img_b, valid_b = crop_heading_up(b, pose, size, res or b.resolution)
        np.testing.assert_array_equal(img_a, img_b)
        np.testing.assert_array_equal(valid_a, valid_b)


def test_windowed_geotiff_decodes_nothing_at_start_and_crops_like_the_array(
        tmp_path: Path) -> None:
    m = textured_map()
    save_geotiff(tmp_path / 'm.tif', m)
    w = load_map(tmp_path / 'm.tif', cache_tiles=6)
    assert w.windowed and w.image.shape == m.image.shape
    assert w.image.cache_info()['misses'] == 0       # start-up decoded nothing
    assert_same_crops(m, w)
    assert w.image.cache_info()['tiles'] <= 6        # the cache stays bounded
    np.testing.assert_array_equal(w.image[100:400:3, 650:], m.image[100:400:3, 650:])
    # The matcher's gray (blurred) copy, tile by tile, equals the whole-map conversion.
    for blur in (0.0, 1.7):
        gray_m = matching_map(m, (0.5, 0.3, 0.2), blur)
        gray_w = matching_map(w, (0.5, 0.3, 0.2), blur)
        assert gray_w.windowed and gray_w.image.shape == m.image.shape[:2]
        np.testing.assert_array_equal(np.asarray(gray_w.image), gray_m.image)
        assert_same_crops(gray_m, gray_w)


def test_decimated_map_is_block_means_in_memory_and_windowed_alike(tmp_path: Path) -> None:
    m = textured_map()  # 900 x 700 px: not a multiple of the factor 4 nor of the tiles
    alpha = np.ones((900, 700), bool)
    alpha[300:340, 200:205] = False
    m.image[~alpha] = 0  # as the windowed reader returns a hole
    m = GeoMap(m.image, m.resolution, m.corner_utm, m.crs, m.origin_utm, m.source, alpha)
    write_rgba_geotiff(tmp_path / 'm.tif', m, alpha)
    w = load_map(tmp_path / 'm.tif', cache_tiles=4)
    for factor in (2, 4):
        dm, dw = decimated_map(m, factor), decimated_map(w, factor)
        assert dw.windowed and dm.resolution == dw.resolution == m.resolution * factor
        assert dm.image.shape == (900 // factor, 700 // factor, 3)
        block = m.image[8 * factor:9 * factor, 20 * factor:21 * factor].reshape(-1, 3)
        np.testing.assert_array_equal(dm.image[8, 20], np.rint(block.mean(axis=0)))
        # A block touching the hole is invalid; the georeference is the same.
        assert not dm.valid[300 // factor, 200 // factor] and dm.valid[0, 0]
        np.testing.assert_allclose(dm.pixel_to_map(np.zeros(2)),
                                   m.pixel_to_map(np.full(2, (factor - 1) / 2)))
        assert_same_crops(dm, dw)
    assert decimated_map(m, 1) is m


def test_folder_of_tiles_and_vrt_read_as_the_single_file(tmp_path: Path) -> None:
    m = textured_map()
    save_geotiff(tmp_path / 'm.tif', m)
    files = split_into_tiles(m, tmp_path / 'tiles', tile_m=250.0)  # 2 x 2, uneven
    assert len(files) == 4
    (tmp_path / 'm.vrt').write_text(vrt_xml(tmp_path / 'm.tif', m))
    single = load_map(tmp_path / 'm.tif')
    for other in (load_map(tmp_path / 'tiles'), load_map(tmp_path / 'm.vrt')):
        assert other.corner_utm == single.corner_utm and other.image.shape == m.image.shape
        assert_same_crops(single, other)


def vrt_xml(tif: Path, m: GeoMap) -> str:
    """A GDAL VRT of three bands that points at ``tif`` (what gdalbuildvrt writes)."""
    bands = ''.join(
        f'<VRTRasterBand dataType="Byte" band="{b}"><SimpleSource>'
        f'<SourceFilename relativeToVRT="1">{tif.name}</SourceFilename>'
        f'<SourceBand>{b}</SourceBand></SimpleSource></VRTRasterBand>' for b in (1, 2, 3))
    return (f'<VRTDataset rasterXSize="{m.width_px}" rasterYSize="{m.height_px}">'
            f'<SRS>EPSG:32617</SRS><GeoTransform>{m.corner_utm[0]}, {m.resolution}, 0, '
            f'{m.corner_utm[1]}, 0, {-m.resolution}</GeoTransform>{bands}</VRTDataset>')


def test_a_worlds_map_split_into_four_tiles_gives_bit_identical_fixes(tiny_world: Path,
                                                                      tmp_path: Path) -> None:
    from bevrender_ros.evaluation.runner import EvalSequence, evaluate_sequence
    single = load_map(tiny_world / 'map.tif')
    half_m = math.ceil(single.width_px / 2) * single.resolution
    assert len(split_into_tiles(single, tmp_path / 'tiles', half_m)) == 4
    seq = EvalSequence.from_world(tiny_world)
    runs = [evaluate_sequence(seq, ['ipm'], geo_map=load_map(src), progress=False)['ipm']
            for src in (tiny_world / 'map.tif', tmp_path / 'tiles')]
    a, b = (run.records for run in runs)
    assert len(a) == len(b) > 20
    assert sum(r.fix is not None for r in a) > 5
    for ra, rb in zip(a, b):
        assert (ra.fix is None) == (rb.fix is None)
        if ra.fix is not None:
            assert ra.fix.as_tuple() == rb.fix.as_tuple()
        assert ra.filtered.as_tuple() == rb.filtered.as_tuple()
        assert ra.score == rb.score or (math.isnan(ra.score) and math.isnan(rb.score))


def write_rgba_geotiff(path: Path, m: GeoMap, alpha: np.ndarray) -> None:
    """An RGB + unassociated-alpha GeoTIFF (GDAL reads alpha = 0 as invalid)."""
    rgba = np.dstack([m.image, alpha.astype(np.uint8)])
    keys = (1, 1, 0, 3, 1024, 0, 1, 1, 1025, 0, 1, 1, 3072, 0, 1, 32617)
    tifffile.imwrite(path, rgba, photometric='rgb', extrasamples=['unassalpha'],
                     tile=(256, 256), extratags=[
                         (33550, 'd', 3, (m.resolution, m.resolution, 0.0), True),
                         (33922, 'd', 6, (0, 0, 0, *m.corner_utm, 0), True),
                         (34735, 'H', len(keys), keys, True)])


def test_nodata_holes_are_masked_not_matched(tmp_path: Path) -> None:
    from bevrender_ros.matcher_config import MatcherConfig
    from bevrender_ros.registration import MapMatcher
    m = textured_map(800, 800)
    hole = np.zeros(m.image.shape[:2], bool)
    hole[300:500, 300:500] = True     # 100 x 100 m; its pixels keep their texture
    write_rgba_geotiff(tmp_path / 'alpha.tif', m, np.where(hole, 0, 255))
    masked = load_map(tmp_path / 'alpha.tif')
    centre_xy = m.pixel_to_map(np.array([399.5, 399.5]))
    pose = SE2(float(centre_xy[0]), float(centre_xy[1]), 0.4)
    crop, valid = crop_heading_up(masked, pose, 41, 0.5)
    assert not valid.any() and not crop.any()              # inside the hole: all invalid, black
    _, valid = crop_heading_up(masked, SE2(pose.x + 60.0, pose.y, 0.0), 81, 0.5)
    assert 0.2 < valid.mean() < 0.8                         # across its edge: partly

    # A BEV of the (masked) ground inside the hole: matched on the plain map, not on the masked.
    bev, _ = crop_heading_up(m, pose, 60, 0.5)
    cfg = MatcherConfig(search_m=120.0, min_score=-1.0, min_sharpness=0.0, min_peak_ratio=1.0)
    prior = SE2(pose.x + 3.0, pose.y - 2.0, pose.yaw)
    plain = MapMatcher(m, cfg).register(bev, None, prior, bev_res=0.5)
    assert plain.accepted and math.dist(plain.pose.as_tuple()[:2], (pose.x, pose.y)) < 0.3
    hidden = MapMatcher(masked, cfg).register(bev, None, prior, bev_res=0.5)
    assert (not hidden.accepted
            or math.dist(hidden.pose.as_tuple()[:2], (pose.x, pose.y)) > 20.0)

    # A nodata value (GDAL_NODATA) and the gaps of a tile folder are invalid alike.
    image = m.image.copy()
    image[hole] = 0
    write_geotiff_tiles(tmp_path / 'nodata.tif', 800, 800,
                        lambda v0, v1, u0, u1: image[v0:v1, u0:u1], m.resolution, m.corner_utm,
                        m.crs, nodata=0)
    _, valid = crop_heading_up(load_map(tmp_path / 'nodata.tif'), pose, 41, 0.5)
    assert not valid.any()
    files = split_into_tiles(m, tmp_path / 'tiles', 200.0)
    files[1].unlink()                                        # north-east quarter missing
    gappy = load_map(tmp_path / 'tiles')
    assert gappy.image.shape == m.image.shape
    ne = m.pixel_to_map(np.array([600.0, 200.0]))
    _, valid = crop_heading_up(gappy, SE2(float(ne[0]), float(ne[1]), 0.0), 41, 0.5)
    assert not valid.any()


def test_maps_at_other_resolutions_are_resampled_on_read(tmp_path: Path) -> None:
    import cv2
    m = textured_map(800, 800)
    save_geotiff(tmp_path / 'm.tif', m)
    fine = load_map(tmp_path / 'm.tif', resolution=0.25)
    assert fine.resolution == 0.25 and fine.image.shape == (1600, 1600, 3)
    assert fine.bounds_map == m.bounds_map
    pose = SE2(200.0, 200.0, 0.3)
    a, _ = crop_heading_up(fine, pose, 200, 0.25)
    b, _ = crop_heading_up(m, pose, 200, 0.25)
    assert np.abs(a.astype(int) - b).mean() < 2.0
    # Shrinking: an area average, from a COG's overviews when it has them.
    import rasterio
    with rasterio.open(tmp_path / 'm.tif') as src:
        profile = {**src.profile, 'driver': 'COG', 'overview_resampling': 'average'}
        profile.pop('blockxsize'), profile.pop('blockysize'), profile.pop('tiled')
        with rasterio.open(tmp_path / 'cog.tif', 'w', **profile) as dst:
            dst.write(src.read())
    with rasterio.open(tmp_path / 'cog.tif') as cog:
        assert cog.overviews(1)                              # it has overviews
    coarse = load_map(tmp_path / 'cog.tif', resolution=2.0)
    assert coarse.image.shape == (200, 200, 3)
    expect = cv2.resize(m.image, (200, 200), interpolation=cv2.INTER_AREA)
    assert np.abs(np.asarray(coarse.image).astype(int) - expect).mean() < 3.0


def test_striped_bigtiff_in_another_projected_crs(tmp_path: Path) -> None:
    m = textured_map(300, 200)
    keys = (1, 1, 0, 3, 1024, 0, 1, 1, 1025, 0, 1, 1, 3072, 0, 1, 2056)   # Swiss LV95
    tifffile.imwrite(tmp_path / 's.tif', m.image, photometric='rgb', rowsperstrip=7,
                     bigtiff=True, compression='zlib', extratags=[
                         (33550, 'd', 3, (0.5, 0.5, 0.0), True),
                         (33922, 'd', 6, (0, 0, 0, 2600000.0, 1200000.0, 0), True),
                         (34735, 'H', len(keys), keys, True)])
    s = load_map(tmp_path / 's.tif')
    assert s.crs == 'EPSG:2056' and s.corner_utm == (2600000.0, 1200000.0)
    np.testing.assert_array_equal(np.asarray(s.image), m.image)


def test_mosaic_tiles_must_share_one_crs(tmp_path: Path) -> None:
    m = textured_map(300, 300)
    (tmp_path / 'tiles').mkdir()
    save_geotiff(tmp_path / 'tiles' / 'a.tif', m)
    other = GeoMap.create(m.image, 0.5, (500150.0, 4000000.0), 'EPSG:32618')
    save_geotiff(tmp_path / 'tiles' / 'b.tif', other)
    with pytest.raises(MapError, match='CRS EPSG:32618 differs'):
        load_map(tmp_path / 'tiles')
    with pytest.raises(MapError, match='no GeoTIFF tiles'):
        load_map(tmp_path)


def test_tiled_writer_asks_for_one_tile_at_a_time(tmp_path: Path) -> None:
    calls = []

    def tile_fn(v0: int, v1: int, u0: int, u1: int) -> np.ndarray:
        calls.append((v1 - v0, u1 - u0))
        return np.full((v1 - v0, u1 - u0, 3), (v0 // 256 * 7 + u0 // 256) % 256, np.uint8)

    write_geotiff_tiles(tmp_path / 't.tif', 600, 520, tile_fn, 0.3, (500000.0, 4000000.0),
                        'EPSG:32617')
    assert max(calls) == (256, 256) and len(calls) == 9
    t = load_map(tmp_path / 't.tif')
    assert t.image[599, 519, 0] == 2 * 7 + 2 and t.image[0, 300, 1] == 1


def test_a_damaged_tile_is_a_read_error_not_outside_the_map(tmp_path: Path) -> None:
    from bevrender_ros.errors import MapReadError
    m = textured_map(600, 600)
    save_geotiff(tmp_path / 'm.tif', m)
    with tifffile.TiffFile(tmp_path / 'm.tif') as tif:
        offset = tif.pages[0].dataoffsets[4]      # tile row 1, column 1
    raw = bytearray((tmp_path / 'm.tif').read_bytes())
    raw[offset:offset + 64] = bytes(64)
    (tmp_path / 'm.tif').write_bytes(bytes(raw))
    damaged = load_map(tmp_path / 'm.tif')          # headers only: fine
    crop_heading_up(damaged, SE2(20.0, 280.0, 0.0), 41, 0.5)   # tiles elsewhere: fine
    with pytest.raises(MapReadError, match='m.tif: pixels of window'):
        crop_heading_up(damaged, SE2(150.0, 150.0, 0.0), 41, 0.5)


def test_a_projected_crs_without_an_epsg_code_is_read(tmp_path: Path) -> None:
    from affine import Affine
    import rasterio
    m = textured_map(100, 120)
    custom = '+proj=tmerc +lat_0=0 +lon_0=10.3 +k=1 +x_0=500000 +y_0=0 +ellps=GRS80 +units=m'
    with rasterio.open(tmp_path / 'c.tif', 'w', driver='GTiff', width=120, height=100, count=3,
                       dtype='uint8', crs=custom,
                       transform=Affine(0.5, 0.0, 500000.0, 0.0, -0.5, 4000000.0)) as dst:
        dst.write(np.moveaxis(m.image, -1, 0))
    c = load_map(tmp_path / 'c.tif')
    assert 'Transverse_Mercator' in c.crs and c.corner_utm == (500000.0, 4000000.0)
    np.testing.assert_array_equal(np.asarray(c.image), m.image)
    with pytest.raises(MapError, match='needs a CRS with an EPSG code'):
        save_geotiff(tmp_path / 'out.tif', c)
