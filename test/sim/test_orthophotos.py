"""The real-orthophoto corpus (fetch from a package, checks, resampling) and its worlds."""

from __future__ import annotations

import argparse
import hashlib
from pathlib import Path
import zipfile

import cv2
import numpy as np
import pytest
import yaml

from test.test_canopy import RES, synthetic_orthophoto

from bevrender_ros.map_loading import load_map
from bevrender_ros.sim import orthophotos as op
from bevrender_ros.training.config import ConfigError


def test_the_shipped_sources_are_complete():
    sources = op.load_sources()
    assert sources['resolution_m'] == pytest.approx(0.229)
    roles = {img['role'] for img in sources['images']}
    assert roles == {'train', 'heldout'}
    for img in sources['images']:
        assert 0.1 <= img['native_resolution_m'] <= 1.0
        assert img['licence'] and img['package']['sha256'] and img['member_sha256']
        assert img['crs'].startswith('EPSG:')


def test_resample_keeps_the_extent():
    img = np.zeros((2472, 2299, 3), np.uint8)
    out = op.resample(img, 0.1, 0.229)
    assert out.shape == (1079, 1004, 3)
    assert abs(out.shape[1] * 0.229 - 2299 * 0.1) < 0.229


def _fake_package(tmp_path: Path, image: np.ndarray) -> tuple[Path, dict]:
    """A wheel-like zip holding one PNG, and a SOURCES file describing it."""
    pkgs = tmp_path / 'corpus' / 'packages'
    pkgs.mkdir(parents=True)
    ok, png = cv2.imencode('.png', cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    assert ok
    wheel = pkgs / 'fakepkg-1.0-py3-none-any.whl'
    with zipfile.ZipFile(wheel, 'w') as zf:
        zf.writestr('fakepkg/data/ortho.png', png.tobytes())
    entry = {
        'name': 'fake-forest', 'role': 'heldout',
        'package': {'registry': 'pypi', 'name': 'fakepkg', 'version': '1.0',
                    'file': wheel.name,
                    'sha256': hashlib.sha256(wheel.read_bytes()).hexdigest()},
        'member': 'fakepkg/data/ortho.png',
        'member_sha256': hashlib.sha256(png.tobytes()).hexdigest(),
        'licence': 'CC0 1.0', 'native_resolution_m': 0.1, 'crs': 'EPSG:32612',
        'corner_utm': [528000.0, 4978100.0], 'area': 'synthetic forest'}
    sources = tmp_path / 'SOURCES.yaml'
    sources.write_text(yaml.safe_dump({'resolution_m': 0.229, 'images': [entry]}))
    return sources, entry


def test_fetch_checks_extracts_and_resamples(tmp_path):
    image = np.full((1000, 800, 3), 120, np.uint8)
    image[:, :400] = 60
    sources, _ = _fake_package(tmp_path, image)
    corpus = op.fetch_corpus(tmp_path / 'corpus', sources)
    listing = yaml.safe_load(corpus.read_text())['images']
    assert [e['name'] for e in listing] == ['fake-forest'] and listing[0]['role'] == 'heldout'
    geo = load_map(tmp_path / 'corpus' / 'fake-forest.tif')
    assert geo.resolution == pytest.approx(0.229)
    assert (geo.width_px, geo.height_px) == (349, 437)
    assert geo.corner_utm == (528000.0, 4978100.0) and geo.crs == 'EPSG:32612'
    assert op.list_folder(tmp_path / 'corpus')[0][2] == 'heldout'


def test_a_changed_package_is_refused(tmp_path):
    sources, entry = _fake_package(tmp_path, np.zeros((100, 100, 3), np.uint8))
    entry['package']['sha256'] = '0' * 64
    sources.write_text(yaml.safe_dump({'images': [entry]}))
    with pytest.raises(op.CorpusError, match='sha256'):
        op.fetch_corpus(tmp_path / 'corpus', sources)
    sources.write_text(yaml.safe_dump({'images': [{'name': 'x'}]}))
    with pytest.raises(op.CorpusError, match='lacks'):
        op.load_sources(sources)


def test_a_folder_of_orthophotos_becomes_worlds_with_3d_trees(tmp_path, capsys):
    from bevrender_ros.map_writers import save_geotiff
    from bevrender_ros.maps import GeoMap
    image, _, _, _ = synthetic_orthophoto(seed=1, size_m=110.0)
    folder = tmp_path / 'orthos'
    folder.mkdir()
    save_geotiff(folder / 'forest.tif', GeoMap.create(image, RES, (528000.0, 4978110.0),
                                                      'EPSG:32612'))
    parser = argparse.ArgumentParser(prog='bevrender')
    op.register(parser.add_subparsers(dest='command', required=True))
    args = parser.parse_args(['orthophotos', 'worlds', '--folder', str(folder), '--out',
                              str(tmp_path / 'worlds'), '--seeds', '301', '--frames', '2',
                              '--workers', '1'])
    assert args.func(args) == 0
    world = tmp_path / 'worlds' / 'ortho-forest-301'
    meta = yaml.safe_load((world / 'world.yaml').read_text())
    assert meta['status'] == 'complete' and meta['seed'] == 301
    assert meta['objects']['crown'] > 10 and meta['objects']['trunk'] == meta['objects']['crown']
    assert meta['map_objects']['detected_trees'] >= meta['objects']['crown']
    # The small map got the margin that fits it; the aerial map is the orthophoto itself.
    assert meta['trajectory']['margin_m'] < 170
    np.testing.assert_array_equal(load_map(world / 'map.tif').image, image)
    # Bad seeds: one line, exit code 2.
    args = parser.parse_args(['orthophotos', 'worlds', '--folder', str(folder), '--out',
                              str(tmp_path / 'w2'), '--seeds', 'x'])
    assert args.func(args) == 2
    assert 'seeds' in capsys.readouterr().err


def test_training_refuses_a_heldout_orthophoto(tmp_path):
    from bevrender_ros.training.data import ensure_world
    heldout = [i['name'] for i in op.load_sources()['images'] if i['role'] == 'heldout'][0]
    with pytest.raises(ConfigError, match='held out'):
        ensure_world(tmp_path, {'map_image': heldout, 'seed': 301, 'frames': 10})
    with pytest.raises(ConfigError, match='unknown orthophoto'):
        ensure_world(tmp_path, {'map_image': 'no-such-image', 'seed': 301, 'frames': 10})


def test_the_varied_training_config_keeps_held_out_data_out():
    from bevrender_ros.training.config import load_config
    from bevrender_ros.training.data import EVAL_SEEDS
    cfg = load_config(Path(__file__).resolve().parents[2] / 'config' / 'train_varied.yaml')
    specs = cfg['data']['worlds'] + cfg['data']['val_worlds']
    assert not any(int(s['seed']) in EVAL_SEEDS for s in specs)
    images = {s['map_image'] for s in specs if 'map_image' in s}
    assert images and all(op.image_entry(n)['role'] == 'train' for n in images)
    assert {s.get('preset') for s in cfg['data']['worlds']} >= {'offroad', 'offroad-varied'}
