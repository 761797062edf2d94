"""A training run set up: ranks, data, model, optimiser, resumed state (:func:`setup_run`).

Several processes (torchrun sets ``WORLD_SIZE`` / ``RANK``) join a gloo process group; rank 0
builds the data first (generating simulated worlds, writing caches), the others then open it.
The model starts identical on every rank (seeded as rank 0); everything after is seeded per
rank.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import json
import os
from pathlib import Path
import random
from typing import Any, Callable

import numpy as np
import torch
import torch.distributed as dist
from torch import nn

from bevrender_ros.geometry import BevGeometry
from bevrender_ros.model.config import BevRenderConfig
from bevrender_ros.model.network import BevRenderNet
from bevrender_ros.training.checkpoints import check_same_model, checkpoint_to_resume
from bevrender_ros.training.config import ConfigError
from bevrender_ros.training.model_setup import build_model, EveryFrameRenders, split_model_config
from bevrender_ros.training.optimizer import build_optimizer
from bevrender_ros.training.validate import NccValidator


def seed_everything(seed: int, rank: int) -> None:
    """Seed python, numpy and torch, per rank (model init is broadcast from rank 0 by DDP)."""
    random.seed(seed * 1000 + rank)
    np.random.seed((seed * 1000 + rank) % 2**32)
    torch.manual_seed(seed * 1000 + rank)


@dataclass
class TrainingRun:
    """Everything a training run's loop works on; ``step``, ``history`` change as it runs."""

    cfg: dict[str, Any]
    world: int                          # number of ranks
    rank: int
    say: Callable[[str], None]          # line logger
    run_dir: Path
    geometry: BevGeometry
    net_cfg: BevRenderConfig
    data: Any                           # TrainingData-like (train / val datasets, caches)
    model: BevRenderNet
    trained: nn.Module                  # what the step calls: model or its every-frame view,
    every_frame: bool                   # DDP-wrapped with several ranks
    optimizer: torch.optim.AdamW
    scheduler: torch.optim.lr_scheduler.LambdaLR
    validator: NccValidator | None      # rank 0 with validation sequences only
    batch_size: int                     # per rank
    steps_per_epoch: int
    max_steps: int
    loss_kind: str                      # 'l1' or 'mse'
    ncc_weight: float
    step: int = 0
    elapsed_before: float = 0.0         # s of training before this process (resumes)
    history: list[dict[str, Any]] = field(default_factory=list)   # validation entries

    @property
    def distributed(self) -> bool:
        """More than one rank."""
        return self.world > 1

    @property
    def main(self) -> bool:
        """Rank 0 (validates, logs, writes checkpoints)."""
        return self.rank == 0

    @property
    def seed(self) -> int:
        """The run's seed."""
        return int(self.cfg['seed'])

    @property
    def input_size(self) -> tuple[int, int]:
        """The network's input ``(width, height)`` in px."""
        return (self.net_cfg.input_width, self.net_cfg.input_height)


def setup_run(cfg: dict[str, Any], resume: str | Path | None,
              log: Callable[[str], None] | None, dataset: Any) -> TrainingRun:
    """Join the ranks, build data and model, the optimiser; load the resumed state.

    Args:
        cfg: the configuration (:func:`bevrender_ros.training.config.load_config`).
        resume: a checkpoint, ``'auto'`` (``<run_dir>/last.pt`` if it exists) or None.
        log: line logger (default: print on rank 0).
        dataset: a prepared TrainingData-like object, or None to build it from ``cfg['data']``.
    """
    world = int(os.environ.get('WORLD_SIZE', '1'))
    rank = int(os.environ.get('RANK', '0'))
    distributed = world > 1
    if distributed and not dist.is_initialized():
        dist.init_process_group('gloo')
    main = rank == 0
    say = log or (lambda m: print(m, flush=True)) if main else (lambda _m: None)
    tc, vc = cfg['train'], cfg['val']
    torch.set_num_threads(max(1, int(tc['threads']) // world))
    seed = int(cfg['seed'])
    run_dir = Path(cfg['run_dir'])
    ckpt = checkpoint_to_resume(run_dir, resume, say)
    geometry, net_cfg = split_model_config(cfg['model'])
    if ckpt is not None:
        check_same_model(ckpt, geometry, net_cfg)
    input_size = (net_cfg.input_width, net_cfg.input_height)

    # Data: rank 0 generates worlds and builds caches first, the others then open them.
    if dataset is None:
        from bevrender_ros.training.data import build_data
        if main:
            dataset = build_data(cfg, geometry, input_size, say)
        if distributed:
            dist.barrier()
        if not main:
            dataset = build_data(cfg, geometry, input_size)
    data = dataset
    seed_everything(seed, 0)                 # identical init on every rank
    model = build_model(geometry, data.cameras, net_cfg, tc, data, ckpt, say)
    seed_everything(seed, rank)
    every_frame = data.train.sample.supervise == 'all'
    trained: nn.Module = EveryFrameRenders(model) if every_frame else model
    if distributed:
        trained = nn.parallel.DistributedDataParallel(trained)
    max_steps = int(tc['max_steps'])
    opt, sched = build_optimizer(model.parameters(), tc, max_steps)
    step, elapsed_before, history = 0, 0.0, []
    if ckpt is not None:
        opt.load_state_dict(ckpt['optimizer'])
        sched.load_state_dict(ckpt['scheduler'])
        step = int(ckpt['step'])
        elapsed_before = float(ckpt['elapsed_s'])
        history = list(ckpt.get('history', []))

    validator = None
    if main and data.val_caches:
        validator = NccValidator(data.val_caches, [str(s.map_path) for s in data.val_sources],
                                 geometry, float(vc['search_m']), int(vc['max_frames']),
                                 int(vc['match_every']))
    bs = int(tc['batch_size'])
    n_train = len(data.train)
    steps_per_epoch = max(1, (n_train // world) // bs)
    kind = str(tc['loss']).lower()
    if kind not in ('l1', 'mse'):
        raise ConfigError(f"train.loss must be 'l1' or 'mse', got {tc['loss']!r}")
    ncc_weight = float(tc['ncc_weight'])
    if main:
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / 'config.json').write_text(json.dumps(cfg, indent=1))
        say(f'{n_train} training samples, {len(data.val)} validation samples, {world} rank(s), '
            f'{steps_per_epoch} steps/epoch, batch {bs}/rank, {max_steps} steps')
    return TrainingRun(cfg=cfg, world=world, rank=rank, say=say, run_dir=run_dir,
                       geometry=geometry, net_cfg=net_cfg, data=data, model=model,
                       trained=trained, every_frame=every_frame, optimizer=opt,
                       scheduler=sched, validator=validator, batch_size=bs,
                       steps_per_epoch=steps_per_epoch, max_steps=max_steps, loss_kind=kind,
                       ncc_weight=ncc_weight, step=step,
                       elapsed_before=elapsed_before, history=history)
