"""Shapes, ranges, input checks and the parameter budget of the BEVRender network."""

from __future__ import annotations

from modeltest_utils import random_window, small_config, SMALL_GEOMETRY
import numpy as np
import pytest
import torch

from bevrender_ros.geometry import BevGeometry, camera_mount, PinholeCamera
from bevrender_ros.model import BevRenderConfig, BevRenderNet, count_parameters
from bevrender_ros.model.__main__ import main as model_main
from bevrender_ros.model.rig import trinocular_rig


def test_step_render_forward_shapes(small_net: BevRenderNet) -> None:
    net = small_net.eval()
    images, motions = random_window(2, 3, 3)
    with torch.no_grad():
        bev, valid, ground = net.init_state(2)
        assert bev.shape == (2, 16, 8, 8) and valid.shape == (2, 1, 8, 8)
        assert ground.shape == (2, 0, 64, 64)  # no ground path
        assert float(valid.abs().sum()) == 0.0
        bev, valid, ground = net.step(images[:, 0], (bev, valid, ground), motions[:, 0])
        assert bev.shape == (2, 16, 8, 8) and valid.shape == (2, 1, 8, 8)
        assert torch.all(valid == 1.0)
        out = net.render((bev, valid, ground))
        assert out.shape == (2, 3, 64, 64)
        assert float(out.min()) >= 0.0 and float(out.max()) <= 1.0
        window = net(images, motions)
    assert window.shape == (2, 3, 64, 64)
    assert torch.isfinite(window).all()


def test_two_small_views(attention: str) -> None:
    k = np.array([[32.0, 0.0, 31.5], [0.0, 32.0, 31.5], [0.0, 0.0, 1.0]])
    cams = [PinholeCamera(name, 64, 64, k, camera_mount((0.0, 0.0, 1.5), yaw, 0.2))
            for name, yaw in (('left', 0.5), ('right', -0.5))]
    net = BevRenderNet(SMALL_GEOMETRY, cams, small_config(attention)).eval()
    images, motions = random_window(1, 2, 2)
    with torch.no_grad():
        assert net(images, motions).shape == (1, 3, 64, 64)
    assert net.reference.valid.shape == (2, 64, 3)
    assert net.reference.valid.any(axis=(1, 2)).all()


def test_render_resized_to_render_size(rig: list[PinholeCamera]) -> None:
    # 6 cells -> natural 48 px; the geometry asks for 50 px.
    geom = BevGeometry(cells_l=6, cells_w=6, cells_h=2, cell_size_m=2.0, render_size=50,
                       map_resolution=0.24)
    net = BevRenderNet(geom, rig, small_config()).eval()
    with torch.no_grad():
        assert net.render(net.init_state(1)).shape == (1, 3, 50, 50)


def test_bad_inputs_are_rejected(small_net: BevRenderNet) -> None:
    state = small_net.init_state(1)
    with pytest.raises(ValueError, match='expected images'):
        small_net.step(torch.zeros(1, 2, 3, 64, 64), state, torch.zeros(1, 3))
    with pytest.raises(ValueError, match='expected images'):
        small_net.step(torch.zeros(1, 3, 3, 32, 64), state, torch.zeros(1, 3))
    with pytest.raises(ValueError, match='motion'):
        small_net.step(torch.zeros(1, 3, 3, 64, 64), state, torch.zeros(1, 2))
    with pytest.raises(ValueError, match='attention'):
        BevRenderConfig(attention='dense')


@pytest.mark.parametrize('variant', ['global', 'local'])
def test_parameter_count_at_paper_settings(variant: str) -> None:
    net = BevRenderNet(BevGeometry(), trinocular_rig(), BevRenderConfig(attention=variant))
    counts = count_parameters(net)
    assert 1_300_000 <= counts['total'] <= 1_500_000, counts['total']
    assert counts['total'] == sum(p.numel() for p in net.parameters())
    top = ('bev_query', 'backbone', 'encoder', 'render_head')
    assert sum(counts[k] for k in top) == counts['total']
    # The paper's fixed parts: 28 x 28 x 64 query, 28,896 patch projection.
    assert counts['bev_query'] == 28 * 28 * 64
    assert counts['backbone'] == 28_896
    assert counts['render_head'] > 0.75 * counts['total']


def test_params_command(capsys: pytest.CaptureFixture[str]) -> None:
    assert model_main(['--params', '--attention', 'local']) == 0
    out = capsys.readouterr().out
    assert 'attention=local' in out and 'render_head' in out and 'total' in out
