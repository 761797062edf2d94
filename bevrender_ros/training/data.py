"""From the ``data`` section of a training config to cached sequences and the two datasets.

Simulated worlds are named ``<worlds_dir>/<preset>-<seed>`` and generated with
:func:`bevrender_ros.sim.simulate.simulate` when missing, so one training command reproduces
its own data. Seeds 1-20 are reserved for evaluation and refused here.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from bevrender_ros.calibration import load_cameras
from bevrender_ros.geometry import BevGeometry, PinholeCamera
from bevrender_ros.model.export import camera_differences
from bevrender_ros.calibration import cameras_to_dict
from bevrender_ros.training.cache import build_cache, SequenceCache, SequenceSource
from bevrender_ros.training.config import ConfigError
from bevrender_ros.training.dataset import (SampleConfig, split_frames, TRAIN, VAL,
                                            WindowDataset)
from bevrender_ros.world_folder import WorldFolder

#: Simulator seeds kept for evaluation; training on them would leak the test worlds.
EVAL_SEEDS = range(1, 21)


def training_world_names(model_metadata: dict[str, Any]) -> set[str]:
    """Names (:func:`world_name`) of the worlds an exported model was trained or validated on,
    from its metadata (``load_exported``'s second value): its sequences and its world specs
    (empty when it says neither)."""
    data = model_metadata.get('training', {}).get('data', {})
    names = {str(seq['name']) for seq in data.get('sequences', [])
             if isinstance(seq, dict) and 'name' in seq}
    return names | {world_name(spec) for key in ('worlds', 'val_worlds')
                    for spec in data.get(key, []) if isinstance(spec, dict) and 'seed' in spec}


def world_name(spec: dict[str, Any]) -> str:
    """Folder name of a world: ``<preset>-<seed>``, or ``ortho-<image>-<seed>`` on a corpus
    orthophoto, from a training config's world spec (``map_image: NAME``) or a ``world.yaml``
    (``map_image``: the image's path). The same preset and seed simulate largely the same map
    whatever the number of frames."""
    if spec.get('map_image'):
        from bevrender_ros.sim.orthophotos import world_name as ortho_world
        image = Path(str(spec['map_image']))
        name = image.stem if image.suffix.lower() in ('.tif', '.tiff') else image.name
        return ortho_world(name, int(spec['seed']))
    return f'{spec.get("preset", "offroad")}-{int(spec["seed"])}'


def world_folder(worlds_dir: str | Path, spec: dict[str, Any]) -> Path:
    """Folder of a simulated world spec ``{preset, seed, frames[, map_size]}``, or of a world on
    a corpus orthophoto ``{map_image: NAME, seed, frames[, preset]}``
    (:mod:`bevrender_ros.sim.orthophotos`)."""
    return Path(worlds_dir) / world_name(spec)


def ensure_world(worlds_dir: str | Path, spec: dict[str, Any],
                 log: Callable[[str], None] | None = None,
                 orthophotos_dir: str | Path = '.cache/orthophotos') -> Path:
    """Generate the world if it is missing or was made with other settings; return its folder.

    A ``map_image`` spec names a corpus orthophoto of role ``train`` (held-out ones are refused);
    the corpus is fetched into ``orthophotos_dir`` when it is missing.
    """
    say = log or (lambda _m: None)
    seed = int(spec['seed'])
    if seed in EVAL_SEEDS:
        raise ConfigError(f'world seed {seed} is reserved for evaluation (seeds 1-20); '
                          'never train or validate on it')
    folder = world_folder(worlds_dir, spec)
    preset = str(spec.get('preset', 'offroad'))
    frames = int(spec.get('frames', 450))
    image = None
    if spec.get('map_image'):
        from bevrender_ros.sim.orthophotos import corpus_image, CorpusError, image_entry
        name = str(spec['map_image'])
        try:
            entry = image_entry(name)
        except CorpusError as exc:
            raise ConfigError(f'data: {exc}') from None
        if entry['role'] != 'train':
            raise ConfigError(f'orthophoto {name} is held out (role {entry["role"]} in '
                              'data/orthophotos/SOURCES.yaml); never train or validate on it')
        try:
            image = corpus_image(name, orthophotos_dir, log=log)
        except CorpusError as exc:
            raise ConfigError(f'data: {exc}') from None
    if WorldFolder(folder).was_made_with(preset, seed, frames,
                                         map_image=None if image is None else image.name):
        return folder
    from bevrender_ros.sim.simulate import simulate
    say(f'generating world {folder} (preset {preset}, seed {seed}, {frames} frames'
        + (f', orthophoto {image.name})' if image is not None else ')'))
    simulate(folder, preset, seed, frames, map_image=image, map_size_m=spec.get('map_size'),
             progress=False)
    return folder


@dataclass
class TrainingData:
    """Cached sequences, the split, the two datasets and the rig."""

    caches: list[SequenceCache]
    train: WindowDataset
    val: WindowDataset
    val_caches: list[SequenceCache]
    val_sources: list[SequenceSource]
    cameras: list[PinholeCamera]
    summary: dict[str, Any]


def _sources(cfg: dict[str, Any], key_worlds: str, key_seqs: str,
             log: Callable[[str], None] | None) -> list[SequenceSource]:
    data = cfg['data']
    out = []
    for spec in data[key_worlds]:
        world = WorldFolder(ensure_world(data['worlds_dir'], spec, log, data['orthophotos_dir']))
        out.append(SequenceSource(world.name, world.bag_path, world.map_path,
                                  world.cameras_path, data['truth_topic'], data['odom_topic']))
    for spec in data[key_seqs]:
        try:
            out.append(SequenceSource(str(spec['name']), Path(spec['bag']), Path(spec['map']),
                                      Path(spec['cameras']),
                                      spec.get('truth_topic', data['truth_topic']),
                                      spec.get('odom_topic', data['odom_topic'])))
        except KeyError as exc:
            raise ConfigError(f'data.{key_seqs}: entry {spec} lacks {exc}') from None
    return out


def build_data(cfg: dict[str, Any], geometry: BevGeometry, input_size: tuple[int, int],
               log: Callable[[str], None] | None = None) -> TrainingData:
    """Generate / cache everything the config names and split it."""
    data = cfg['data']
    train_src = _sources(cfg, 'worlds', 'sequences', log)
    val_src = _sources(cfg, 'val_worlds', 'val_sequences', log)
    if not train_src:
        raise ConfigError('data: no training worlds or sequences configured')
    names = [s.name for s in train_src + val_src]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ConfigError(f'data: sequences {dup} appear twice (train and val must differ)')
    cameras = load_cameras(train_src[0].cameras_path)
    for src in train_src[1:] + val_src:
        diffs = camera_differences(cameras_to_dict(load_cameras(src.cameras_path)), cameras)
        if diffs:
            raise ConfigError(f'{src.cameras_path}: another rig than {train_src[0].cameras_path}'
                              f' ({"; ".join(diffs)}); one model serves one rig')
    caches = [build_cache(s, geometry, input_size, data['cache_dir'], log=log)
              for s in train_src + val_src]
    is_val = [False] * len(train_src) + [True] * len(val_src)
    roles, segments = [], []
    for cache, whole_val in zip(caches, is_val):
        role, seg = split_frames(cache, val_sequence=whole_val, block_s=float(data['block_s']),
                                 val_every=int(data['val_every']),
                                 guard_s=float(data['guard_s']))
        roles.append(role)
        segments.append(seg)
    sample = SampleConfig(**cfg['sample'])
    seed = int(cfg['seed'])
    train = WindowDataset(caches, roles, segments, TRAIN, sample, seed)
    val = WindowDataset(caches, roles, segments, VAL, sample, seed + 1, fixed=True)
    if len(train) == 0:
        raise ConfigError('data: no training samples (sequences too short for the window?)')
    val_caches = [c for c, v in zip(caches, is_val) if v]
    summary = {
        'sequences': [{'name': c.name, 'frames': len(c), 'duration_s': c.meta['duration_s'],
                       'bag': c.meta['bag'], 'truth_topic': c.meta['truth_topic'],
                       'train_frames': int(np.sum(r == TRAIN)),
                       'val_frames': int(np.sum(r == VAL))}
                      for c, r in zip(caches, roles)],
        'worlds': data['worlds'], 'val_worlds': data['val_worlds'],
        'train_samples': len(train), 'val_samples': len(val),
        'split': {'block_s': data['block_s'], 'val_every': data['val_every'],
                  'guard_s': data['guard_s']},
        'sample': cfg['sample'],
    }
    return TrainingData(caches, train, val, val_caches, val_src, cameras, summary)
