"""Per-sequence cache of network-resolution inputs, labels and poses (memory-mapped ``.npy``).

Decoding three camera images, resizing them and cropping the label costs ~20 ms per frame; an
epoch over the cache costs a memory copy. One folder per sequence and settings::

    <cache_dir>/<sequence name>-<hash>/
        images.npy       (F, V, H, W, 3) uint8 RGB, each view resized to the network input
                         (cv2.INTER_AREA, :func:`bevrender_ros.model.preprocess.resize_view`)
        labels.npy       (F, S, S, 3) uint8 RGB: crop_heading_up(map, truth, S, res) per frame
        label_valid.npy  (F, S, S) bool: the label pixel lies inside the map
        stamps.npy       (F,) int64 frame stamps (ns)
        truth.npy        (F, 3) float64 T_map_base (x m, y m, ROS yaw rad) at the stamp
        odom.npy         (F, 3) float64 T_odom_base (VIO) at the stamp
        meta.json        what was cached, from what (the hash covers it)

The hash covers the cache format, the bag's and map's size and mtime, the camera calibration,
the topics and the render geometry, so a changed input never reuses a stale cache. Frames come
from :func:`bevrender_ros.recording.read_frames`, i.e. the node's own ``FrameAssembler``.
"""

from __future__ import annotations

from dataclasses import dataclass
import hashlib
import json
import os
from pathlib import Path
import shutil
import time
from typing import Any, Callable

import numpy as np

from bevrender_ros.calibration import cameras_to_dict, load_cameras
from bevrender_ros.geometry import BevGeometry, SE2
from bevrender_ros.images import decode_any
from bevrender_ros.map_loading import load_map
from bevrender_ros.maps import crop_heading_up, MapError
from bevrender_ros.model.preprocess import resize_view
from bevrender_ros.recording import read_frames, RecordingError, RecordingTopics
from bevrender_ros.training.truth import read_truth_any
from bevrender_ros.world_folder import WorldFolder

CACHE_FORMAT = 1
_ARRAYS = ('images', 'labels', 'label_valid', 'stamps', 'truth', 'odom')


@dataclass(frozen=True)
class SequenceSource:
    """One recording with its map and calibration.

    Attributes:
        name: short name (e.g. ``offroad-101``), used in the cache folder and the reports.
        bag: rosbag2 folder.
        map_path: GeoTIFF or PNG/JPG+YAML map.
        cameras_path: ``cameras.yaml`` (camera topics are taken from it).
        truth_topic: ground-truth topic, or None to pick a default one.
        odom_topic: VIO topic (frames are assembled with it, as in the node).
    """

    name: str
    bag: Path
    map_path: Path
    cameras_path: Path
    truth_topic: str | None = None
    odom_topic: str = '/vio/odom'

    @staticmethod
    def from_world(world: str | Path, truth_topic: str | None = None) -> SequenceSource:
        """A ``bevrender simulate`` output folder."""
        folder = WorldFolder(world)
        return SequenceSource(folder.name, folder.bag_path, folder.map_path,
                              folder.cameras_path, truth_topic)


@dataclass
class SequenceCache:
    """The cached arrays of one sequence (memory-mapped, read-only)."""

    name: str
    folder: Path
    images: np.ndarray
    labels: np.ndarray
    label_valid: np.ndarray
    stamps: np.ndarray
    truth: np.ndarray
    odom: np.ndarray
    meta: dict[str, Any]

    def __len__(self) -> int:
        return int(self.stamps.shape[0])

    @staticmethod
    def open(folder: Path) -> SequenceCache:
        """Open a complete cache folder (arrays memory-mapped)."""
        meta = json.loads((folder / 'meta.json').read_text())
        arrays = {k: np.load(folder / f'{k}.npy', mmap_mode='r') for k in _ARRAYS}
        return SequenceCache(meta['name'], folder, meta=meta, **arrays)


def _file_id(path: Path) -> list[Any]:
    """Size and mtime of a file, or of every file of a folder (a bag)."""
    files = sorted(p for p in path.rglob('*') if p.is_file()) if path.is_dir() else [path]
    return [[p.name, p.stat().st_size, int(p.stat().st_mtime)] for p in files]


def cache_key(source: SequenceSource, geometry: BevGeometry, input_size: tuple[int, int]
              ) -> str:
    """Hash of everything the cached arrays depend on (16 hex digits)."""
    cameras = load_cameras(source.cameras_path)
    payload = {
        'format': CACHE_FORMAT, 'bag': _file_id(source.bag), 'map': _file_id(source.map_path),
        'cameras': cameras_to_dict(cameras), 'truth_topic': source.truth_topic,
        'odom_topic': source.odom_topic, 'input_size': list(input_size),
        'render': [geometry.render_size, geometry.map_resolution, geometry.forward_offset_m],
    }
    text = json.dumps(payload, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def build_cache(source: SequenceSource, geometry: BevGeometry, input_size: tuple[int, int],
                cache_dir: str | Path = '.cache/datasets', *,
                log: Callable[[str], None] | None = None) -> SequenceCache:
    """Return the cache of ``source``, building it first if needed.

    Args:
        source: the recording.
        geometry: only the render (label) size, resolution and forward offset are used.
        input_size: network input ``(width, height)`` per view (pixels).
        cache_dir: parent folder of the per-sequence caches.
        log: progress messages (default: none).

    Raises:
        RecordingError: missing bag / topics (named, with the topics the bag has).
        MapError: unreadable map.
    """
    say = log or (lambda _m: None)
    folder = Path(cache_dir) / f'{source.name}-{cache_key(source, geometry, input_size)}'
    if (folder / 'meta.json').is_file():
        return SequenceCache.open(folder)
    t0 = time.perf_counter()
    cameras = load_cameras(source.cameras_path)
    geo_map = load_map(source.map_path)
    truth, truth_topic = read_truth_any(source.bag, source.truth_topic, geo_map)
    topics = RecordingTopics.for_rig(cameras, odom=source.odom_topic, truth=truth_topic)
    width, height = input_size
    size, res = geometry.render_size, geometry.map_resolution
    offset = (geometry.forward_offset_m, 0.0)
    images, labels, valids, stamps, gts, odoms = [], [], [], [], [], []
    skipped = {'no_truth': 0, 'outside_map': 0}
    for frame in read_frames(source.bag, topics):
        gt = truth.lookup(frame.stamp_ns)
        if gt is None:
            skipped['no_truth'] += 1
            continue
        try:
            label, valid = crop_heading_up(geo_map, gt, size, res, offset)
        except MapError:
            skipped['outside_map'] += 1
            continue
        views = [resize_view(decode_any(m), width, height) for m in frame.images]
        images.append(np.stack(views))
        labels.append(label)
        valids.append(valid)
        stamps.append(frame.stamp_ns)
        gts.append(gt.as_tuple())
        odoms.append(frame.odom_pose.as_tuple())
    if not stamps:
        raise RecordingError(f'{source.bag}: no frame with ground truth inside the map '
                             f'({skipped})')
    tmp = folder.with_name(f'{folder.name}.tmp{os.getpid()}')
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    arrays = {'images': np.stack(images), 'labels': np.stack(labels),
              'label_valid': np.stack(valids), 'stamps': np.asarray(stamps, np.int64),
              'truth': np.asarray(gts, np.float64), 'odom': np.asarray(odoms, np.float64)}
    for key, value in arrays.items():
        np.save(tmp / f'{key}.npy', value)
    meta = {'name': source.name, 'bag': str(source.bag), 'map': str(source.map_path),
            'cameras': str(source.cameras_path), 'truth_topic': truth_topic,
            'frames': len(stamps), 'skipped': skipped, 'input_size': list(input_size),
            'render_size': size, 'map_resolution': res,
            'duration_s': float((stamps[-1] - stamps[0]) * 1e-9),
            'cameras_rig': cameras_to_dict(cameras)}
    (tmp / 'meta.json').write_text(json.dumps(meta, indent=1))
    if (folder / 'meta.json').is_file():      # another process finished it meanwhile
        shutil.rmtree(tmp, ignore_errors=True)
        return SequenceCache.open(folder)
    shutil.rmtree(folder, ignore_errors=True)
    tmp.replace(folder)        # atomic: a half-written cache never has the real name
    say(f'cached {source.name}: {len(stamps)} frames in {time.perf_counter() - t0:.0f} s '
        f'-> {folder}')
    return SequenceCache.open(folder)


def truth_pose(cache: SequenceCache, i: int) -> SE2:
    """``T_map_base`` of frame ``i``."""
    return SE2(*map(float, cache.truth[i]))


def odom_pose(cache: SequenceCache, i: int) -> SE2:
    """``T_odom_base`` of frame ``i``."""
    return SE2(*map(float, cache.odom[i]))
