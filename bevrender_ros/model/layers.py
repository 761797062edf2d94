"""Small building blocks of the encoder.

Channel LayerNorm, conv MLP, local perception unit, drop path, the offset networks, the masked
softmax and the initial sample pattern of the local attentions.

All maps are channels-first ``(B, C, H, W)``.
"""

from __future__ import annotations

import torch
from torch import nn, Tensor
import torch.nn.functional as F


class ChannelLayerNorm(nn.Module):
    """LayerNorm over the channel axis of a ``(B, C, H, W)`` map (per pixel, like DAT's proxy)."""

    def __init__(self, channels: int, eps: float = 1e-5) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(channels, eps=eps)

    def forward(self, x: Tensor) -> Tensor:
        """``(B, C, H, W)`` -> ``(B, C, H, W)``."""
        return self.norm(x.permute(0, 2, 3, 1)).permute(0, 3, 1, 2)


class DropPath(nn.Module):
    """Stochastic depth on a residual branch: zero the branch per sample with probability p.

    Active only in training mode (``self.training`` is read, never set). p = 0 is the identity.
    """

    def __init__(self, p: float = 0.0) -> None:
        super().__init__()
        self.p = float(p)

    def forward(self, x: Tensor) -> Tensor:
        """``(B, ...)`` -> ``(B, ...)``."""
        if self.p == 0.0 or not self.training:
            return x
        keep = 1.0 - self.p
        shape = [x.shape[0]] + [1] * (x.dim() - 1)
        mask = torch.empty(shape, dtype=x.dtype, device=x.device).bernoulli_(keep)
        return x * mask / keep


class LocalPerception(nn.Module):
    """Depthwise 3x3 conv (with bias) used as a residual local-perception unit before attention."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(channels, channels, 3, padding=1, groups=channels)

    def forward(self, x: Tensor) -> Tensor:
        """``(B, C, H, W)`` -> ``(B, C, H, W)`` (the branch only; the caller adds the residual)."""
        return self.conv(x)


class ConvMlp(nn.Module):
    """Transformer MLP with a depthwise conv: 1x1 C->eC, y + DW3x3(y), GELU, 1x1 eC->C."""

    def __init__(self, channels: int, ratio: int) -> None:
        super().__init__()
        hidden = channels * ratio
        self.fc1 = nn.Conv2d(channels, hidden, 1)
        self.dwconv = nn.Conv2d(hidden, hidden, 3, padding=1, groups=hidden)
        self.fc2 = nn.Conv2d(hidden, channels, 1)

    def forward(self, x: Tensor) -> Tensor:
        """``(B, C, H, W)`` -> ``(B, C, H, W)``."""
        y = self.fc1(x)
        y = y + self.dwconv(y)
        return self.fc2(F.gelu(y))


class OffsetNet(nn.Module):
    """DAT offset network: depthwise 3x3 -> channel LN -> GELU -> 1x1 (no bias) -> ``out`` maps.

    The output is the raw (unbounded) offset; callers bound it with ``tanh`` and scale it. The
    last conv starts small so the initial samples sit on their reference points, but not at
    zero, so every layer of the net gets a gradient from the first step on.
    """

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.dwconv = nn.Conv2d(in_channels, in_channels, 3, padding=1, groups=in_channels)
        self.norm = ChannelLayerNorm(in_channels)
        self.proj = nn.Conv2d(in_channels, out_channels, 1, bias=False)
        nn.init.normal_(self.proj.weight, std=0.01)

    def forward(self, x: Tensor) -> Tensor:
        """``(B, Cin, H, W)`` -> ``(B, out_channels, H, W)``."""
        return self.proj(F.gelu(self.norm(self.dwconv(x))))


class PillarOffsetNet(nn.Module):
    """Per-view SCA offset network on pillar tokens.

    The paper's per-view "distinct convolution layers", with one output layout for all views.

    Each query channel is expanded to h channels (one per height slice; the reference's grouped
    1x1 conv C -> C h) -> LayerNorm -> GELU -> linear (no bias) -> ``out`` raw offsets. All of it
    is per pillar (1x1), so it runs only on the pillars a view sees, in token layout.
    """

    def __init__(self, channels: int, cells_h: int, out_channels: int) -> None:
        super().__init__()
        self.expand_weight = nn.Parameter(torch.empty(channels, cells_h))
        self.expand_bias = nn.Parameter(torch.zeros(channels, cells_h))
        # Like a grouped conv with one input channel per group: U(-1, 1).
        nn.init.uniform_(self.expand_weight, -1.0, 1.0)
        self.norm = nn.LayerNorm(channels * cells_h)
        self.proj = nn.Linear(channels * cells_h, out_channels, bias=False)
        nn.init.normal_(self.proj.weight, std=0.01)

    def forward(self, tokens: Tensor) -> Tensor:
        """``(B, A, C)`` pillar query tokens -> ``(B, A, out_channels)`` raw offsets."""
        x = tokens.unsqueeze(-1) * self.expand_weight + self.expand_bias      # (B, A, C, h)
        x = self.norm(x.flatten(2))
        return self.proj(F.gelu(x))


def masked_softmax(logits: Tensor, mask: Tensor) -> Tensor:
    """Softmax over the last axis with invalid keys at -inf; a row with no valid key gives zeros.

    Args:
        logits: ``(..., S)`` attention logits.
        mask: bool, broadcastable to ``logits``; True = valid key.

    Returns:
        ``(..., S)`` weights; rows with no valid key are all zero (and pass zero gradient: their
        logits are replaced before the softmax, so no NaN appears forward or backward).
    """
    mask = mask.expand_as(logits)
    any_valid = mask.any(dim=-1, keepdim=True)
    logits = logits.masked_fill(~mask, float('-inf'))
    logits = torch.where(any_valid, logits, torch.zeros_like(logits))
    return torch.softmax(logits, dim=-1) * any_valid.to(logits.dtype)


def ring_pattern(points: int, radius: float) -> Tensor:
    """Return the initial sample pattern ``(points, 2)`` (dx, dy): centre, then a ring.

    The local attentions add their learned offsets to it, so that their samples start spread
    around the reference point instead of all on top of it.
    """
    pattern = torch.zeros(points, 2)
    if points > 1:
        angles = torch.arange(points - 1, dtype=torch.float32) * (6.283185307179586 / (points - 1))
        pattern[1:, 0] = radius * torch.cos(angles)
        pattern[1:, 1] = radius * torch.sin(angles)
    return pattern
