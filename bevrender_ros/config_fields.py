"""Configuration fields that describe themselves: one source for a setting's default,
description, range and node-parameter name.

The config dataclasses (:class:`~bevrender_ros.matcher_config.MatcherConfig`,
:class:`~bevrender_ros.filtering.FilterConfig`,
:class:`~bevrender_ros.supervisor_config.SupervisorConfig`) declare their fields with
:func:`setting`; :func:`param_specs` turns those fields into the node's parameters
(:mod:`bevrender_ros.params`), from which the node's declarations and descriptors, the shipped
YAML files, the README table and ``bevrender evaluate``'s flags are generated, and
:func:`config_from_values` builds a config back from validated node values. ROS-free.

A node parameter's name is the field's, or ``<prefix>.<field>`` for the settings that are
grouped (``filter.robust_k``, ``supervisor.confirm_fixes``, ``matcher.temperature``); in a
params file a dotted name is written nested (``filter:`` then ``robust_k: 2.0``), as rcl reads
it.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

from bevrender_ros.errors import ConfigError

#: Key of a field's :class:`Setting` in ``dataclasses.field(metadata=...)``.
SETTING = 'bevrender_setting'


@dataclass(frozen=True)
class ParamSpec:
    """One node parameter: name, default (its type is the parameter's type), description.

    ``choices``, ``min_value`` and ``max_value`` (inclusive) constrain the value at start-up and
    in the node's descriptors (``ros2 param describe``). ``live``: the node accepts and applies
    a new value while it runs (the gates and search settings); every other parameter is
    read-only once the node is up.
    """

    name: str
    default: Any
    description: str
    choices: tuple[str, ...] = ()
    min_value: float | None = None
    max_value: float | None = None
    live: bool = False

    def constraints(self) -> str:
        """The constraints in words (the descriptor's ``additional_constraints``)."""
        parts = []
        if self.choices:
            parts.append('one of ' + ', '.join(repr(c) for c in self.choices))
        if self.min_value is not None:
            parts.append(f'>= {self.min_value:g}')
        if self.max_value is not None:
            parts.append(f'<= {self.max_value:g}')
        if isinstance(self.default, list):
            parts.append(f'{len(self.default)} numbers')
        parts.append('can be set while running' if self.live else 'read-only after start-up')
        return '; '.join(parts)


@dataclass(frozen=True)
class Setting:
    """What a config field says of itself as a node parameter.

    Attributes:
        description: one or two sentences for the parameter's descriptor, the YAML files and
            the README (units in the text).
        min_value, max_value: inclusive range of the node parameter (the dataclass itself may
            accept more, e.g. ``inf`` from code).
        choices: the allowed strings.
        live: the node applies a new value while it runs.
        param: the node parameter's name when it is not ``<prefix><field>`` (``ncc_method``
            for ``MatcherConfig.method``).
        node: False for a field that code sets (not a node parameter).
        node_default: the node's default where the field's cannot be a ROS value (``None``);
            unset: the field's default (a tuple becomes a list).
    """

    description: str
    min_value: float | None = None
    max_value: float | None = None
    choices: tuple[str, ...] = ()
    live: bool = False
    param: str | None = None
    node: bool = True
    node_default: Any = None


def setting(default: Any, description: str, **meta: Any) -> Any:
    """A dataclass field with default ``default`` that describes itself (:class:`Setting`)."""
    return field(default=default, metadata={SETTING: Setting(description, **meta)})


def _node_fields(cls: type) -> list[tuple[Any, Setting]]:
    return [(f, f.metadata[SETTING]) for f in fields(cls)
            if SETTING in f.metadata and f.metadata[SETTING].node]


def param_name(field_name: str, meta: Setting, prefix: str) -> str:
    """The node parameter's name of a field."""
    return meta.param or f'{prefix}{field_name}'


def param_specs(cls: type, prefix: str = '') -> tuple[ParamSpec, ...]:
    """The node parameters of a config dataclass's :func:`setting` fields, in field order.

    ``prefix``: prepended to the field names (``'filter.'``) unless a field names its
    parameter itself.
    """
    specs = []
    for f, meta in _node_fields(cls):
        default = f.default if meta.node_default is None else meta.node_default
        if isinstance(default, tuple):
            default = list(default)
        specs.append(ParamSpec(param_name(f.name, meta, prefix), default, meta.description,
                               meta.choices, meta.min_value, meta.max_value, meta.live))
    return tuple(specs)


def from_known_keys(cls: type, values: dict[str, Any], label: str) -> Any:
    """``cls(**values)`` from a plain dict (YAML, code); keys that are not fields raise
    ``ValueError`` naming them and the fields (``label``: what the keys are, e.g. 'filter')."""
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValueError(f'unknown {label} keys {unknown}; expected some of {sorted(known)}')
    return cls(**values)


def config_from_values(cls: type, values: dict[str, Any], prefix: str = '',
                       **fixed: Any) -> Any:
    """Build ``cls`` from validated node values (by parameter name) plus ``fixed`` fields.

    Lists become tuples where the field's default is a tuple. The dataclass's own checks run;
    their ``ValueError`` (``'Class.field: expected ...'``) becomes a :class:`ConfigError` that
    names the node parameter.
    """
    kwargs: dict[str, Any] = dict(fixed)
    names = {}
    for f, meta in _node_fields(cls):
        name = names[f.name] = param_name(f.name, meta, prefix)
        if name in values and f.name not in fixed:
            value = values[name]
            kwargs[f.name] = tuple(value) if isinstance(f.default, tuple) else value
    try:
        return cls(**kwargs)
    except ValueError as exc:
        head, _, rest = str(exc).partition(': ')
        field_name = head.removeprefix(f'{cls.__name__}.')
        if field_name in names and rest:
            raise ConfigError(f'parameter {names[field_name]}: {rest}') from None
        raise ConfigError(str(exc)) from None
