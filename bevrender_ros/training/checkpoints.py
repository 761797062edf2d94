"""Training checkpoints: their layout, loading, saving, resuming, and a run's initial weights.

A checkpoint (``<run_dir>/last.pt``, ``best.pt``; git-ignored) holds only tensors and plain
types, so it loads with ``torch.load(weights_only=True)``: ``format``, ``version``, ``step``,
``elapsed_s`` (training wall time in s, over all resumes), model / optimizer / scheduler state,
the config, the geometry, model config and rig (``cameras``), the data summary, the validation
history, the hardware and the number of ranks (``world_size``). Written to ``NAME.tmp`` and
renamed, so an interrupted save never leaves a truncated checkpoint behind.
"""

from __future__ import annotations

import os
from pathlib import Path
import pickle
import platform
from typing import Any, Callable

import numpy as np
import torch

from bevrender_ros.calibration import cameras_to_dict
from bevrender_ros.geometry import BevGeometry, PinholeCamera
from bevrender_ros.model.config import BevRenderConfig
from bevrender_ros.model.network import BevRenderNet
from bevrender_ros.training.config import ConfigError

CHECKPOINT_FORMAT = 'bevrender_ros.checkpoint'
CHECKPOINT_VERSION = 1


def cameras_from_dict(data: list[dict[str, Any]]) -> list[PinholeCamera]:
    """Inverse of :func:`bevrender_ros.calibration.cameras_to_dict`."""
    return [PinholeCamera(str(c['name']), int(c['width']), int(c['height']),
                          np.asarray(c['K'], float).reshape(3, 3),
                          np.asarray(c['T_base_cam'], float).reshape(4, 4)) for c in data]


def model_from_checkpoint(ckpt: dict[str, Any]) -> BevRenderNet:
    """Rebuild the network of a checkpoint and load its weights."""
    net = BevRenderNet(BevGeometry.from_dict(ckpt['geometry']),
                       cameras_from_dict(ckpt['cameras']),
                       BevRenderConfig.from_dict(ckpt['model_config']))
    net.load_state_dict(ckpt['model'])
    return net


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """``torch.load(weights_only=True)`` with a readable error."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f'{path}: checkpoint does not exist')
    try:
        ckpt = torch.load(path, map_location='cpu', weights_only=True)
    except pickle.UnpicklingError:
        raise ValueError(f'{path}: refused by the weights_only loader: it holds Python objects '
                         'other than tensors and plain data (not a bevrender_ros checkpoint; '
                         'never load such a file from an untrusted source)') from None
    except (RuntimeError, EOFError, OSError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ValueError(f'{path}: not a readable checkpoint (truncated?): {first}') from None
    if not isinstance(ckpt, dict) or ckpt.get('format') != CHECKPOINT_FORMAT:
        raise ValueError(f'{path}: not a bevrender_ros training checkpoint')
    return ckpt


def checkpoint_to_resume(run_dir: Path, resume: str | Path | None,
                         say: Callable[[str], None]) -> dict[str, Any] | None:
    """The checkpoint ``--resume`` names: a path, ``'auto'`` or None.

    ``'auto'`` is ``<run_dir>/last.pt`` when it exists (else a fresh run, None); a named
    checkpoint that does not exist is a FileNotFoundError.
    """
    if resume is None:
        return None
    path = run_dir / 'last.pt' if str(resume) == 'auto' else Path(resume)
    if path.is_file():
        ckpt = load_checkpoint(path)
        say(f'resuming from {path} at step {ckpt["step"]}')
        return ckpt
    if str(resume) != 'auto':
        raise FileNotFoundError(f'{path}: checkpoint to resume does not exist')
    return None


def check_same_model(ckpt: dict[str, Any], geometry: BevGeometry,
                     net_cfg: BevRenderConfig) -> None:
    """ConfigError unless the checkpoint was trained with this geometry and network config."""
    diffs = BevGeometry.from_dict(ckpt['geometry']).differences(geometry)
    if diffs or BevRenderConfig.from_dict(ckpt['model_config']) != net_cfg:
        raise ConfigError(f'checkpoint was trained with another model: geometry {diffs}, '
                          f'model_config {ckpt["model_config"]} vs {net_cfg.to_dict()}')


def initial_weights(path: str | Path) -> tuple[dict[str, torch.Tensor], dict[str, Any],
                                               dict[str, Any], str]:
    """Weights that start a run (``train.init_from``): a checkpoint or an exported model.

    An exported model (``models/NAME.pt``, e.g. the shipped one) lets a user fine-tune on their
    own recordings without the checkpoint it came from.

    Returns:
        ``(state_dict, geometry dict, model_config dict, description for the log)``.
    """
    from bevrender_ros.model.export import is_exported_model, load_exported, ModelLoadError
    if is_exported_model(path):
        try:
            module, meta = load_exported(path)
        except ModelLoadError as exc:
            raise ConfigError(f'train.init_from: {exc}') from None
        steps = meta.get('training', {}).get('steps')
        return (module.state_dict(), meta['geometry'], meta['model_config'],
                f'{path} (exported model, {steps} training steps)')
    init = load_checkpoint(path)
    return init['model'], init['geometry'], init['model_config'], f"{path} (step {init['step']})"


def hardware() -> dict[str, Any]:
    """What the run ran on (for the model card)."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                cpu = line.split(':', 1)[1].strip()
                break
    except OSError:
        pass
    return {'cpu': cpu, 'cores': os.cpu_count(), 'torch': str(torch.__version__),
            'threads': torch.get_num_threads(), 'python': platform.python_version()}


def checkpoint_state(*, step: int, elapsed_s: float, model: torch.nn.Module,
                     optimizer: torch.optim.Optimizer,
                     scheduler: torch.optim.lr_scheduler.LRScheduler, cfg: dict[str, Any],
                     geometry: BevGeometry, net_cfg: BevRenderConfig,
                     cameras: list[PinholeCamera], data_summary: dict[str, Any],
                     history: list[dict[str, Any]], world_size: int) -> dict[str, Any]:
    """The checkpoint dictionary (the layout in the module docstring); ``elapsed_s`` in s."""
    return {
        'format': CHECKPOINT_FORMAT, 'version': CHECKPOINT_VERSION,
        'step': step, 'elapsed_s': elapsed_s,
        'model': model.state_dict(), 'optimizer': optimizer.state_dict(),
        'scheduler': scheduler.state_dict(), 'config': cfg,
        'geometry': geometry.to_dict(), 'model_config': net_cfg.to_dict(),
        'cameras': cameras_to_dict(cameras), 'data': data_summary,
        'history': history, 'hardware': hardware(), 'world_size': world_size,
    }


def save_checkpoint(state: dict[str, Any], path: Path) -> None:
    """Write ``state`` to ``path`` through ``path.tmp`` and a rename."""
    tmp = path.parent / (path.name + '.tmp')
    torch.save(state, tmp)
    tmp.replace(path)
