"""The ground on uneven terrain: DEM files, the tilt from VIO, and the IPM on the terrain."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bevrender_ros.calibration import load_cameras
from bevrender_ros.errors import MapError
from bevrender_ros.evaluation.runner import anchored_frames
from bevrender_ros.frames import FrameAssembler
from bevrender_ros.geometry import (BevGeometry, quaternion_from_rotation, rotation_from_rpy, SE2,
                                    Tilt, tilt_from_quaternion)
from bevrender_ros.images import decode_any
from bevrender_ros.ipm import ground_lookup, IpmRenderer
from bevrender_ros.localizer import Localizer
from bevrender_ros.map_loading import load_map
from bevrender_ros.map_writers import save_dem_geotiff, save_geotiff
from bevrender_ros.maps import GeoMap
from bevrender_ros.matcher_config import MatcherConfig
from bevrender_ros.recording import read_truth
from bevrender_ros.sync import PoseBuffer
from bevrender_ros.terrain import ElevationModel, load_elevation, TerrainGround


def _plane_dem(geo_map: GeoMap, slope_x: float, slope_y: float, res: float = 2.0
               ) -> ElevationModel:
    """A DEM of the plane ``z = 100 + slope_x x + slope_y y`` over the map (and 50 m beyond)."""
    x0, y0, x1, y1 = geo_map.bounds_map
    xs = np.arange(x0 - 50 + res / 2, x1 + 50, res)
    ys = np.arange(y1 + 50 - res / 2, y0 - 50, -res)
    gx, gy = np.meshgrid(xs, ys)
    heights = (100.0 + slope_x * gx + slope_y * gy).astype(np.float32)
    return ElevationModel(heights, res, x0 - 50, y1 + 50)


def test_tilt_from_quaternion_inverts_rotation_from_rpy():
    for roll, pitch, yaw in [(0.0, 0.0, 0.0), (0.05, -0.03, 1.2), (-0.2, 0.15, -2.9)]:
        q = quaternion_from_rotation(rotation_from_rpy(roll, pitch, yaw))
        tilt = tilt_from_quaternion(*q)
        assert tilt.roll == pytest.approx(roll, abs=1e-9)
        assert tilt.pitch == pytest.approx(pitch, abs=1e-9)
    with pytest.raises(ValueError):
        tilt_from_quaternion(0.0, 0.0, 0.0, 0.0)


def test_the_pose_buffer_interpolates_the_tilt_and_frames_carry_it():
    buf = PoseBuffer()
    buf.add(0, SE2(), Tilt(0.0, 0.1))
    buf.add(100, SE2(1.0, 0.0, 0.0), Tilt(0.2, 0.3))
    assert buf.lookup_tilt(25) == pytest.approx(Tilt(0.05, 0.15))
    assert buf.lookup_tilt(-1) is None
    buf.add(200, SE2(2.0, 0.0, 0.0))   # a pose without a tilt: none where it is needed
    assert buf.lookup_tilt(150) is None
    assembler = FrameAssembler(1, slop_ns=10)
    assembler.add_odom(0, SE2(), Tilt(0.01, 0.02))
    assembler.add_image(0, 50, 'image')
    (frame,) = assembler.add_odom(100, SE2(1.0, 0.0, 0.0), Tilt(0.03, 0.04))
    assert frame.odom_tilt == pytest.approx(Tilt(0.02, 0.03))


def test_elevation_sampling_is_bilinear_and_nan_off_the_dem(small_map):
    dem = _plane_dem(small_map, 0.05, -0.02)
    x = np.array([10.0, 33.3, 57.1])
    y = np.array([5.0, 40.2, 12.9])
    assert dem.sample(x, y) == pytest.approx(100 + 0.05 * x - 0.02 * y, abs=1e-3)
    assert np.isnan(dem.sample(np.array([-1e4]), np.array([0.0]))[0])


def test_a_dem_file_is_read_over_the_map_and_bad_ones_are_refused(tmp_path, small_map):
    dem = _plane_dem(small_map, 0.03, 0.01)
    corner = (small_map.origin_utm[0] + dem.x0, small_map.origin_utm[1] + dem.y1)
    path = tmp_path / 'dem.tif'
    save_dem_geotiff(path, dem.heights, dem.resolution, corner, small_map.crs)
    loaded = load_elevation(path, small_map)
    x, y = np.array([3.0, 25.0]), np.array([7.0, 44.0])
    assert loaded.sample(x, y) == pytest.approx(dem.sample(x, y), abs=1e-4)

    other = tmp_path / 'other_crs.tif'
    save_dem_geotiff(other, dem.heights, dem.resolution, corner, 'EPSG:32618')
    with pytest.raises(MapError, match='CRS'):
        load_elevation(other, small_map)
    far = tmp_path / 'far.tif'
    save_dem_geotiff(far, dem.heights, dem.resolution, (corner[0] + 1e5, corner[1]),
                     small_map.crs)
    with pytest.raises(MapError, match='does not overlap'):
        load_elevation(far, small_map)
    rgb = tmp_path / 'rgb.tif'
    save_geotiff(rgb, small_map)
    with pytest.raises(MapError, match='one band'):
        load_elevation(rgb, small_map)
    with pytest.raises(MapError, match='does not exist'):
        load_elevation(tmp_path / 'missing.tif', small_map)


def test_flat_land_and_a_vehicle_on_a_uniform_slope_see_the_base_link_plane(small_map):
    geometry = BevGeometry()
    n = geometry.render_size
    grid = np.stack(np.meshgrid(np.arange(n), np.arange(n), indexing='xy'), axis=-1)
    plane = geometry.bev_pixel_to_vehicle(grid)
    pose = SE2(30.0, 25.0, 0.7)
    flat = TerrainGround(geometry, _plane_dem(small_map, 0.0, 0.0)).points(pose, Tilt(0, 0))
    assert flat is not None
    assert np.abs(flat[..., :2] - plane).max() < 1e-9 and np.abs(flat[..., 2]).max() < 1e-4
    # A 6 % slope rising to the north-east; the vehicle standing on it is tilted by it, so in
    # base_link the terrain is the plane z = 0 again (only stretched by the slope).
    sx, sy = 0.06, 0.04
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    fwd, left = sx * c + sy * s, -sx * s + sy * c     # slope along and across the heading
    tilt = Tilt(roll=math.atan(left), pitch=-math.atan(fwd))
    sloped = TerrainGround(geometry, _plane_dem(small_map, sx, sy)).points(pose, tilt)
    assert sloped is not None
    assert np.abs(sloped[..., 2]).max() < 0.02
    # The same terrain seen from a level-held vehicle: points ahead uphill lie above z = 0.
    level = TerrainGround(geometry, _plane_dem(small_map, sx, sy)).points(pose, Tilt(0, 0))
    assert level is not None
    assert level[..., 2] == pytest.approx(fwd * level[..., 0] + left * level[..., 1], abs=0.01)
    # Off the DEM: no terrain, the caller keeps the plane.
    assert TerrainGround(geometry, _plane_dem(small_map, sx, sy)).points(
        SE2(-1e4, 0.0, 0.0), tilt) is None


def test_the_ipm_projects_terrain_points_where_the_cameras_see_them(rig):
    geometry = BevGeometry()
    n = geometry.render_size
    grid = np.stack(np.meshgrid(np.arange(n), np.arange(n), indexing='xy'), axis=-1)
    xy = geometry.bev_pixel_to_vehicle(grid)
    ground = np.concatenate([xy, (0.1 * xy[..., :1])], axis=-1)   # rising ahead
    lookup = ground_lookup(geometry, rig, ground=ground)
    flat = ground_lookup(geometry, rig)
    i = 1  # a pixel ahead of the vehicle that the front camera sees
    row, col = n // 4, n // 2
    assert lookup.owner[row, col] == flat.owner[row, col] == i
    uv, _, _ = rig[i].project(ground[row, col][None])
    assert lookup.uv[i, row, col] == pytest.approx(uv[0], abs=1e-3)
    assert not np.allclose(lookup.uv[i, row, col], flat.uv[i, row, col], atol=1.0)
    with pytest.raises(ValueError, match='ground points'):
        ground_lookup(geometry, rig, ground=ground[:10])
    renderer = IpmRenderer(geometry, rig)
    images = [np.full((c.height, c.width, 3), 40 * (k + 1), np.uint8) for k, c in enumerate(rig)]
    bev, valid = renderer.render(images, ground=ground)
    assert valid[row, col] and bev[row, col, 0] == 80


def test_on_a_simulated_world_the_terrain_makes_ipm_fixes_more_precise(tiny_world):
    """The tiny offroad world (seed 5, gentle relief): IPM fixes searched around VIO, on the
    world's DEM with the VIO tilt against the base_link plane. Measured at the commit: median
    peak error 0.26 m against 1.95 m."""
    cameras = load_cameras(tiny_world / 'cameras.yaml')
    geo_map = load_map(tiny_world / 'map.tif')
    dem = load_elevation(tiny_world / 'dem.tif', geo_map)
    truth = read_truth(tiny_world / 'bag')
    errors: dict[str, list[float]] = {'plane': [], 'terrain': []}
    for ground, terrain in (('plane', None), ('terrain', dem)):
        loc = Localizer(geo_map, IpmRenderer(BevGeometry(), cameras), MatcherConfig(), None,
                        overlap_search=False, terrain=terrain)
        for _, frame, gt, vio, first in anchored_frames(tiny_world / 'bag', cameras, truth):
            if first:
                loc.set_pose(gt, frame.odom_pose, np.eye(3))
            result = loc.process_images([decode_any(m) for m in frame.images], frame.stamp_ns,
                                        frame.odom_pose, tilt=frame.odom_tilt)
            assert result.match is not None
            errors[ground].append(result.match.pose.distance_to(gt))
        if terrain is not None:
            assert loc.terrain_frames == len(errors[ground]) and loc.flat_frames == 0
    plane, on_terrain = np.median(errors['plane']), np.median(errors['terrain'])
    assert on_terrain < 0.5 * plane, (on_terrain, plane)


def test_a_simulated_world_s_dem_is_the_ground_its_vehicle_drives_on(tiny_world):
    """dem.tif (heights above the ellipsoid) lies under the ground-truth path (map z), within
    the difference between the terrain at the centre and the mean of the wheels' contacts."""
    from bevrender_ros.recording import open_recording
    from bevrender_ros.sim.world import BASE_ALTITUDE_M
    dem = load_elevation(tiny_world / 'dem.tif', load_map(tiny_world / 'map.tif'))
    reader = open_recording(tiny_world / 'bag')
    try:
        conns = [c for c in reader.connections if c.topic == '/ground_truth/pose']
        points = [reader.deserialize(raw, conn.msgtype).pose.position
                  for conn, _, raw in reader.messages(connections=conns)]
    finally:
        reader.close()
    xyz = np.array([(p.x, p.y, p.z) for p in points])
    heights = dem.sample(xyz[:, 0], xyz[:, 1]) - BASE_ALTITUDE_M
    assert len(xyz) > 100 and np.ptp(xyz[:, 2]) > 0.2   # the path goes up and down
    assert np.abs(heights - xyz[:, 2]).max() < 0.05
