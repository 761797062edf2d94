"""The optimiser of a training run: AdamW and a per-step LR schedule (warmup + cosine)."""

from __future__ import annotations

import math
from typing import Any, cast, Iterable

import torch


def lr_factor(step: int, warmup: int, total: int, min_ratio: float, schedule: str) -> float:
    """LR multiplier at ``step`` (0-based): linear warmup from 1/warmup, then cosine, clamped."""
    if warmup > 0 and step < warmup:
        return (step + 1) / warmup
    if schedule == 'constant':
        return 1.0
    span = max(1, total - warmup)
    progress = min(1.0, (step - warmup) / span)      # clamped: never rises after total
    return min_ratio + (1.0 - min_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))


def build_optimizer(params: Iterable[torch.nn.Parameter], tc: dict[str, Any], max_steps: int
                    ) -> tuple[torch.optim.AdamW, torch.optim.lr_scheduler.LambdaLR]:
    """AdamW and its LR schedule from the ``train`` section (``lr``, ``betas``, ``eps``,
    ``weight_decay``, ``min_lr``, ``warmup_steps``, ``schedule``) over ``max_steps`` steps."""
    opt = torch.optim.AdamW(params, lr=float(tc['lr']),
                            betas=cast(tuple[float, float], tuple(float(b) for b in tc['betas'])),
                            eps=float(tc['eps']), weight_decay=float(tc['weight_decay']))
    min_ratio = float(tc['min_lr']) / float(tc['lr'])

    def factor(s: int) -> float:
        return lr_factor(s, int(tc['warmup_steps']), max_steps, min_ratio, str(tc['schedule']))
    return opt, torch.optim.lr_scheduler.LambdaLR(opt, factor)
