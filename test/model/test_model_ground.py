"""The ground skip path: the views projected onto the ground refine the render (issue 16)."""

from __future__ import annotations

from dataclasses import replace

from modeltest_utils import random_window, small_config, SMALL_GEOMETRY
import numpy as np
import pytest
import torch

from bevrender_ros.geometry import PinholeCamera
from bevrender_ros.ipm import IpmRenderer
from bevrender_ros.model import BevRenderNet
from bevrender_ros.model.export import export_torchscript, load_exported
from bevrender_ros.model.ground import GroundProjection
from bevrender_ros.training.config import ConfigError
from bevrender_ros.training.model_setup import build_model, init_output_bias


def test_ground_projection_is_the_ipm_of_the_scaled_views(rig: list[PinholeCamera]) -> None:
    """Each camera painted one colour: every BEV pixel shows the colour of the camera the IPM
    renderer takes it from (the one IPM geometry), and the validity is the IPM's."""
    colours = [(200, 30, 30), (30, 200, 30), (30, 30, 200)]
    ipm = IpmRenderer(SMALL_GEOMETRY, rig)
    native = [np.full((c.height, c.width, 3), col, np.uint8) for c, col in zip(rig, colours)]
    expected, valid = ipm.render(native)
    ground = GroundProjection(SMALL_GEOMETRY, rig, 64, 64)
    views = torch.tensor(np.array(colours, np.float32))[:, :, None, None].expand(3, 3, 64, 64)
    out = ground(views[None]).numpy()[0]
    assert out.shape == (4, 64, 64)
    got_valid = out[3] > 0.5
    # Scaling the cameras to 64 px moves the image borders by a fraction of a pixel.
    assert (got_valid == valid).mean() > 0.99 and valid.any()
    both = got_valid & valid
    assert np.allclose(out[:3].transpose(1, 2, 0)[both], expected[both], atol=1e-3)
    assert np.all(out[:3, ~got_valid] == 0.0)


def test_a_new_ground_path_renders_what_the_model_without_it_renders(
        rig: list[PinholeCamera], tmp_path) -> None:
    torch.manual_seed(0)
    plain = BevRenderNet(SMALL_GEOMETRY, rig, small_config('local')).eval()
    with_ground = BevRenderNet(SMALL_GEOMETRY, rig, small_config('local', ground_width=8))
    keys = with_ground.load_state_dict(plain.state_dict(), strict=False)
    assert keys.missing_keys and not keys.unexpected_keys
    with_ground.eval()
    images, motions = random_window(1, 3, 3)
    with torch.no_grad():
        state = with_ground.step(images[:, 0], with_ground.init_state(1), motions[:, 0])
        assert state[2].shape == (1, 4, 64, 64)
        same = with_ground.render(state)
        plain_state = plain.step(images[:, 0], plain.init_state(1), motions[:, 0])
        assert torch.equal(same, plain.render(plain_state))
        # Once trained, the path changes the render, and the export carries it.
        for p in with_ground.render_head.refine.parameters():
            p.normal_(0.0, 0.1)
        changed = with_ground.render(state)
    assert not torch.allclose(changed, same)
    export_torchscript(with_ground, tmp_path / 'm.pt')
    module, meta = load_exported(tmp_path / 'm.pt')
    assert meta['model_config']['ground_width'] == 8
    with torch.no_grad():
        exported = module.render(module.step(images[:, 0], module.init_state(1), motions[:, 0]))
    assert torch.allclose(exported, changed, atol=1e-5)


def _train_section(init_from: str) -> dict[str, object]:
    return {'init_from': init_from, 'init_output_bias': False}


def test_fine_tuning_a_model_into_one_with_the_ground_path(rig: list[PinholeCamera],
                                                           tmp_path) -> None:
    torch.manual_seed(0)
    plain = BevRenderNet(SMALL_GEOMETRY, rig, small_config('local')).eval()
    export_torchscript(plain, tmp_path / 'plain.pt')
    said: list[str] = []
    model = build_model(SMALL_GEOMETRY, rig, small_config('local', ground_width=8),
                        _train_section(str(tmp_path / 'plain.pt')), None, None, said.append)
    assert 'the ground path starts at zero' in said[-1]
    for name, value in plain.state_dict().items():
        assert torch.equal(model.state_dict()[name], value), name
    # Anything else that differs is still refused.
    with pytest.raises(ConfigError, match='trained with another model'):
        build_model(SMALL_GEOMETRY, rig, small_config('local', ground_width=8, mlp_ratio=3),
                    _train_section(str(tmp_path / 'plain.pt')), None, None, said.append)


def test_the_output_bias_goes_to_the_rgb_conv_not_the_ground_path(
        rig: list[PinholeCamera]) -> None:
    net = BevRenderNet(SMALL_GEOMETRY, rig, replace(small_config('local'), ground_width=8))
    init_output_bias(net, [0.25, 0.5, 0.75])
    rgb = net.render_head.upsample3[-1].bias.detach().numpy()
    assert np.allclose(rgb, np.log(np.array([1 / 3, 1.0, 3.0])), atol=1e-5)
    assert float(net.render_head.refine[-1].bias.detach().abs().sum()) == 0.0
