"""Lifting an orthophoto's cast shadows (``bevrender lift-shadows``) on a synthetic orthophoto
whose trees and shadows are known."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from bevrender_ros.cli import main as bevrender
from bevrender_ros.map_loading import load_map
from bevrender_ros.maps import GeoMap
from bevrender_ros.shadow_lifting import lift_shadows, LUMA, map_anti_sun, write_lifted_map
from test.test_canopy import ANTI_SUN, RES, synthetic_orthophoto, TAN_EL

CORNER = (500000.0, 4000000.0)
CRS = 'EPSG:32612'


def _regions(shape: tuple[int, int], uv: np.ndarray, radius_m: np.ndarray,
             height_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The cast shadows outside the crowns and the crowns' cores (0.8 of the radius), the way
    :func:`synthetic_orthophoto` draws them; ``(H, W)`` bool each."""
    shadow = np.zeros(shape, np.uint8)
    crowns = np.zeros(shape, np.uint8)
    du, dv = ANTI_SUN[0], -ANTI_SUN[1]
    for (u, v), r, h in zip(uv, radius_m, height_m):
        length = h / TAN_EL
        cu, cv = u + du * 0.5 * length / RES, v + dv * 0.5 * length / RES
        cv2.ellipse(shadow, (int(cu), int(cv)), (int(0.5 * length / RES + r / RES), int(r / RES)),
                    math.degrees(math.atan2(dv, du)), 0, 360, 1, -1)
        cv2.circle(crowns, (int(round(u)), int(round(v))), int(1.0 * r / RES), 1, -1)
    cores = np.zeros(shape, np.uint8)
    for (u, v), r in zip(uv, radius_m):
        cv2.circle(cores, (int(round(u)), int(round(v))), int(0.8 * r / RES), 1, -1)
    # Away from the crowns' rims (the detector's masks are ~1 px off there).
    rim = cv2.dilate(crowns, np.ones((5, 5), np.uint8)).astype(bool)
    return shadow.astype(bool) & ~rim, cores.astype(bool)


@pytest.fixture(scope='module')
def orthophoto():
    return synthetic_orthophoto(seed=3)


def test_shadows_take_the_lit_grounds_colour_and_crowns_stay(orthophoto):
    image, uv, radius, height = orthophoto
    lifted, mask = lift_shadows(image, RES, ANTI_SUN)
    shadow, cores = _regions(image.shape[:2], uv, radius, height)
    luma_in, luma_out = image @ LUMA, lifted @ LUMA
    meadow = ~cv2.dilate((shadow | cores).astype(np.uint8), np.ones((41, 41), np.uint8)).astype(
        bool)
    ground = float(np.median(luma_in[meadow]))
    before = float(np.median(luma_in[shadow])) / ground
    after = float(np.median(luma_out[shadow])) / ground
    assert before < 0.6, before
    assert 0.85 < after < 1.15, after
    assert float(np.mean(mask[shadow])) > 0.9
    # The crowns are what the cameras see: untouched, and so is the open meadow.
    assert float(np.mean(np.all(lifted[cores] == image[cores], axis=-1))) > 0.98
    assert np.array_equal(lifted[meadow], image[meadow])


def test_tiles_join_without_seams_and_keep_the_grid(orthophoto, tmp_path):
    image = orthophoto[0]
    geo = GeoMap.create(image, RES, CORNER, CRS)
    anti_sun = map_anti_sun(geo)
    assert anti_sun is not None and float(np.dot(anti_sun, ANTI_SUN)) > math.cos(
        math.radians(15.0))
    report = write_lifted_map(geo, tmp_path / 'lifted.tif', anti_sun, tile_px=128)
    out = load_map(tmp_path / 'lifted.tif')
    assert (out.resolution, out.corner_utm, out.height_px, out.width_px) == (
        RES, CORNER, geo.height_px, geo.width_px)
    whole, mask = lift_shadows(image, RES, anti_sun)
    assert np.array_equal(np.asarray(out.image), whole)
    assert report.tiles == math.ceil(geo.height_px / 128) ** 2
    assert report.shadow_share == pytest.approx(float(mask.mean()))


def test_invalid_pixels_stay_invalid(orthophoto, tmp_path):
    image = orthophoto[0]
    valid = np.ones(image.shape[:2], bool)
    valid[100:180, 200:300] = False
    geo = GeoMap.create(image, RES, CORNER, CRS, valid=valid)
    write_lifted_map(geo, tmp_path / 'lifted.tif', ANTI_SUN, tile_px=256)
    out = load_map(tmp_path / 'lifted.tif')
    _, read_valid = out.read(0, out.height_px, 0, out.width_px)
    assert read_valid is not None and np.array_equal(read_valid, valid)


def test_the_command_writes_the_lifted_map_and_refuses_bad_input(orthophoto, tmp_path, capsys):
    from bevrender_ros.map_writers import save_geotiff
    source = tmp_path / 'ortho.tif'
    save_geotiff(source, GeoMap.create(orthophoto[0], RES, CORNER, CRS))
    out = tmp_path / 'lifted.tif'
    assert bevrender(['lift-shadows', str(source), '--out', str(out), '--quiet']) == 0
    assert 'of the pixels lifted' in capsys.readouterr().out
    assert np.array_equal(np.asarray(load_map(out).image),
                          lift_shadows(orthophoto[0], RES, map_anti_sun(load_map(source)))[0])
    assert bevrender(['lift-shadows', str(source), '--out', str(out), '--quiet']) == 2
    assert 'exists' in capsys.readouterr().err
    assert bevrender(['lift-shadows', str(source), '--out', str(tmp_path / 'b.tif'),
                      '--anti-sun', '0', '0', '--quiet']) == 2
    assert 'not a direction' in capsys.readouterr().err
    meadow = np.full((300, 300, 3), (130, 150, 85), np.uint8)
    flat = tmp_path / 'meadow.tif'
    save_geotiff(flat, GeoMap.create(meadow, RES, CORNER, CRS))
    assert bevrender(['lift-shadows', str(flat), '--out', str(tmp_path / 'c.tif'),
                      '--quiet']) == 2
    assert 'no cast shadows found' in capsys.readouterr().err
