"""The training losses, the fused augmentation and every-frame supervision."""

from __future__ import annotations

import json
from pathlib import Path

from trainingtest_utils import synthetic_cache, tiny_config
import numpy as np
import pytest
import torch

from bevrender_ros.training.augment import augment_normalized, normalize_uint8
from bevrender_ros.training.checkpoints import load_checkpoint
from bevrender_ros.training.dataset import SampleConfig, split_frames, TRAIN, WindowDataset
from bevrender_ros.training.model_setup import EveryFrameRenders
from bevrender_ros.training.train import train
from bevrender_ros.training.validate import masked_gray_ncc, masked_loss


def _jitter_step_by_step(images: torch.Tensor, gen: torch.Generator, brightness: float,
                         contrast: float, saturation: float) -> torch.Tensor:
    """The jitter as its docstring states it, one operation at a time."""
    x = images.float()
    b, _t, v = x.shape[:3]

    def draw(amount: float) -> torch.Tensor:
        return 1.0 + amount * (2.0 * torch.rand(b, 1, v, 1, 1, 1, generator=gen) - 1.0)
    x = x * draw(brightness)
    mean = x.mean(dim=(3, 4, 5), keepdim=True)
    x = (x - mean) * draw(contrast) + mean
    gray = 0.299 * x[:, :, :, :1] + 0.587 * x[:, :, :, 1:2] + 0.114 * x[:, :, :, 2:]
    x = (x - gray) * draw(saturation) + gray
    return normalize_uint8(x.clamp(0.0, 255.0))


@pytest.mark.parametrize('amounts', [(0.1, 0.1, 0.1), (0.5, 0.4, 0.6)])
def test_fused_augmentation_equals_the_step_by_step_jitter(amounts) -> None:
    images = torch.randint(0, 256, (2, 3, 3, 3, 16, 20), dtype=torch.uint8)
    fused = augment_normalized(images, torch.Generator().manual_seed(4), *amounts)
    ref = _jitter_step_by_step(images, torch.Generator().manual_seed(4), *amounts)
    assert fused.shape == ref.shape
    assert torch.allclose(fused, ref, atol=1e-4)


def test_no_augmentation_is_plain_normalisation() -> None:
    images = torch.randint(0, 256, (1, 2, 3, 3, 8, 8), dtype=torch.uint8)
    out = augment_normalized(images, torch.Generator().manual_seed(0), 0.0, 0.0, 0.0)
    assert torch.allclose(out, normalize_uint8(images), atol=1e-5)


def test_gray_ncc_ignores_mean_and_contrast_and_masked_pixels() -> None:
    g = torch.Generator().manual_seed(1)
    label = torch.rand(2, 3, 12, 12, generator=g)
    w = torch.ones(2, 1, 12, 12)
    assert torch.allclose(masked_gray_ncc(0.3 * label + 0.2, label, w), torch.ones(2),
                          atol=1e-5)
    assert torch.allclose(masked_gray_ncc(1.0 - label, label, w), -torch.ones(2), atol=1e-5)
    garbage = label.clone()
    garbage[:, :, :, 6:] = torch.rand(2, 3, 12, 6, generator=g)
    w[:, :, :, 6:] = 0.0
    assert torch.allclose(masked_gray_ncc(garbage, label, w), torch.ones(2), atol=1e-5)


def test_ncc_term_prefers_structure_over_the_mean_colour() -> None:
    """L1 alone rates a flat mean-colour render better than a correct but darker one."""
    g = torch.Generator().manual_seed(2)
    label = 0.4 + 0.2 * torch.rand(1, 3, 16, 16, generator=g)
    valid = torch.ones(1, 16, 16, dtype=torch.bool)
    flat = torch.full_like(label, float(label.mean()))
    darker = label - 0.12
    assert masked_loss(flat, label, valid, 'l1') < masked_loss(darker, label, valid, 'l1')
    assert (masked_loss(darker, label, valid, 'l1', ncc_weight=0.2)
            < masked_loss(flat, label, valid, 'l1', ncc_weight=0.2))


def test_supervise_all_samples_carry_every_frames_label() -> None:
    cache = synthetic_cache(frames=20)
    role, seg = split_frames(cache)
    ds = WindowDataset([cache], [role], [seg], TRAIN,
                       SampleConfig(history=3, window_s=3.0, supervise='all'))
    item = ds[5]
    _s, frames = ds.frame_indices(5)
    assert item['labels'].shape == (4, 3, 40, 40) and item['valids'].shape == (4, 40, 40)
    for t, j in enumerate(frames):
        expect = torch.from_numpy(np.asarray(cache.labels[j])).permute(2, 0, 1).float() / 255
        assert torch.allclose(item['labels'][t], expect)
    assert torch.equal(item['labels'][-1], item['label'])


def test_every_frame_renders_match_the_recurrent_loop(tiny_world: Path) -> None:
    from bevrender_ros.calibration import load_cameras
    from bevrender_ros.model.network import BevRenderNet
    from bevrender_ros.training.model_setup import split_model_config
    from trainingtest_utils import TINY_MODEL
    geometry, net_cfg = split_model_config(dict(TINY_MODEL))
    net = BevRenderNet(geometry, load_cameras(tiny_world / 'cameras.yaml'), net_cfg).eval()
    images = torch.randn(2, 3, 3, 3, net_cfg.input_height, net_cfg.input_width)
    motions = torch.tensor([[0.0, 0, 0], [2.0, 0.5, 0.1], [1.0, -0.5, -0.05]]).expand(2, 3, 3)
    with torch.no_grad():
        renders = EveryFrameRenders(net)(images, motions)
        state = net.init_state(2)
        for t in range(3):
            state = net.step(images[:, t], state, motions[:, t])
            assert torch.allclose(renders[:, t], net.render(state), atol=1e-6)
        assert torch.allclose(renders[:, -1], net(images, motions), atol=1e-6)


def _assert_same_learned_weights(expected: dict[str, torch.Tensor],
                                 actual: dict[str, torch.Tensor]) -> None:
    """Equal parameters; batch-norm statistics are left out (they move even at LR 0)."""
    for name, value in expected.items():
        if 'running' not in name and 'num_batches' not in name:
            assert torch.allclose(value, actual[name], atol=1e-6), name


def test_training_with_every_frame_ncc_loss_and_init_from(tiny_world: Path,
                                                          tmp_path: Path) -> None:
    first = tiny_config(tmp_path / 'first', tiny_world, max_steps=3)
    train(first, progress=False, log=lambda _m: None)
    start = load_checkpoint(Path(first['run_dir']) / 'last.pt')['model']
    cfg = tiny_config(tmp_path / 'second', tiny_world, max_steps=12, ncc_weight=0.2,
                      init_from=str(Path(first['run_dir']) / 'last.pt'), lr=1e-12, min_lr=0.0,
                      weight_decay=0.0)
    cfg['sample']['supervise'] = 'all'
    logs: list[str] = []
    summary = train(cfg, progress=False, log=logs.append)
    assert any('initialised from' in line for line in logs)
    # A vanishing LR: the run starts from, and keeps, the first run's weights; a fresh
    # initialisation would differ everywhere.
    _assert_same_learned_weights(start, summary['weights'])
    lines = (Path(cfg['run_dir']) / 'metrics.jsonl').read_text().splitlines()
    losses = [json.loads(x)['loss'] for x in lines if '"train"' in x]
    assert losses and all(0.0 < x < 1.2 for x in losses), losses


def test_init_from_an_exported_model_starts_from_its_weights(tiny_world: Path,
                                                             tmp_path: Path) -> None:
    from bevrender_ros.cli import main
    first = tiny_config(tmp_path / 'first', tiny_world, max_steps=2)
    train(first, progress=False, log=lambda _m: None)
    start = load_checkpoint(Path(first['run_dir']) / 'last.pt')['model']
    exported = tmp_path / 'tiny.pt'
    assert main(['export', '--checkpoint', str(Path(first['run_dir']) / 'last.pt'),
                 '--out', str(exported)]) == 0
    cfg = tiny_config(tmp_path / 'second', tiny_world, max_steps=2, init_from=str(exported),
                      lr=1e-12, min_lr=0.0, weight_decay=0.0)
    logs: list[str] = []
    summary = train(cfg, progress=False, log=logs.append)
    assert any('exported model, 2 training steps' in line for line in logs)
    _assert_same_learned_weights(start, summary['weights'])
    exported.write_bytes(exported.read_bytes()[:5000])      # truncated: a clear error
    with pytest.raises(ValueError, match='tiny.pt: not a readable checkpoint'):
        train(tiny_config(tmp_path / 'third', tiny_world, max_steps=1,
                          init_from=str(exported)), progress=False, log=lambda _m: None)


def test_fine_tuning_adds_the_ground_path_and_trains_it(tiny_world: Path,
                                                        tmp_path: Path) -> None:
    """init_from a model without the ground path: its weights carry over, the path learns."""
    from bevrender_ros.cli import main
    first = tiny_config(tmp_path / 'first', tiny_world, max_steps=2)
    train(first, progress=False, log=lambda _m: None)
    exported = tmp_path / 'plain.pt'
    assert main(['export', '--checkpoint', str(Path(first['run_dir']) / 'last.pt'),
                 '--out', str(exported)]) == 0
    cfg = tiny_config(tmp_path / 'second', tiny_world, max_steps=6, init_from=str(exported))
    cfg['model']['ground_width'] = 4
    logs: list[str] = []
    summary = train(cfg, progress=False, log=logs.append)
    assert any('the ground path starts at zero' in line for line in logs)
    out = summary['weights']['render_head.refine.4.weight']
    assert float(out.abs().sum()) > 0.0  # the zero-initialised output conv has moved
    ckpt = load_checkpoint(Path(cfg['run_dir']) / 'last.pt')
    assert ckpt['model_config']['ground_width'] == 4
