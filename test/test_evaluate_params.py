"""``bevrender evaluate --params FILE``: the localizer the node builds from that file; the
held-out benchmark on a short JPEG world."""

from __future__ import annotations

from dataclasses import asdict, fields
import importlib.util
import json
from pathlib import Path
import sys

import numpy as np
import pytest
import yaml

from bevrender_ros import cli
from bevrender_ros.evaluation import runner
from bevrender_ros.evaluation.params_file import flatten, node_values
from bevrender_ros.params import ConfigError, PARAMS, settings_from_values

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = (ROOT / 'config' / 'localizer_ipm.yaml', ROOT / 'config' / 'localizer.yaml')


def _file_values(path: Path) -> dict:
    return flatten(yaml.safe_load(path.read_text())['/**']['ros__parameters'])


@pytest.mark.parametrize('config', SHIPPED, ids=lambda p: p.name)
def test_params_build_the_nodes_localizer(config: Path, tiny_world: Path, tmp_path: Path,
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    # Every parameter of the shipped file reaches the node's validator unchanged ...
    values = node_values(config)
    assert values == _file_values(config) and set(values) == {p.name for p in PARAMS}
    built = []
    real = runner.build_localizer

    def spy(settings):
        built.append(settings)
        return real(settings)
    monkeypatch.setattr(runner, 'build_localizer', spy)
    out = tmp_path / 'eval.json'
    assert cli.main(['evaluate', '--world', str(tiny_world), '--params', str(config),
                     '--frames', '3', '--quiet', '--json', str(out)]) == 0
    # ... and the localizer is built by the node's own function from the node's settings for
    # that file, with only the map, calibration and DEM taken from the world.
    expected = settings_from_values({**_file_values(config),
                                     'map_path': str(tiny_world / 'map.tif'),
                                     'cameras_file': str(tiny_world / 'cameras.yaml'),
                                     'dem_path': str(tiny_world / 'dem.tif')})
    (settings,) = built
    assert settings == expected
    record = json.loads(out.read_text())
    (seq,) = record['sequences'].values()
    assert set(seq) == {values['renderer'], 'vio'}  # the config's renderer beside VIO alone
    assert record['params_file'] == str(config)
    assert record['node_parameters'] == {k: v for k, v in expected.values.items()
                                         if k not in ('map_path', 'cameras_file', 'dem_path')}
    assert record['dem'] == {tiny_world.name: str(tiny_world / 'dem.tif')}
    assert record['matcher']['fusion_frames'] == values['fusion_frames']
    # Every field of the configs the node built is on record.
    assert record['filter'] == asdict(expected.filter)
    assert record['supervisor']['confirm_fixes'] == values['supervisor.confirm_fixes']
    assert len(record['matcher']) == len(fields(expected.matcher))


def test_explicit_flags_override_the_params_file(tiny_world: Path, tmp_path: Path) -> None:
    out = tmp_path / 'eval.json'
    assert cli.main(['evaluate', '--world', str(tiny_world), '--params', str(SHIPPED[0]),
                     '--method', 'ipm-accum', '--fusion-frames', '3', '--no-filter',
                     '--frames', '3', '--quiet', '--json', str(out)]) == 0
    record = json.loads(out.read_text())
    params = record['node_parameters']
    assert params['fusion_frames'] == 3.0 and params['use_filter'] is False
    assert params['min_sharpness'] == _file_values(SHIPPED[0])['min_sharpness']
    assert set(next(iter(record['sequences'].values()))) == {'ipm-accum'}
    assert record['filter'] is None


def test_any_node_parameter_can_be_set_from_the_command_line(tiny_world: Path,
                                                             tmp_path: Path) -> None:
    out = tmp_path / 'eval.json'
    assert cli.main(['evaluate', '--world', str(tiny_world), '--method', 'ipm',
                     '--param', 'filter.robust=cauchy', '--param', 'supervisor.confirm_fixes=3',
                     '--param', 'matcher.cov_scale=2', '--frames', '3', '--quiet',
                     '--json', str(out)]) == 0
    record = json.loads(out.read_text())
    assert record['filter']['robust'] == 'cauchy' and record['matcher']['cov_scale'] == 2.0
    assert record['supervisor']['confirm_fixes'] == 3
    with pytest.raises(SystemExit):  # argparse: not a node parameter
        cli.main(['evaluate', '--world', str(tiny_world), '--param', 'filter.typo=1'])


def test_params_file_sections_and_errors(tmp_path: Path, capsys) -> None:
    f = tmp_path / 'p.yaml'
    f.write_text("/**:\n  ros__parameters:\n    search_m: 120.0\n    use_sim_time: true\n"
                 "/robot/localizer:\n  ros__parameters:\n    search_m: 80.0\n")
    assert node_values(f) == {'search_m': 80.0, 'use_sim_time': True}  # own section wins
    f.write_text('other_node:\n  ros__parameters: {a: 1}\n')
    with pytest.raises(ConfigError, match="no section for node 'localizer'"):
        node_values(f)
    f.write_text('localizer: [1, 2]\n')
    with pytest.raises(ConfigError, match='no ros__parameters'):
        node_values(f)
    with pytest.raises(ConfigError, match='cannot read'):
        node_values(tmp_path / 'missing.yaml')
    # A bad value is the node's own one-line error, and evaluate exits 2.
    f.write_text('localizer:\n  ros__parameters:\n    search_m: -5.0\n')
    assert cli.main(['evaluate', '--world', str(tmp_path), '--params', str(f), '--quiet']) == 2
    assert 'search_m' in capsys.readouterr().err


def _benchmark_module():
    spec = importlib.util.spec_from_file_location('benchmark', ROOT / 'bench' / 'benchmark.py')
    module = importlib.util.module_from_spec(spec)
    sys.modules['benchmark'] = module
    spec.loader.exec_module(module)
    return module


def test_benchmark_on_a_short_jpeg_world(tmp_path: Path) -> None:
    bench = _benchmark_module()
    assert [w.name for w in bench.suite_worlds('short')] == [f'offroad-{s}' for s in range(1, 11)]
    assert all('--vio-drift' in w.args and 'jpeg' in w.args for w in bench.suite_worlds('long'))
    assert bench.suite_worlds('ortho') == []  # no orthophoto given: skipped
    spec = bench.WorldSpec('short', 'mini', ('--preset', 'easy', '--seed', '3', '--frames', '9',
                                             '--map-size', '400', '--vio-drift', '2',
                                             '--image-format', 'jpeg'))
    out = tmp_path / 'bench.json'
    bench.run_config(str(SHIPPED[0]), [spec], tmp_path, None, False, out, [])
    record = json.loads(out.read_text())
    world = record['worlds']['mini']
    assert world['image_format'] == 'jpeg' and world['vio_drift_percent'] == 2.0
    assert world['simulate'].startswith('bevrender simulate --preset easy')
    meta = yaml.safe_load((tmp_path / 'mini' / 'world.yaml').read_text())
    assert meta['topics']['/cam_front/image_raw/compressed'] == 9
    assert '/cam_front/image_raw' not in meta['topics']
    ipm = world['methods']['ipm']
    assert ipm['frames'] == world['methods']['vio']['frames'] >= 8  # every frame was decoded
    assert ipm['filtered']['nees_count'] == ipm['frames']
    assert {'provenance', 'config', 'node_parameters'} <= set(record)
    table = bench.render_table(record)
    assert '| mini |' in table and 'short: worst' in table


def test_the_ortho_suite_matches_against_the_map_with_its_shadows_lifted(tmp_path: Path) -> None:
    from bevrender_ros.map_loading import load_map
    from bevrender_ros.map_writers import save_geotiff
    from bevrender_ros.maps import GeoMap
    from test.test_canopy import RES, synthetic_orthophoto
    bench = _benchmark_module()
    ortho = tmp_path / 'ortho.tif'
    save_geotiff(ortho, GeoMap.create(synthetic_orthophoto(seed=4, size_m=130.0)[0], RES,
                                      (500000.0, 4000000.0), 'EPSG:32612'))
    spec = bench.WorldSpec('ortho', 'mini-ortho', ('--map-image', str(ortho), '--seed', '3',
                                                   '--frames', '6'))
    out = tmp_path / 'bench.json'
    bench.run_config(str(SHIPPED[0]), [spec], tmp_path, None, False, out, [])
    world = json.loads(out.read_text())['worlds']['mini-ortho']
    lifted = tmp_path / 'lifted' / 'mini-ortho.tif'
    assert world['map'] == f'shadows lifted ({lifted})'
    as_simulated = np.asarray(load_map(tmp_path / 'mini-ortho' / 'map.tif').image)
    assert not np.array_equal(np.asarray(load_map(lifted).image), as_simulated)
    bench.run_config(str(SHIPPED[0]), [spec], tmp_path, None, False, out, [], lift_ortho=False)
    assert json.loads(out.read_text())['worlds']['mini-ortho']['map'] == 'as simulated'
