"""A tiny training run on a tiny recorded world; resume; export; the model renderer."""

from __future__ import annotations

import json
from pathlib import Path

from trainingtest_utils import tiny_config
import numpy as np
import pytest
import torch

from bevrender_ros.calibration import load_cameras
from bevrender_ros.geometry import SE2
from bevrender_ros.model import ModelLoadError
from bevrender_ros.model.renderer import ModelRenderer
from bevrender_ros.training.config import ConfigError, load_config
from bevrender_ros.training.checkpoints import load_checkpoint
from bevrender_ros.training.optimizer import lr_factor
from bevrender_ros.training.train import train


@pytest.fixture(scope='module')
def trained(tiny_world: Path, tmp_path_factory: pytest.TempPathFactory):
    tmp = tmp_path_factory.mktemp('train')
    cfg = tiny_config(tmp, tiny_world, max_steps=30)
    return cfg, train(cfg, progress=False, log=lambda _m: None)


def test_tiny_training_run_lowers_the_loss(trained) -> None:
    cfg, _summary = trained
    lines = [json.loads(x) for x in (Path(cfg['run_dir']) / 'metrics.jsonl').read_text()
             .splitlines()]
    losses = [e['loss'] for e in lines if e['type'] == 'train']
    assert len(losses) == 6
    assert losses[-1] < 0.8 * losses[0], losses


def test_checkpoint_loads_with_weights_only_and_resumes_exactly(tiny_world: Path,
                                                                tmp_path: Path) -> None:
    straight = train(tiny_config(tmp_path / 'a', tiny_world, max_steps=4), progress=False,
                     log=lambda _m: None)
    cfg = tiny_config(tmp_path / 'b', tiny_world, max_steps=2)
    train(cfg, progress=False, log=lambda _m: None)
    ckpt = load_checkpoint(Path(cfg['run_dir']) / 'last.pt')      # weights_only=True inside
    assert ckpt['step'] == 2
    cfg['train']['max_steps'] = 4
    resumed = train(cfg, resume='auto', progress=False, log=lambda _m: None)
    assert resumed['step'] == 4
    for name, value in straight['weights'].items():
        assert torch.equal(value, resumed['weights'][name]), name


def test_export_and_model_renderer(trained, tiny_world: Path, tmp_path: Path) -> None:
    from bevrender_ros.cli import main
    cfg, _ = trained
    out = tmp_path / 'tiny.pt'
    evaluation = tmp_path / 'eval.json'
    evaluation.write_text(json.dumps({
        'search_m': 200.0, 'filter': False, 'matcher': {'fusion_frames': 20.0},
        'sequences': {'w1': {'bevrender': {
            'frames': 10, 'fixes': 7, 'fix': {'mean_m': 1.5, 'std_m': 0.5, 'match_rate': 0.7},
            'peak': {'match_rate': 0.9}, 'filtered': {'mean_m': 1.0},
            'ms_per_frame_median': 50.0}}}}))
    assert main(['export', '--checkpoint', str(Path(cfg['run_dir']) / 'best.pt'),
                 '--out', str(out), '--card', '--eval-json', str(evaluation),
                 '--command', 'make model']) == 0
    assert out.is_file()
    card = out.with_suffix('.md').read_text()
    assert 'Settings: `search_m` 200.0, `filter` False, `fusion_frames` 20.0' in card
    assert '| w1 | bevrender | 10 | 7 | 1.50 ± 0.50 | 70.0 | 90.0 | 1.00 | 50.0 |' in card
    assert 'make model' in card
    cameras = load_cameras(tiny_world / 'cameras.yaml')
    renderer = ModelRenderer.load(out, cameras, threads=1)
    assert renderer.name == 'bevrender' and renderer.geometry.render_size == 40
    assert renderer.metadata['training']['steps'] == 30
    images = [np.full((400, 640, 3), 90, np.uint8) for _ in cameras]
    bev, valid = renderer.render(images, SE2(0.0, 0.0, 0.0), stamp_ns=0)
    assert bev.shape == (40, 40, 3) and bev.dtype == np.uint8 and valid.all()
    renderer.render(images, SE2(1.0, 0.0, 0.0), stamp_ns=333_000_000)
    assert renderer.steps_since_reset == 2
    renderer.render(images, SE2(2.0, 0.0, 0.0), stamp_ns=6_000_000_000)    # gap > 5 s
    assert renderer.steps_since_reset == 1
    renderer.render(images, SE2(3.0, 0.0, 0.0), stamp_ns=1_000_000_000)    # time went back
    assert renderer.steps_since_reset == 1
    renderer.reset()
    assert renderer.steps_since_reset == 0
    # Another rig: the error names the field.
    moved = [cameras[0].scaled(320, 200)] + cameras[1:]
    with pytest.raises(ModelLoadError, match="camera 'left' size"):
        ModelRenderer.load(out, moved)


@pytest.mark.filterwarnings('ignore:`torch.jit.load` is deprecated')
def test_card_is_regenerated_from_the_exported_model(trained, tmp_path: Path, capsys) -> None:
    from bevrender_ros.cli import main
    from bevrender_ros.training.card import MARKER
    cfg, _ = trained
    out = tmp_path / 'tiny.pt'
    assert main(['export', '--checkpoint', str(Path(cfg['run_dir']) / 'last.pt'),
                 '--out', str(out), '--card']) == 0
    card = out.with_suffix('.md')
    first = card.read_text()
    curve = [line for line in first.splitlines() if line.startswith('| 30 |')]
    assert len(curve) == 1, first                    # the validation curve from the metadata
    card.write_text(first + 'A hand-written note.\n')
    evaluation = tmp_path / 'eval.json'
    evaluation.write_text(json.dumps({'sequences': {'w2': {'ipm': {
        'frames': 4, 'fixes': 2, 'fix': {'mean_m': 0.5, 'std_m': 0.1, 'match_rate': 0.5}}}}}))
    fused = tmp_path / 'fused.json'
    fused.write_text(json.dumps({'matcher': {'fusion_frames': 20.0}, 'sequences': {'w3': {
        'bevrender': {'frames': 4, 'fixes': 4, 'fix': {'mean_m': 0.7, 'std_m': 0.2,
                                                       'match_rate': 1.0}}}}}))
    assert main(['card', '--model', str(out), '--eval-json', str(evaluation),
                 '--eval-json', str(fused)]) == 0
    text = card.read_text()
    assert '| w2 | ipm | 4 | 2 | 0.50 ± 0.10 | 50.0 |' in text
    # One table per evaluation, under its own settings.
    assert text.index('| w2 | ipm') < text.index('Settings: `fusion_frames` 20.0') \
        < text.index('| w3 | bevrender | 4 | 4 | 0.70 ± 0.20 | 100.0 |')
    assert curve[0] in text and text.endswith(MARKER + '\nA hand-written note.\n')
    # A model exported before the metadata carried the curve keeps the card's curve section.
    extra = {'metadata.json': ''}
    module = torch.jit.load(str(out), _extra_files=extra)
    meta = json.loads(extra['metadata.json'])
    del meta['training']['history']
    old = tmp_path / 'old.pt'
    module.save(str(old), _extra_files={'metadata.json': json.dumps(meta)})
    old.with_suffix('.md').write_text(text)
    assert main(['card', '--model', str(old)]) == 0
    assert curve[0] in old.with_suffix('.md').read_text()
    # Bad inputs: a clear message and exit code 2, the card untouched.
    (tmp_path / 'bad.json').write_text('{not json')
    assert main(['card', '--model', str(out), '--eval-json', str(tmp_path / 'bad.json')]) == 2
    assert main(['card', '--model', str(tmp_path / 'missing.pt')]) == 2
    err = capsys.readouterr().err
    assert 'bad.json: not a readable evaluation JSON' in err and 'missing.pt' in err
    assert card.read_text() == text


def test_lr_schedule_warms_up_and_is_clamped() -> None:
    f = [lr_factor(s, 10, 100, 0.1, 'cosine') for s in range(200)]
    assert f[0] == pytest.approx(0.1) and f[9] == pytest.approx(1.0)
    assert all(a >= b - 1e-12 for a, b in zip(f[10:], f[11:]))
    assert f[100] == pytest.approx(0.1) and f[199] == pytest.approx(0.1)


def test_config_overrides_and_errors(tmp_path: Path) -> None:
    cfg = load_config(None, ['train.lr=1e-3', 'model.attention=global'])
    assert cfg['train']['lr'] == 1e-3 and cfg['model']['attention'] == 'global'
    with pytest.raises(ConfigError, match='train.lrr'):
        load_config(None, ['train.lrr=1'])
    bad = tmp_path / 'bad.yaml'
    bad.write_text('data: {worlds: [{preset: offroad, seed: 11}]}\n')
    from bevrender_ros.training.data import ensure_world
    with pytest.raises(ConfigError, match='reserved for evaluation'):
        ensure_world(tmp_path, {'preset': 'offroad', 'seed': 11})


def test_the_worlds_a_model_was_trained_on_are_known_by_the_names_evaluation_gives_them(
        ) -> None:
    """The shipped network was trained on offroad seeds 101-106 and 108-117 (107 its
    validation): figures of it there are not held out (bench/calibrate_covariance.py flags
    them), whatever the number of frames simulated (the map is largely the same)."""
    from bevrender_ros.model.export import load_exported
    from bevrender_ros.training.data import training_world_names, world_folder, world_name
    _, meta = load_exported(Path(__file__).resolve().parents[2] / 'models'
                            / 'bevrender_offroad.pt')
    names = training_world_names(meta)
    assert {world_name({'preset': 'offroad', 'seed': s, 'frames': 180})
            for s in (101, 107, 111, 117)} <= names
    assert not {world_name({'preset': 'offroad', 'seed': s}) for s in (1, 118, 131, 161)} & names
    # An orthophoto world is named from its image, as a training config names it.
    spec = {'map_image': 'yell-541000-4977000', 'seed': 301}
    assert world_name({'preset': 'offroad', 'seed': 301, 'map_image':
                       '.cache/orthophotos/yell-541000-4977000.tif'}) == \
        world_folder('worlds', spec).name
    assert training_world_names({}) == set()


def test_card_lists_every_real_orthophoto_trained_on_with_its_licence() -> None:
    from bevrender_ros.training.card import orthophoto_table
    worlds = [{'preset': 'offroad', 'seed': 101},
              {'map_image': 'yell-541000-4977000', 'seed': 301},
              {'map_image': 'yell-541000-4977000', 'seed': 302},
              {'map_image': 'nowhere', 'seed': 303}]
    rows = orthophoto_table(worlds)
    assert len(rows) == 4  # header, rule, two images
    ours = next(r for r in rows if r.startswith('| yell-541000-4977000 |'))
    assert 'seeds 301, 302' in ours and 'CC0 1.0' in ours and 'pypi: deepforest 1.5.2' in ours
    assert 'not in the corpus' in next(r for r in rows if r.startswith('| nowhere |'))
    assert orthophoto_table(worlds[:1]) == []
