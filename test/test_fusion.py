"""Temporal fusion of NCC surfaces: transport by the VIO motion, averaging, reset."""

import math

import numpy as np
import pytest

from bevrender_ros.fusion import SurfaceFusion
from bevrender_ros.geometry import SE2

RES = 0.5  # m per surface cell
SIZE = 81


def grid(prior: SE2) -> np.ndarray:
    """cell (col, row) -> map (x, y) of a heading-up surface centred on ``prior``: columns to
    the vehicle's right, rows backwards (row 0 ahead), as the matcher's surfaces are."""
    c, s = math.cos(prior.yaw), math.sin(prior.yaw)
    fwd, left = np.array([c, s]), np.array([-s, c])
    col, row = -left * RES, -fwd * RES   # one column right, one row back
    half = (SIZE - 1) / 2
    origin = np.array([prior.x, prior.y]) - half * col - half * row
    return np.column_stack([col, row, origin])


def blob(cell_to_map: np.ndarray, centre: tuple[float, float], sigma_m: float = 1.5,
         height: float = 1.0) -> np.ndarray:
    """A Gaussian bump of the hypothesis score around map point ``centre``."""
    cols, rows = np.meshgrid(np.arange(SIZE), np.arange(SIZE))
    x = cell_to_map[0, 0] * cols + cell_to_map[0, 1] * rows + cell_to_map[0, 2]
    y = cell_to_map[1, 0] * cols + cell_to_map[1, 1] * rows + cell_to_map[1, 2]
    d2 = (x - centre[0]) ** 2 + (y - centre[1]) ** 2
    return (height * np.exp(-d2 / (2 * sigma_m ** 2))).astype(np.float32)


def peak_in_map(surface: np.ndarray, cell_to_map: np.ndarray) -> np.ndarray:
    row, col = np.unravel_index(int(np.argmax(surface)), surface.shape)
    return cell_to_map @ np.array([col, row, 1.0])


def test_one_frame_is_returned_unchanged():
    surface = np.random.default_rng(0).uniform(-1, 1, (SIZE, SIZE)).astype(np.float32)
    fusion = SurfaceFusion(10)
    out = fusion.fuse(surface, grid(SE2(0, 0, 0.3)), 0.3, SE2(5, 5, 1.0))
    np.testing.assert_allclose(out, surface, rtol=1e-6)
    assert not fusion.empty
    np.testing.assert_allclose(SurfaceFusion(1).fuse(surface, grid(SE2()), 0.0, SE2()),
                               surface, rtol=1e-6)


def test_consistent_evidence_survives_while_a_moving_distractor_is_averaged_out():
    """The truth drives a curve; each frame sees it (score 0.6) and a distractor (score 0.8)
    somewhere else. Alone, every frame picks the distractor; fused, the truth wins."""
    rng = np.random.default_rng(1)
    fusion = SurfaceFusion(8)
    truth = SE2(100.0, 50.0, 0.4)
    odom = SE2(-3.0, 7.0, -1.2)        # the odom frame is rotated and shifted against map
    prior_error = SE2(2.0, -1.5, 0.0)  # a constant VIO error: the grid is not centred on truth
    for k in range(12):
        step = SE2(1.5, 0.0, 0.08)     # 1.5 m forward, turning left
        if k:
            truth, odom = truth @ step, odom @ step
        prior = truth @ prior_error
        cells = grid(prior)
        distractor = prior @ SE2(*rng.uniform(-15, 15, 2), 0.0)
        surface = (blob(cells, (truth.x, truth.y), height=0.6)
                   + blob(cells, (distractor.x, distractor.y), height=0.8))
        fused = fusion.fuse(surface, cells, prior.yaw, odom)
        if k:
            assert np.linalg.norm(peak_in_map(surface, cells) - [distractor.x, distractor.y]) < 1
    assert np.linalg.norm(peak_in_map(fused, cells) - [truth.x, truth.y]) < 2 * RES
    assert fused.max() > 0.5   # the truth's evidence kept its height: it was carried exactly


@pytest.mark.parametrize('turn', [0.0, 0.3, -0.3])
def test_transport_follows_the_vio_motion_exactly(turn):
    """Identical evidence about the truth in every frame: the fused surface is that surface."""
    fusion = SurfaceFusion(5)
    truth, odom = SE2(20.0, -10.0, 2.0), SE2(0.0, 0.0, 0.0)
    for k in range(4):
        if k:
            step = SE2(2.0, 0.5, turn)
            truth, odom = truth @ step, odom @ step
        prior = truth @ SE2(-3.0, 2.0, 0.0)
        cells = grid(prior)
        surface = blob(cells, (truth.x, truth.y), sigma_m=3.0)
        fused = fusion.fuse(surface, cells, prior.yaw, odom)
    inner = slice(20, SIZE - 20)  # cells seen by every frame
    np.testing.assert_allclose(fused[inner, inner], surface[inner, inner], atol=0.02)


def test_a_vio_scale_estimate_removes_the_fused_peaks_lead():
    """A VIO 5 % too long carries old evidence too far ahead; with the scale the filter
    estimated (1 / 1.05) the fused peak is back on the truth."""
    leads = {}
    for scale in (1.0, 1 / 1.05):
        fusion = SurfaceFusion(20)
        fusion.scale = scale
        truth, odom = SE2(20.0, -10.0, 0.3), SE2(0.0, 0.0, 0.0)
        for k in range(30):
            if k:
                step = SE2(2.0, 0.0, 0.0)
                truth, odom = truth @ step, odom @ SE2(1.05 * step.x, 0.0, 0.0)
            cells = grid(truth)
            fused = fusion.fuse(blob(cells, (truth.x, truth.y)), cells, truth.yaw, odom)
        peak = peak_in_map(fused, cells)
        leads[scale] = float(np.dot(peak - [truth.x, truth.y],
                                    [math.cos(truth.yaw), math.sin(truth.yaw)]))
    assert leads[1.0] >= 2 * RES - 1e-6   # ahead: 5 % of the evidence's age, two cells
    assert abs(leads[1 / 1.05]) <= RES


def test_cells_without_a_placement_stay_empty_and_reset_forgets():
    fusion = SurfaceFusion(4)
    cells = grid(SE2(0, 0, 0))
    first = np.full((SIZE, SIZE), 0.9, np.float32)
    fusion.fuse(first, cells, 0.0, SE2())
    second = np.full((SIZE, SIZE), 0.1, np.float32)
    second[:, :10] = -np.inf   # off the map this time
    out = fusion.fuse(second, cells, 0.0, SE2())
    assert np.all(np.isneginf(out[:, :10]))
    # Weighted mean with weights 1 (now) and 0.75 (before): (0.1 + 0.75 * 0.9) / 1.75.
    assert out[40, 40] == pytest.approx((0.1 + 0.75 * 0.9) / 1.75, abs=1e-6)
    fusion.reset()
    assert fusion.empty
    np.testing.assert_array_equal(fusion.fuse(second, cells, 0.0, SE2()), second)


def test_a_cell_seen_once_does_not_beat_steady_evidence():
    """The vehicle stands still while the search centre creeps 1 m per frame to the right of
    the grid (e.g. filter corrections), so cells enter the window at its right edge. One lucky
    score of 0.7 in a cell that entered this frame must lose to the truth's steady 0.5 (the
    plain mean would pick the lucky cell)."""
    fusion = SurfaceFusion(10)
    truth = odom = SE2(0.0, 0.0, 0.0)
    for k in range(10):
        cells = grid(SE2(0.0, -1.0 * k, 0.0))  # heading +x: columns point to -y
        surface = blob(cells, (truth.x, truth.y), height=0.5, sigma_m=2.0)
        if k == 9:
            surface[40, SIZE - 1] = 0.7
        fused = fusion.fuse(surface, cells, truth.yaw, odom)
    assert fusion._den[40, SIZE - 1] == pytest.approx(1.0)  # really a new cell
    assert np.linalg.norm(peak_in_map(fused, cells) - [truth.x, truth.y]) < RES
    assert fused.max() == pytest.approx(0.5, abs=0.02)


def test_bad_arguments():
    with pytest.raises(ValueError, match='frames'):
        SurfaceFusion(0.5)
    with pytest.raises(ValueError, match='cell_to_map'):
        SurfaceFusion(3).fuse(np.zeros((4, 4), np.float32), np.eye(3), 0.0, SE2())
