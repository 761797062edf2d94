"""Training configuration: a YAML file (``config/train.yaml``) plus ``--set key=value`` overrides.

Sections (every key has a default in :data:`DEFAULTS`; unknown keys are errors)::

    seed, run_dir
    data:    worlds (simulated, generated when missing), val_worlds, sequences, val_sequences,
             worlds_dir, cache_dir, block_s, val_every, guard_s
    sample:  history, window_s, history_mode, recent_prob, motion_source, supervise
             (SampleConfig)
    model:   BevGeometry fields (cells_*, cell_size_m, ...) and BevRenderConfig fields
    train:   batch_size, max_steps, max_minutes, lr, min_lr, weight_decay, betas, eps,
             warmup_steps, grad_clip, loss, ncc_weight, init_from, threads, num_workers,
             augment, log_every, checkpoint_minutes
    val:     every_steps, every_minutes, loss_samples, max_frames, match_every, search_m,
             prior_offset_m

Overrides use dotted keys and YAML values: ``--set train.lr=5e-4 --set model.attention=global``.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import yaml

from bevrender_ros.errors import ConfigError

DEFAULTS: dict[str, Any] = {
    'seed': 0,
    'run_dir': 'checkpoints/run',
    'data': {
        'worlds_dir': '.cache/worlds',
        # [{preset, seed, frames, map_size}] -> <worlds_dir>/<preset>-<seed>;
        # [{map_image: NAME, seed, frames}] -> <worlds_dir>/ortho-<NAME>-<seed> (a corpus
        # orthophoto of role train, fetched into orthophotos_dir when missing)
        'worlds': [],
        'val_worlds': [],
        'sequences': [],         # [{name, bag, map, cameras, truth_topic}] explicit recordings
        'val_sequences': [],
        'orthophotos_dir': '.cache/orthophotos',
        'cache_dir': '.cache/datasets',
        'block_s': 0.0,          # >0: also hold out every val_every-th block of block_s seconds
        'val_every': 0,
        'guard_s': 6.0,
        'truth_topic': None,
        'odom_topic': '/vio/odom',
    },
    'sample': {'history': 5, 'window_s': 5.0, 'history_mode': 'mixed', 'recent_prob': 0.5,
               'motion_source': 'truth', 'supervise': 'last'},
    'model': {'attention': 'local', 'cell_size_m': 1.832},
    'train': {
        'batch_size': 4,
        'max_steps': 1000,
        'max_minutes': 0.0,      # >0: stop (and checkpoint) after this wall time
        'lr': 4e-5,              # the paper's; see the model card for the measured choice
        'min_lr': 0.0,
        'weight_decay': 0.05,
        'betas': [0.9, 0.999],
        'eps': 1e-8,
        'warmup_steps': 50,
        'schedule': 'cosine',    # cosine (to max_steps, then clamped at min_lr) | constant
        'grad_clip': 1.0,
        'init_output_bias': True,  # start the render at the mean label colour
        'loss': 'l1',            # l1 | mse
        'ncc_weight': 0.0,       # + ncc_weight * (1 - gray NCC of render vs label)
        'init_from': None,       # checkpoint or exported model whose weights start this run
        'threads': 2,
        'num_workers': 0,
        'augment': {'brightness': 0.1, 'contrast': 0.1, 'saturation': 0.1},
        'log_every': 10,
        'checkpoint_minutes': 5.0,
    },
    'val': {
        'every_steps': 0,        # 0: only by time / at the end
        'every_minutes': 10.0,
        'loss_samples': 64,
        'max_frames': 200,       # recurrent NCC validation: frames per held-out sequence
        'match_every': 2,
        'search_m': 100.0,
        'prior': 'vio',          # vio: T_map_odom from the first frame's truth, then VIO
    },
}


def _merge(base: dict[str, Any], new: dict[str, Any], where: str) -> None:
    for key, value in new.items():
        if key not in base:
            raise ConfigError(f'unknown config key {where}{key}; expected one of '
                              f'{sorted(base)}')
        if isinstance(base[key], dict) and key != 'model':
            if not isinstance(value, dict):
                raise ConfigError(f'{where}{key} must be a mapping')
            _merge(base[key], value, f'{where}{key}.')
        elif key == 'model':
            if not isinstance(value, dict):
                raise ConfigError('model must be a mapping')
            base[key].update(value)        # checked against the model's own fields later
        else:
            base[key] = value


def load_config(path: str | Path | None = None, overrides: list[str] | None = None
                ) -> dict[str, Any]:
    """Defaults, then the YAML file, then the ``key=value`` overrides."""
    cfg = copy.deepcopy(DEFAULTS)
    if path is not None:
        path = Path(path)
        if not path.is_file():
            raise ConfigError(f'{path}: config file does not exist')
        try:
            data = yaml.safe_load(path.read_text()) or {}
        except yaml.YAMLError as exc:
            raise ConfigError(f'{path}: invalid YAML ({exc})') from None
        if not isinstance(data, dict):
            raise ConfigError(f'{path}: expected a mapping')
        _merge(cfg, data, '')
    for item in overrides or []:
        key, sep, raw = item.partition('=')
        if not sep or not key:
            raise ConfigError(f'override {item!r} is not key=value')
        value = yaml.safe_load(raw) if raw else None
        if isinstance(value, str):
            try:                   # YAML 1.1 reads '1e-3' (no dot) as a string
                value = float(value)
            except ValueError:
                pass
        node: dict[str, Any] = {}
        cur = node
        parts = key.split('.')
        for part in parts[:-1]:
            cur[part] = {}
            cur = cur[part]
        cur[parts[-1]] = value
        _merge(cfg, node, '')
    return cfg
