"""Invalid camera projections are masked out of the spatial attention.

They never sample pixel (0, 0), image content no valid reference point reaches changes nothing,
and a view that sees no reference point contributes exactly zero.
"""

from __future__ import annotations

import math

from modeltest_utils import random_window, sky_camera, small_config, SMALL_GEOMETRY
import numpy as np
import torch

from bevrender_ros.geometry import PinholeCamera
from bevrender_ros.model import BevRenderNet
from bevrender_ros.model.backbone import feature_size, FEATURE_STRIDE
from bevrender_ros.model.layers import masked_softmax
from bevrender_ros.model.projection import project_reference_points


def test_projection_validity_and_normalisation(rig: list[PinholeCamera]) -> None:
    proj = project_reference_points(SMALL_GEOMETRY, rig, 64, 64)
    points = SMALL_GEOMETRY.cell_centres().reshape(64, 3, 3)
    front = rig[1]
    # Points behind the front camera (x < 0 relative to it, i.e. rows in the rear half) are
    # invalid for it; the same points are what the scaled camera says.
    uv, depth, valid = front.scaled(64, 64).project(points)
    assert np.array_equal(proj.valid[1], valid)
    assert np.allclose(proj.uv[1][valid], uv[valid])
    assert not proj.valid[1][points[..., 0] < 0.0].any()
    assert (proj.depth[1][~proj.valid[1]] <= 0.1).any()               # some fail on depth
    assert ((proj.depth[1] > 0.1) & ~proj.valid[1]).any()             # some on the image edge
    # Normalised coordinates hit the feature cell under the pixel (feature i <-> pixel 8 i).
    hf, wf = feature_size(64), feature_size(64)
    assert proj.feature_hw == (hf, wf)
    f = proj.uv[1][valid] / FEATURE_STRIDE
    assert np.allclose(proj.grid[1][valid][:, 0], (2 * f[:, 0] + 1) / wf - 1)
    assert np.allclose(proj.grid[1][valid][:, 1], (2 * f[:, 1] + 1) / hf - 1)
    feat = torch.arange(hf * wf, dtype=torch.float32).reshape(1, 1, hf, wf)
    grid = torch.tensor([[[[(2 * 3 + 1) / wf - 1, (2 * 5 + 1) / hf - 1]]]], dtype=torch.float32)
    sampled = torch.nn.functional.grid_sample(feat, grid, align_corners=False)
    assert float(sampled) == 5 * wf + 3


def test_masked_softmax_rows_and_gradients() -> None:
    logits = torch.randn(2, 1, 3, 4, requires_grad=True)
    mask = torch.tensor([[True, False, True, False], [False, False, False, False]])
    mask = mask.reshape(2, 1, 1, 4)
    attn = masked_softmax(logits, mask)
    assert torch.allclose(attn[0].sum(-1), torch.ones(1, 3))
    assert torch.all(attn[0, ..., 1] == 0.0) and torch.all(attn[1] == 0.0)
    attn.sum().backward()
    assert torch.isfinite(logits.grad).all()


def _reach_rows(net: BevRenderNet, offset_range: float, ring: float) -> int:
    """First input row that any sample of any valid reference point can depend on."""
    ref = net.reference
    v_feat = ref.uv[..., 1][ref.valid] / FEATURE_STRIDE
    first_cell = math.floor(float(v_feat.min()) - offset_range - ring)
    # Feature row i sees input rows 8 i - 7 ... 8 i + 7 (three 3x3 stride-2 convs).
    return FEATURE_STRIDE * first_cell - 7


def test_unreached_pixels_change_nothing(rig: list[PinholeCamera], attention: str) -> None:
    torch.manual_seed(0)
    net = BevRenderNet(SMALL_GEOMETRY, rig, small_config(
        attention, input_width=128, input_height=128, sca_offset_range=1.0)).eval()
    rows = _reach_rows(net, 1.0, 1.0 if attention == 'local' else 0.0)
    assert rows >= 24, rows                     # the sky part of every view is unreachable
    images, motions = random_window(1, 2, 3, size=128)
    changed = images.clone()
    changed[..., :rows, :] = torch.randn_like(changed[..., :rows, :]) * 5.0
    with torch.no_grad():
        a = net.step(images[:, 0], net.init_state(1), motions[:, 0])
        b = net.step(changed[:, 0], net.init_state(1), motions[:, 0])
        ra, rb = net(images, motions), net(changed, motions)
    assert torch.equal(a[0], b[0])
    assert torch.equal(ra, rb)
    # ... while pixels that are reached do change it.
    changed[..., -20:, :] += 1.0
    with torch.no_grad():
        c = net.step(changed[:, 0], net.init_state(1), motions[:, 0])
    assert not torch.equal(a[0], c[0])


def test_view_without_valid_points_contributes_zero(rig: list[PinholeCamera],
                                                    attention: str) -> None:
    torch.manual_seed(0)
    cams = [rig[1], sky_camera()]
    net = BevRenderNet(SMALL_GEOMETRY, cams, small_config(attention)).eval()
    assert not net.reference.valid[1].any() and net.reference.valid[0].any()
    images, motions = random_window(1, 1, 2)
    feats = net.backbone(images[0, 0]).unsqueeze(0)
    query = torch.randn(1, 16, 8, 8)
    with torch.no_grad():
        per_view = net.encoder.sca.attend_views(query, feats)
        assert per_view.shape == (1, 2, 16, 8, 8)
        assert torch.all(per_view[:, 1] == 0.0)
        assert per_view[:, 0].abs().sum() > 0
        if attention == 'local':
            # Queries whose pillar the front camera does not see get zero from it, too.
            unseen = ~net.reference.valid[0].any(axis=1)
            assert unseen.any()
            flat = per_view[0, 0].reshape(16, -1)
            assert torch.all(flat[:, torch.from_numpy(unseen)] == 0.0)
        other = images.clone()
        other[:, :, 1] = torch.randn_like(other[:, :, 1]) * 10.0
        a = net.step(images[:, 0], net.init_state(1), motions[:, 0])
        b = net.step(other[:, 0], net.init_state(1), motions[:, 0])
    assert torch.equal(a[0], b[0])


def test_deformed_samples_leaving_the_image_are_masked(rig: list[PinholeCamera]) -> None:
    # Huge offsets push samples off the feature map: masked, never clamped to the border.
    torch.manual_seed(0)
    net = BevRenderNet(SMALL_GEOMETRY, rig, small_config('global', sca_offset_range=50.0)).eval()
    for view in net.encoder.sca.views:
        torch.nn.init.constant_(view.offset_net.proj.weight, 10.0)
    images, motions = random_window(1, 1, 3)
    feats = net.backbone(images[0, 0]).unsqueeze(0)
    with torch.no_grad():
        per_view = net.encoder.sca.attend_views(torch.randn(1, 16, 8, 8), feats)
    # Every sample is >= 49 feature cells away from its reference point: all keys are masked.
    assert torch.equal(per_view, torch.zeros_like(per_view))
