"""The localizer node's parameters: one table with types, defaults and descriptions, ROS-free.

The node's own parameters are :class:`ParamSpec` rows here; those of the matcher, the filter
and the supervisor come from their config dataclasses' fields
(:mod:`bevrender_ros.config_fields`). The node declares exactly these (with descriptors: type,
range, choices, read-only unless ``live``), ``config/localizer.yaml`` (the network, the
default) and ``config/localizer_ipm.yaml`` (the IPM baseline) set them, and the README table is
checked against them by a test. :func:`settings_from_values` validates a full set of values
and raises :class:`ConfigError` naming the parameter, expected vs got; :func:`apply_changes`
validates a change made while the node runs (``ros2 param set``, rqt), which only ``live``
parameters allow.

Parameter files are keyed ``/**:`` (every node name and namespace), so the shipped files work
under ``namespace:=`` and ``-r __ns:=`` too.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
import math
from typing import Any

from bevrender_ros.config_fields import config_from_values, param_specs, ParamSpec
from bevrender_ros.errors import ConfigError
from bevrender_ros.filtering import FilterConfig
from bevrender_ros.localizer import DEFAULT_INITIAL_SIGMAS
from bevrender_ros.matcher_config import DEFAULT_MIN_SCORE, MatcherConfig
from bevrender_ros.renderers import WINDOW_FRAMES, WINDOW_SECONDS
from bevrender_ros.supervisor_config import SupervisorConfig

#: The matcher's parameters: the common ones by their own names, the expert ones ``matcher.*``.
_MATCHER_PARAMS = param_specs(MatcherConfig)


#: How the path parameters may be written (:func:`bevrender_ros.paths.resolve_resource`).
PATH_FORMS = ('Absolute, package://PACKAGE/PATH (in its share directory) or relative (to the '
              'working directory, else to the bevrender_ros share directory).')

PARAMS: tuple[ParamSpec, ...] = (
    # --- inputs --------------------------------------------------------------------------------
    ParamSpec('map_path', '', 'Aerial map: GeoTIFF (.tif) or the .yaml sidecar of a PNG/JPG. '
              + PATH_FORMS),
    ParamSpec('map_origin_utm', [0.0, 0.0], 'Easting, northing of the map frame origin in the '
              "map's CRS; [0, 0] = the map's south-west corner."),
    ParamSpec('map_max_pixels', 400_000_000, 'Refuse maps with more pixels than this (checked '
              'before decoding).', min_value=1),
    ParamSpec('cameras_file', '', 'Camera calibration YAML (cameras.yaml): names, topics, '
              'intrinsics, T_base_cam, in rig order (bevrender calibrate writes one from a '
              'recording). ' + PATH_FORMS),
    ParamSpec('image_transport', 'raw', "'raw' subscribes to sensor_msgs/Image on each camera "
              "topic; 'compressed' to CompressedImage on <topic>/compressed.",
              choices=('raw', 'compressed')),
    ParamSpec('odom_topic', 'vio/odom', 'VIO odometry (nav_msgs/Odometry, odom -> base_link).'),
    ParamSpec('sync_slop_s', 0.05, 'Largest spread of the camera stamps in one frame (s).',
              min_value=0.0, max_value=1.0),
    ParamSpec('sync_queue_size', 5, 'Messages kept per camera while waiting for partners.',
              min_value=1, max_value=100),
    ParamSpec('frame_queue_size', 1, 'Complete frames waiting for the worker. 1: the newest '
              'frame replaces a waiting one (dropped_busy), the lowest latency for a live '
              'vehicle. More: frames queue up and the oldest is dropped only when the queue is '
              'full, for bag replays where every frame should be localized (latency then '
              'grows while the worker catches up).', min_value=1, max_value=1000),
    ParamSpec('vio_timeout_s', 1.0, 'Stop publishing fixes when the newest VIO pose is older '
              'than this relative to the image stamp (s).', min_value=0.01),
    # --- renderer ------------------------------------------------------------------------------
    ParamSpec('renderer', 'bevrender', "BEV renderer: 'bevrender' (the network, default: the "
              'shipped model and the matching chosen for it unless model_path, gray_weights, '
              "map_blur_m or fusion_frames say otherwise), 'ipm' (ground-plane projection, the "
              "classical baseline) or 'ipm-accum' (IPM fused over recent frames).",
              choices=('bevrender', 'ipm', 'ipm-accum')),
    ParamSpec('model_path', '', 'Exported TorchScript model (bevrender export); its BEV '
              'geometry and camera calibration must match cameras_file. ' + PATH_FORMS),
    ParamSpec('window_frames', WINDOW_FRAMES, 'Frames in the rolling window (bevrender, '
              'ipm-accum).',
              min_value=1, max_value=50),
    ParamSpec('window_seconds', WINDOW_SECONDS, 'Longest time span of the rolling window (s).',
              min_value=0.1),
    # --- registration (MatcherConfig) -----------------------------------------------------------
    *(spec for spec in _MATCHER_PARAMS if '.' not in spec.name),
    # --- temporal filter ------------------------------------------------------------------------
    ParamSpec('use_filter', True, 'Keep a filtered map <- odom correction and centre each '
              'search on it; false centres every search on VIO alone (the paper).'),
    ParamSpec('initial_pose', [0.0, 0.0, 0.0], 'x, y (m) and yaw (rad, ROS) of base_link in '
              'map to start from; used when set_initial_pose is true. Otherwise the node '
              'waits for the initialpose topic.'),
    ParamSpec('set_initial_pose', False, 'Start from initial_pose instead of waiting for '
              'initialpose.'),
    ParamSpec('initial_pose_sigma', list(DEFAULT_INITIAL_SIGMAS), 'Standard deviations of x, '
              'y (m) and yaw (rad) of the initial pose.'),
    # --- outputs ---------------------------------------------------------------------------------
    ParamSpec('map_frame', 'map', 'Frame id of the published poses.'),
    ParamSpec('base_frame', 'base_link', 'Frame id of the vehicle body.'),
    ParamSpec('diagnostics_period_s', 1.0, 'Period of the /diagnostics status (s, on the '
              'steady clock: the status keeps coming while sim time stands still).',
              min_value=0.1),
    # --- map reading (appended) ----------------------------------------------------------------
    ParamSpec('map_cache_tiles', 64, 'GeoTIFF, VRT and tile-folder maps are read window by '
              'window (map_max_pixels then limits PNG/JPG maps only): decoded 256 px tiles '
              'kept per layer (RGB and the gray copy; 64 = 16 MB; a rotated 200 m search '
              'region needs up to 36).', min_value=4, max_value=100_000),
    ParamSpec('dem_path', '', 'Terrain heights of the map area (a DTM): a single-band GeoTIFF '
              "or VRT in the map's CRS, metres, any resolution (1-10 m/px is typical). With it "
              'the IPM renderers project onto the terrain under the search centre, tilted by '
              "the VIO's roll and pitch (its odom frame must be gravity-aligned, as VIO's is); "
              'empty = the ground is the plane of base_link (flat land). The network renderer '
              'does not use it. ' + PATH_FORMS),
    # --- time and plausibility (input_guard, time_policy) ---------------------------------------
    ParamSpec('initial_pose_stamp', 0.0, 'ROS time (s) at which initial_pose holds; it is tied '
              'to the VIO pose interpolated there. 0 = the stamp of the first camera image.',
              min_value=0.0),
    ParamSpec('max_position_m', 1e5, 'Refuse VIO and initial poses whose x, y or z is farther '
              'than this from 0 (m).', min_value=1.0),
    ParamSpec('max_vio_speed_mps', 40.0, 'Refuse a VIO pose that implies a speed above this '
              'since the last accepted one (m/s); five such poses in a row that agree with each '
              'other are taken as a VIO re-initialisation.', min_value=0.1),
    ParamSpec('quaternion_norm_tolerance', 0.1, 'Refuse orientations whose quaternion norm is '
              'off 1 by more than this.', min_value=1e-6, max_value=0.9),
    # --- expert settings: matcher.*, filter.*, supervisor.* -------------------------------------
    *(spec for spec in _MATCHER_PARAMS if '.' in spec.name),
    *param_specs(FilterConfig, 'filter.'),
    *param_specs(SupervisorConfig, 'supervisor.'),
)

SPECS = {spec.name: spec for spec in PARAMS}

#: Matcher settings chosen for the shipped network on the validation world (offroad seed 107;
#: ``bench/tune_matching.py``, ``models/bevrender_offroad.md``): its renders carry the terrain
#: in red and are smooth. ``config/localizer.yaml`` is generated with them.
NETWORK_MATCHING: dict[str, Any] = {'gray_weights': [1.0, 0.0, 0.0], 'map_blur_m': 0.0,
                                    'fusion_frames': 20.0}
#: Matcher settings of the IPM renderer (validation worlds 131-136, README "Cross-check"):
#: its luma fixes are kept only where the green share's peak agrees, within 0.5 m since
#: 2026-12-24 (1.5 m before; the validation worlds on a real orthophoto, ortho-541 131-133,
#: README "Where the two IPM cues disagree"); the fixes that pass are right within ~0.2 m, and
#: their covariance is calibrated on them (pooled NEES 1.14, 99 % inside the 95 % bound;
#: bench/calibrate_covariance.py). Fixes with a peak NCC below 0.5 get a wider covariance
#: (matcher.score_cov_reference, since 2026-12-24): on the validation long drives 141-142 the
#: fused fixes scoring 0.30-0.35 had a NEES mean of 11.8 (0.5-0.7: 1.5-1.7), and a run of
#: them 3-4 m off made long-141's maximum (4.34 -> 3.66 m; README "Weak peaks").
IPM_MATCHING: dict[str, Any] = {'matcher.cross_check_m': 0.5, 'matcher.cov_scale': 0.5,
                                'matcher.min_sigma_m': 0.1, 'matcher.score_cov_reference': 0.5}
#: The network's fused fixes carry region-wise biases of 2-4 m: each is kept only where an
#: IPM projection of the same frame, matched on the green share 30 m around it, puts the
#: vehicle within 2 m (validation worlds 131-136, README "Cross-check"), and then takes that
#: peak's position and covariance (validation 131-136 and long drives 141-143, README
#: "Refinement"), if the projection's luma peak agrees with it within 0.5 m, as IPM's own
#: fixes must, and then the luma peak's (README "Where the two IPM cues disagree"). While the
#: estimate is unconfirmed, that projection's own search also looks for the vehicle, its
#: fixes evidence and confirmation only (a kidnapped start 80 m off: validation 131-136
#: 0 -> 6 of 6 re-acquired; README "The check view finds").
NETWORK_CROSS_CHECK: dict[str, Any] = {'matcher.cross_check_m': 2.0,
                                       'matcher.cross_check_cue': 'ipm',
                                       'matcher.cross_check_refine': True,
                                       'matcher.cross_check_confirm_m': 0.5,
                                       'matcher.cross_check_finds': True}
#: The network the package ships (resolved by :func:`bevrender_ros.paths.resolve_resource`).
SHIPPED_MODEL = 'package://bevrender_ros/models/bevrender_offroad.pt'
#: Defaults that depend on another parameter's value, ``{driver: {value: {parameter:
#: default}}}``: a parameter left unset takes the value here for its drivers' values, else its
#: :data:`PARAMS` default. ``renderer: bevrender`` alone thus runs the shipped network with the
#: matching chosen for it, not the network with IPM's matching; ``ncc_method: ccorr_normed``
#: alone gets that method's score threshold.
DEPENDENT_DEFAULTS: dict[str, dict[str, dict[str, Any]]] = {
    'renderer': {'bevrender': {'model_path': SHIPPED_MODEL, **NETWORK_MATCHING,
                               **NETWORK_CROSS_CHECK},
                 'ipm': IPM_MATCHING},
    'ncc_method': {'ccorr_normed': {'min_score': DEFAULT_MIN_SCORE['ccorr_normed']}},
}
#: The parameters whose values pick other defaults; they are read (and declared) first.
DRIVERS = tuple(DEPENDENT_DEFAULTS)


def default_for(name: str, chosen: Mapping[str, Any]) -> Any:
    """The default of parameter ``name`` given the :data:`DRIVERS`' values in ``chosen``
    (those missing take their own defaults)."""
    for driver, by_value in DEPENDENT_DEFAULTS.items():
        value = chosen.get(driver, SPECS[driver].default)
        if name in by_value.get(value, {}):
            return by_value[value][name]
    return SPECS[name].default


@dataclass(frozen=True)
class NodeSettings:
    """Validated node settings, grouped for the core: the values by parameter name, and the
    configurations built from them (``filter`` None when ``use_filter`` is false)."""

    values: dict[str, Any]
    matcher: MatcherConfig
    filter: FilterConfig | None
    supervisor: SupervisorConfig
    #: The IPM view's own matching while the estimate is unconfirmed or lost
    #: (``matcher.cross_check_finds``; :func:`finder_matching`); None without it.
    finder: MatcherConfig | None = None

    def __getitem__(self, name: str) -> Any:
        return self.values[name]


def _check_type(spec: ParamSpec, value: Any) -> Any:
    default = spec.default
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f'parameter {spec.name}: expected a bool, got {value!r}')
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f'parameter {spec.name}: expected an integer, got {value!r}')
    elif isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f'parameter {spec.name}: expected a number, got {value!r}')
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f'parameter {spec.name}: expected a finite number, got {value}')
    elif isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f'parameter {spec.name}: expected a string, got {value!r}')
        if spec.choices and value not in spec.choices:
            raise ConfigError(f'parameter {spec.name}: expected one of {list(spec.choices)}, '
                              f'got {value!r}')
    elif isinstance(default, list):
        if (not isinstance(value, (list, tuple)) or len(value) != len(default)
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                           and math.isfinite(v) for v in value)):
            raise ConfigError(f'parameter {spec.name}: expected {len(default)} finite numbers, '
                              f'got {value!r}')
        value = [float(v) for v in value]
    if spec.min_value is not None and value < spec.min_value:
        raise ConfigError(f'parameter {spec.name}: must be >= {spec.min_value}, got {value}')
    if spec.max_value is not None and value > spec.max_value:
        raise ConfigError(f'parameter {spec.name}: must be <= {spec.max_value}, got {value}')
    return value


def settings_from_values(values: dict[str, Any], node_name: str = '') -> NodeSettings:
    """Validate parameter values (missing ones take their defaults, those of
    :data:`DEPENDENT_DEFAULTS` for the drivers' values first) into :class:`NodeSettings`.

    ``node_name``: the node's fully qualified name (``/ugv/localizer``), named in the error
    about a missing required parameter (usually a params file keyed for another node).
    """
    unknown = sorted(set(values) - set(SPECS))
    if unknown:
        raise ConfigError(f'unknown parameters {unknown}')
    drivers = {name: _check_type(SPECS[name], values.get(name, SPECS[name].default))
               for name in DRIVERS}
    checked = {spec.name: _check_type(spec, values.get(spec.name,
                                                       default_for(spec.name, drivers)))
               for spec in PARAMS}
    for name in ('map_path', 'cameras_file'):
        if not checked[name]:
            raise ConfigError(missing_parameter_message(name, node_name))
    if checked['renderer'] == 'bevrender' and not checked['model_path']:
        raise ConfigError("parameter model_path is required when renderer is 'bevrender'")
    if min(checked['initial_pose_sigma']) <= 0:
        raise ConfigError('parameter initial_pose_sigma: standard deviations must be > 0, got '
                          f'{checked["initial_pose_sigma"]}')
    matcher = config_from_values(MatcherConfig, checked)
    supervisor = config_from_values(SupervisorConfig, checked, 'supervisor.',
                                    fusion_frames=matcher.fusion_frames)
    filter_config = config_from_values(FilterConfig, checked, 'filter.')
    finder = (finder_matching(checked, drivers)
              if matcher.cross_check_cue == 'ipm' and matcher.cross_check_finds else None)
    return NodeSettings(checked, matcher, filter_config if checked['use_filter'] else None,
                        supervisor, finder)


def finder_matching(checked: dict[str, Any], drivers: dict[str, Any]) -> MatcherConfig:
    """The matcher settings of the IPM view's own search (``matcher.cross_check_finds``):
    the node's, with those that follow the renderer (:data:`DEPENDENT_DEFAULTS`) at their
    IPM defaults, so that it matches as ``config/localizer_ipm.yaml`` does."""
    ipm = {**drivers, 'renderer': 'ipm'}
    follow = {name for by_value in DEPENDENT_DEFAULTS['renderer'].values() for name in by_value}
    return config_from_values(MatcherConfig, {**checked, **{
        name: default_for(name, ipm) for name in follow}})


def missing_parameter_message(name: str, node_name: str = '') -> str:
    """The error for a required parameter without a value, naming the node when known."""
    if not node_name:
        return f'parameter {name} is required (set it in the params file)'
    short = node_name.rsplit('/', 1)[-1]
    return (f'parameter {name} is required and node {node_name} got no value for it: set it '
            f'in the params file, and check the file is keyed for this node: a file keyed '
            f"'{short}:' matches only /{short}, one keyed '/**:' any node name and namespace")


def apply_changes(settings: NodeSettings, changes: dict[str, Any]) -> NodeSettings:
    """Validate new values of running parameters; returns the settings with them applied.

    Raises :class:`ConfigError` naming the parameter for one that is not ``live`` (read-only
    after start-up), unknown, of a wrong type or out of range.
    """
    unknown = sorted(set(changes) - set(SPECS))
    if unknown:
        raise ConfigError(f'unknown parameters {unknown}')
    fixed = [name for name in changes if not SPECS[name].live]
    if fixed:
        raise ConfigError(f'parameter {fixed[0]} is read-only while the node runs (live '
                          f'parameters: {[p.name for p in PARAMS if p.live]})')
    return settings_from_values({**settings.values, **changes})


def _yaml_value(value: Any) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, str):
        return f"'{value}'"
    return str(value)


#: Header of the README's parameter table (scripts/update_generated_docs.py finds it by this).
TABLE_HEADER = '| parameter | default | range | live | description |'
#: The key of the shipped parameter files: every node name in every namespace.
PARAMS_FILE_KEY = '/**'


def _range_text(p: ParamSpec) -> str:
    if p.choices:
        return ', '.join(p.choices)
    if p.min_value is not None and p.max_value is not None:
        return f'{p.min_value:g}..{p.max_value:g}'
    if p.min_value is not None:
        return f'>= {p.min_value:g}'
    return '' if p.max_value is None else f'<= {p.max_value:g}'


def markdown_table() -> str:
    """The README's parameter table, generated from :data:`PARAMS`."""
    rows = [TABLE_HEADER, '|---|---|---|---|---|']
    rows += [f'| `{p.name}` | {default_text(p)} | {_range_text(p)} | '
             f'{"yes" if p.live else ""} | {p.description} |' for p in PARAMS]
    return '\n'.join(rows)


def default_text(p: ParamSpec, quote: str = '`') -> str:
    """The default of ``p`` in words: the value the node takes when nothing is set (the drivers
    at their defaults), then the values other driver values give (:data:`DEPENDENT_DEFAULTS`),
    e.g. ``'pkg.pt' (renderer: ipm, ipm-accum: '')``. ``quote``: around each value (the
    README's backticks; '' in ``localizer --help``)."""
    effective = default_for(p.name, {})
    text = f'{quote}{_yaml_value(effective)}{quote}'
    for driver, by_value in DEPENDENT_DEFAULTS.items():
        if not any(p.name in defaults for defaults in by_value.values()):
            continue
        others: dict[str, list[str]] = {}
        for choice in SPECS[driver].choices:
            value = default_for(p.name, {driver: choice})
            if value != effective:
                others.setdefault(_yaml_value(value), []).append(choice)
        for value_text, choices in others.items():
            text += f' ({quote}{driver}: {", ".join(choices)}{quote}: {quote}{value_text}{quote})'
    return text


def yaml_template(overrides: dict[str, Any] | None = None) -> str:
    """A commented ``localizer.yaml`` with every parameter (defaults unless overridden, those
    for the overrides' :data:`DRIVERS` first), keyed ``/**:`` so that it applies under any node
    name and namespace. Dotted names are written nested (``filter:`` then ``robust_k: 2.0``),
    as rcl reads them; the groups follow the plain parameters."""
    overrides = overrides or {}
    chosen = {name: overrides.get(name, SPECS[name].default) for name in DRIVERS}
    lines = [f'{PARAMS_FILE_KEY}:', '  ros__parameters:']
    groups: dict[str, list[ParamSpec]] = {}
    for p in PARAMS:
        group, _, _ = p.name.rpartition('.')
        groups.setdefault(group, []).append(p)
    for group, specs in groups.items():
        indent = '    '
        if group:
            lines.append(f'    {group}:')
            indent = '      '
        for p in specs:
            value = overrides.get(p.name, default_for(p.name, chosen))
            lines.append(f'{indent}# {p.description}')
            lines.append(f'{indent}{p.name.rpartition(".")[2]}: {_yaml_value(value)}')
    return '\n'.join(lines) + '\n'


if __name__ == '__main__':
    import sys
    print(markdown_table() if '--markdown' in sys.argv else yaml_template())
