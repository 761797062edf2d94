"""The node and ``bevrender evaluate`` build the same renderer: window settings, one default.

Regression tests of three reproduced bugs (issue 19): ``window_seconds`` never reached the
network renderer; ``ipm-accum`` fused 5 frames in the node and 10 in ``evaluate``; ``evaluate
--method bevrender --model missing.pt`` ended in a traceback.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from bevrender_ros import cli
from bevrender_ros.calibration import save_cameras
from bevrender_ros.map_writers import save_geotiff
from bevrender_ros.params import settings_from_values, SPECS
from bevrender_ros.pipeline import build_localizer
from bevrender_ros.renderers import make_renderer


@pytest.fixture(scope='module')
def inputs(tmp_path_factory: pytest.TempPathFactory, small_map: Any) -> dict[str, str]:
    """A map, the trinocular rig's calibration and a small exported model for that rig."""
    import torch
    from bevrender_ros.model import BevRenderNet, export_torchscript
    from bevrender_ros.model.rig import trinocular_rig
    from test.model.modeltest_utils import small_config, SMALL_GEOMETRY
    folder = tmp_path_factory.mktemp('window')
    rig = trinocular_rig()
    save_geotiff(folder / 'map.tif', small_map)
    save_cameras(folder / 'cameras.yaml', rig)
    torch.manual_seed(0)
    export_torchscript(BevRenderNet(SMALL_GEOMETRY, rig, small_config('global')),
                       folder / 'model.ts')
    return {'map_path': str(folder / 'map.tif'), 'cameras_file': str(folder / 'cameras.yaml'),
            'model_path': str(folder / 'model.ts')}


def test_window_seconds_reaches_the_network_renderer(inputs: dict[str, str]) -> None:
    settings = settings_from_values({**inputs, 'renderer': 'bevrender', 'window_seconds': 0.2})
    localizer, _cameras = build_localizer(settings)
    assert localizer.renderer.window_seconds == pytest.approx(0.2)


def test_the_networks_cross_check_renders_ipm_at_its_geometry(inputs: dict[str, str]) -> None:
    """The network's default cross-check (``matcher.cross_check_cue: ipm``) gets an IPM
    renderer of the network's geometry; IPM's own cross-check matches its render."""
    from bevrender_ros.ipm import IpmRenderer
    from bevrender_ros.matcher_config import MatcherConfig
    from bevrender_ros.renderers import make_check_renderer
    net, _ = build_localizer(settings_from_values({**inputs, 'renderer': 'bevrender'}))
    assert isinstance(net.check_renderer, IpmRenderer)
    assert net.check_renderer.geometry == net.renderer.geometry
    ipm, _ = build_localizer(settings_from_values({**inputs, 'renderer': 'ipm'}))
    assert ipm.check_renderer is None and ipm.matcher.config.cross_check_m > 0
    with pytest.raises(ValueError, match='camera rig'):
        make_check_renderer(MatcherConfig(cross_check_cue='ipm'), net.renderer, None)


def test_the_network_renderer_defaults_to_the_parameter_default(inputs: dict[str, str]) -> None:
    from bevrender_ros.calibration import load_cameras
    renderer: Any = make_renderer('bevrender', load_cameras(inputs['cameras_file']),
                                  Path(inputs['model_path']))
    assert renderer.window_seconds == SPECS['window_seconds'].default


def test_ipm_accum_fuses_as_many_frames_in_the_node_as_in_evaluate(
        inputs: dict[str, str]) -> None:
    from bevrender_ros.calibration import load_cameras
    node, _cameras = build_localizer(settings_from_values({**inputs, 'renderer': 'ipm-accum'}))
    # evaluate_sequence builds its renderers with make_renderer(method, cameras, model, geometry)
    evaluate: Any = make_renderer('ipm-accum', load_cameras(inputs['cameras_file']))
    assert node.renderer.frames == evaluate.frames == SPECS['window_frames'].default
    tuned, _ = build_localizer(settings_from_values({**inputs, 'renderer': 'ipm-accum',
                                                     'window_frames': 3}))
    assert tuned.renderer.frames == 3


def test_evaluate_with_a_missing_model_is_one_line_and_exit_2(tiny_world: Path, tmp_path: Path,
                                                              capsys) -> None:
    missing = tmp_path / 'missing.pt'
    assert cli.main(['evaluate', '--world', str(tiny_world), '--method', 'bevrender',
                     '--model', str(missing), '--quiet']) == 2
    err = capsys.readouterr().err
    assert err.startswith('bevrender evaluate: ') and str(missing) in err, err
    assert err.count('\n') == 1, err
