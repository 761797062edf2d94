"""The ROS-free part of ``launch/localizer.launch.py``: its arguments and the node they start.

``ros2 launch bevrender_ros localizer.launch.py`` declares :data:`ARGUMENTS` and, once they are
known, starts ``launch_ros.actions.Node(**node_options(values))`` (an ``OpaqueFunction``:
remappings and optional overrides are only known at launch time). Keeping the computation here
makes it testable where ``launch``/``launch_ros`` are not installed.
"""

from __future__ import annotations

import re
from typing import Any

from bevrender_ros.paths import resolve_resource

#: (name, default, description) of every launch argument, in order.
ARGUMENTS: tuple[tuple[str, str, str], ...] = (
    ('params_file', 'package://bevrender_ros/config/localizer.yaml',
     'YAML file with the localizer parameters (keyed /**: so that it applies in any '
     'namespace); absolute, package://PKG/PATH or relative'),
    ('namespace', '', 'Namespace of the node and its relative topics (e.g. ugv)'),
    ('remappings', '',
     'Topic remappings FROM:=TO, separated by commas or spaces, e.g. '
     '"cam_front/image_raw:=/front/image vio/odom:=/vio/odometry"'),
    ('map_path', '', 'Aerial map; when set, overrides map_path of params_file'),
    ('dem_path', '', 'Terrain DEM of the map area; when set, overrides dem_path'),
    ('cameras_file', '', 'Camera calibration YAML; when set, overrides cameras_file'),
    ('model_path', '', 'TorchScript model; when set, overrides model_path'),
    ('use_sim_time', 'false', 'Use /clock (bag replay) instead of the wall clock'),
    ('log_level', 'info', 'Logging level'),
)
#: Launch arguments that override the parameter of the same name when not empty.
PATH_OVERRIDES = ('map_path', 'dem_path', 'cameras_file', 'model_path')


def parse_remappings(text: str) -> list[tuple[str, str]]:
    """``'a:=b, c:=d'`` (commas or whitespace) -> ``[('a', 'b'), ('c', 'd')]``.

    Raises ValueError naming an item that is not ``FROM:=TO``.
    """
    rules = []
    for item in (part for part in re.split(r'[,\s]+', text.strip()) if part):
        source, sep, target = item.partition(':=')
        if not sep or not source or not target or ':=' in target:
            raise ValueError(f'remappings: expected FROM:=TO, got {item!r}')
        rules.append((source, target))
    return rules


def _bool(name: str, text: str) -> bool:
    value = text.strip().lower()
    if value not in ('true', 'false'):
        raise ValueError(f'{name}: expected true or false, got {text!r}')
    return value == 'true'


def node_options(values: dict[str, str]) -> dict[str, Any]:
    """Keyword arguments of ``launch_ros.actions.Node`` for the evaluated launch arguments.

    ``parameters`` is ``[params file path, {overrides}]``: the file (resolved like every path
    parameter, :func:`bevrender_ros.paths.resolve_resource`) and then ``use_sim_time`` and the
    non-empty path overrides, which win over the file. Raises ValueError (or
    :class:`bevrender_ros.paths.ResourceError`) naming a bad argument.
    """
    params_file = resolve_resource(values['params_file'])
    if not params_file.is_file():
        raise ValueError(f'params_file: {params_file} does not exist')
    overrides: dict[str, Any] = {'use_sim_time': _bool('use_sim_time', values['use_sim_time'])}
    overrides.update({name: values[name] for name in PATH_OVERRIDES if values.get(name)})
    return {
        'package': 'bevrender_ros', 'executable': 'localizer', 'name': 'localizer',
        'namespace': values['namespace'], 'output': 'screen',
        'parameters': [str(params_file), overrides],
        'remappings': parse_remappings(values['remappings']),
        'arguments': ['--ros-args', '--log-level', values['log_level']],
    }
