"""One optimisation step of a training run: its batch, augmentation, loss, backward, AdamW.

Sample order: every epoch a seeded permutation of the training samples, split evenly over the
ranks (:func:`epoch_shard`); step ``s`` takes batch ``s % steps_per_epoch`` of epoch
``s // steps_per_epoch``. Augmentation draws from a generator seeded by (seed, step, rank).
Both are functions of the seed, so a resumed run continues in the same order.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from bevrender_ros.training.augment import augment_normalized
from bevrender_ros.training.run_setup import TrainingRun
from bevrender_ros.training.validate import masked_loss


def collate(items: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """Stack the samples of a batch."""
    return {k: torch.stack([it[k] for it in items]) for k in items[0]}


def epoch_shard(n: int, epoch: int, seed: int, rank: int, world: int) -> list[int]:
    """This rank's sample order for an epoch: a seeded permutation, split evenly by rank."""
    gen = torch.Generator().manual_seed(seed * 7919 + epoch)
    perm = torch.randperm(n, generator=gen).tolist()
    per_rank = n // world
    return perm[rank * per_rank:(rank + 1) * per_rank]


class BatchOrder:
    """This rank's batches, step by step (sets the training dataset's epoch when it changes)."""

    def __init__(self, run: TrainingRun) -> None:
        self.run = run
        self.epoch = -1
        self._shard: list[int] = []

    def batch(self, step: int) -> dict[str, torch.Tensor]:
        """The batch of ``step`` (0-based): ``images (B, T, V, 3, H, W)`` uint8, ``motions
        (B, T, 3)``, labels and valid masks (see :class:`~.dataset.WindowDataset`)."""
        run = self.run
        if step // run.steps_per_epoch != self.epoch:
            self.epoch = step // run.steps_per_epoch
            run.data.train.set_epoch(self.epoch)
            self._shard = epoch_shard(len(run.data.train), self.epoch, run.seed, run.rank,
                                      run.world)
        b = step % run.steps_per_epoch
        bs = run.batch_size
        return collate([run.data.train[i] for i in self._shard[b * bs:(b + 1) * bs]])


def optimisation_step(run: TrainingRun, batch: dict[str, torch.Tensor]) -> float:
    """Augment, forward, loss, backward, clip, AdamW and LR step at ``run.step``; the loss.

    ``run.step`` is left to the caller to advance.
    """
    tc: dict[str, Any] = run.cfg['train']
    aug = tc['augment'] or {}
    gen = torch.Generator().manual_seed(run.seed * 1_000_003 + run.step * 131 + run.rank)
    images = augment_normalized(batch['images'], gen, float(aug.get('brightness', 0.0)),
                                float(aug.get('contrast', 0.0)),
                                float(aug.get('saturation', 0.0)))
    out = run.trained(images, batch['motions'])
    if run.every_frame:
        loss = masked_loss(out, batch['labels'], batch['valids'], run.loss_kind, run.ncc_weight)
    else:
        loss = masked_loss(out, batch['label'], batch['valid'], run.loss_kind, run.ncc_weight)
    run.optimizer.zero_grad(set_to_none=True)
    loss.backward()
    if float(tc['grad_clip']) > 0:
        nn.utils.clip_grad_norm_(run.model.parameters(), float(tc['grad_clip']))
    run.optimizer.step()
    run.scheduler.step()
    return float(loss.detach())
