"""The localizer node's parameters over rclpy: the table of :mod:`bevrender_ros.params`
declared with full descriptors (type, range, choices, read-only unless live), and the help text
of ``localizer --help``. The values are validated by the ROS-free
:func:`~bevrender_ros.params.settings_from_values`.
"""

from __future__ import annotations

import math
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.node import Node
from rclpy.parameter import Parameter

from bevrender_ros.params import (default_for, default_text, DRIVERS, NodeSettings, PARAMS,
                                  ParamSpec, settings_from_values, SPECS)

HELP_EPILOG = ('Run: ros2 run bevrender_ros localizer --ros-args --params-file '
               'config/localizer.yaml\n\nParameters ([live]: can be set while running, the '
               'others are read-only):\n' + '\n'.join(
                   f'  {p.name} (default {default_text(p, "")})'
                   f'{" [live]" if p.live else ""}: '
                   f'{p.description}' for p in PARAMS))


def parameter_descriptor(spec: ParamSpec) -> Any:
    """The ``ParameterDescriptor`` of a parameter: static type, range, choices, read-only."""
    descriptor = ParameterDescriptor(
        name=spec.name, description=spec.description, read_only=not spec.live,
        additional_constraints=spec.constraints(),
        type=Parameter.Type.from_parameter_value(spec.default).value)
    bounded = spec.min_value is not None or spec.max_value is not None
    if bounded and isinstance(spec.default, float):
        descriptor.floating_point_range = [FloatingPointRange(
            from_value=-math.inf if spec.min_value is None else float(spec.min_value),
            to_value=math.inf if spec.max_value is None else float(spec.max_value), step=0.0)]
    elif bounded and isinstance(spec.default, int) and not isinstance(spec.default, bool):
        descriptor.integer_range = [IntegerRange(
            from_value=-2**63 if spec.min_value is None else int(spec.min_value),
            to_value=2**63 - 1 if spec.max_value is None else int(spec.max_value), step=1)]
    return descriptor


def declare_parameters(node: Node) -> NodeSettings:
    """Declare every parameter of :data:`~bevrender_ros.params.PARAMS` on ``node``; returns
    the validated settings (:class:`~bevrender_ros.params.ConfigError` on a bad value).

    First untyped, so that a wrong type or value in the params file stops start-up with
    the validator's one-line message (and 200 is taken for 200.0), the drivers (``renderer``,
    ``ncc_method``) first: the others default to their values (``params.default_for``);
    then again with the validated value and the full descriptor: static type, range,
    choices and read-only unless live, so that ``ros2 param set`` refuses what would not
    be applied.
    """
    untyped = ParameterDescriptor(dynamic_typing=True)
    # The drivers pick the defaults of the others (params.DEPENDENT_DEFAULTS).
    values = {name: node.declare_parameter(name, SPECS[name].default, untyped).value
              for name in DRIVERS}
    keyed = {name: value if value in SPECS[name].choices else SPECS[name].default
             for name, value in values.items()}
    values.update({spec.name: node.declare_parameter(
        spec.name, default_for(spec.name, keyed), untyped).value
        for spec in PARAMS if spec.name not in DRIVERS})
    settings = settings_from_values(values, node.get_fully_qualified_name())
    for spec in PARAMS:
        node.undeclare_parameter(spec.name)
        node.declare_parameter(spec.name, settings[spec.name], parameter_descriptor(spec),
                               ignore_override=True)
    return settings
