"""The BEVRender network: patch projection, one encoder layer over a recurrent BEV state, render.

Recurrent use (the node)::

    state = net.init_state(1)
    for each frame:
        state = net.step(images, state, motion)     # motion = T_prev_cur as (dx, dy, dyaw)
        bev = net.render(state)                      # (1, 3, 224, 224) in [0, 1], heading-up

Training uses ``forward`` on a window: it runs :meth:`step` over the T frames (the history
frames under ``no_grad`` unless ``config.backprop_history``) and renders the last state. Every
transition, the first included, goes through the same metric SE(2) warp; the first motion of a
window only moves an empty state, so its value does not matter.

The state is a tuple ``(bev (B, C, l, w), valid (B, 1, l, w), ground (B, G, S, S))`` in the
frame of the last step: ``valid`` is 1 where the features are an encoder output and 0 where
there is nothing (the initial state; cells the warp brings in from outside the grid). Features
are 0 where ``valid`` is 0. ``ground`` is the last step's views projected onto the ground
(:mod:`bevrender_ros.model.ground`, G = 4) for a network with the ground skip path
(``config.ground_width`` > 0), else empty (G = 0); it is the current frame's only, never
warped.

The module never changes its own train/eval mode. It is TorchScript-friendly: ``init_state``,
``step``, ``render`` and ``forward`` are scripted by :mod:`bevrender_ros.model.export`.
"""

from __future__ import annotations

from typing import Sequence, Tuple

import torch
from torch import nn, Tensor

from bevrender_ros.geometry import BevGeometry, PinholeCamera
from bevrender_ros.model.backbone import PatchProjection
from bevrender_ros.model.config import BevRenderConfig
from bevrender_ros.model.encoder import EncoderLayer
from bevrender_ros.model.ground import GROUND_CHANNELS, GroundProjection
from bevrender_ros.model.projection import project_reference_points, ReferenceProjection
from bevrender_ros.model.render_head import RenderHead
from bevrender_ros.model.warp import BevWarp


class BevRenderNet(nn.Module):
    """BEVRender for one camera rig and one BEV geometry.

    Args:
        geometry: the BEV grid and render (:class:`BevGeometry`).
        cameras: the rig at native resolution, in input order (e.g. left, front, right).
        config: hyper-parameters (defaults: the paper's).
    """

    # Plain-Python descriptions of the rig; TorchScript must not try to compile them.
    __jit_ignored_attributes__ = ['geometry', 'cameras', 'config', 'reference']
    __constants__ = ['ground_skip']  # TorchScript prunes the branch not taken

    def __init__(self, geometry: BevGeometry, cameras: Sequence[PinholeCamera],
                 config: BevRenderConfig | None = None) -> None:
        super().__init__()
        config = BevRenderConfig() if config is None else config
        self.geometry = geometry
        self.cameras = list(cameras)
        self.config = config
        self.reference: ReferenceProjection = project_reference_points(
            geometry, self.cameras, config.input_width, config.input_height, config.min_depth_m)
        self.num_views = len(self.cameras)
        self.input_height = config.input_height
        self.input_width = config.input_width
        self.embed_dim = config.embed_dim
        self.cells_l = geometry.cells_l
        self.cells_w = geometry.cells_w
        self.backprop_history = config.backprop_history

        # The query is the only positional signal of the BEV cells (no extra encoding).
        self.bev_query = nn.Parameter(torch.empty(1, config.embed_dim, geometry.cells_l,
                                                  geometry.cells_w))
        nn.init.trunc_normal_(self.bev_query, std=1.0, a=-2.0, b=2.0)
        self.backbone = PatchProjection(config.backbone_dims)
        self.warp = BevWarp(geometry)
        self.encoder = EncoderLayer(geometry, self.reference, config)
        self.render_head = RenderHead(config.embed_dim, geometry.render_size,
                                      config.render_width, config.render_inner_relu,
                                      config.ground_width)
        self.ground_skip = config.ground_width > 0
        self.render_size = geometry.render_size
        self.ground_channels = GROUND_CHANNELS if self.ground_skip else 0
        if self.ground_skip:
            self.ground = GroundProjection(geometry, self.cameras, config.input_width,
                                           config.input_height, config.ground_range_m)

    @torch.jit.export
    def init_state(self, batch: int) -> Tuple[Tensor, Tensor, Tensor]:
        """Empty state for ``batch`` sequences: zeros ``(B, C, l, w)``, ``(B, 1, l, w)``,
        ``(B, G, S, S)``."""
        q = self.bev_query
        bev = torch.zeros(batch, self.embed_dim, self.cells_l, self.cells_w, dtype=q.dtype,
                          device=q.device)
        valid = torch.zeros(batch, 1, self.cells_l, self.cells_w, dtype=q.dtype,
                            device=q.device)
        ground = torch.zeros(batch, self.ground_channels, self.render_size, self.render_size,
                             dtype=q.dtype, device=q.device)
        return bev, valid, ground

    @torch.jit.export
    def step(self, images: Tensor, prev_state: Tuple[Tensor, Tensor, Tensor],
             motion: Tensor) -> Tuple[Tensor, Tensor, Tensor]:
        """One encoder pass: warp the previous state to this frame, attend to the cameras.

        Args:
            images: ``(B, V, 3, H, W)`` normalised views (:mod:`bevrender_ros.model.preprocess`).
            prev_state: ``(bev, valid)`` of the previous frame (or :meth:`init_state`).
            motion: ``(B, 3)`` ``T_prev_cur = prev.between(cur)``: (dx m, dy m, dyaw rad) of
                this frame's ``base_link`` in the previous one.

        Returns:
            the new state ``(bev (B, C, l, w), valid (B, 1, l, w) = 1, ground)``.
        """
        if images.dim() != 5 or images.shape[1] != self.num_views or images.shape[2] != 3 \
                or images.shape[3] != self.input_height or images.shape[4] != self.input_width:
            raise ValueError('expected images (B, ' + str(self.num_views) + ', 3, '
                             + str(self.input_height) + ', ' + str(self.input_width)
                             + '), got ' + str(images.shape))
        if motion.dim() != 2 or motion.shape[1] != 3 or motion.shape[0] != images.shape[0]:
            raise ValueError('expected motion (B, 3), got ' + str(motion.shape))
        b, v = images.shape[0], images.shape[1]
        feats = self.backbone(images.reshape(b * v, 3, images.shape[3], images.shape[4]))
        feats = feats.reshape(b, v, feats.shape[1], feats.shape[2], feats.shape[3])
        prev, prev_valid = self.warp(prev_state[0], prev_state[1], motion)
        bev = self.encoder(self.bev_query.expand(b, -1, -1, -1), prev, prev_valid, feats)
        ground = prev_state[2]
        if self.ground_skip:
            ground = self.ground(images)
        return bev, torch.ones_like(prev_valid), ground

    @torch.jit.export
    def render(self, state: Tuple[Tensor, Tensor, Tensor]) -> Tensor:
        """``(bev, valid, ground)`` -> ``(B, 3, S, S)`` heading-up RGB render in [0, 1]."""
        return self.render_head(state[0], state[2])

    def forward(self, images: Tensor, motions: Tensor) -> Tensor:
        """Render the last frame of a window.

        Args:
            images: ``(B, T, V, 3, H, W)`` normalised views, oldest frame first.
            motions: ``(B, T, 3)``; ``motions[:, t]`` is ``T_prev_cur`` from frame t - 1 to t
                (``motions[:, 0]`` is unused in effect: it warps the empty initial state).

        Returns:
            ``(B, 3, S, S)`` render of frame T - 1.
        """
        t_count = images.shape[1]
        if motions.dim() != 3 or motions.shape[1] != t_count or motions.shape[2] != 3:
            raise ValueError('expected motions (B, T, 3), got ' + str(motions.shape))
        state = self.init_state(images.shape[0])
        for t in range(t_count - 1):
            if self.backprop_history:
                state = self.step(images[:, t], state, motions[:, t])
            else:
                with torch.no_grad():
                    state = self.step(images[:, t], state, motions[:, t])
        state = self.step(images[:, t_count - 1], state, motions[:, t_count - 1])
        return self.render(state)
