"""The key geometry check: on ``easy``, the cameras projected onto the ground are the map.

The inverse-perspective BEV of a frame (bevrender_ros.ipm) must match THE map crop at the
ground-truth pose, and must not match it 10 m away: this ties the renderer, the rig
(cameras.yaml), the stamps, the ground-truth poses and the map's georeference together.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from simtest_utils import image_array, read_bag, stamp_ns

from bevrender_ros.calibration import load_cameras
from bevrender_ros.geometry import BevGeometry, interpolate_se2, SE2, yaw_from_quaternion
from bevrender_ros.ipm import IpmRenderer
from bevrender_ros.map_loading import load_map
from bevrender_ros.maps import crop_heading_up


def _ncc(a: np.ndarray, b: np.ndarray, valid: np.ndarray) -> float:
    ga = cv2.cvtColor(a, cv2.COLOR_RGB2GRAY).astype(np.float64)[valid]
    gb = cv2.cvtColor(b, cv2.COLOR_RGB2GRAY).astype(np.float64)[valid]
    ga -= ga.mean()
    gb -= gb.mean()
    return float((ga * gb).sum() / math.sqrt((ga * ga).sum() * (gb * gb).sum()))


def _pose_at(poses: list[tuple[int, SE2]], ns: int) -> SE2:
    for (t0, p0), (t1, p1) in zip(poses, poses[1:]):
        if t0 <= ns <= t1:
            return interpolate_se2(p0, p1, (ns - t0) / (t1 - t0))
    raise AssertionError('stamp outside the ground truth')


def test_ipm_of_easy_frames_matches_the_map(easy_world):
    cameras = load_cameras(easy_world.cameras_path)
    geo_map = load_map(easy_world.map_path)
    geometry = BevGeometry()
    ipm = IpmRenderer(geometry, cameras)
    bag = read_bag(easy_world.bag_path)
    poses = []
    for _, m in bag['/ground_truth/pose']:
        q = m.pose.orientation
        poses.append((stamp_ns(m), SE2(m.pose.position.x, m.pose.position.y,
                                       yaw_from_quaternion(q.x, q.y, q.z, q.w))))
    scores, shifted = [], []
    for k in range(0, easy_world.frames, 3):
        msgs = [bag[f'/{c.topic}'][k][1] for c in cameras]
        bev, valid = ipm.render([image_array(m) for m in msgs])
        pose = _pose_at(poses, stamp_ns(msgs[1]))
        crop, crop_valid = crop_heading_up(geo_map, pose, geometry.render_size,
                                           geometry.map_resolution)
        scores.append(_ncc(bev, crop, valid & crop_valid))
        for dx, dy in ((10.0, 0.0), (0.0, -10.0)):
            moved = SE2(pose.x + dx, pose.y + dy, pose.yaw)
            other, other_valid = crop_heading_up(geo_map, moved, geometry.render_size,
                                                 geometry.map_resolution)
            shifted.append(_ncc(bev, other, valid & other_valid))
    assert min(scores) > 0.8, scores
    assert max(shifted) < 0.5, shifted
    # A heading error is seen too (the map crop rotated by 10 degrees).
    rotated, rv = crop_heading_up(geo_map, SE2(pose.x, pose.y, pose.yaw + math.radians(10)),
                                  geometry.render_size, geometry.map_resolution)
    assert _ncc(bev, rotated, valid & rv) < scores[-1] - 0.1
