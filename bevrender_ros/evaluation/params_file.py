"""Read the localizer's values from a ROS 2 parameter file (``--ros-args --params-file``).

Only the file format is handled here: which node section applies and that it is a mapping. The
values themselves are checked by the node's own validator,
:func:`bevrender_ros.params.settings_from_values`, so that ``bevrender evaluate --params FILE``
runs exactly what the node runs with that file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from bevrender_ros.params import ConfigError

#: The node's name (``node.py``: ``Node('localizer')``).
NODE_NAME = 'localizer'


def node_values(path: str | Path, node: str = NODE_NAME) -> dict[str, Any]:
    """The parameter values a node named ``node`` gets from the params file at ``path``.

    As ``rcl`` does, the wildcard sections (``/**``, ``**``) apply first and the node's own
    (``localizer``, ``/localizer`` or ``/<namespace>/localizer``) override them.

    Raises:
        ConfigError: unreadable file, not a params file, or no section for the node.
    """
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ConfigError(f'{path}: cannot read the params file ({exc.strerror})') from None
    except yaml.YAMLError as exc:
        raise ConfigError(f'{path}: not valid YAML ({str(exc).splitlines()[0]})') from None
    if not isinstance(data, dict):
        raise ConfigError(f'{path}: a params file maps node names to ros__parameters')
    wildcard = [k for k in data if str(k).strip('/') in ('**', '*')]
    own = [k for k in data if str(k).strip('/').split('/')[-1] == node]
    if not wildcard and not own:
        raise ConfigError(f'{path}: no section for node {node!r} (or /**); sections: '
                          f'{sorted(map(str, data))}')
    values: dict[str, Any] = {}
    for key in (*wildcard, *own):
        section = data[key]
        params = section.get('ros__parameters') if isinstance(section, dict) else None
        if not isinstance(params, dict):
            raise ConfigError(f'{path}: section {key!r} has no ros__parameters mapping')
        values.update(flatten(params))
    return values


def flatten(params: dict[str, Any], prefix: str = '') -> dict[str, Any]:
    """Nested mappings -> dotted names, as rcl reads a params file (``filter: {robust_k: 2}``
    is the parameter ``filter.robust_k``)."""
    flat: dict[str, Any] = {}
    for key, value in params.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            flat.update(flatten(value, name + '.'))
        else:
            flat[name] = value
    return flat
