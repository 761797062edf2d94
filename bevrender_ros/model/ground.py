"""The ground skip path: the current views projected onto the ground, at full render resolution.

The BEV state is a 28 x 28 grid of 1.8 m cells; the render head has to invent every detail
finer than that, and it invents it in the look of the terrain it was trained on. The ground
projection (the IPM of :func:`bevrender_ros.ipm.ground_lookup`, the one IPM geometry, with the
cameras scaled to the network input) carries the texture the cameras really see into the render
head, which refines its render with it (:class:`bevrender_ros.model.render_head.RenderHead`).

The lookup is static for a rig, so it is computed once (numpy) and kept as buffers: per camera a
``grid_sample`` grid over the render grid, and a one-hot weight that selects the camera nearest
to each ground point. The output is ``(B, 4, S, S)``: the normalised RGB of the views (as fed
to the backbone) where some camera sees the ground within range, 0 elsewhere, and the validity
as a fourth channel.
"""

from __future__ import annotations

from typing import Sequence, TYPE_CHECKING

import numpy as np
import torch
from torch import nn, Tensor
import torch.nn.functional as F

from bevrender_ros.geometry import BevGeometry, PinholeCamera
from bevrender_ros.ipm import ground_lookup

#: Channels of the ground projection: normalised R, G, B and the validity.
GROUND_CHANNELS = 4


class GroundProjection(nn.Module):
    """Normalised views ``(B, V, 3, H, W)`` -> ground projection ``(B, 4, S, S)``.

    Args:
        geometry: the BEV render grid (``render_size`` S, ``map_resolution``, forward offset).
        cameras: the rig at native resolution, in input order.
        input_width, input_height: the network input size the views are resized to (pixels).
        max_range_m: ground points farther than this from a camera are left out.
    """

    if TYPE_CHECKING:  # buffers set by register_buffer (mypy only; TorchScript never sees them)
        grid: Tensor     # (V, S, S, 2) grid_sample coordinates per camera
        weight: Tensor   # (V, 1, S, S) 1 where the camera is the pixel's nearest, else 0
        valid: Tensor    # (1, 1, S, S) 1 where some camera sees the ground within range

    def __init__(self, geometry: BevGeometry, cameras: Sequence[PinholeCamera],
                 input_width: int, input_height: int, max_range_m: float = 30.0) -> None:
        super().__init__()
        scaled = [cam.scaled(input_width, input_height) for cam in cameras]
        lookup = ground_lookup(geometry, scaled, max_range_m)
        uv = lookup.uv.astype(np.float64)
        # Pixel centres for align_corners=False: x = (2 u + 1) / W - 1.
        grid = np.stack([(2.0 * uv[..., 0] + 1.0) / input_width - 1.0,
                         (2.0 * uv[..., 1] + 1.0) / input_height - 1.0], axis=-1)
        owner = lookup.owner
        weight = np.stack([owner == i for i in range(len(scaled))]).astype(np.float32)
        grid = np.where(weight[..., None] > 0, grid, 0.0)  # unused samples: a harmless value
        self.register_buffer('grid', torch.from_numpy(grid.astype(np.float32)))
        self.register_buffer('weight', torch.from_numpy(weight[:, None]))  # (V, 1, S, S)
        self.register_buffer('valid', torch.from_numpy(
            lookup.valid.astype(np.float32))[None, None])                 # (1, 1, S, S)
        self.num_views = len(scaled)

    def forward(self, images: Tensor) -> Tensor:
        """``(B, V, 3, H, W)`` normalised views -> ``(B, 4, S, S)`` (RGB, validity)."""
        b, v = images.shape[0], images.shape[1]
        flat = images.reshape(b * v, images.shape[2], images.shape[3], images.shape[4])
        grid = self.grid.unsqueeze(0).expand(b, -1, -1, -1, -1)
        grid = grid.reshape(b * v, self.grid.shape[1], self.grid.shape[2], 2)
        sampled = F.grid_sample(flat, grid, mode='bilinear', padding_mode='border',
                                align_corners=False)
        sampled = sampled.reshape(b, v, 3, sampled.shape[2], sampled.shape[3])
        rgb = (sampled * self.weight.unsqueeze(0)).sum(dim=1)
        return torch.cat([rgb, self.valid.expand(b, -1, -1, -1)], dim=1)
