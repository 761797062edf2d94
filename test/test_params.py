"""Node parameters: one table drives the declarations, the shipped YAML and the README."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest
import yaml

from bevrender_ros.evaluation.params_file import flatten
from bevrender_ros.params import (ConfigError, markdown_table, PARAMS, settings_from_values,
                                  SPECS, yaml_template)

ROOT = Path(__file__).resolve().parents[1]
REQUIRED = {'map_path': 'm.tif', 'cameras_file': 'c.yaml'}


@pytest.mark.parametrize('name', ['localizer.yaml', 'localizer_ipm.yaml'])
def test_shipped_config_sets_exactly_the_declared_parameters(name: str) -> None:
    data = yaml.safe_load((ROOT / 'config' / name).read_text())
    values = flatten(data['/**']['ros__parameters'])
    assert sorted(values) == sorted(SPECS)
    settings_from_values(values)  # and they validate


def test_readme_parameter_table_is_the_generated_one() -> None:
    assert markdown_table() in (ROOT / 'README.md').read_text()


def test_defaults_validate_and_build_the_core_configs() -> None:
    settings = settings_from_values(dict(REQUIRED))
    assert settings.matcher.search_m == SPECS['search_m'].default
    assert settings.filter is not None
    assert settings_from_values({**REQUIRED, 'use_filter': False}).filter is None
    assert settings_from_values({**REQUIRED, 'search_m': 100}).matcher.search_m == 100.0


@pytest.mark.parametrize('values, message', [
    ({'search_m': 'far'}, 'parameter search_m: expected a number'),
    ({'search_m': 5.0}, 'parameter search_m: must be >= 10'),
    ({'renderer': 'magic'}, 'parameter renderer: expected one of'),
    ({'use_filter': 1}, 'parameter use_filter: expected a bool'),
    ({'initial_pose': [1.0, 2.0]}, 'parameter initial_pose: expected 3 finite numbers'),
    ({'sync_queue_size': 2.5}, 'parameter sync_queue_size: expected an integer'),
    ({'renderer': 'bevrender', 'model_path': ''}, 'model_path is required'),
    ({'cameras_file': ''}, 'parameter cameras_file is required'),
    ({'initial_pose_sigma': [0.0, 1.0, 1.0]}, 'standard deviations must be > 0'),
    ({'typo_param': 1}, "unknown parameters \\['typo_param'\\]"),
])
def test_bad_values_name_the_parameter(values: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        settings_from_values({**REQUIRED, **values})


def test_every_parameter_has_a_description() -> None:
    assert all(len(p.description) > 15 for p in PARAMS)


def test_live_parameters_are_the_safe_ones_and_others_are_refused_while_running() -> None:
    from bevrender_ros.params import apply_changes
    live = sorted(p.name for p in PARAMS if p.live)
    assert live == ['fusion_frames', 'matcher.cross_check_confirm_m', 'matcher.cross_check_m',
                    'max_jump_m', 'min_score', 'min_sharpness', 'search_m']
    settings = settings_from_values(dict(REQUIRED))
    changed = apply_changes(settings, {'search_m': 150.0, 'min_score': 0.5})
    assert (changed.matcher.search_m, changed.matcher.min_score) == (150.0, 0.5)
    assert settings.matcher.search_m == 200.0  # the old settings are untouched
    ipm = settings_from_values({**REQUIRED, 'renderer': 'ipm'})  # each renderer's own check
    assert ipm.matcher.cross_check_m == 0.5 and settings.matcher.cross_check_m == 2.0
    # The network's IPM check counts where the IPM's two cues agree as closely as IPM's own
    # fixes must (README "Where the two IPM cues disagree").
    assert (ipm.matcher.cross_check_confirm_m, settings.matcher.cross_check_confirm_m) == (
        0.0, 0.5)
    assert (ipm.matcher.cross_check_cue, settings.matcher.cross_check_cue) == ('render', 'ipm')
    # The network's fixes take their IPM check's peak; IPM's keep their own (README
    # "Refinement").
    assert (ipm.matcher.cross_check_refine, settings.matcher.cross_check_refine) == (False, True)
    assert apply_changes(ipm, {'matcher.cross_check_m': 0.0}).matcher.cross_check_m == 0.0
    with pytest.raises(ConfigError, match='cross_check_confirm_m'):
        apply_changes(ipm, {'matcher.cross_check_confirm_m': 0.5})  # IPM checks its own BEV
    with pytest.raises(ConfigError, match='parameter renderer is read-only'):
        apply_changes(settings, {'renderer': 'ipm'})
    with pytest.raises(ConfigError, match='parameter search_m: must be >= 10'):
        apply_changes(settings, {'search_m': -5.0})
    with pytest.raises(ConfigError, match='parameter search_m: expected a number'):
        apply_changes(settings, {'search_m': 'hello'})


def test_missing_required_parameter_names_the_node_and_the_keying() -> None:
    with pytest.raises(ConfigError) as info:
        settings_from_values({'cameras_file': 'c.yaml'}, node_name='/ugv/localizer')
    message = str(info.value)
    assert 'map_path is required' in message and 'node /ugv/localizer' in message
    assert "keyed 'localizer:' matches only /localizer" in message and "'/**:'" in message


def test_constraints_are_spelled_for_the_descriptors() -> None:
    assert SPECS['renderer'].constraints() == ("one of 'bevrender', 'ipm', 'ipm-accum'; "
                                               'read-only after start-up')
    assert SPECS['search_m'].constraints() == '>= 10; <= 2000; can be set while running'
    assert SPECS['gray_weights'].constraints() == '3 numbers; read-only after start-up'


def test_defaults_follow_the_renderer_unless_given() -> None:
    from bevrender_ros.params import (default_for, NETWORK_CROSS_CHECK, NETWORK_MATCHING,
                                      SHIPPED_MODEL)
    paths = {'map_path': 'm.tif', 'cameras_file': 'c.yaml'}
    net = settings_from_values({**paths, 'renderer': 'bevrender'})
    assert net['model_path'] == SHIPPED_MODEL
    assert settings_from_values(paths).values == net.values  # the network is the default
    assert {k: net[k] for k in NETWORK_MATCHING} == NETWORK_MATCHING
    assert net.matcher.fusion_frames == NETWORK_MATCHING['fusion_frames']
    assert {k: net[k] for k in NETWORK_CROSS_CHECK} == NETWORK_CROSS_CHECK
    ipm = settings_from_values({**paths, 'renderer': 'ipm'})
    assert ipm['gray_weights'] == SPECS['gray_weights'].default and ipm['model_path'] == ''
    assert not ipm.matcher.gray_chromaticity and not net.matcher.gray_chromaticity
    given = settings_from_values({**paths, 'renderer': 'bevrender', 'fusion_frames': 3.0})
    assert given['fusion_frames'] == 3.0 and given['gray_weights'] == [1.0, 0.0, 0.0]
    assert default_for('search_m', {'renderer': 'bevrender'}) == SPECS['search_m'].default
    # The template writes the renderer's defaults too (config/localizer.yaml).
    assert "model_path: 'package://bevrender_ros/models/bevrender_offroad.pt'" in \
        yaml_template({'renderer': 'bevrender'})


def test_config_dataclasses_are_the_parameters_source() -> None:
    """Every MatcherConfig / FilterConfig / SupervisorConfig field that code does not set is a
    node parameter with its field default, and the node values build the configs back."""
    from dataclasses import fields, replace

    from bevrender_ros.filtering import FilterConfig
    from bevrender_ros.supervisor_config import SupervisorConfig
    from bevrender_ros.matcher_config import MatcherConfig
    from bevrender_ros.params import IPM_MATCHING
    settings = settings_from_values({**REQUIRED, 'renderer': 'ipm'})
    assert settings.filter == FilterConfig()
    assert settings.supervisor == SupervisorConfig()
    # The method's default score; the IPM's own matching (cross-check, its covariance).
    ipm_matching = {k.removeprefix('matcher.'): v for k, v in IPM_MATCHING.items()}
    assert settings.matcher == replace(MatcherConfig(), min_score=0.3, **ipm_matching)
    for cls, prefix in ((FilterConfig, 'filter.'), (SupervisorConfig, 'supervisor.')):
        names = {f.name for f in fields(cls)} - {'fusion_frames'}
        assert {n for n in SPECS if n.startswith(prefix)} == {prefix + n for n in names}
    matcher_fields = {f.name for f in fields(MatcherConfig)} - {'keep_surface', 'method'}
    assert all(n in SPECS or f'matcher.{n}' in SPECS for n in matcher_fields)
    tuned = settings_from_values({**REQUIRED, 'filter.robust': 'cauchy',
                                  'supervisor.confirm_fixes': 3, 'matcher.temperature': 0.05,
                                  'fusion_frames': 10.0})
    assert tuned.filter is not None and tuned.filter.robust == 'cauchy'
    assert tuned.supervisor.confirm_fixes == 3 and tuned.matcher.temperature == 0.05
    assert tuned.supervisor.fusion_frames == 10.0  # the matcher's, not a parameter


@pytest.mark.parametrize('values, message', [
    ({'filter.robust': 'l1'}, "parameter filter.robust: expected one of"),
    ({'supervisor.confirm_fixes': 0}, 'parameter supervisor.confirm_fixes: must be >= 1'),
    ({'supervisor.window_fixes': 2.5}, 'parameter supervisor.window_fixes: expected an integer'),
    ({'matcher.fft_workers': 0}, 'parameter matcher.fft_workers: expected -1 or a positive'),
    ({'max_jump_m': 0.0}, 'parameter max_jump_m: expected a positive number'),
])
def test_bad_config_values_name_the_node_parameter(values: dict[str, object],
                                                   message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        settings_from_values({**REQUIRED, **values})


def test_score_threshold_default_follows_the_ncc_method() -> None:
    assert settings_from_values(dict(REQUIRED)).matcher.score_threshold == 0.3
    ccorr = settings_from_values({**REQUIRED, 'ncc_method': 'ccorr_normed'})
    assert ccorr['min_score'] == 0.95 and ccorr.matcher.score_threshold == 0.95
    given = settings_from_values({**REQUIRED, 'ncc_method': 'ccorr_normed', 'min_score': 0.9})
    assert given.matcher.score_threshold == 0.9


def test_grouped_parameters_are_written_nested_as_rcl_reads_them() -> None:
    data = yaml.safe_load(yaml_template(REQUIRED))['/**']['ros__parameters']
    assert data['filter']['robust_k'] == 2.0 and data['supervisor']['confirm_fixes'] == 2
    assert data['matcher']['cov_scale'] == 1.5 and 'filter.robust_k' not in data


def test_the_network_finds_with_its_check_views_own_matching_as_ipm_matches() -> None:
    """``matcher.cross_check_finds``: the IPM view's search uses exactly the matcher that
    ``renderer: ipm`` gets, with the node's other settings (search, gates) kept."""
    paths = {'map_path': 'm.tif', 'cameras_file': 'c.yaml'}
    net = settings_from_values({**paths, 'search_m': 150.0, 'min_score': 0.35,
                                'matcher.cross_check_finds': True})
    ipm = settings_from_values({**paths, 'renderer': 'ipm', 'search_m': 150.0,
                                'min_score': 0.35, 'matcher.cross_check_finds': True})
    assert net.finder == replace(ipm.matcher, cross_check_finds=False) and ipm.finder is None
    assert net.finder is not None and net.finder.fusion_frames == 1.0
    assert net.finder.cross_check_cue == 'render' and net.finder.search_m == 150.0
    # The network's default (README "The check view finds"); IPM has no such view.
    default = settings_from_values(paths)
    assert default.matcher.cross_check_finds and default.finder is not None
    assert not settings_from_values({**paths, 'renderer': 'ipm'}).matcher.cross_check_finds
    off = settings_from_values({**paths, 'matcher.cross_check_finds': False})
    assert off.finder is None
