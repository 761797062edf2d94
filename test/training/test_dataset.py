"""Dataset from recordings: labels, sampling window, split, ground-truth topics, errors."""

from __future__ import annotations

from pathlib import Path

from trainingtest_utils import synthetic_cache, TINY_GEOMETRY
import numpy as np
import pytest

from bevrender_ros.geometry import SE2
from bevrender_ros.map_loading import load_map
from bevrender_ros.maps import crop_heading_up
from bevrender_ros.recording import read_truth, RecordingError
from bevrender_ros.training.cache import build_cache, SequenceSource
from bevrender_ros.training.dataset import (GUARD, SampleConfig, split_frames, TRAIN, VAL,
                                            WindowDataset)
from bevrender_ros.training.truth import read_truth_any, travel_yaw


@pytest.fixture(scope='module')
def tiny_cache(tiny_world: Path, tmp_path_factory: pytest.TempPathFactory):
    source = SequenceSource.from_world(tiny_world)
    return build_cache(source, TINY_GEOMETRY, (48, 32), tmp_path_factory.mktemp('cache'))


def test_labels_are_the_crop_at_the_ground_truth_pose(tiny_world: Path, tiny_cache) -> None:
    geo_map = load_map(tiny_world / 'map.tif')
    truth = read_truth(tiny_world / 'bag')
    assert len(tiny_cache) >= 30
    for i in (0, len(tiny_cache) // 2, len(tiny_cache) - 1):
        gt = truth.lookup(int(tiny_cache.stamps[i]))
        assert gt is not None
        assert np.allclose(tiny_cache.truth[i], gt.as_tuple())
        label, valid = crop_heading_up(geo_map, gt, 40, 0.8)
        assert np.array_equal(tiny_cache.labels[i], label)
        assert np.array_equal(tiny_cache.label_valid[i], valid)
    assert tiny_cache.images.shape[1:] == (3, 32, 48, 3)


def test_cache_is_reused(tiny_world: Path, tiny_cache) -> None:
    again = build_cache(SequenceSource.from_world(tiny_world), TINY_GEOMETRY, (48, 32),
                        tiny_cache.folder.parent)
    assert again.folder == tiny_cache.folder


@pytest.mark.parametrize('mode', ['random', 'recent', 'mixed'])
def test_sample_frames_lie_within_the_window_before_the_current_frame(
        tiny_cache, mode: str) -> None:
    sample = SampleConfig(history=5, window_s=5.0, history_mode=mode)
    role, seg = split_frames(tiny_cache)
    ds = WindowDataset([tiny_cache], [role], [seg], TRAIN, sample, seed=3)
    assert len(ds) > 0
    stamps = np.asarray(tiny_cache.stamps)
    for k in range(len(ds)):
        _s, frames = ds.frame_indices(k)
        assert len(frames) == 6 and frames == sorted(set(frames))
        t = stamps[frames]
        assert t[-1] - t[0] <= 5e9
    item = ds[len(ds) - 1]
    assert tuple(item['images'].shape) == (6, 3, 3, 32, 48)
    assert tuple(item['label'].shape) == (3, 40, 40) and float(item['label'].max()) <= 1.0
    # Motions are the relative ground-truth motions between the chosen frames.
    _s, frames = ds.frame_indices(len(ds) - 1)
    a, b = SE2(*tiny_cache.truth[frames[-2]]), SE2(*tiny_cache.truth[frames[-1]])
    assert np.allclose(item['motions'][-1].numpy(), a.between(b).as_tuple(), atol=1e-5)
    assert np.allclose(item['motions'][0].numpy(), 0.0)


def test_draws_depend_on_seed_epoch_index_only(tiny_cache) -> None:
    role, seg = split_frames(tiny_cache)
    sample = SampleConfig(history_mode='random')
    a = WindowDataset([tiny_cache], [role], [seg], TRAIN, sample, seed=1)
    b = WindowDataset([tiny_cache], [role], [seg], TRAIN, sample, seed=1)
    frames_a = [a.frame_indices(k) for k in range(len(a))]
    assert frames_a == [b.frame_indices(k) for k in range(len(b))]
    b.set_epoch(1)
    assert frames_a != [b.frame_indices(k) for k in range(len(b))]


def test_block_split_has_no_neighbouring_frames() -> None:
    cache = synthetic_cache(frames=300)          # 100 s at 3 Hz
    role, seg = split_frames(cache, block_s=20.0, val_every=3, guard_s=6.0)
    t = np.asarray(cache.stamps) * 1e-9
    t_train, t_val = t[role == TRAIN], t[role == VAL]
    assert len(t_train) > 100 and len(t_val) > 40 and np.any(role == GUARD)
    gap = np.min(np.abs(t_train[:, None] - t_val[None, :]))
    assert gap >= 6.0
    # History never crosses into another block.
    sample = SampleConfig(history=5, window_s=5.0, history_mode='random')
    for want in (TRAIN, VAL):
        ds = WindowDataset([cache], [role], [seg], want, sample)
        for k in range(len(ds)):
            _s, frames = ds.frame_indices(k)
            assert np.all(role[frames] == want) and len(set(seg[frames])) == 1


def test_whole_sequence_split() -> None:
    cache = synthetic_cache(frames=30)
    role, _ = split_frames(cache, val_sequence=True)
    assert np.all(role == VAL)


def test_missing_truth_topic_names_it_and_lists_the_topics(tiny_world: Path) -> None:
    with pytest.raises(RecordingError, match=r'/no/such/topic.*/ground_truth/pose'):
        read_truth_any(tiny_world / 'bag', '/no/such/topic')
    with pytest.raises(RecordingError, match='/cam_front/image_raw is sensor_msgs/msg/Image'):
        read_truth_any(tiny_world / 'bag', '/cam_front/image_raw')


def test_odometry_and_navsatfix_ground_truth(tiny_world: Path) -> None:
    geo_map = load_map(tiny_world / 'map.tif')
    pose, topic = read_truth_any(tiny_world / 'bag', None)
    assert topic == '/ground_truth/pose'
    fix, _ = read_truth_any(tiny_world / 'bag', '/ground_truth/fix', geo_map)
    odom, _ = read_truth_any(tiny_world / 'bag', '/vio/odom')     # an Odometry topic
    assert len(odom) > len(pose) // 2            # 20 Hz Odometry read as ground truth
    stamps = np.linspace(pose.oldest_stamp_ns + 2e9, pose.newest_stamp_ns - 2e9, 10)
    for s in stamps.astype(np.int64):
        p, f, o = pose.lookup(int(s)), fix.lookup(int(s)), odom.lookup(int(s))
        assert p is not None and f is not None and o is not None
        assert p.distance_to(f) < 0.2                  # projection through pyproj
        assert abs(np.angle(np.exp(1j * (p.yaw - f.yaw)))) < np.radians(8)  # travel direction


def test_travel_yaw_holds_heading_when_standing() -> None:
    xy = np.array([[0, 0], [1, 0], [2, 0], [2, 0], [2, 0], [2, 1], [2, 2]], float)
    yaw = travel_yaw(xy, min_step_m=0.5)
    assert np.allclose(yaw[:2], 0.0) and np.allclose(yaw[-1], np.pi / 2)
