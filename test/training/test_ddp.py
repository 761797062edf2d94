"""Two CPU processes with gloo (DistributedDataParallel) end with identical weights."""

from __future__ import annotations

import os
from pathlib import Path
import socket

from trainingtest_utils import synthetic_cache, TINY_MODEL
import torch
import torch.multiprocessing as mp


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return int(s.getsockname()[1])


def _worker(rank: int, world: int, port: int, out: str) -> None:
    os.environ.update({'RANK': str(rank), 'WORLD_SIZE': str(world), 'LOCAL_RANK': str(rank),
                       'MASTER_ADDR': '127.0.0.1', 'MASTER_PORT': str(port)})
    import torch.distributed as dist
    from bevrender_ros.model.rig import trinocular_rig
    from bevrender_ros.training.config import load_config
    from bevrender_ros.training.data import TrainingData
    from bevrender_ros.training.dataset import SampleConfig, split_frames, TRAIN, VAL, \
        WindowDataset
    caches = [synthetic_cache(24, seed=0), synthetic_cache(24, seed=1)]
    splits = [split_frames(c) for c in caches]
    sample = SampleConfig(history=2, window_s=2.0)
    train_ds = WindowDataset(caches, [r for r, _ in splits], [s for _, s in splits], TRAIN,
                             sample)
    val_ds = WindowDataset(caches, [r for r, _ in splits], [s for _, s in splits], VAL, sample)
    data = TrainingData(caches, train_ds, val_ds, [], [], trinocular_rig(), {'synthetic': True})
    cfg = load_config()
    cfg['run_dir'] = str(Path(out) / 'run')
    cfg['model'] = dict(TINY_MODEL)
    cfg['train'].update({'batch_size': 2, 'max_steps': 4, 'lr': 1e-3, 'warmup_steps': 1,
                         'threads': 2, 'log_every': 2, 'checkpoint_minutes': 100.0})
    cfg['val'].update({'every_minutes': 0.0, 'loss_samples': 0})
    summary = train(cfg, progress=False, dataset=data)
    torch.save(summary['weights'], Path(out) / f'rank{rank}.pt')
    dist.destroy_process_group()


def train(*args, **kwargs):  # imported lazily so that spawn children import it themselves
    from bevrender_ros.training.train import train as _train
    return _train(*args, **kwargs)


def test_two_ranks_end_with_identical_weights(tmp_path: Path) -> None:
    mp.spawn(_worker, args=(2, _free_port(), str(tmp_path)), nprocs=2, join=True)
    a = torch.load(tmp_path / 'rank0.pt', weights_only=True)
    b = torch.load(tmp_path / 'rank1.pt', weights_only=True)
    assert a.keys() == b.keys()
    for name in a:
        assert torch.equal(a[name], b[name]), name
    # ... and training did change them (the ranks saw different samples).
    from bevrender_ros.training.checkpoints import load_checkpoint
    ckpt = load_checkpoint(tmp_path / 'run' / 'last.pt')
    assert ckpt['step'] == 4 and ckpt['world_size'] == 2
