"""The generated aerial map: georeference, texture, and where the trajectory may go."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pyproj
from simtest_utils import stamp_ns
import yaml

from bevrender_ros.map_loading import load_map
from bevrender_ros.sim.presets import get_preset, PRESETS


def test_default_map_is_large_enough():
    for preset in PRESETS.values():
        assert preset.world.size_m >= 600.0
        assert preset.world.resolution == 0.229
        assert preset.trajectory.margin_m >= 170.0


def test_map_georeference_matches_world_yaml(offroad_world):
    geo = load_map(offroad_world.map_path)
    meta = yaml.safe_load(offroad_world.world_path.read_text())['map']
    assert geo.crs == meta['crs'] == 'EPSG:32617'
    assert math.isclose(geo.resolution, meta['resolution'])
    np.testing.assert_allclose(geo.corner_utm, meta['corner_utm'])
    np.testing.assert_allclose(geo.origin_utm, meta['origin_utm'])
    # The map frame origin is the default one: the raster's south-west corner.
    x0, y0, x1, y1 = geo.bounds_map
    assert abs(x0) < 1e-6 and abs(y0) < 1e-6
    np.testing.assert_allclose([x1, y1], meta['size_m'], atol=1e-3)
    assert [geo.width_px, geo.height_px] == meta['size_px']


def test_ground_truth_stays_inside_with_margin(offroad_world, offroad_bag):
    geo = load_map(offroad_world.map_path)
    margin = get_preset('offroad').trajectory.margin_m
    xy = np.array([[m.pose.position.x, m.pose.position.y]
                   for _, m in offroad_bag['/ground_truth/pose']])
    assert np.all(geo.contains(xy, margin_m=margin - 1e-6))
    # The fix is the same position in WGS84.
    to_utm = pyproj.Transformer.from_crs('EPSG:4326', geo.crs, always_xy=True)
    fixes = offroad_bag['/ground_truth/fix']
    poses = offroad_bag['/ground_truth/pose']
    for (_, fix), (_, pose) in zip(fixes[::10], poses[::10]):
        assert stamp_ns(fix) == stamp_ns(pose)
        e, n = to_utm.transform(fix.longitude, fix.latitude)
        ex, ny = geo.map_to_utm(np.array([pose.pose.position.x, pose.pose.position.y]))
        assert abs(e - ex) < 0.01 and abs(n - ny) < 0.01


def test_speed_within_range(offroad_bag):
    poses = offroad_bag['/ground_truth/pose']
    xy = np.array([[m.pose.position.x, m.pose.position.y] for _, m in poses])
    t = np.array([stamp_ns(m) for _, m in poses]) * 1e-9
    speed = np.hypot(*np.diff(xy, axis=0).T) / np.diff(t)
    assert speed.min() > 0.8 and speed.max() < 5.2


def test_map_has_texture_at_all_scales(offroad_world):
    img = cv2.cvtColor(np.asarray(load_map(offroad_world.map_path).image), cv2.COLOR_RGB2GRAY)
    img = img.astype(np.float32)
    win = 224  # a 51 m BEV
    stds = [img[r:r + win, c:c + win].std()
            for r in range(0, img.shape[0] - win, win) for c in range(0, img.shape[1] - win, win)]
    assert min(stds) > 4.0  # no featureless patch of BEV size
    # Detail at the finest scale too (not a smooth, upsampled texture).
    lap = cv2.Laplacian(img, cv2.CV_32F)
    assert float(np.abs(lap).mean()) > 1.0
