"""The metric SE(2) warp of the BEV state, checked with synthetic blobs.

Heading-up convention: row 0 farthest ahead, column 0 leftmost; moving forward by d moves
content DOWN by d / cell_size rows.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from bevrender_ros.geometry import BevGeometry, SE2
from bevrender_ros.model import window_motions
from bevrender_ros.model.warp import BevWarp

# 15 x 15 cells of 1 m: the centre cell (7, 7) holds base_link's origin.
GEOM = BevGeometry(cells_l=15, cells_w=15, cells_h=1, cell_size_m=1.0, render_size=120,
                   map_resolution=0.125)


def cell_of(geom: BevGeometry, x: float, y: float) -> tuple[int, int]:
    """(row, col) of the cell containing base_link point (x, y)."""
    row = (geom.cells_l - 1) / 2.0 - (x - geom.forward_offset_m) / geom.cell_size_m
    col = (geom.cells_w - 1) / 2.0 - y / geom.cell_size_m
    return int(round(row)), int(round(col))


def blob_state(geom: BevGeometry, row: int, col: int) -> tuple[torch.Tensor, torch.Tensor]:
    bev = torch.zeros(1, 2, geom.cells_l, geom.cells_w)
    bev[0, 0, row, col] = 1.0
    bev[0, 1] = 0.5                                   # a constant channel: shows the borders
    return bev, torch.ones(1, 1, geom.cells_l, geom.cells_w)


def warp(geom: BevGeometry, bev: torch.Tensor, valid: torch.Tensor,
         motion: tuple[float, float, float]) -> tuple[torch.Tensor, torch.Tensor]:
    return BevWarp(geom)(bev, valid, torch.tensor([motion], dtype=torch.float32))


def peak(bev: torch.Tensor) -> tuple[int, int]:
    idx = int(torch.argmax(bev[0, 0]))
    return divmod(idx, bev.shape[-1])


@pytest.mark.parametrize('dx, drow', [(2.0, 2), (-2.0, -2), (3.0, 3)])
def test_forward_motion_moves_content_down(dx: float, drow: int) -> None:
    bev, valid = blob_state(GEOM, 7, 5)
    out, out_valid = warp(GEOM, bev, valid, (dx, 0.0, 0.0))
    assert peak(out) == (7 + drow, 5)
    # Integer shift: an exact copy, with the vacated rows marked as coming from outside.
    expected = torch.roll(bev, drow, dims=2)
    vacated = slice(0, drow) if drow > 0 else slice(GEOM.cells_l + drow, GEOM.cells_l)
    expected[:, :, vacated] = 0.0
    assert torch.allclose(out, expected, atol=1e-6)
    assert torch.all(out_valid[0, 0, vacated] == 0.0)
    rest = torch.ones_like(out_valid)
    rest[:, :, vacated] = 0.0
    assert torch.allclose(out_valid, rest, atol=1e-6)


@pytest.mark.parametrize('dy, dcol', [(2.0, 2), (-2.0, -2)])
def test_lateral_motion(dy: float, dcol: int) -> None:
    # Moving left (+y) by 2 m: what was on the left is now closer -> content moves RIGHT.
    bev, valid = blob_state(GEOM, 4, 7)
    out, out_valid = warp(GEOM, bev, valid, (0.0, dy, 0.0))
    assert peak(out) == (4, 7 + dcol)
    vacated = slice(0, dcol) if dcol > 0 else slice(GEOM.cells_w + dcol, GEOM.cells_w)
    assert torch.all(out_valid[0, 0, :, vacated] == 0.0)
    assert float(out_valid.sum()) == pytest.approx(15 * 13)


@pytest.mark.parametrize('dyaw, expected_xy', [(math.pi / 2, (0.0, -4.0)),
                                               (-math.pi / 2, (0.0, 4.0))])
def test_quarter_turns(dyaw: float, expected_xy: tuple[float, float]) -> None:
    # A blob 4 m ahead; turning left (+90 deg, CCW) puts it on the vehicle's right.
    bev, valid = blob_state(GEOM, *cell_of(GEOM, 4.0, 0.0))
    out, out_valid = warp(GEOM, bev, valid, (0.0, 0.0, dyaw))
    assert peak(out) == cell_of(GEOM, *expected_xy)
    assert float(out[0, 0].max()) == pytest.approx(1.0, abs=1e-4)
    # A square grid centred on the vehicle maps onto itself under a quarter turn.
    assert torch.allclose(out_valid, torch.ones_like(out_valid), atol=1e-4)


def test_motion_from_se2_between_with_forward_offset() -> None:
    geom = BevGeometry(cells_l=15, cells_w=15, cells_h=1, cell_size_m=1.0, render_size=120,
                       map_resolution=0.125, forward_offset_m=3.0)
    prev_pose = SE2(10.0, -4.0, 0.7)
    motion = SE2(2.0, 1.0, math.pi / 2)                   # in the previous base_link
    cur_pose = prev_pose @ motion
    rel = prev_pose.between(cur_pose)
    assert np.allclose(rel.as_tuple(), motion.as_tuple(), atol=1e-9)
    # A landmark at (6, 2) in the previous base_link ...
    bev, valid = blob_state(geom, *cell_of(geom, 6.0, 2.0))
    out, out_valid = warp(geom, bev, valid, rel.as_tuple())
    # ... is at T_prev_cur^-1 * p = R(-90 deg) (4, 1) = (1, -4) in the current one.
    x, y = rel.inverse().apply(np.array([6.0, 2.0]))
    assert (x, y) == pytest.approx((1.0, -4.0), abs=1e-9)
    assert peak(out) == cell_of(geom, x, y)
    # Cells whose source lies outside the previous grid are invalid, the others valid.
    rows, cols = np.meshgrid(np.arange(15), np.arange(15), indexing='ij')
    centres = np.stack([geom.forward_offset_m + 7.0 - rows, 7.0 - cols], axis=-1)
    src = rel.apply(centres)
    src_rows = 7.0 - (src[..., 0] - geom.forward_offset_m)
    src_cols = 7.0 - src[..., 1]
    inside = (src_rows > -0.01) & (src_rows < 14.01) & (src_cols > -0.01) & (src_cols < 14.01)
    v = out_valid[0, 0].numpy()
    assert np.all(v[inside] > 0.99) and np.all(v[~inside] < 0.01)


def test_invalid_cells_stay_invalid_and_empty() -> None:
    bev, valid = blob_state(GEOM, 7, 7)
    valid[:, :, :, :5] = 0.0                              # no history on the left
    bev[:, 1] = 3.0                                       # garbage under the invalid cells
    out, out_valid = warp(GEOM, bev, valid, (0.0, 0.0, 0.0))
    assert torch.all(out_valid[:, :, :, :5] == 0.0)
    assert torch.all(out[:, :, :, :5] == 0.0)             # premultiplied by validity
    assert torch.allclose(out[:, 1, :, 5:], torch.full((1, 15, 10), 3.0))


def test_identity_and_batch() -> None:
    bev = torch.randn(3, 4, 15, 15)
    valid = torch.ones(3, 1, 15, 15)
    motion = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    out, out_valid = BevWarp(GEOM)(bev, valid, motion)
    assert torch.allclose(out[0], bev[0], atol=1e-5)
    assert torch.allclose(out[2], bev[2], atol=1e-5)
    assert torch.allclose(out[1, :, 1:], bev[1, :, :-1], atol=1e-5)


def test_window_motions_are_relative_se2() -> None:
    start = SE2(100.0, 50.0, 2.0)
    steps = [SE2(1.0, 0.0, 0.0), SE2(0.5, 0.2, 0.3), SE2(0.0, 0.0, -math.pi / 2)]
    poses = [start]
    for s in steps:
        poses.append(poses[-1] @ s)
    motions = window_motions(poses)
    assert motions.shape == (4, 3) and motions.dtype == torch.float32
    assert torch.all(motions[0] == 0.0)
    for got, want in zip(motions[1:], steps):
        assert np.allclose(got.numpy(), want.as_tuple(), atol=1e-5)
    assert window_motions([start]).shape == (1, 3)
