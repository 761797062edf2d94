"""The render head of the paper's Table I: BEV features ``(B, C, l, w)`` -> RGB ``(B, 3, S, S)``.

Width ``w0`` = 64 at paper settings; ``conv`` = 3x3 conv without bias + BatchNorm::

    decoder block 0   7x7 stride-2 conv C -> w0 + BN + ReLU              (l/2)
    decoder block 1   4 x conv w0 -> w0, ReLU
    decoder block 2   4 x conv, w0 -> 2 w0 -> 2 w0 ...
    decoder block 3   4 x conv, 2 w0 -> w0 -> w0 ...
    upsample block 0  bilinear x2, 2 x conv w0 -> w0/2                   (l)
    upsample block 1  bilinear x2, 2 x conv w0/2 -> w0/4                 (2 l)
    upsample block 2  bilinear x2, 2 x conv w0/4 -> w0/4                 (4 l)
    upsample block 3  bilinear x2, conv w0/4 -> w0/8, 1x1 conv -> 3, sigmoid   (8 l)

28 cells give 224 px. The last block ends in a biased 1x1 conv and the sigmoid, like the
reference code (Table I's "(Conv2d + BN) x 2 + Sigmoid" would put a BN right before the
sigmoid). With ``inner_relu`` every conv + BN is followed by a ReLU; otherwise (the reference)
only the end of each block is, which makes each block's 4 convs a single linear map. If ``8 l``
(or ``8 w``) differs from the render size, the image is bilinearly resized to it at the end.

With ``ground_width`` > 0 (``BevRenderConfig.ground_width``) the head also takes the current
views projected onto the ground at full render resolution
(:class:`~bevrender_ros.model.ground.GroundProjection`, 4 channels) and refines its render with
them: the last block's features and the projection go through two 3x3 convs (ReLU) and a 1x1
conv whose output is added to the RGB logits before the sigmoid. That 1x1 conv starts at zero,
so a head fine-tuned from one without the path starts from the same renders.
"""

from __future__ import annotations

from typing import List

import torch
from torch import nn, Tensor
import torch.nn.functional as F

from bevrender_ros.model.ground import GROUND_CHANNELS


def _conv_stack(widths: List[int], inner_relu: bool, first_kernel: int = 3,
                first_stride: int = 1) -> List[nn.Module]:
    """Conv + BN layers ``widths[0] -> widths[1] -> ...``, ReLU inside if asked and at the end."""
    layers: List[nn.Module] = []
    for i in range(len(widths) - 1):
        k = first_kernel if i == 0 else 3
        s = first_stride if i == 0 else 1
        layers.append(nn.Conv2d(widths[i], widths[i + 1], k, stride=s, padding=k // 2,
                                bias=False))
        layers.append(nn.BatchNorm2d(widths[i + 1]))
        if inner_relu or i == len(widths) - 2:
            layers.append(nn.ReLU(inplace=True))
    return layers


class RenderHead(nn.Module):
    """``(B, C, l, w)`` BEV features -> ``(B, 3, render_size, render_size)`` in [0, 1]."""

    __constants__ = ['ground_skip']  # TorchScript prunes the branch not taken

    def __init__(self, in_channels: int, render_size: int, width: int = 64,
                 inner_relu: bool = True, ground_width: int = 0) -> None:
        super().__init__()
        w0, w2, w4, w8 = width, width // 2, width // 4, width // 8
        self.render_size = int(render_size)
        self.decoder0 = nn.Sequential(*_conv_stack([in_channels, w0], True, 7, 2))
        self.decoder1 = nn.Sequential(*_conv_stack([w0] * 5, inner_relu))
        self.decoder2 = nn.Sequential(*_conv_stack([w0] + [2 * w0] * 4, inner_relu))
        self.decoder3 = nn.Sequential(*_conv_stack([2 * w0] + [w0] * 4, inner_relu))
        self.upsample0 = nn.Sequential(*_conv_stack([w0, w2, w2], inner_relu))
        self.upsample1 = nn.Sequential(*_conv_stack([w2, w4, w4], inner_relu))
        self.upsample2 = nn.Sequential(*_conv_stack([w4, w4, w4], inner_relu))
        last: List[nn.Module] = [nn.Conv2d(w4, w8, 3, padding=1, bias=False), nn.BatchNorm2d(w8)]
        if inner_relu:
            last.append(nn.ReLU(inplace=True))
        last.append(nn.Conv2d(w8, 3, 1))
        self.upsample3 = nn.Sequential(*last)
        self.ground_skip = ground_width > 0
        if self.ground_skip:
            out = nn.Conv2d(ground_width, 3, 1)
            nn.init.zeros_(out.weight)
            nn.init.zeros_(out.bias)  # type: ignore[arg-type]  # a biased conv
            self.refine = nn.Sequential(
                nn.Conv2d(w8 + GROUND_CHANNELS, ground_width, 3, padding=1),
                nn.ReLU(inplace=True),
                nn.Conv2d(ground_width, ground_width, 3, padding=1),
                nn.ReLU(inplace=True),
                out)

    @staticmethod
    def _up(x: Tensor) -> Tensor:
        return F.interpolate(x, scale_factor=2.0, mode='bilinear', align_corners=False)

    def _to_render_size(self, x: Tensor) -> Tensor:
        if x.shape[-2] != self.render_size or x.shape[-1] != self.render_size:
            x = F.interpolate(x, size=[self.render_size, self.render_size], mode='bilinear',
                              align_corners=False)
        return x

    def forward(self, bev: Tensor, ground: Tensor) -> Tensor:
        """``(B, C, l, w)`` features and ``(B, 4, S, S)`` ground projection (``(B, 0, S, S)``
        without the ground path, where it is not used) -> ``(B, 3, S, S)`` RGB in [0, 1]."""
        # Channels-last runs the oneDNN convs ~25 % faster on CPU; the output is made contiguous.
        x = bev.contiguous(memory_format=torch.channels_last)
        x = self.decoder3(self.decoder2(self.decoder1(self.decoder0(x))))
        x = self.upsample0(self._up(x))
        x = self.upsample1(self._up(x))
        x = self.upsample2(self._up(x))
        x = self._up(x)
        last = len(self.upsample3) - 1
        feats = x
        for i, layer in enumerate(self.upsample3):
            if i == last:
                feats = x  # the last block's features, before the 1x1 conv to RGB
            x = layer(x)
        if not self.ground_skip:
            return self._to_render_size(x.sigmoid().contiguous())
        x = self._to_render_size(x)
        skip = torch.cat([self._to_render_size(feats), ground.to(feats.dtype)], dim=1)
        # Channels-last: these few-channel convs at full resolution run ~3x faster.
        x = x + self.refine(skip.contiguous(memory_format=torch.channels_last))
        return x.sigmoid().contiguous()
