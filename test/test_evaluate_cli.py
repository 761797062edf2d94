"""``bevrender evaluate`` from the command line: JSON contents and the sharpness gate."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bevrender_ros import cli


def _fixes(world: Path, tmp: Path, sharpness: float) -> dict:
    out = tmp / f'eval-{sharpness}.json'
    assert cli.main(['evaluate', '--world', str(world), '--method', 'ipm,vio', '--no-filter',
                     '--min-sharpness', str(sharpness), '--frames', '36', '--quiet',
                     '--json', str(out)]) == 0
    record = json.loads(out.read_text())
    assert record['matcher']['min_sharpness'] == sharpness and record['filter'] is None
    (seq,) = record['sequences'].values()
    assert set(seq) == {'ipm', 'vio'} and seq['vio']['fixes'] == 36
    return seq['ipm']


def test_a_stricter_sharpness_gate_never_accepts_more_fixes(tiny_world: Path,
                                                            tmp_path: Path) -> None:
    # Without the filter every search is centred on VIO, so only the gate differs.
    loose, default, none = (_fixes(tiny_world, tmp_path, s) for s in (0.0, 3.0, 1e6))
    assert loose['fixes'] >= default['fixes'] >= none['fixes'] == 0
    assert loose['fixes'] > 0
    assert loose['peak'] == default['peak'] == none['peak']  # the same NCC peaks


def test_bad_gate_value_is_a_one_line_error(tiny_world: Path, capsys) -> None:
    assert cli.main(['evaluate', '--world', str(tiny_world), '--method', 'ipm',
                     '--min-sharpness', '-1', '--quiet']) == 2
    assert 'min_sharpness' in capsys.readouterr().err


def test_matcher_flags_reach_the_json(tiny_world: Path, tmp_path: Path) -> None:
    out = tmp_path / 'eval.json'
    assert cli.main(['evaluate', '--world', str(tiny_world), '--method', 'ipm', '--no-filter',
                     '--gray-weights', '2,0,0', '--map-blur-m', '1.5', '--fusion-frames', '8',
                     '--frames', '6', '--quiet', '--json', str(out)]) == 0
    matcher = json.loads(out.read_text())['matcher']
    assert matcher['gray_weights'] == [1.0, 0.0, 0.0]  # normalised
    assert matcher['map_blur_m'] == 1.5 and matcher['fusion_frames'] == 8.0


def test_network_matching_preset(tiny_world: Path, tmp_path: Path) -> None:
    from bevrender_ros.params import NETWORK_MATCHING
    out = tmp_path / 'eval.json'
    assert cli.main(['evaluate', '--world', str(tiny_world), '--method', 'ipm', '--no-filter',
                     '--network-matching', '--frames', '4', '--quiet', '--json', str(out)]) == 0
    matcher = json.loads(out.read_text())['matcher']
    assert {k: matcher[k] for k in NETWORK_MATCHING} == NETWORK_MATCHING


def test_malformed_gray_weights_are_refused(tiny_world: Path, capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        cli.main(['evaluate', '--world', str(tiny_world), '--gray-weights', '1,2'])
    assert exc.value.code == 2
    assert 'R,G,B' in capsys.readouterr().err


def test_an_unfinished_world_is_refused(tmp_path: Path, capsys) -> None:
    world = tmp_path / 'offroad-99'
    world.mkdir()
    (world / 'world.yaml').write_text('generator: bevrender_ros.sim\nstatus: incomplete\n')
    assert cli.main(['evaluate', '--world', str(world), '--method', 'vio', '--quiet']) == 2
    err = capsys.readouterr().err
    assert "world.yaml: status 'incomplete', expected 'complete'" in err


def test_every_matcher_flag_is_the_nodes_parameter(tiny_world: Path, tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    from bevrender_ros.evaluation.cli import PARAMETER_FLAGS
    from bevrender_ros.params import default_for, PARAMS, SPECS
    out = tmp_path / 'eval.json'
    given = {'search_m': 150.0, 'ncc_method': 'ccorr_normed', 'yaw_search_deg': 2.0,
             'min_score': 0.5, 'min_sharpness': 2.5, 'max_jump_m': 30.0,
             'gray_weights': [0.0, 1.0, 0.0], 'map_blur_m': 0.5, 'fusion_frames': 4.0}
    assert set(given) == set(PARAMETER_FLAGS)
    argv = ['evaluate', '--world', str(tiny_world), '--method', 'ipm', '--frames', '3',
            '--quiet', '--json', str(out)]
    for name, value in given.items():
        text = ','.join(map(str, value)) if isinstance(value, list) else str(value)
        argv += ['--' + name.replace('_', '-'), text]
    assert cli.main(argv) == 0
    params = json.loads(out.read_text())['node_parameters']
    assert {k: params[k] for k in given} == given
    # Everything else is the node's default for the method's renderer: evaluate runs what the
    # node runs.
    chosen = {**given, 'renderer': 'ipm'}
    assert {k: v for k, v in params.items() if k not in given} == {
        p.name: chosen.get(p.name, default_for(p.name, chosen)) for p in PARAMS
        if p.name not in (*given, 'map_path', 'cameras_file', 'dem_path')}
    # The flags' help is the parameter table's.
    capsys.readouterr()
    with pytest.raises(SystemExit):
        cli.main(['evaluate', '--help'])
    help_text = ' '.join(capsys.readouterr().out.split())
    for name in PARAMETER_FLAGS:
        assert f'node parameter {name}; default {SPECS[name].default!r}' in help_text
