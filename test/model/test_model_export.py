"""TorchScript export and the checked loading of exported models.

The scripted recurrent API equals the eager model, metadata round-trips, and load_exported
rejects what does not fit.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from modeltest_utils import random_window, SMALL_GEOMETRY
import numpy as np
import pytest
import torch

from bevrender_ros.geometry import PinholeCamera
from bevrender_ros.model import (BevRenderConfig, BevRenderNet, export_torchscript,
                                 IMAGENET_MEAN, load_exported, ModelLoadError)
from bevrender_ros.model.export import script_model


@pytest.fixture
def exported(tmp_path: Path, small_net: BevRenderNet) -> tuple[Path, BevRenderNet]:
    path = tmp_path / 'model.ts'
    export_torchscript(small_net, path, {'training': {'frames': 3, 'sequences': ['a']},
                                         'git_revision': 'abc123'})
    return path, small_net


def test_exported_step_and_render_equal_eager(exported: tuple[Path, BevRenderNet],
                                              rig: list[PinholeCamera]) -> None:
    path, net = exported
    assert net.training                      # exporting did not touch the caller's model
    module, meta = load_exported(path, SMALL_GEOMETRY, rig)
    net.eval()
    images, motions = random_window(2, 4, 3, seed=3)
    with torch.no_grad():
        eager = net.init_state(2)
        ts = module.init_state(2)
        for t in range(images.shape[1]):
            eager = net.step(images[:, t], eager, motions[:, t])
            ts = module.step(images[:, t], ts, motions[:, t])
            assert torch.allclose(eager[0], ts[0], atol=1e-5)
            assert torch.allclose(eager[1], ts[1], atol=1e-5)
            assert torch.allclose(net.render(eager), module.render(ts), atol=1e-5)
        assert torch.allclose(net(images, motions), module(images, motions), atol=1e-5)
    assert meta['geometry'] == SMALL_GEOMETRY.to_dict()
    assert [c['name'] for c in meta['cameras']] == ['left', 'front', 'right']
    assert meta['input']['width'] == 64 and meta['input']['mean'] == list(IMAGENET_MEAN)
    assert BevRenderConfig.from_dict(meta['model_config']) == net.config
    assert meta['training']['frames'] == 3 and meta['git_revision'] == 'abc123'
    assert meta['parameters'] == sum(p.numel() for p in net.parameters())


def test_geometry_mismatch_names_the_field(exported: tuple[Path, BevRenderNet],
                                           rig: list[PinholeCamera]) -> None:
    path, _ = exported
    with pytest.raises(ModelLoadError, match='cell_size_m'):
        load_exported(path, replace(SMALL_GEOMETRY, cell_size_m=1.0), rig)
    with pytest.raises(ModelLoadError, match='cells_h.*render_size|render_size.*cells_h'):
        load_exported(path, replace(SMALL_GEOMETRY, cells_h=4, render_size=96), rig)


def test_camera_mismatch_names_the_field(exported: tuple[Path, BevRenderNet],
                                         rig: list[PinholeCamera]) -> None:
    path, _ = exported
    renamed = [replace(rig[0], name='port')] + rig[1:]
    with pytest.raises(ModelLoadError, match='camera names'):
        load_exported(path, SMALL_GEOMETRY, renamed)
    with pytest.raises(ModelLoadError, match='camera names'):
        load_exported(path, SMALL_GEOMETRY, rig[:2])
    k = rig[1].K.copy()
    k[0, 0] += 2.0
    with pytest.raises(ModelLoadError, match="'front' K"):
        load_exported(path, SMALL_GEOMETRY, [rig[0], replace(rig[1], K=k), rig[2]])
    t = rig[2].T_base_cam.copy()
    t[2, 3] += 0.05
    with pytest.raises(ModelLoadError, match="'right' T_base_cam"):
        load_exported(path, SMALL_GEOMETRY, rig[:2] + [replace(rig[2], T_base_cam=t)])
    with pytest.raises(ModelLoadError, match="'left' size"):
        load_exported(path, SMALL_GEOMETRY, [replace(rig[0], width=800)] + rig[1:])
    # Within tolerance (YAML round-off) is accepted.
    k = rig[1].K + 1e-7
    load_exported(path, SMALL_GEOMETRY, [rig[0], replace(rig[1], K=k), rig[2]])


def test_bad_files_are_rejected(exported: tuple[Path, BevRenderNet], tmp_path: Path,
                                small_net: BevRenderNet) -> None:
    path, _ = exported
    with pytest.raises(ModelLoadError, match='does not exist'):
        load_exported(tmp_path / 'missing.ts')
    data = path.read_bytes()
    for cut in (len(data) // 2, len(data) - 100):
        truncated = tmp_path / f'truncated_{cut}.ts'
        truncated.write_bytes(data[:cut])
        with pytest.raises(ModelLoadError, match='truncated'):
            load_exported(truncated)
    garbage = tmp_path / 'garbage.ts'
    garbage.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(ModelLoadError):
        load_exported(garbage)
    checkpoint = tmp_path / 'checkpoint.pth'
    torch.save({'model': small_net.state_dict()}, checkpoint)
    with pytest.raises(ModelLoadError, match='TorchScript'):
        load_exported(checkpoint)
    bare = tmp_path / 'bare.ts'
    script_model(small_net).save(str(bare))
    with pytest.raises(ModelLoadError, match='metadata.json'):
        load_exported(bare)


def test_metadata_cannot_override_the_model(small_net: BevRenderNet, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match='geometry'):
        export_torchscript(small_net, tmp_path / 'm.ts', {'geometry': {}})
    assert not (tmp_path / 'm.ts').exists()
