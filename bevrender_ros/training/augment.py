"""The network's input as training feeds it: photometric jitter fused with the normalisation.

Images come from the cache as ``(B, T, V, 3, H, W)`` uint8 RGB; the model takes float32
normalised with the ImageNet mean / std (:mod:`bevrender_ros.model.preprocess`).
"""

from __future__ import annotations

import torch

from bevrender_ros.images import LUMA_WEIGHTS
from bevrender_ros.model.preprocess import IMAGENET_MEAN, IMAGENET_STD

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
