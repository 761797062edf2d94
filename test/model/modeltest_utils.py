"""Helpers of the model tests (imported by the tests and conftest.py).

A small BEV geometry, small network configs, a camera that sees no reference point, and random
windows.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from bevrender_ros.geometry import BevGeometry, camera_mount, PinholeCamera
from bevrender_ros.model import BevRenderConfig


# 8 x 8 x 3 cells of 2 m (16 m), rendered at 64 px of 0.25 m: the grid covers the render.
SMALL_GEOMETRY = BevGeometry(cells_l=8, cells_w=8, cells_h=3, cell_size_m=2.0,
                             cell_height_m=0.4, z_min_m=-0.6, render_size=64,
                             map_resolution=0.25)


def small_config(attention: str = 'global', **overrides: object) -> BevRenderConfig:
    """Return a fast config: C = 16, 64 x 64 views, narrow render head."""
    values: dict[str, object] = {
        'embed_dim': 16, 'num_heads': 2, 'mlp_ratio': 2, 'attention': attention,
        'input_width': 64, 'input_height': 64, 'backbone_dims': (8, 8, 16), 'render_width': 16,
        'tsa_points': 3, 'sca_points': 2}
    values.update(overrides)
    return BevRenderConfig(**values)  # type: ignore[arg-type]


def sky_camera() -> PinholeCamera:
    """Return a camera looking 70 deg up: no BEV reference point projects into it."""
    k = np.array([[320.0, 0.0, 319.5], [0.0, 320.0, 199.5], [0.0, 0.0, 1.0]])
    return PinholeCamera('sky', 640, 400, k, camera_mount((0.0, 0.0, 1.8), 0.0,
                                                          math.radians(-70.0)))


def random_window(batch: int, frames: int, views: int, size: int = 64, seed: int = 0
                  ) -> tuple[torch.Tensor, torch.Tensor]:
    """Random normalised images ``(B, T, V, 3, size, size)`` and small motions ``(B, T, 3)``."""
    gen = torch.Generator().manual_seed(seed)
    images = torch.randn(batch, frames, views, 3, size, size, generator=gen)
    motions = torch.randn(batch, frames, 3, generator=gen) * torch.tensor([1.0, 0.3, 0.1])
    return images, motions
