"""The one metric SE(2) warp of the BEV state to the current frame.

One ``affine_grid`` + ``grid_sample``, with a validity mask that travels with the state.

Frames and units: the BEV map ``(B, C, l, w)`` is heading-up, row 0 farthest ahead, column 0
leftmost, cell centres at :meth:`BevGeometry.cell_centres` (``base_link``, metres). The motion is
``T_prev_cur = prev.between(cur)`` (:class:`bevrender_ros.geometry.SE2`): the current
``base_link`` pose expressed in the previous one, as ``(dx, dy, dyaw)`` in (m, m, rad, ROS yaw).

A current cell centre ``p_cur`` sees the previous state at ``p_prev = R(dyaw) p_cur + (dx, dy)``;
so driving forward by d moves content DOWN by d / cell_size rows, moving left by d moves it RIGHT
by d / cell_size columns, and turning left (dyaw > 0) moves what was ahead to the right.

Normalised ``grid_sample`` coordinates (``align_corners=False``, x = column, y = row) relate to
``base_link`` by ``gx = -y / (W / 2)``, ``gy = -(x - forward_offset) / (L / 2)`` with (L, W) the
grid extent, so the whole warp is the single affine ``theta = N @ T_prev_cur @ N^-1``.
"""

from __future__ import annotations

from typing import Sequence, Tuple, TYPE_CHECKING

import torch
from torch import nn, Tensor
import torch.nn.functional as F

from bevrender_ros.geometry import BevGeometry, SE2


def window_motions(poses: Sequence[SE2]) -> torch.Tensor:
    """Return the ``(T, 3)`` motions of a window of poses, as ``BevRenderNet.forward`` wants.

    Args:
        poses: ``T_world_base`` of each frame, oldest first, in any one world frame (``map``,
            ``odom``); only relative motion matters.

    Returns:
        ``motions[t] = poses[t - 1].between(poses[t])`` as (dx m, dy m, dyaw rad), float32;
        ``motions[0] = 0`` (it only moves the empty initial state).
    """
    rows = [(0.0, 0.0, 0.0)] + [poses[t - 1].between(poses[t]).as_tuple()
                                for t in range(1, len(poses))]
    return torch.tensor(rows[:len(poses)], dtype=torch.float32).reshape(len(poses), 3)


class BevWarp(nn.Module):
    """Warp a BEV state ``(bev, valid)`` from the previous frame into the current one."""

    if TYPE_CHECKING:  # buffers set by register_buffer (mypy only; TorchScript never sees them)
        to_norm: Tensor
        from_norm: Tensor

    def __init__(self, geometry: BevGeometry) -> None:
        super().__init__()
        length, width = geometry.grid_extent_m
        off = geometry.forward_offset_m
        # base_link (x, y, 1) -> normalised (gx, gy, 1), and back.
        to_norm = torch.tensor([[0.0, -2.0 / width, 0.0],
                                [-2.0 / length, 0.0, 2.0 * off / length],
                                [0.0, 0.0, 1.0]], dtype=torch.float64)
        from_norm = torch.tensor([[0.0, -length / 2.0, off],
                                  [-width / 2.0, 0.0, 0.0],
                                  [0.0, 0.0, 1.0]], dtype=torch.float64)
        self.register_buffer('to_norm', to_norm.float())
        self.register_buffer('from_norm', from_norm.float())

    def theta(self, motion: Tensor) -> Tensor:
        """``(B, 3)`` motions (dx m, dy m, dyaw rad) -> ``(B, 2, 3)`` ``affine_grid`` matrices."""
        c = torch.cos(motion[:, 2])
        s = torch.sin(motion[:, 2])
        zero = torch.zeros_like(c)
        one = torch.ones_like(c)
        t = torch.stack([torch.stack([c, -s, motion[:, 0]], dim=-1),
                         torch.stack([s, c, motion[:, 1]], dim=-1),
                         torch.stack([zero, zero, one], dim=-1)], dim=1)
        return (self.to_norm @ t @ self.from_norm)[:, :2, :]

    def forward(self, bev: Tensor, valid: Tensor, motion: Tensor) -> Tuple[Tensor, Tensor]:
        """Warp one state.

        Args:
            bev: ``(B, C, l, w)`` previous BEV features.
            valid: ``(B, 1, l, w)`` their validity in [0, 1].
            motion: ``(B, 3)`` ``T_prev_cur`` as (dx, dy, dyaw).

        Returns:
            ``(bev, valid)`` in the current frame. Features are premultiplied by validity, so
            cells that came from outside the previous grid (or from invalid cells) are 0 in both.
        """
        size = [bev.shape[0], 1, bev.shape[2], bev.shape[3]]
        grid = F.affine_grid(self.theta(motion.to(bev.dtype)), size, align_corners=False)
        both = torch.cat([bev * valid, valid], dim=1)
        out = F.grid_sample(both, grid, mode='bilinear', padding_mode='zeros',
                            align_corners=False)
        channels = bev.shape[1]
        return out[:, :channels], out[:, channels:]
