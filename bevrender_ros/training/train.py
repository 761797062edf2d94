"""The training loop of ``bevrender train``: AdamW, warmup + cosine per step, DDP over gloo.

Single process: ``bevrender train --config config/train.yaml``. Several processes (CPU):
``torchrun --nproc-per-node 2 -m bevrender_ros.training.train --config ...``; every rank gets
its own shard of each epoch's permutation (same length on every rank), gradients are averaged
by :class:`~torch.nn.parallel.DistributedDataParallel` (gloo), rank 0 validates and writes
checkpoints, and stop / validate / checkpoint decisions are broadcast from rank 0 so the ranks
never diverge.

Per step: a batch of windows (``(B, T, V, 3, H, W)`` uint8 from the cache), photometric
augmentation per camera fused with the normalisation, ``BevRenderNet.forward`` (history under
``no_grad``; or, with ``sample.supervise: all``, a render after every recurrent step),
masked L1 (or MSE) against the label(s) plus ``train.ncc_weight`` x (1 - gray NCC), gradient
clipping, AdamW, the LR schedule. ``train.init_from`` starts a fresh run (new optimiser and
schedule) from another run's weights.

Checkpoints (``<run_dir>/last.pt``, ``best.pt``; git-ignored) hold only tensors and plain
types, so they load with ``torch.load(weights_only=True)``: model and optimizer state, the
scheduler state, the step, the config, the geometry, model config and rig, the data summary and
the validation history. ``--resume`` continues bit-for-bit in the same sample order (the
per-epoch permutation and every sample's draws are functions of the seed, epoch and index).
"""

from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path
import pickle
import platform
import random
import sys
import time
from typing import Any, Callable, cast

import numpy as np
import torch
import torch.distributed as dist
from torch import nn
from tqdm import tqdm

from bevrender_ros.calibration import cameras_to_dict
from bevrender_ros.errors import BevrenderError
from bevrender_ros.geometry import BevGeometry, PinholeCamera
from bevrender_ros.images import LUMA_WEIGHTS
from bevrender_ros.model.config import BevRenderConfig
from bevrender_ros.model.network import BevRenderNet
from bevrender_ros.model.preprocess import IMAGENET_MEAN, IMAGENET_STD
from bevrender_ros.runtime import keep_freed_memory
from bevrender_ros.training.config import ConfigError, load_config
from bevrender_ros.training.validate import masked_loss, NccValidator, val_loss

CHECKPOINT_VERSION = 1


# --- model ---------------------------------------------------------------------------------
def split_model_config(values: dict[str, Any]) -> tuple[BevGeometry, BevRenderConfig]:
    """The ``model`` section -> (geometry, network config); unknown keys name themselves."""
    geo_keys = set(BevGeometry.__dataclass_fields__)
    net_keys = set(BevRenderConfig.__dataclass_fields__)
    unknown = sorted(set(values) - geo_keys - net_keys)
    if unknown:
        raise ConfigError(f'unknown model keys {unknown}; geometry keys {sorted(geo_keys)}, '
                          f'network keys {sorted(net_keys)}')
    geometry = BevGeometry.from_dict({k: v for k, v in values.items() if k in geo_keys})
    net = BevRenderConfig.from_dict({k: v for k, v in values.items() if k in net_keys})
    return geometry, net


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
    if not isinstance(ckpt, dict) or ckpt.get('format') != 'bevrender_ros.checkpoint':
        raise ValueError(f'{path}: not a bevrender_ros training checkpoint')
    return ckpt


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


# --- helpers -------------------------------------------------------------------------------
def seed_everything(seed: int, rank: int) -> None:
    """Seed python, numpy and torch, per rank (model init is broadcast from rank 0 by DDP)."""
    random.seed(seed * 1000 + rank)
    np.random.seed((seed * 1000 + rank) % 2**32)
    torch.manual_seed(seed * 1000 + rank)


def lr_factor(step: int, warmup: int, total: int, min_ratio: float, schedule: str) -> float:
    """LR multiplier at ``step`` (0-based): linear warmup from 1/warmup, then cosine, clamped."""
    if warmup > 0 and step < warmup:
        return (step + 1) / warmup
    if schedule == 'constant':
        return 1.0
    span = max(1, total - warmup)
    progress = min(1.0, (step - warmup) / span)      # clamped: never rises after total
    return min_ratio + (1.0 - min_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))


_MEAN = torch.tensor(IMAGENET_MEAN).view(3, 1, 1) * 255.0
_STD = torch.tensor(IMAGENET_STD).view(3, 1, 1) * 255.0


def normalize_uint8(images: torch.Tensor) -> torch.Tensor:
    """``(..., 3, H, W)`` uint8 (or float 0..255) -> normalised float32 (the model's input)."""
    return (images.float() - _MEAN) / _STD


def augment_normalized(images: torch.Tensor, gen: torch.Generator, brightness: float,
                       contrast: float, saturation: float) -> torch.Tensor:
    """Photometric jitter + normalisation in one pass: ``(B, T, V, 3, H, W)`` uint8 -> float32.

    One draw per sample and camera (the same over the window's frames), applied in this order:
    brightness ``x * b``; contrast ``(x - m) * c + m`` around the frame's mean ``m`` (over
    channels and pixels); saturation ``(x - g) * s + g`` around the pixel's luma ``g``; clamp
    to [0, 255]; then the model's input normalisation (:func:`normalize_uint8`). All three are
    linear in the pixel, so they fold into one 3 x 3 colour matrix and an offset per frame and
    camera: ``c b S x + (1 - c) b m`` with ``S = s I + (1 - s) 1 luma^T`` (``S 1 = 1`` because
    the luma weights sum to 1). This is 3-4 passes over the images instead of ~12 (the jitter
    took a fifth of a CPU training step).
    """
    b, t, v, ch, h, w = images.shape
    x = images.float()

    def draw(amount: float) -> torch.Tensor:
        if amount <= 0:
            return torch.ones(b, 1, v)
        return 1.0 + amount * (2.0 * torch.rand(b, 1, v, 1, 1, 1, generator=gen) - 1.0
                               ).view(b, 1, v)
    gain_b, gain_c, gain_s = draw(brightness), draw(contrast), draw(saturation)
    luma = torch.tensor(LUMA_WEIGHTS)
    sat = (gain_s[..., None, None] * torch.eye(3)
           + (1.0 - gain_s)[..., None, None] * luma.view(1, 3))          # (B, 1, V, 3, 3)
    matrix = (gain_c * gain_b)[..., None, None] * sat
    offset = (1.0 - gain_c) * gain_b * x.mean(dim=(3, 4, 5))              # (B, T, V)
    std, mean = _STD.view(3), _MEAN.view(3)
    matrix = (matrix / std.view(3, 1)).expand(b, t, v, 3, 3).reshape(-1, 3, 3)
    offset = ((offset[..., None] - mean) / std).reshape(-1, 3, 1)
    out = torch.baddbmm(offset, matrix, x.view(-1, ch, h * w))
    lo, hi = (-mean / std).view(3, 1), ((255.0 - mean) / std).view(3, 1)
    return torch.clamp_(out, lo, hi).view(b, t, v, ch, h, w)


class EveryFrameRenders(nn.Module):
    """Training view of a :class:`BevRenderNet` that renders after every recurrent step.

    ``forward(images (B, T, V, 3, H, W), motions (B, T, 3)) -> (B, T, 3, S, S)``: the node's
    recurrent loop (warp, encoder step, render per frame), with the state detached between
    frames (truncated back-propagation, like the history under ``no_grad`` in
    ``BevRenderNet.forward``) so that every frame's render is supervised for the cost of one
    encoder pass each (``sample.supervise: all``).
    """

    def __init__(self, net: BevRenderNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, images: torch.Tensor, motions: torch.Tensor) -> torch.Tensor:
        state = self.net.init_state(images.shape[0])
        renders = []
        for t in range(images.shape[1]):
            state = self.net.step(images[:, t], (state[0].detach(), state[1].detach()),
                                  motions[:, t])
            renders.append(self.net.render(state))
        return torch.stack(renders, dim=1)


def label_mean_rgb(caches: list[Any], every: int = 10) -> list[float]:
    """Mean label colour (RGB in [0, 1]) over every ``every``-th frame of the caches."""
    sums, count = np.zeros(3), 0
    for cache in caches:
        labels = np.asarray(cache.labels[::every], dtype=np.float64)
        sums += labels.reshape(-1, 3).sum(axis=0) / 255.0
        count += labels.shape[0] * labels.shape[1] * labels.shape[2]
    return (sums / max(count, 1)).tolist()


def init_output_bias(model: BevRenderNet, mean_rgb: list[float]) -> None:
    """Start the render at the mean label colour: bias of the last 1x1 conv = logit(mean).

    A fresh render head outputs sigmoid(~0) = mid-grey; the first few hundred CPU steps would
    otherwise go into learning the average colour of the terrain.
    """
    last = [m for m in model.render_head.modules() if isinstance(m, nn.Conv2d)][-1]
    if last.bias is None or last.bias.numel() != 3:
        return
    p = torch.tensor(mean_rgb, dtype=last.bias.dtype).clamp(0.02, 0.98)
    with torch.no_grad():
        last.bias.copy_(torch.log(p / (1.0 - p)))


def collate(items: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """Stack the samples of a batch."""
    return {k: torch.stack([it[k] for it in items]) for k in items[0]}


def epoch_shard(n: int, epoch: int, seed: int, rank: int, world: int) -> list[int]:
    """This rank's sample order for an epoch: a seeded permutation, split evenly by rank."""
    gen = torch.Generator().manual_seed(seed * 7919 + epoch)
    perm = torch.randperm(n, generator=gen).tolist()
    per_rank = n // world
    return perm[rank * per_rank:(rank + 1) * per_rank]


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


# --- the loop ------------------------------------------------------------------------------
def train(cfg: dict[str, Any], resume: str | Path | None = None, progress: bool = True,
          log: Callable[[str], None] | None = None, dataset: Any = None) -> dict[str, Any]:
    """Run (or resume) a training run; returns a summary.

    Args:
        cfg: the configuration (:func:`bevrender_ros.training.config.load_config`).
        resume: a checkpoint, ``'auto'`` (``<run_dir>/last.pt`` if it exists) or None.
        progress: show the tqdm bar (rank 0).
        log: line logger (default: print on rank 0).
        dataset: a prepared :class:`~bevrender_ros.training.data.TrainingData`-like object
            (tests); by default built from ``cfg['data']``.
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
    ckpt = None
    if resume is not None:
        path = run_dir / 'last.pt' if str(resume) == 'auto' else Path(resume)
        if path.is_file():
            ckpt = load_checkpoint(path)
            say(f'resuming from {path} at step {ckpt["step"]}')
        elif str(resume) != 'auto':
            raise FileNotFoundError(f'{path}: checkpoint to resume does not exist')
    geometry, net_cfg = split_model_config(cfg['model'])
    if ckpt is not None:
        stored = BevGeometry.from_dict(ckpt['geometry'])
        diffs = stored.differences(geometry)
        if diffs or BevRenderConfig.from_dict(ckpt['model_config']) != net_cfg:
            raise ConfigError(f'checkpoint was trained with another model: geometry {diffs}, '
                              f'model_config {ckpt["model_config"]} vs {net_cfg.to_dict()}')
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
    model = BevRenderNet(geometry, data.cameras, net_cfg)
    if ckpt is not None:
        model.load_state_dict(ckpt['model'])
    elif tc['init_from']:
        weights, init_geometry, init_config, described = initial_weights(tc['init_from'])
        diffs = BevGeometry.from_dict(init_geometry).differences(geometry)
        if diffs or BevRenderConfig.from_dict(init_config) != net_cfg:
            raise ConfigError(f"train.init_from {tc['init_from']}: trained with another model: "
                              f"geometry {diffs}, model_config {init_config}")
        model.load_state_dict(weights)
        say(f'initialised from {described}; fresh optimiser')
    elif tc['init_output_bias']:
        val_ids = {id(c) for c in data.val_caches}
        train_caches = [c for c in data.caches if id(c) not in val_ids]
        init_output_bias(model, label_mean_rgb(train_caches))
    model.train()
    seed_everything(seed, rank)
    every_frame = data.train.sample.supervise == 'all'
    trained: nn.Module = EveryFrameRenders(model) if every_frame else model
    ddp_model: nn.Module = (nn.parallel.DistributedDataParallel(trained) if distributed
                            else trained)
    opt = torch.optim.AdamW(model.parameters(), lr=float(tc['lr']),
                            betas=cast(tuple[float, float], tuple(float(b) for b in tc['betas'])),
                            eps=float(tc['eps']), weight_decay=float(tc['weight_decay']))
    max_steps = int(tc['max_steps'])
    min_ratio = float(tc['min_lr']) / float(tc['lr'])

    def factor(s: int) -> float:
        return lr_factor(s, int(tc['warmup_steps']), max_steps, min_ratio, str(tc['schedule']))
    sched = torch.optim.lr_scheduler.LambdaLR(opt, factor)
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
    aug = tc['augment'] or {}
    kind = str(tc['loss']).lower()
    if kind not in ('l1', 'mse'):
        raise ConfigError(f"train.loss must be 'l1' or 'mse', got {tc['loss']!r}")
    ncc_weight = float(tc['ncc_weight'])
    if main:
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / 'config.json').write_text(json.dumps(cfg, indent=1))
        say(f'{n_train} training samples, {len(data.val)} validation samples, {world} rank(s), '
            f'{steps_per_epoch} steps/epoch, batch {bs}/rank, {max_steps} steps')
    metrics_file = run_dir / 'metrics.jsonl'

    def write_metrics(entry: dict[str, Any]) -> None:
        if main:
            with metrics_file.open('a') as f:
                f.write(json.dumps(entry) + '\n')

    def save(name: str) -> None:
        if not main:
            return
        state = {
            'format': 'bevrender_ros.checkpoint', 'version': CHECKPOINT_VERSION,
            'step': step, 'elapsed_s': elapsed_before + (time.perf_counter() - t_start),
            'model': model.state_dict(), 'optimizer': opt.state_dict(),
            'scheduler': sched.state_dict(), 'config': cfg,
            'geometry': geometry.to_dict(), 'model_config': net_cfg.to_dict(),
            'cameras': cameras_to_dict(data.cameras), 'data': data.summary,
            'history': history, 'hardware': hardware(), 'world_size': world,
        }
        tmp = run_dir / (name + '.tmp')
        torch.save(state, tmp)
        tmp.replace(run_dir / name)

    def validate() -> dict[str, Any]:
        entry: dict[str, Any] = {'step': step, 'elapsed_s': round(
            elapsed_before + time.perf_counter() - t_start, 1)}
        t0 = time.perf_counter()
        entry['val_loss'] = val_loss(model, data.val, int(vc['loss_samples']), bs, kind,
                                     normalize_uint8, ncc_weight)
        if validator is not None:
            ncc = validator.run(model, input_size)
            entry['ncc'] = ncc
        entry['val_s'] = round(time.perf_counter() - t0, 1)
        history.append(entry)
        write_metrics({'type': 'val', **entry})
        ncc = entry.get('ncc', {})
        say(f'[val] step {step}: loss {entry["val_loss"]:.4f}, NCC match '
            f'{100 * ncc.get("match_rate", float("nan")):.1f} %, mean '
            f'{ncc.get("mean_m", float("nan")):.1f} m, median '
            f'{ncc.get("median_m", float("nan")):.1f} m ({entry["val_s"]} s)')
        return entry

    def better(entry: dict[str, Any]) -> bool:
        def key(e: dict[str, Any]) -> tuple[float, float]:
            rate = float(e.get('ncc', {}).get('match_rate', -1.0))
            loss = float(e.get('val_loss', math.inf))
            return (rate if rate == rate else -1.0, -loss if loss == loss else -math.inf)
        return all(key(entry) >= key(e) for e in history)

    t_start = time.perf_counter()
    t_ckpt = t_val = time.perf_counter()
    max_s = float(tc['max_minutes']) * 60.0
    bar = tqdm(total=max_steps, initial=step, desc='train', unit='step',
               disable=not (main and progress), mininterval=1.0 if sys.stderr.isatty() else 60.0,
               dynamic_ncols=True)
    window_loss, window_n, t_window = 0.0, 0, time.perf_counter()
    epoch = -1
    shard: list[int] = []
    reason = 'max_steps'
    while step < max_steps:
        if step // steps_per_epoch != epoch:
            epoch = step // steps_per_epoch
            data.train.set_epoch(epoch)
            shard = epoch_shard(n_train, epoch, seed, rank, world)
        b = step % steps_per_epoch
        batch = collate([data.train[i] for i in shard[b * bs:(b + 1) * bs]])
        gen = torch.Generator().manual_seed(seed * 1_000_003 + step * 131 + rank)
        images = augment_normalized(batch['images'], gen, float(aug.get('brightness', 0.0)),
                                    float(aug.get('contrast', 0.0)),
                                    float(aug.get('saturation', 0.0)))
        out = ddp_model(images, batch['motions'])
        if every_frame:
            loss = masked_loss(out, batch['labels'], batch['valids'], kind, ncc_weight)
        else:
            loss = masked_loss(out, batch['label'], batch['valid'], kind, ncc_weight)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if float(tc['grad_clip']) > 0:
            nn.utils.clip_grad_norm_(model.parameters(), float(tc['grad_clip']))
        opt.step()
        sched.step()
        step += 1
        window_loss += float(loss.detach())
        window_n += 1
        # Rank 0 decides; everyone follows (a time-based decision must not split the ranks).
        now = time.perf_counter()
        flags = torch.tensor([
            float(max_s > 0 and now - t_start >= max_s),
            float(float(vc['every_minutes']) > 0 and now - t_val >= 60 * float(vc['every_minutes'])
                  or (int(vc['every_steps']) > 0 and step % int(vc['every_steps']) == 0)),
            float(now - t_ckpt >= 60 * float(tc['checkpoint_minutes']))])
        if distributed:
            dist.broadcast(flags, 0)
        if step % int(tc['log_every']) == 0 or step == max_steps:
            sps = window_n * bs * world / max(1e-9, now - t_window)
            mean = window_loss / max(1, window_n)
            bar.set_postfix(loss=f'{mean:.4f}', samples_s=f'{sps:.2f}',
                            lr=f'{sched.get_last_lr()[0]:.2e}')
            write_metrics({'type': 'train', 'step': step, 'epoch': epoch, 'loss': mean,
                           'lr': sched.get_last_lr()[0], 'samples_per_s': sps,
                           'elapsed_s': round(elapsed_before + now - t_start, 1)})
            if not sys.stderr.isatty() or not progress:
                say(f'step {step} epoch {epoch} loss {mean:.4f} lr '
                    f'{sched.get_last_lr()[0]:.2e} {sps:.2f} samples/s')
            window_loss, window_n, t_window = 0.0, 0, time.perf_counter()
        bar.update(1)
        if flags[1] > 0:
            if main:
                entry = validate()
                if better(entry):
                    save('best.pt')
            if distributed:
                dist.barrier()
            t_val = time.perf_counter()
        if flags[2] > 0:
            save('last.pt')
            t_ckpt = time.perf_counter()
        if flags[0] > 0:
            reason = 'max_minutes'
            break
    bar.close()
    if distributed:
        # DDP broadcasts buffers (BN statistics) from rank 0 before each forward; after the
        # last step the ranks' statistics differ by one update, so end on rank 0's.
        for buf in model.buffers():
            dist.broadcast(buf, 0)
    if main:
        entry = validate()
        if better(entry):
            save('best.pt')
    save('last.pt')
    if distributed:
        dist.barrier()
    total_s = elapsed_before + time.perf_counter() - t_start
    say(f'done: {step} steps ({reason}) in {total_s / 60:.1f} min total')
    return {'step': step, 'elapsed_s': total_s, 'history': history, 'reason': reason,
            'final_loss': history[-1]['val_loss'] if history else float('nan'),
            'weights': {k: v.detach().clone() for k, v in model.state_dict().items()}}


def main(argv: list[str] | None = None) -> int:
    """``python -m bevrender_ros.training.train`` (what torchrun launches)."""
    from bevrender_ros.training.cli import add_train_arguments
    keep_freed_memory()  # torch is loaded already: only the allocator setting still applies
    parser = argparse.ArgumentParser(prog='bevrender-train')
    add_train_arguments(parser)
    args = parser.parse_args(argv)
    return run_train(args)


def run_train(args: argparse.Namespace) -> int:
    """Build the config from the arguments and train."""
    overrides = list(args.overrides)
    if args.run_dir:
        overrides.append(f'run_dir={args.run_dir}')
    if args.max_steps is not None:
        overrides.append(f'train.max_steps={args.max_steps}')
    if args.max_minutes is not None:
        overrides.append(f'train.max_minutes={args.max_minutes}')
    try:
        cfg = load_config(args.config, overrides)
        train(cfg, args.resume, progress=not args.no_progress)
    except (BevrenderError, FileNotFoundError, ValueError) as exc:
        print(f'bevrender train: {exc}', file=sys.stderr)
        return 2
    finally:
        if dist.is_initialized():
            dist.destroy_process_group()
    return 0


if __name__ == '__main__':
    sys.exit(main())
