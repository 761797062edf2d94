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

:func:`train` orchestrates; the parts are :func:`~.run_setup.setup_run` (ranks, data, model,
optimiser, resumed state), :func:`~.step.optimisation_step` (one step),
:func:`~.validate.validation_entry` (validation), :mod:`~.checkpoints` (the checkpoint layout,
loading and saving) and :class:`~.run_log.RunLog` (metrics, log lines, progress bar).
"""

from __future__ import annotations

import argparse
from pathlib import Path
import sys
import time
from typing import Any, Callable

import torch
import torch.distributed as dist

from bevrender_ros.errors import BevrenderError
from bevrender_ros.runtime import keep_freed_memory
from bevrender_ros.training.args import add_train_arguments, config_overrides
from bevrender_ros.training.checkpoints import checkpoint_state, save_checkpoint
from bevrender_ros.training.config import load_config
from bevrender_ros.training.run_log import RunLog
from bevrender_ros.training.run_setup import setup_run, TrainingRun
from bevrender_ros.training.step import BatchOrder, optimisation_step
from bevrender_ros.training.validate import is_best, validation_entry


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

    Returns:
        ``{'step', 'elapsed_s' (training time over all resumes, s), 'history' (validation
        entries), 'reason' ('max_steps' or 'max_minutes'), 'final_loss' (last val_loss),
        'weights' (a copy of the final state dict)}``.
    """
    run = setup_run(cfg, resume, log, dataset)
    t_start = time.perf_counter()
    t_ckpt = t_val = time.perf_counter()
    report = RunLog(run, progress)
    order = BatchOrder(run)
    reason = 'max_steps'
    while run.step < run.max_steps:
        loss = optimisation_step(run, order.batch(run.step))
        run.step += 1
        now = time.perf_counter()
        stop, validate_now, checkpoint_now = decisions(run, now - t_start, now - t_val,
                                                       now - t_ckpt)
        report.train_step(loss, order.epoch, now, run.elapsed_before + now - t_start)
        if validate_now:
            if run.main:
                validate(run, report, t_start)
            if run.distributed:
                dist.barrier()
            t_val = time.perf_counter()
        if checkpoint_now:
            save(run, 'last.pt', t_start)
            t_ckpt = time.perf_counter()
        if stop:
            reason = 'max_minutes'
            break
    report.close()
    if run.distributed:
        # DDP broadcasts buffers (BN statistics) from rank 0 before each forward; after the
        # last step the ranks' statistics differ by one update, so end on rank 0's.
        for buf in run.model.buffers():
            dist.broadcast(buf, 0)
    if run.main:
        validate(run, report, t_start)
    save(run, 'last.pt', t_start)
    if run.distributed:
        dist.barrier()
    total_s = run.elapsed_before + time.perf_counter() - t_start
    run.say(f'done: {run.step} steps ({reason}) in {total_s / 60:.1f} min total')
    history = run.history
    return {'step': run.step, 'elapsed_s': total_s, 'history': history, 'reason': reason,
            'final_loss': history[-1]['val_loss'] if history else float('nan'),
            'weights': {k: v.detach().clone() for k, v in run.model.state_dict().items()}}


def decisions(run: TrainingRun, since_start_s: float, since_val_s: float,
              since_ckpt_s: float) -> tuple[bool, bool, bool]:
    """``(stop, validate, checkpoint)`` after ``run.step``, decided by rank 0 for all ranks.

    A time-based decision must not split the ranks, so rank 0's is broadcast. Times in s since
    this process started training, last validated and last wrote ``last.pt``.
    """
    tc, vc = run.cfg['train'], run.cfg['val']
    max_s = float(tc['max_minutes']) * 60.0
    flags = torch.tensor([
        float(max_s > 0 and since_start_s >= max_s),
        float(float(vc['every_minutes']) > 0 and since_val_s >= 60 * float(vc['every_minutes'])
              or (int(vc['every_steps']) > 0 and run.step % int(vc['every_steps']) == 0)),
        float(since_ckpt_s >= 60 * float(tc['checkpoint_minutes']))])
    if run.distributed:
        dist.broadcast(flags, 0)
    return bool(flags[0] > 0), bool(flags[1] > 0), bool(flags[2] > 0)


def validate(run: TrainingRun, report: RunLog, t_start: float) -> None:
    """Validate (rank 0), add the entry to the history and log; ``best.pt`` if it is the best.

    ``t_start``: ``time.perf_counter()`` when this process started training.
    """
    entry = validation_entry(run.model, run.data.val, run.validator, run.input_size,
                             int(run.cfg['val']['loss_samples']), run.batch_size, run.loss_kind,
                             run.ncc_weight, run.step,
                             run.elapsed_before + time.perf_counter() - t_start)
    run.history.append(entry)
    report.validation(entry)
    if is_best(entry, run.history):
        save(run, 'best.pt', t_start)


def save(run: TrainingRun, name: str, t_start: float) -> None:
    """Write the checkpoint ``<run_dir>/NAME`` (rank 0; the other ranks do nothing)."""
    if not run.main:
        return
    state = checkpoint_state(
        step=run.step, elapsed_s=run.elapsed_before + (time.perf_counter() - t_start),
        model=run.model, optimizer=run.optimizer, scheduler=run.scheduler, cfg=run.cfg,
        geometry=run.geometry, net_cfg=run.net_cfg, cameras=run.data.cameras,
        data_summary=run.data.summary, history=run.history, world_size=run.world)
    save_checkpoint(state, run.run_dir / name)


def main(argv: list[str] | None = None) -> int:
    """``python -m bevrender_ros.training.train`` (what torchrun launches)."""
    keep_freed_memory()  # torch is loaded already: only the allocator setting still applies
    parser = argparse.ArgumentParser(prog='bevrender-train')
    add_train_arguments(parser)
    args = parser.parse_args(argv)
    return run_train(args)


def run_train(args: argparse.Namespace) -> int:
    """Build the config from the arguments and train; returns the exit code."""
    try:
        cfg = load_config(args.config, config_overrides(args))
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
