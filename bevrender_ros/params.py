"""The localizer node's parameters: one table with types, defaults and descriptions, ROS-free.

The node declares exactly these (with descriptors: type, range, choices, read-only unless
``live``), ``config/localizer.yaml`` sets them, and the README table is checked against them by a
test. :func:`settings_from_values` validates a full set of values and raises
:class:`ConfigError` naming the parameter, expected vs got; :func:`apply_changes` validates a
change made while the node runs (``ros2 param set``, rqt), which only ``live`` parameters allow.

Parameter files are keyed ``/**:`` (every node name and namespace), so the shipped files work
under ``namespace:=`` and ``-r __ns:=`` too.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Any

from bevrender_ros.errors import ConfigError
from bevrender_ros.filtering import FilterConfig
from bevrender_ros.localizer import DEFAULT_INITIAL_SIGMAS
from bevrender_ros.registration import MatcherConfig
from bevrender_ros.renderers import WINDOW_FRAMES, WINDOW_SECONDS

_MATCHER = MatcherConfig()


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name, default (its type is the parameter's type), description.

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
    ParamSpec('renderer', 'ipm', "BEV renderer: 'bevrender' (the network: the shipped model "
              'and the matching chosen for it unless model_path, gray_weights, map_blur_m or '
              "fusion_frames say otherwise), 'ipm' (ground-plane projection) or 'ipm-accum' "
              '(IPM fused over recent frames).',
              choices=('bevrender', 'ipm', 'ipm-accum')),
    ParamSpec('model_path', '', 'Exported TorchScript model (bevrender export); its BEV '
              'geometry and camera calibration must match cameras_file. ' + PATH_FORMS),
    ParamSpec('window_frames', WINDOW_FRAMES, 'Frames in the rolling window (bevrender, '
              'ipm-accum).',
              min_value=1, max_value=50),
    ParamSpec('window_seconds', WINDOW_SECONDS, 'Longest time span of the rolling window (s).',
              min_value=0.1),
    # --- registration --------------------------------------------------------------------------
    # Defaults come from MatcherConfig, so the node and `bevrender evaluate` agree.
    ParamSpec('search_m', _MATCHER.search_m, 'Side of the square search region around the '
              'prior (m).', min_value=10.0, max_value=2000.0, live=True),
    ParamSpec('ncc_method', _MATCHER.method, "NCC variant: 'ccoeff_normed' (zero-mean, "
              "default) or 'ccorr_normed' (the paper's).",
              choices=('ccoeff_normed', 'ccorr_normed')),
    ParamSpec('yaw_search_deg', _MATCHER.yaw_search_deg, 'Half-range of a heading search '
              'around the prior (deg); 0 disables it.', min_value=0.0, max_value=45.0),
    ParamSpec('min_score', -1.0, 'Reject matches whose peak NCC is below this; a negative '
              "value selects the method's default (0.3 for ccoeff_normed, 0.95 for "
              'ccorr_normed).', min_value=-1.0, max_value=1.0, live=True),
    ParamSpec('min_sharpness', _MATCHER.min_sharpness, 'Reject matches whose '
              'peak-to-sidelobe ratio is below this.', min_value=0.0, live=True),
    ParamSpec('max_jump_m', 1e9 if math.isinf(_MATCHER.max_jump_m) else _MATCHER.max_jump_m,
              "Reject fixes farther than this from the prior (m); the filter's Mahalanobis "
              'gate usually decides first.', min_value=0.0, live=True),
    ParamSpec('gray_weights', list(_MATCHER.gray_weights), 'Weights of red, green, blue in '
              'the single-channel image that is matched (map and BEV alike); default luma. '
              'The shipped network matches best on red (config/localizer_bevrender.yaml).'),
    ParamSpec('map_blur_m', _MATCHER.map_blur_m, 'Gaussian low-pass of the map before '
              "matching, sigma (m): brings the map to a smooth render's level of detail; 0 = "
              'none.', min_value=0.0, max_value=50.0),
    ParamSpec('fusion_frames', _MATCHER.fusion_frames, 'Average the NCC surfaces over this '
              'effective number of frames, each carried by the VIO motion, before the peak is '
              'found and gated; 1 = every frame alone (the paper).', min_value=1.0,
              max_value=1000.0, live=True),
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
    ParamSpec('diagnostics_period_s', 1.0, 'Period of the /diagnostics status (s).',
              min_value=0.1),
    # --- map reading (appended) ----------------------------------------------------------------
    ParamSpec('map_cache_tiles', 64, 'GeoTIFF, VRT and tile-folder maps are read window by '
              'window (map_max_pixels then limits PNG/JPG maps only): decoded 256 px tiles '
              'kept per layer (RGB and the gray copy; 64 = 16 MB; a rotated 200 m search '
              'region needs up to 36).', min_value=4, max_value=100_000),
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
)

SPECS = {spec.name: spec for spec in PARAMS}

#: Matcher settings chosen for the shipped network on the validation world (offroad seed 107;
#: ``bench/tune_matching.py``, ``models/bevrender_offroad.md``): its renders carry the terrain
#: in red and are smooth. ``config/localizer_bevrender.yaml`` is generated with them.
NETWORK_MATCHING: dict[str, Any] = {'gray_weights': [1.0, 0.0, 0.0], 'map_blur_m': 0.0,
                                    'fusion_frames': 20.0}
#: The network the package ships (resolved by :func:`bevrender_ros.paths.resolve_resource`).
SHIPPED_MODEL = 'package://bevrender_ros/models/bevrender_offroad.pt'
#: Defaults that depend on the renderer: a parameter left unset takes its renderer's value
#: here, else the :data:`PARAMS` default. ``renderer: bevrender`` alone thus runs the shipped
#: network with the matching chosen for it, not the network with IPM's matching.
RENDERER_DEFAULTS: dict[str, dict[str, Any]] = {
    'bevrender': {'model_path': SHIPPED_MODEL, **NETWORK_MATCHING}}


def default_for(name: str, renderer: str) -> Any:
    """The default of parameter ``name`` when the renderer is ``renderer``."""
    return RENDERER_DEFAULTS.get(renderer, {}).get(name, SPECS[name].default)


@dataclass(frozen=True)
class NodeSettings:
    """Validated node settings, grouped for the core."""

    values: dict[str, Any]
    matcher: MatcherConfig
    filter: FilterConfig | None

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
    :data:`RENDERER_DEFAULTS` for the renderer first) into :class:`NodeSettings`.

    ``node_name``: the node's fully qualified name (``/ugv/localizer``), named in the error
    about a missing required parameter (usually a params file keyed for another node).
    """
    unknown = sorted(set(values) - set(SPECS))
    if unknown:
        raise ConfigError(f'unknown parameters {unknown}')
    renderer = _check_type(SPECS['renderer'], values.get('renderer', SPECS['renderer'].default))
    checked = {spec.name: _check_type(spec, values.get(spec.name,
                                                       default_for(spec.name, renderer)))
               for spec in PARAMS}
    for name in ('map_path', 'cameras_file'):
        if not checked[name]:
            raise ConfigError(missing_parameter_message(name, node_name))
    if checked['renderer'] == 'bevrender' and not checked['model_path']:
        raise ConfigError("parameter model_path is required when renderer is 'bevrender'")
    if min(checked['initial_pose_sigma']) <= 0:
        raise ConfigError('parameter initial_pose_sigma: standard deviations must be > 0, got '
                          f'{checked["initial_pose_sigma"]}')
    try:
        matcher = MatcherConfig(search_m=checked['search_m'], method=checked['ncc_method'],
                                yaw_search_deg=checked['yaw_search_deg'],
                                min_score=None if checked['min_score'] < 0
                                else checked['min_score'],
                                min_sharpness=checked['min_sharpness'],
                                gray_weights=tuple(checked['gray_weights']),
                                map_blur_m=checked['map_blur_m'],
                                fusion_frames=checked['fusion_frames'],
                                max_jump_m=math.inf if checked['max_jump_m'] >= 1e9
                                else checked['max_jump_m'])
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    return NodeSettings(checked, matcher, FilterConfig() if checked['use_filter'] else None)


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
    rows += [f'| `{p.name}` | {_default_text(p)} | {_range_text(p)} | '
             f'{"yes" if p.live else ""} | {p.description} |' for p in PARAMS]
    return '\n'.join(rows)


def _default_text(p: ParamSpec) -> str:
    """The default column: the value, and the renderers' own where they differ."""
    text = f'`{_yaml_value(p.default)}`'
    for renderer, values in RENDERER_DEFAULTS.items():
        if p.name in values:
            text += f' (`{renderer}`: `{_yaml_value(values[p.name])}`)'
    return text


def yaml_template(overrides: dict[str, Any] | None = None) -> str:
    """A commented ``localizer.yaml`` with every parameter (defaults unless overridden, those
    of the overrides' renderer first), keyed ``/**:`` so that it applies under any node name
    and namespace."""
    overrides = overrides or {}
    renderer = str(overrides.get('renderer', SPECS['renderer'].default))
    lines = [f'{PARAMS_FILE_KEY}:', '  ros__parameters:']
    for p in PARAMS:
        lines.append(f'    # {p.description}')
        lines.append(f'    {p.name}: '
                     f'{_yaml_value(overrides.get(p.name, default_for(p.name, renderer)))}')
    return '\n'.join(lines) + '\n'


if __name__ == '__main__':
    import sys
    print(markdown_table() if '--markdown' in sys.argv else yaml_template())
