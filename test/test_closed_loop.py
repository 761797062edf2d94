"""One short closed loop on a simulated world: the filter is never worse than VIO, and honest."""

from __future__ import annotations

import numpy as np
import pytest

from bevrender_ros.calibration import load_cameras
from bevrender_ros.evaluation.runner import anchored_frames
from bevrender_ros.filtering import FilterConfig
from bevrender_ros.geometry import SE2
from bevrender_ros.images import decode_any
from bevrender_ros.localizer import DEFAULT_INITIAL_SIGMAS, Localizer
from bevrender_ros.map_loading import load_map
from bevrender_ros.matcher_config import MatcherConfig
from bevrender_ros.recording import read_truth
from bevrender_ros.renderers import make_renderer


def test_filtered_pose_is_no_worse_than_vio_and_its_covariance_is_honest(tiny_world):
    cameras = load_cameras(tiny_world / 'cameras.yaml')
    geo_map = load_map(tiny_world / 'map.tif')
    loc = Localizer(geo_map, make_renderer('ipm', cameras), MatcherConfig(), FilterConfig(),
                    overlap_search=False)
    truth = read_truth(tiny_world / 'bag')
    vio_err, filt_err, nees, states = [], [], [], []
    for _, frame, gt, vio, first in anchored_frames(tiny_world / 'bag', cameras, truth):
        if first:
            loc.set_pose(gt, frame.odom_pose, np.diag(np.square(DEFAULT_INITIAL_SIGMAS)))
        result = loc.process_images([decode_any(m) for m in frame.images], frame.stamp_ns,
                                    frame.odom_pose)
        vio_err.append(vio.distance_to(gt))
        e = np.array([result.filtered.x - gt.x, result.filtered.y - gt.y])
        filt_err.append(float(np.hypot(*e)))
        nees.append(float(e @ np.linalg.solve(result.filtered_covariance[:2, :2], e)))
        states.append(result.state)
    assert len(filt_err) >= 30
    # 12 s from the true pose: VIO is still within ~0.15 m, and fixes within ~0.4 m move a
    # filter that starts with the operator's 3 m sigma; the 100 s worlds' target is + 0.2 m.
    assert np.mean(filt_err) <= np.mean(vio_err) + 0.5, (np.mean(filt_err), np.mean(vio_err))
    assert np.max(filt_err) <= 1.5, filt_err
    assert np.mean(nees) <= 6.0 and np.mean(np.array(nees) <= 13.8) >= 0.9, nees
    assert 'lost' not in states, states


@pytest.mark.slow
def test_kidnapped_start_on_a_simulated_world_recovers_within_60_s(tmp_path):
    """IPM on an offroad world (validation seed 131), started 80 m off along the heading with
    the 200 m search: lost, widened search, re-acquired within 60 s (180 frames)."""
    from bevrender_ros.sim.simulate import simulate
    world = tmp_path / 'offroad-131'
    simulate(world, preset='offroad', seed=131, frames=180, progress=False)
    cameras = load_cameras(world / 'cameras.yaml')
    loc = Localizer(load_map(world / 'map.tif'), make_renderer('ipm', cameras), MatcherConfig(),
                    FilterConfig(), overlap_search=False)
    truth = read_truth(world / 'bag')
    states, result, gt = [], None, None
    for _, frame, gt, _, first in anchored_frames(world / 'bag', cameras, truth):
        if first:
            loc.set_pose(gt @ SE2(80.0, 0.0, 0.0), frame.odom_pose,
                         np.diag(np.square(DEFAULT_INITIAL_SIGMAS)))
        result = loc.process_images([decode_any(m) for m in frame.images], frame.stamp_ns,
                                    frame.odom_pose)
        states.append(result.state)
        if 'lost' in states and result.state == 'localizing':
            break
    assert 'lost' in states and states[-1] == 'localizing', states
    assert len(states) <= 180
    assert result.filtered.distance_to(gt) < 5.0
