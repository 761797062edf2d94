"""Temporal self-attention (TSA): the BEV query attends to the warped previous BEV state.

Both variants take the layer-normed query ``(B, C, l, w)`` and the layer-normed previous state
``(B, C, l, w)`` (already warped into the current frame, with cells that have no history replaced
by the query; see :mod:`bevrender_ros.model.encoder`) and return ``(B, C, l, w)``.

Offsets are predicted from the query *and* the previous state (BEVFormer does this too): the
query alone is a learned constant, so DAT-style query-only offsets would not depend on the input
at all. Offsets are in BEV cells, channel layout ``(point, (d_col, d_row))``, bounded by
``tanh * offset_range``. Sampling uses ``align_corners=False`` and border padding (cells at the
grid edge are real cells; there is nothing to mask).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from torch import nn, Tensor
import torch.nn.functional as F

from bevrender_ros.model.layers import OffsetNet, ring_pattern


def _cell_positions(cells_l: int, cells_w: int) -> Tensor:
    """``(l, w, 2)`` cell-centre positions (col, row) in cell units."""
    rows = torch.arange(cells_l, dtype=torch.float32)
    cols = torch.arange(cells_w, dtype=torch.float32)
    rr, cc = torch.meshgrid(rows, cols, indexing='ij')
    return torch.stack([cc, rr], dim=-1)


class _TemporalBase(nn.Module):
    """Projections and grid bookkeeping shared by both variants."""

    if TYPE_CHECKING:  # buffers set by register_buffer (mypy only; TorchScript never sees them)
        cell_pos: Tensor
        cell_to_norm: Tensor

    def __init__(self, channels: int, heads: int, cells_l: int, cells_w: int,
                 offset_range: float, offset_channels: int) -> None:
        super().__init__()
        self.heads = heads
        self.head_dim = channels // heads
        self.scale = self.head_dim ** -0.5
        self.offset_range = float(offset_range)
        self.proj_q = nn.Conv2d(channels, channels, 1)
        self.proj_k = nn.Conv2d(channels, channels, 1)
        self.proj_v = nn.Conv2d(channels, channels, 1)
        self.proj_out = nn.Conv2d(channels, channels, 1)
        self.offset_net = OffsetNet(2 * channels, offset_channels)
        self.register_buffer('cell_pos', _cell_positions(cells_l, cells_w))
        # cell units -> normalised grid_sample units (align_corners=False): x = (c + 0.5) 2/w - 1
        self.register_buffer('cell_to_norm', torch.tensor([2.0 / cells_w, 2.0 / cells_l]))

    def _offsets(self, query: Tensor, prev: Tensor) -> Tensor:
        """``(B, P * 2, l, w)`` bounded offsets in cells."""
        return torch.tanh(self.offset_net(torch.cat([query, prev], dim=1))) * self.offset_range


class GlobalTemporalAttention(_TemporalBase):
    """DAT deformable attention: one deformed sample per cell; every query attends to all of them.

    Logits get a Swin/DAT relative position bias, bilinearly sampled from a
    ``(heads, 2l - 1, 2w - 1)`` table at the (query cell - sample position) displacement in cells.
    Cost: ``(l w)^2`` logits per head.
    """

    if TYPE_CHECKING:  # buffers set by register_buffer (mypy only; TorchScript never sees them)
        disp_to_table: Tensor

    def __init__(self, channels: int, heads: int, cells_l: int, cells_w: int,
                 offset_range: float) -> None:
        super().__init__(channels, heads, cells_l, cells_w, offset_range, 2)
        self.rpe_table = nn.Parameter(torch.zeros(heads, 2 * cells_l - 1, 2 * cells_w - 1))
        nn.init.trunc_normal_(self.rpe_table, std=0.01)
        # displacement in cells -> table coordinates (align_corners=True: 1 cell = 1 entry)
        self.register_buffer('disp_to_table', torch.tensor([1.0 / max(cells_w - 1, 1),
                                                            1.0 / max(cells_l - 1, 1)]))

    def forward(self, query: Tensor, prev: Tensor) -> Tensor:
        """``query``, ``prev`` ``(B, C, l, w)`` -> ``(B, C, l, w)``."""
        b, c, h, w = query.shape
        n = h * w
        pos = self.cell_pos + self._offsets(query, prev).permute(0, 2, 3, 1)     # (B, l, w, 2)
        samples = F.grid_sample(prev, (pos + 0.5) * self.cell_to_norm - 1.0, mode='bilinear',
                                padding_mode='border', align_corners=False)      # (B, C, l, w)
        q = self.proj_q(query).reshape(b, self.heads, self.head_dim, n)
        k = self.proj_k(samples).reshape(b, self.heads, self.head_dim, n)
        v = self.proj_v(samples).reshape(b, self.heads, self.head_dim, n)
        logits = torch.einsum('bhdn,bhds->bhns', q, k) * self.scale
        disp = self.cell_pos.reshape(1, n, 1, 2) - pos.reshape(b, 1, n, 2)     # (B, N, S, 2)
        table = self.rpe_table.unsqueeze(0).expand(b, -1, -1, -1)
        bias = F.grid_sample(table, disp * self.disp_to_table, mode='bilinear',
                             padding_mode='border', align_corners=True)          # (B, h, N, S)
        attn = torch.softmax(logits + bias, dim=-1)
        out = torch.einsum('bhns,bhds->bhdn', attn, v).reshape(b, c, h, w)
        return self.proj_out(out)


class LocalTemporalAttention(_TemporalBase):
    """Local deformable attention: each query attends to ``points`` samples around its own cell.

    Sample ``p`` of cell ``(r, c)`` sits at ``(c, r) + ring[p] + offset_p`` (cells; ``ring`` is
    the centre plus a radius-1 ring). Logits are ``q . k`` plus a learned bias per (head, point).
    Cost: ``l w points`` logits per head.
    """

    if TYPE_CHECKING:  # buffers set by register_buffer (mypy only; TorchScript never sees them)
        pattern: Tensor

    def __init__(self, channels: int, heads: int, cells_l: int, cells_w: int,
                 offset_range: float, points: int) -> None:
        super().__init__(channels, heads, cells_l, cells_w, offset_range, 2 * points)
        self.points = points
        self.point_bias = nn.Parameter(torch.zeros(heads, points))
        self.register_buffer('pattern', ring_pattern(points, 1.0))

    def forward(self, query: Tensor, prev: Tensor) -> Tensor:
        """``query``, ``prev`` ``(B, C, l, w)`` -> ``(B, C, l, w)``."""
        b, c, h, w = query.shape
        n = h * w
        off = self._offsets(query, prev).reshape(b, self.points, 2, h, w).permute(0, 3, 4, 1, 2)
        pos = self.cell_pos.unsqueeze(2) + self.pattern + off                 # (B, l, w, P, 2)
        grid = ((pos + 0.5) * self.cell_to_norm - 1.0).reshape(b, n, self.points, 2)
        kv = torch.cat([self.proj_k(prev), self.proj_v(prev)], dim=1)
        s = F.grid_sample(kv, grid, mode='bilinear', padding_mode='border',
                          align_corners=False)                                  # (B, 2C, N, P)
        k = s[:, :c].reshape(b, self.heads, self.head_dim, n, self.points)
        v = s[:, c:].reshape(b, self.heads, self.head_dim, n, self.points)
        q = self.proj_q(query).reshape(b, self.heads, self.head_dim, n, 1)
        logits = (q * k).sum(dim=2) * self.scale + self.point_bias.unsqueeze(1)
        attn = torch.softmax(logits, dim=-1)                                    # (B, h, N, P)
        out = (attn.unsqueeze(2) * v).sum(dim=-1).reshape(b, c, h, w)
        return self.proj_out(out)
