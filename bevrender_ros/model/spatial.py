"""Spatial cross-attention (SCA) of the BEV query to the camera features.

The query attends to camera features at the projections of the BEV pillars' 3D reference points.

Inputs: the layer-normed query ``(B, C, l, w)`` and camera features ``(B, V, C, Hf, Wf)``;
output ``(B, C, l, w)``: the per-view results ``(B, V, C, l, w)`` (:meth:`attend_views`) are
stacked to ``(B, V C, l, w)`` and mixed by a 1x1 conv, as in the paper.

Shared by both variants:

* the static projection (:mod:`bevrender_ros.model.projection`) as buffers, one small module per
  view (:class:`GlobalViewKeys` / :class:`LocalViewKeys`) holding that view's exact key set; a
  reference point is a key of a view only where it is valid there (in front of the camera,
  inside the image), and a deformed sample that leaves the feature map is masked too. Masked
  keys get -inf logits; a query with no valid key in a view gets exactly zero from that view
  (never pixel (0, 0), as in the reference). Because the key sets are static, invalid keys are
  simply never sampled, which is most of the CPU saving;
* ``proj_q`` / ``proj_k`` / ``proj_v`` shared by the views (k and v are computed on the feature
  map, then sampled: bilinear sampling and 1x1 convs commute for in-image samples);
* one offset network per view (:class:`PillarOffsetNet`), all with the same layout: for BEV
  cell ``(r, c)`` the channels are ``(slice k, [point p,] (du, dv))``, i.e. 2 offsets per
  reference point (per sample point in the local variant), in camera-feature cells,
  ``tanh``-bounded by ``offset_range`` in u and v alike.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import List, TYPE_CHECKING

import numpy as np
import torch
from torch import nn, Tensor
import torch.nn.functional as F

from bevrender_ros.model.layers import masked_softmax, PillarOffsetNet, ring_pattern
from bevrender_ros.model.projection import ReferenceProjection


class GlobalViewKeys(nn.Module):
    """One view of :class:`GlobalSpatialAttention`: its offset net, keys and position bias.

    Buffers (M = number of valid reference points of the view, at least 1; A = pillars holding
    them): ``pillars`` ``(A,)`` flat cell indices, ``key_grid`` ``(M, 2)`` normalised
    feature-map coordinates, ``key_mask`` ``(M,)`` (False only for the one masked-out point
    that stands in for a view without valid points), ``key_point`` ``(M,)`` flat index into
    the ``(A, h)`` offsets, ``key_rpe`` ``(M,)`` / ``query_rpe`` ``(l w,)`` whose sum is the
    flat index of ``rpe_table[head, k', r - r' + l - 1, c - c' + w - 1]``.
    """

    if TYPE_CHECKING:  # buffers set by register_buffer (mypy only; TorchScript never sees them)
        key_grid: Tensor
        key_mask: Tensor
        pillars: Tensor
        key_point: Tensor
        key_rpe: Tensor
        query_rpe: Tensor

    def __init__(self, channels: int, heads: int, cells: tuple[int, int, int],
                 grid: np.ndarray, valid: np.ndarray) -> None:
        super().__init__()
        cl, cw, ch = cells
        self.offset_net = PillarOffsetNet(channels, ch, 2 * ch)
        self.rpe_table = nn.Parameter(torch.zeros(heads, ch, 2 * cl - 1, 2 * cw - 1))
        nn.init.trunc_normal_(self.rpe_table, std=0.01)
        idx = np.flatnonzero(valid.reshape(-1))
        mask = np.ones(idx.size, bool)
        if idx.size == 0:
            idx, mask = np.zeros(1, np.int64), np.zeros(1, bool)
        rows, cols, slices = idx // (cw * ch), (idx // ch) % cw, idx % ch
        pillars, local = np.unique(idx // ch, return_inverse=True)
        key_rpe = (slices * (2 * cl - 1) * (2 * cw - 1) + (cl - 1 - rows) * (2 * cw - 1)
                   + (cw - 1 - cols))
        qr, qc = np.meshgrid(np.arange(cl), np.arange(cw), indexing='ij')
        self.register_buffer('key_grid', torch.from_numpy(
            grid.reshape(-1, 2)[idx].astype(np.float32)))
        self.register_buffer('key_mask', torch.from_numpy(mask))
        self.register_buffer('pillars', torch.from_numpy(pillars.astype(np.int64)))
        self.register_buffer('key_point', torch.from_numpy(
            (local.reshape(-1) * ch + slices).astype(np.int64)))
        self.register_buffer('key_rpe', torch.from_numpy(key_rpe.astype(np.int64)))
        self.register_buffer('query_rpe', torch.from_numpy(
            (qr * (2 * cw - 1) + qc).reshape(-1).astype(np.int64)))


class LocalViewKeys(nn.Module):
    """One view of :class:`LocalSpatialAttention`: its offset net, pillars and point bias.

    Only the A pillars with at least one valid reference point in the view are attended
    (``pillars`` ``(A,)`` flat cell indices); ``ref_grid`` ``(A, h, 2)`` and ``ref_valid``
    ``(A, h)`` are their points. ``point_bias`` ``(heads, h P)`` is a learned logit bias per
    (slice, sample point).
    """

    if TYPE_CHECKING:  # buffers set by register_buffer (mypy only; TorchScript never sees them)
        pillars: Tensor
        ref_grid: Tensor
        ref_valid: Tensor

    def __init__(self, channels: int, heads: int, cells_h: int, points: int,
                 grid: np.ndarray, valid: np.ndarray) -> None:
        super().__init__()
        self.offset_net = PillarOffsetNet(channels, cells_h, 2 * cells_h * points)
        self.point_bias = nn.Parameter(torch.zeros(heads, cells_h * points))
        pillars = np.flatnonzero(valid.any(axis=1))
        ref_valid = valid[pillars]
        if pillars.size == 0:
            pillars, ref_valid = np.zeros(1, np.int64), np.zeros((1, cells_h), bool)
        self.register_buffer('pillars', torch.from_numpy(pillars.astype(np.int64)))
        self.register_buffer('ref_grid', torch.from_numpy(grid[pillars].astype(np.float32)))
        self.register_buffer('ref_valid', torch.from_numpy(ref_valid.copy()))


class _SpatialBase(nn.Module, ABC):
    """Projections shared by both variants; each supplies :meth:`attend_views`."""

    if TYPE_CHECKING:  # buffers set by register_buffer (mypy only; TorchScript never sees them)
        feat_to_norm: Tensor

    def __init__(self, channels: int, heads: int, cells: tuple[int, int, int],
                 projection: ReferenceProjection, offset_range: float) -> None:
        super().__init__()
        self.cells_l, self.cells_w, self.cells_h = cells
        self.num_views = int(projection.grid.shape[0])
        self.heads = heads
        self.head_dim = channels // heads
        self.scale = self.head_dim ** -0.5
        self.offset_range = float(offset_range)
        self.proj_q = nn.Conv2d(channels, channels, 1)
        self.proj_k = nn.Conv2d(channels, channels, 1)
        self.proj_v = nn.Conv2d(channels, channels, 1)
        self.proj_out = nn.Conv2d(self.num_views * channels, channels, 1)
        hf, wf = projection.feature_hw
        # feature cells -> normalised units (align_corners=False)
        self.register_buffer('feat_to_norm', torch.tensor([2.0 / wf, 2.0 / hf]))

    def forward(self, query: Tensor, feats: Tensor) -> Tensor:
        """``query`` ``(B, C, l, w)``, ``feats`` ``(B, V, C, Hf, Wf)`` -> ``(B, C, l, w)``."""
        return self.proj_out(self.attend_views(query, feats).flatten(1, 2))

    @abstractmethod
    def attend_views(self, query: Tensor, feats: Tensor) -> Tensor:
        """Per-view attention results ``(B, V, C, l, w)`` before the view-mixing conv."""

    def _kv_maps(self, feats: Tensor) -> Tensor:
        """``(B, V, C, Hf, Wf)`` -> ``(B, V, 2C, Hf, Wf)`` keys and values on the feature maps."""
        b, v, c, hf, wf = feats.shape
        flat = feats.reshape(b * v, c, hf, wf)
        kv = torch.cat([self.proj_k(flat), self.proj_v(flat)], dim=1)
        return kv.reshape(b, v, 2 * c, hf, wf)


class GlobalSpatialAttention(_SpatialBase):
    """DAT-style: each BEV query attends to every valid deformed reference point of a view.

    Relative position bias: key ``j`` of pillar ``(r', c')`` and slice ``k'`` adds
    ``rpe_table[head, k', r - r' + l - 1, c - c' + w - 1]`` to query ``(r, c)``, a true BEV
    displacement (the reference subtracted image coordinates from BEV coordinates).
    Cost: ``l w M`` logits per head and view.
    """

    def __init__(self, channels: int, heads: int, cells: tuple[int, int, int],
                 projection: ReferenceProjection, offset_range: float) -> None:
        super().__init__(channels, heads, cells, projection, offset_range)
        self.views = nn.ModuleList([
            GlobalViewKeys(channels, heads, cells, projection.grid[v], projection.valid[v])
            for v in range(self.num_views)])

    def attend_views(self, query: Tensor, feats: Tensor) -> Tensor:
        """Per-view attention results ``(B, V, C, l, w)``."""
        b, c, h, w = query.shape
        n = h * w
        q = self.proj_q(query).reshape(b, self.heads, self.head_dim, n)
        kv = self._kv_maps(feats)
        outs: List[Tensor] = []
        tokens = query.flatten(2).transpose(1, 2)                               # (B, N, C)
        for view, keys in enumerate(self.views):
            assert isinstance(keys, GlobalViewKeys)  # for mypy; TorchScript resolves it
            m = keys.key_grid.shape[0]
            off = keys.offset_net(tokens[:, keys.pillars])                      # (B, A, 2h)
            off = torch.tanh(off).reshape(b, -1, 2)[:, keys.key_point] * self.offset_range
            pos = keys.key_grid + off * self.feat_to_norm                       # (B, M, 2)
            valid = keys.key_mask & (pos.abs() <= 1.0).all(dim=-1)            # (B, M)
            s = F.grid_sample(kv[:, view], pos.unsqueeze(1), mode='bilinear',
                              padding_mode='zeros', align_corners=False)        # (B, 2C, 1, M)
            k = s[:, :c].reshape(b, self.heads, self.head_dim, m)
            v = s[:, c:].reshape(b, self.heads, self.head_dim, m)
            idx = (keys.query_rpe.unsqueeze(1) + keys.key_rpe.unsqueeze(0)).reshape(-1)
            bias = keys.rpe_table.reshape(self.heads, -1).index_select(1, idx)
            # The key mask joins the position bias (one pass over the N x M logits, not three).
            any_valid = valid.any(dim=-1)                                       # (B,)
            neg = torch.zeros(b, 1, 1, m, dtype=q.dtype, device=q.device).masked_fill(
                (~valid & any_valid.unsqueeze(1)).reshape(b, 1, 1, m), float('-inf'))
            bias = bias.reshape(1, self.heads, n, m) + neg                      # (B, h, N, M)
            logits = torch.baddbmm(bias.reshape(b * self.heads, n, m),
                                   q.transpose(2, 3).reshape(b * self.heads, n, self.head_dim),
                                   k.reshape(b * self.heads, self.head_dim, m), alpha=self.scale)
            attn = torch.softmax(logits, dim=-1)
            out = torch.bmm(v.reshape(b * self.heads, self.head_dim, m), attn.transpose(1, 2))
            # A view without any valid key gives zero (its softmax was uniform over nothing).
            out = out.reshape(b, c, n) * any_valid.to(out.dtype).reshape(b, 1, 1)
            outs.append(out.reshape(b, c, h, w))
        return torch.stack(outs, dim=1)


class LocalSpatialAttention(_SpatialBase):
    """BEVFormer-style: each BEV query attends only to samples around its own pillar's points.

    Query ``(r, c)`` samples ``points`` locations around the projection of each of its ``h``
    reference points (``ring[p] + offset``, feature cells) and attends over those ``h points``
    samples of a view, with a learned bias per (view, head, slice, point). Queries whose pillar
    has no valid point in a view get zero from it without being computed.
    Cost: ``A h points`` logits per head and view (A = pillars seen by the view).
    """

    if TYPE_CHECKING:  # buffers set by register_buffer (mypy only; TorchScript never sees them)
        pattern: Tensor

    def __init__(self, channels: int, heads: int, cells: tuple[int, int, int],
                 projection: ReferenceProjection, offset_range: float, points: int) -> None:
        super().__init__(channels, heads, cells, projection, offset_range)
        self.points = points
        self.views = nn.ModuleList([
            LocalViewKeys(channels, heads, cells[2], points, projection.grid[v],
                          projection.valid[v])
            for v in range(self.num_views)])
        self.register_buffer('pattern', ring_pattern(points, 1.0))

    def attend_views(self, query: Tensor, feats: Tensor) -> Tensor:
        """Per-view attention results ``(B, V, C, l, w)``."""
        b, c, h, w = query.shape
        n = h * w
        ch, p = self.cells_h, self.points
        q = self.proj_q(query).reshape(b, self.heads, self.head_dim, n)
        kv = self._kv_maps(feats)
        tokens = query.flatten(2).transpose(1, 2)                               # (B, N, C)
        outs: List[Tensor] = []
        for view, keys in enumerate(self.views):
            assert isinstance(keys, LocalViewKeys)  # for mypy; TorchScript resolves it
            a = keys.pillars.shape[0]
            off = keys.offset_net(tokens[:, keys.pillars])                      # (B, A, 2hP)
            off = torch.tanh(off).reshape(b, a, ch, p, 2) * self.offset_range
            pos = keys.ref_grid.unsqueeze(2) + (off + self.pattern) * self.feat_to_norm
            pos = pos.reshape(b, a, ch * p, 2)
            valid = keys.ref_valid.unsqueeze(2).expand(a, ch, p).reshape(1, a, ch * p)
            valid = valid & (pos.abs() <= 1.0).all(dim=-1)                    # (B, A, S)
            s = F.grid_sample(kv[:, view], pos, mode='bilinear', padding_mode='zeros',
                              align_corners=False)                              # (B, 2C, A, S)
            k = s[:, :c].reshape(b, self.heads, self.head_dim, a, ch * p)
            v = s[:, c:].reshape(b, self.heads, self.head_dim, a, ch * p)
            qa = q[:, :, :, keys.pillars].unsqueeze(-1)                         # (B, h, d, A, 1)
            logits = (qa * k).sum(dim=2) * self.scale + keys.point_bias.unsqueeze(1)
            attn = masked_softmax(logits, valid.unsqueeze(1))                   # (B, h, A, S)
            out_a = (attn.unsqueeze(2) * v).sum(dim=-1).reshape(b, c, a)
            out = torch.zeros(b, c, n, dtype=out_a.dtype, device=out_a.device)
            out = out.index_copy(2, keys.pillars, out_a)
            outs.append(out.reshape(b, c, h, w))
        return torch.stack(outs, dim=1)
