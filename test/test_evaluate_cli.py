"""``bevrender evaluate`` from the command line: JSON contents and the sharpness gate."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bevrender_ros import cli


def _fixes(world: Path, tmp: Path, sharpness: float) -> dict:
    out = tmp / f'eval-{sharpness}.json'
    assert cli.main(['evaluate', '--world', str(world), '--method', 'ipm,vio', '--no-filter',
                     '--min-sharpness', str(sharpness), '--frames', '12', '--quiet',
                     '--json', str(out)]) == 0
    record = json.loads(out.read_text())
    assert record['matcher']['min_sharpness'] == sharpness and record['filter'] is False
    (seq,) = record['sequences'].values()
    assert set(seq) == {'ipm', 'vio'} and seq['vio']['fixes'] == 12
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
