"""``bevrender evaluate``: the paper's metrics for each method on recorded sequences."""

from __future__ import annotations

import argparse
from dataclasses import fields, replace
import json
import math
from pathlib import Path
import sys
from typing import Any

import yaml

from bevrender_ros.errors import BevrenderError
from bevrender_ros.evaluation.runner import (EvalSequence, evaluate_sequence, FILE_PARAMETERS,
                                             METHODS, MethodRun, node_settings_for)
from bevrender_ros.map_loading import load_map
from bevrender_ros.params import NETWORK_MATCHING, SPECS
from bevrender_ros.paths import resource_arg
from bevrender_ros.provenance import provenance


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``evaluate`` subcommand."""
    p = sub.add_parser(
        'evaluate', help='localize recordings offline and report APE and match rate',
        description='Replay recordings through the localizer core (no ROS graph) and report, '
                    'per method and sequence: frames, fixes published, mean/std of the absolute '
                    'position error of the gated fixes and of the filtered estimate, match rate '
                    '(share of camera frames with error < 10 m; gated frames count as misses) '
                    'and milliseconds per frame; max error, share of time under 2/5/10 m and the '
                    'NEES (x/y against ground truth) of fixes and filtered pose. Give --world '
                    'DIR (a `bevrender simulate` output; repeatable) or --bag/--map/--cameras '
                    'for one recording. With --params FILE the localizer is built from the '
                    "node's parameter file exactly as the node builds it (renderer, model, "
                    'matching, gates, filter, initial sigma; map and calibration from the '
                    'sequence); flags given explicitly override the file.')
    p.add_argument('--world', type=Path, action='append', default=[],
                   help='simulated world folder with bag/, map.tif, cameras.yaml (repeatable)')
    p.add_argument('--bag', type=Path, help='rosbag2 recording (with --map and --cameras)')
    p.add_argument('--map', type=resource_arg, help='aerial map: GeoTIFF or PNG/JPG + YAML')
    p.add_argument('--cameras', type=resource_arg, help='camera calibration YAML')
    p.add_argument('--dem', type=resource_arg,
                   help="terrain DEM for --bag (single-band GeoTIFF in the map's CRS, the "
                        "node's dem_path); a --world uses its own dem.tif")
    p.add_argument('--no-dem', action='store_true',
                   help="project onto the plane of base_link: ignore the worlds' dem.tif and "
                        '--dem (the IPM before terrain support)')
    p.add_argument('--params', type=Path, metavar='FILE',
                   help="the node's ROS 2 parameter file (e.g. config/localizer.yaml): evaluate "
                        'what the node runs with it; the methods default to its renderer and vio')
    p.add_argument('--model', type=resource_arg,
                   help='exported TorchScript model (method bevrender)')
    p.add_argument('--method', default=None,
                   help=f'comma-separated methods from {",".join(METHODS)} (default: '
                        f'{DEFAULT_METHODS}; with --params: its renderer,vio)')
    add_parameter_flags(p)
    p.add_argument('--param', action='append', default=[], metavar='NAME=VALUE',
                   type=param_assignment,
                   help='set any node parameter (repeatable; YAML value, as ros2 run -p: '
                        '--param filter.robust_k=3.0 --param supervisor.confirm_fixes=3); '
                        'see the README parameter table')
    p.add_argument('--network-matching', action='store_true',
                   help='use the matcher settings chosen for the shipped network ('
                        + ', '.join(f'{k} {v}' for k, v in NETWORK_MATCHING.items())
                        + '; what config/localizer.yaml sets); explicit flags still override them')
    p.add_argument('--no-filter', action='store_true',
                   help='centre every search on VIO alone, as the paper does (no temporal '
                        'filter)')
    p.add_argument('--frames', type=int, help='evaluate only the first N frames per sequence')
    p.add_argument('--json', type=Path, help='write the results as JSON to this file')
    p.add_argument('--plots', type=Path, help='write PNG plots into this folder')
    p.add_argument('--quiet', action='store_true', help='no progress bar')
    p.set_defaults(func=run)


#: Node parameters that ``evaluate`` also takes as flags (``--search-m`` sets ``search_m``):
#: each flag's type, choices, help and default come from the node's parameter table.
PARAMETER_FLAGS = ('search_m', 'ncc_method', 'yaw_search_deg', 'min_score', 'min_sharpness',
                   'max_jump_m', 'gray_weights', 'map_blur_m', 'fusion_frames')
#: Older spellings kept working.
FLAG_ALIASES = {'ncc_method': ('--ncc',)}


def add_parameter_flags(parser: argparse.ArgumentParser) -> None:
    """One flag per name of :data:`PARAMETER_FLAGS`, generated from its
    :class:`~bevrender_ros.params.ParamSpec` (None when not given: the params file's or the
    node's default value applies)."""
    for name in PARAMETER_FLAGS:
        spec = SPECS[name]
        kwargs: dict[str, Any] = {
            'dest': name, 'default': None,
            'help': f'{spec.description} (node parameter {name}; default {spec.default!r})'}
        if isinstance(spec.default, list):
            kwargs.update(type=_weights, metavar='R,G,B')
        elif spec.choices:
            kwargs.update(choices=spec.choices)
        else:
            kwargs.update(type=type(spec.default))
        parser.add_argument('--' + name.replace('_', '-'), *FLAG_ALIASES.get(name, ()), **kwargs)


def param_assignment(text: str) -> tuple[str, Any]:
    """``'NAME=VALUE'`` -> (name, YAML-parsed value) of a node parameter (argparse type)."""
    name, sep, value = text.partition('=')
    if not sep or name.strip() not in SPECS:
        raise argparse.ArgumentTypeError(
            f'expected NAME=VALUE with NAME a node parameter, got {text!r}')
    try:
        parsed = yaml.safe_load(value)
    except yaml.YAMLError:
        raise argparse.ArgumentTypeError(f'{name}: cannot read the value {value!r}') from None
    return name.strip(), parsed


def _sequences(args: argparse.Namespace) -> list[EvalSequence]:
    seqs = [EvalSequence.from_world(w) for w in args.world]
    if args.bag:
        if not (args.map and args.cameras):
            raise SystemExit('bevrender evaluate: --bag needs --map and --cameras')
        seqs.append(EvalSequence(args.bag.name, args.bag, args.map, args.cameras, args.dem))
    if not seqs:
        raise SystemExit('bevrender evaluate: give --world DIR or --bag/--map/--cameras')
    if args.no_dem:
        seqs = [replace(seq, dem_path=None) for seq in seqs]
    return seqs


def _m(value: float | None) -> str:
    return '-' if value is None else f'{value:.2f}'


def _pct(value: float | None) -> str:
    return '-' if value is None else f'{100 * value:.0f}'


def _nees(d: dict) -> str:
    if d.get('nees_mean') is None:
        return '-'
    return f'{d["nees_mean"]:.1f} ({100 * d["nees_inside_95"]:.0f}%)'


def format_table(results: dict[str, dict[str, MethodRun]]) -> str:
    """The evaluation table as fixed-width text (also used in the README).

    Per method and sequence: fixes; fix APE mean/median/max and match rate; filtered APE
    mean/median/max and share of time under 2/5/10 m; NEES mean (share inside the 95 % bound)
    of fixes and of the filtered pose; milliseconds per frame.
    """
    head = (f'{"sequence":<16} {"method":<10} {"frames":>6} {"fixes":>6} '
            f'{"fix APE m mean/med/max":>22} {"match%":>6} '
            f'{"filtered APE m mean/med/max":>27} {"<2/<5/<10 m %":>13} '
            f'{"fix NEES":>10} {"filt NEES":>11} {"ms/frame":>8}')
    lines = [head, '-' * len(head)]
    for seq, runs in results.items():
        for method, run in runs.items():
            s = run.summary()
            fix, filt = s['fix'], s['filtered']

            def ape(d: dict) -> str:
                return f'{_m(d["mean_m"])}/{_m(d["median_m"])}/{_m(d["max_m"])}'
            under = '/'.join(_pct(filt[f'under_{t}m']) for t in (2, 5, 10))
            lines.append(f'{seq:<16} {method:<10} {s["frames"]:>6} {s["fixes"]:>6} '
                         f'{ape(fix):>22} {100 * fix["match_rate"]:>6.1f} '
                         f'{ape(filt):>27} {under:>13} {_nees(fix):>10} {_nees(filt):>11} '
                         f'{s["ms_per_frame_median"]:>8.1f}')
    return '\n'.join(lines)


def _weights(text: str) -> tuple[float, float, float]:
    """``'R,G,B'`` -> three floats (argparse type)."""
    try:
        values = tuple(float(v) for v in text.split(','))
    except ValueError:
        values = ()
    if len(values) != 3:
        raise argparse.ArgumentTypeError(f'expected three comma-separated numbers R,G,B, '
                                         f'got {text!r}')
    return values  # type: ignore[return-value]


#: Methods evaluated without --method or --params.
DEFAULT_METHODS = 'ipm,ipm-accum,vio'


def _flag_overrides(args: argparse.Namespace) -> dict[str, object]:
    """Node parameter values of the flags given on the command line."""
    values: dict[str, object] = {}
    if args.network_matching:
        values.update(NETWORK_MATCHING)
    values.update(dict(args.param))
    for name in PARAMETER_FLAGS:
        value = getattr(args, name)
        if value is not None:
            values[name] = list(value) if isinstance(value, tuple) else value
    if args.no_filter:
        values['use_filter'] = False
    if args.model is not None:
        values['model_path'] = str(args.model)
    return values


def node_values_for(args: argparse.Namespace) -> dict[str, object]:
    """The node parameter values of the command line (see :func:`evaluation_values`)."""
    return evaluation_values(args.params, _flag_overrides(args))


def evaluation_values(params: Path | None = None,
                      overrides: dict[str, object] | None = None) -> dict[str, object]:
    """The node parameter values evaluate runs with: the params file ``params``, then
    ``overrides``; what neither sets takes the node's default for each method's renderer
    (:func:`~bevrender_ros.params.default_for`). Parameters of the file that the node does not
    declare are left out with a warning, as the node ignores them (``use_sim_time`` is rclpy's
    own, silently); the map and calibration come from each sequence."""
    values: dict[str, object] = {}  # unset: the node's default for each method's renderer
    if params is not None:
        from bevrender_ros.evaluation.params_file import node_values
        from_file = node_values(params)
        unknown = sorted(k for k in from_file if k not in SPECS and k != 'use_sim_time')
        if unknown:
            print(f'bevrender evaluate: {params}: the node ignores unknown parameters '
                  f'{unknown}', file=sys.stderr)
        values.update({k: v for k, v in from_file.items() if k in SPECS})
    values.update(overrides or {})
    return values


def run(args: argparse.Namespace) -> int:
    """Execute ``bevrender evaluate``."""
    results: dict[str, dict[str, MethodRun]] = {}
    started = provenance()  # the code that runs: the tree may change while it does
    try:
        node_values = node_values_for(args)
        if args.method is not None:
            method_text = args.method
        elif args.params is not None:
            method_text = f'{node_values.get("renderer", SPECS["renderer"].default)},vio'
        else:
            method_text = DEFAULT_METHODS
        methods = list(dict.fromkeys(m.strip() for m in method_text.split(',') if m.strip()))
        unknown = [m for m in methods if m not in METHODS]
        if unknown:
            print(f'bevrender evaluate: unknown method(s) {unknown}; choose from {METHODS}',
                  file=sys.stderr)
            return 2
        settings = None
        sequences = _sequences(args)
        for seq in sequences:
            # What the node runs: the same validator, the same construction (the settings of
            # the first renderer go into the JSON; every method is built the same way).
            renderer = next((m for m in methods if m != 'vio'),
                            str(node_values.get('renderer', SPECS['renderer'].default)))
            settings = node_settings_for(seq, node_values, renderer)
            geo_map = load_map(seq.map_path)
            runs = evaluate_sequence(seq, methods, max_frames=args.frames,
                                     progress=not args.quiet,
                                     example_every=40 if args.plots else 0, geo_map=geo_map,
                                     node_values=node_values)
            results[seq.name] = runs
            if args.plots:
                _write_plots(args.plots, seq.name, runs, geo_map)
    except (BevrenderError, ValueError) as exc:  # ValueError: MatcherConfig, world.yaml checks
        print(f'bevrender evaluate: {exc}', file=sys.stderr)
        return 2
    print(format_table(results))
    if args.json and settings is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        record = {
            'provenance': started, 'search_m': settings.matcher.search_m,
            'ncc': settings.matcher.method, 'matcher': _config_record(settings.matcher),
            'filter': None if settings.filter is None else _config_record(settings.filter),
            'supervisor': _config_record(settings.supervisor),
            'params_file': None if args.params is None else str(args.params),
            'node_parameters': {k: v for k, v in settings.values.items()
                                if k not in FILE_PARAMETERS},
            'dem': {seq.name: None if seq.dem_path is None else str(seq.dem_path)
                    for seq in sequences},
            'sequences': {seq: {m: r.summary() for m, r in runs.items()}
                          for seq, runs in results.items()}}
        args.json.write_text(json.dumps(record, indent=2))
        print(f'wrote {args.json}')
    return 0


def _config_record(config: Any) -> dict[str, Any]:
    """A config dataclass as JSON values (tuples as lists; ``inf`` as null)."""
    def plain(value: Any) -> Any:
        if isinstance(value, tuple):
            return list(value)
        return None if isinstance(value, float) and not math.isfinite(value) else value
    return {f.name: plain(getattr(config, f.name)) for f in fields(config)}


def _write_plots(folder: Path, name: str, runs: dict[str, MethodRun], geo_map) -> None:
    from bevrender_ros.evaluation import plots
    folder.mkdir(parents=True, exist_ok=True)
    plots.plot_trajectories(folder / f'{name}_trajectories.png', runs, geo_map, name)
    plots.plot_errors(folder / f'{name}_errors.png', runs, name)
    for method, run in runs.items():
        if method != 'vio':
            plots.plot_panels(folder / f'{name}_{method}_panels.png', run, geo_map)
    print(f'wrote plots to {folder}')
