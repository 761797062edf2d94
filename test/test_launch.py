"""launch/localizer.launch.py: its arguments reach the node (remappings, namespace, paths)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from bevrender_ros.launch_args import ARGUMENTS, node_options, parse_remappings

ROOT = Path(__file__).resolve().parents[1]
DEFAULTS = {name: default for name, default, _ in ARGUMENTS}


def test_remappings_are_parsed_from_commas_or_spaces() -> None:
    assert parse_remappings('') == []
    assert parse_remappings('cam_front/image_raw:=/front/image, vio/odom:=/vio/odometry\n'
                            ' a:=b') == [('cam_front/image_raw', '/front/image'),
                                         ('vio/odom', '/vio/odometry'), ('a', 'b')]
    for bad in ('cam_front/image_raw', ':=/x', 'a:=', 'a:=b:=c'):
        with pytest.raises(ValueError, match='remappings: expected FROM:=TO'):
            parse_remappings(bad)


def test_node_options_carry_remappings_namespace_params_file_and_overrides() -> None:
    options = node_options({**DEFAULTS, 'namespace': 'ugv', 'use_sim_time': 'true',
                            'remappings': 'cam_front/image_raw:=/front/image',
                            'map_path': '/data/map.tif'})
    assert options['remappings'] == [('cam_front/image_raw', '/front/image')]
    assert options['namespace'] == 'ugv' and options['name'] == 'localizer'
    # The package-relative default params file: here the source checkout's (no ament entry).
    params_file, overrides = options['parameters']
    assert Path(params_file).resolve() == (ROOT / 'config' / 'localizer.yaml').resolve()
    assert overrides == {'use_sim_time': True, 'map_path': '/data/map.tif'}
    assert options['arguments'] == ['--ros-args', '--log-level', 'info']
    plain = node_options(DEFAULTS)
    assert plain['remappings'] == [] and plain['parameters'][1] == {'use_sim_time': False}


@pytest.mark.parametrize('override, message', [
    ({'use_sim_time': 'yes'}, 'use_sim_time: expected true or false'),
    ({'params_file': '/nonexistent/localizer.yaml'}, 'params_file: .* does not exist'),
    ({'remappings': 'oops'}, 'remappings: expected FROM:=TO'),
])
def test_bad_launch_arguments_are_named(override: dict[str, str], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        node_options({**DEFAULTS, **override})


def test_launch_description_builds_a_node_with_the_remappings() -> None:
    """With launch/launch_ros installed (a Jazzy machine): the real launch description."""
    pytest.importorskip('launch_ros')
    from launch import LaunchContext
    from launch.actions import DeclareLaunchArgument, OpaqueFunction
    from launch_ros.actions import Node
    spec = importlib.util.spec_from_file_location('localizer_launch',
                                                  ROOT / 'launch' / 'localizer.launch.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    description = module.generate_launch_description()
    declared = [e for e in description.entities if isinstance(e, DeclareLaunchArgument)]
    assert [a.name for a in declared] == [name for name, _, _ in ARGUMENTS]
    context = LaunchContext()
    context.launch_configurations.update({**DEFAULTS, 'namespace': 'ugv',
                                          'remappings': 'vio/odom:=/vio/odometry'})
    opaque = next(e for e in description.entities if isinstance(e, OpaqueFunction))
    nodes = [a for a in opaque.execute(context) if isinstance(a, Node)]
    assert len(nodes) == 1
    nodes[0]._perform_substitutions(context)
    assert nodes[0].expanded_remapping_rules == [('vio/odom', '/vio/odometry')]
    assert nodes[0].expanded_node_namespace == '/ugv'
