"""Helpers of the training tests: a tiny simulated world and small model settings."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from bevrender_ros.geometry import BevGeometry

torch.set_num_threads(1)

#: 8 x 8 x 3 cells of 4 m (32 m grid) and a 40 px render at 0.8 m/px (32 m): fast.
TINY_MODEL: dict[str, Any] = {
    'cells_l': 8, 'cells_w': 8, 'cells_h': 3, 'cell_size_m': 4.0, 'cell_height_m': 0.4,
    'z_min_m': -0.6, 'render_size': 40, 'map_resolution': 0.8,
    'embed_dim': 16, 'num_heads': 2, 'mlp_ratio': 2, 'attention': 'local',
    'input_width': 48, 'input_height': 32, 'backbone_dims': [8, 8, 16], 'render_width': 16,
    'tsa_points': 3, 'sca_points': 2}
TINY_GEOMETRY = BevGeometry(cells_l=8, cells_w=8, cells_h=3, cell_size_m=4.0,
                            cell_height_m=0.4, z_min_m=-0.6, render_size=40, map_resolution=0.8)


@pytest.fixture(scope='session')
def tiny_world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 36-frame (12 s) 'easy' world on a 400 m map: bag, map.tif, cameras.yaml."""
    from bevrender_ros.sim.simulate import simulate
    out = tmp_path_factory.mktemp('worlds') / 'easy-201'
    simulate(out, 'easy', 201, 36, map_size_m=400.0, workers=1, progress=False)
    return out


def tiny_config(tmp: Path, world: Path, **train: Any) -> dict[str, Any]:
    """A training config on the tiny world (caches and checkpoints under ``tmp``)."""
    from bevrender_ros.training.config import load_config
    cfg = load_config()
    cfg['run_dir'] = str(tmp / 'run')
    cfg['data']['cache_dir'] = str(tmp / 'cache')
    cfg['data']['sequences'] = [{'name': 'tiny', 'bag': str(world / 'bag'),
                                 'map': str(world / 'map.tif'),
                                 'cameras': str(world / 'cameras.yaml')}]
    cfg['model'] = dict(TINY_MODEL)
    cfg['sample']['history'] = 3
    cfg['sample']['window_s'] = 3.0
    cfg['train'].update({'batch_size': 2, 'max_steps': 30, 'lr': 3e-3, 'warmup_steps': 3,
                         'threads': 1, 'log_every': 5, 'checkpoint_minutes': 100.0,
                         'augment': {}})
    cfg['train'].update(train)
    cfg['val'].update({'every_minutes': 0.0, 'loss_samples': 4, 'max_frames': 12,
                       'search_m': 60.0})
    return cfg


def synthetic_cache(frames: int = 24, views: int = 3, size: tuple[int, int] = (48, 32),
                    render: int = 40, seed: int = 0):
    """A SequenceCache of random images/labels at 3 Hz on a straight drive (no bag)."""
    from bevrender_ros.training.cache import SequenceCache
    rng = np.random.default_rng(seed)
    w, h = size
    stamps = (np.arange(frames) * 333_333_333).astype(np.int64)
    truth = np.stack([np.arange(frames) * 1.0, np.zeros(frames), np.zeros(frames)], axis=1)
    return SequenceCache(
        f'synthetic-{seed}', Path('/nonexistent'),
        rng.integers(0, 255, (frames, views, h, w, 3), dtype=np.uint8),
        rng.integers(0, 255, (frames, render, render, 3), dtype=np.uint8),
        np.ones((frames, render, render), bool), stamps, truth, truth.copy(),
        {'name': f'synthetic-{seed}', 'duration_s': float(stamps[-1] * 1e-9), 'bag': '-',
         'truth_topic': '-'})
