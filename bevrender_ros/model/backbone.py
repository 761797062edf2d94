"""Patch projection backbone: three stride-2 3x3 convs (3 -> 32 -> 32 -> 64), channel LN, GELU.

The paper calls it "a convolutional layer"; the reference's ``PatchProjection`` (28,896
parameters) is what reproduces the paper's 1.44 M. A 224 x 224 view gives a 28 x 28 map.

Pixel convention: with kernel 3, stride 2, padding 1, output pixel ``j`` of a conv is centred on
input pixel ``2 j`` (pixel centres at integers), so feature ``(i, j)`` of the stack is centred on
input pixel ``(FEATURE_STRIDE * i, FEATURE_STRIDE * j)`` (:func:`pixel_to_feature`). The spatial
cross-attention uses this to sample the feature under a projected reference point exactly.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
from torch import nn, Tensor

from bevrender_ros.model.layers import ChannelLayerNorm

FEATURE_STRIDE = 8
"""Input pixels per feature cell of the patch projection."""


def feature_size(size: int) -> int:
    """Feature-map length for an input length (pixels): three ``floor((n - 1) / 2) + 1`` steps."""
    for _ in range(3):
        size = (size - 1) // 2 + 1
    return size


def pixel_to_feature(uv: np.ndarray) -> np.ndarray:
    """Input pixels ``(..., 2)`` -> feature-map coordinates (both pixel-centre convention)."""
    return np.asarray(uv, dtype=float) / FEATURE_STRIDE


class PatchProjection(nn.Module):
    """``(N, 3, H, W)`` normalised images -> ``(N, C, ceil(H/8), ceil(W/8))`` features."""

    def __init__(self, dims: Sequence[int] = (32, 32, 64)) -> None:
        super().__init__()
        d0, d1, d2 = (int(d) for d in dims)
        self.conv1 = nn.Conv2d(3, d0, 3, stride=2, padding=1)
        self.norm1 = ChannelLayerNorm(d0)
        self.act1 = nn.GELU()
        self.conv2 = nn.Conv2d(d0, d1, 3, stride=2, padding=1)
        self.norm2 = ChannelLayerNorm(d1)
        self.act2 = nn.GELU()
        self.conv3 = nn.Conv2d(d1, d2, 3, stride=2, padding=1)
        self.norm3 = ChannelLayerNorm(d2)

    def forward(self, images: Tensor) -> Tensor:
        """``(N, 3, H, W)`` -> ``(N, C, H', W')`` with ``H' = feature_size(H)``."""
        # Channels-last makes the per-pixel LayerNorms copy-free and the convs a bit faster.
        x = images.contiguous(memory_format=torch.channels_last)
        x = self.act1(self.norm1(self.conv1(x)))
        x = self.act2(self.norm2(self.conv2(x)))
        return self.norm3(self.conv3(x)).contiguous()
