"""``bevrender evaluate``: the paper's metrics for each method on recorded sequences."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import sys

from bevrender_ros.evaluation.runner import EvalSequence, evaluate_sequence, METHODS, MethodRun
from bevrender_ros.errors import BevrenderError
from bevrender_ros.filtering import FilterConfig
from bevrender_ros.maps import load_map
from bevrender_ros.params import NETWORK_MATCHING
from bevrender_ros.paths import resource_arg
from bevrender_ros.provenance import provenance
from bevrender_ros.registration import MatcherConfig


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``evaluate`` subcommand."""
    p = sub.add_parser(
        'evaluate', help='localize recordings offline and report APE and match rate',
        description='Replay recordings through the localizer core (no ROS graph) and report, '
                    'per method and sequence: frames, fixes published, mean/std of the absolute '
                    'position error of the gated fixes and of the filtered estimate, match rate '
                    '(share of camera frames with error < 10 m; gated frames count as misses) '
                    'and milliseconds per frame. Give --world DIR (a `bevrender simulate` '
                    'output; repeatable) or --bag/--map/--cameras for one recording.')
    p.add_argument('--world', type=Path, action='append', default=[],
                   help='simulated world folder with bag/, map.tif, cameras.yaml (repeatable)')
    p.add_argument('--bag', type=Path, help='rosbag2 recording (with --map and --cameras)')
    p.add_argument('--map', type=resource_arg, help='aerial map: GeoTIFF or PNG/JPG + YAML')
    p.add_argument('--cameras', type=resource_arg, help='camera calibration YAML')
    p.add_argument('--model', type=resource_arg,
                   help='exported TorchScript model (method bevrender)')
    p.add_argument('--method', default='ipm,ipm-accum,vio',
                   help=f'comma-separated methods from {",".join(METHODS)} (default: %(default)s)')
    p.add_argument('--search-m', type=float, default=200.0,
                   help='side of the square search region around the prior, m (default 200)')
    p.add_argument('--ncc', choices=('ccoeff_normed', 'ccorr_normed'), default='ccoeff_normed',
                   help="NCC variant: zero-mean TM_CCOEFF_NORMED (default) or the paper's "
                        'TM_CCORR_NORMED')
    p.add_argument('--min-sharpness', type=float, default=MatcherConfig.min_sharpness,
                   help='gate: reject matches whose peak-to-sidelobe ratio is below this (the '
                        "node's min_sharpness; default %(default)s, tuned on IPM BEVs)")
    p.add_argument('--gray-weights', type=_weights, default=MatcherConfig.gray_weights,
                   metavar='R,G,B',
                   help='weights of the red, green and blue channels in the matched image (the '
                        "node's gray_weights; default: luma 0.299,0.587,0.114)")
    p.add_argument('--map-blur-m', type=float, default=MatcherConfig.map_blur_m,
                   help='Gaussian low-pass of the map before matching, sigma in m (the node\'s '
                        'map_blur_m; default %(default)s = none)')
    p.add_argument('--fusion-frames', type=float, default=MatcherConfig.fusion_frames,
                   help='average the NCC surfaces over this effective number of frames, '
                        'carried by the VIO motion (the node\'s fusion_frames; default '
                        '%(default)s = every frame alone, as in the paper)')
    p.add_argument('--network-matching', action='store_true',
                   help='use the matcher settings chosen for the shipped network ('
                        + ', '.join(f'{k} {v}' for k, v in NETWORK_MATCHING.items())
                        + '; config/localizer_bevrender.yaml) instead of the three flags above')
    p.add_argument('--no-filter', action='store_true',
                   help='centre every search on VIO alone, as the paper does (no temporal '
                        'filter)')
    p.add_argument('--frames', type=int, help='evaluate only the first N frames per sequence')
    p.add_argument('--json', type=Path, help='write the results as JSON to this file')
    p.add_argument('--plots', type=Path, help='write PNG plots into this folder')
    p.add_argument('--quiet', action='store_true', help='no progress bar')
    p.set_defaults(func=run)


def _sequences(args: argparse.Namespace) -> list[EvalSequence]:
    seqs = [EvalSequence.from_world(w) for w in args.world]
    if args.bag:
        if not (args.map and args.cameras):
            raise SystemExit('bevrender evaluate: --bag needs --map and --cameras')
        seqs.append(EvalSequence(args.bag.name, args.bag, args.map, args.cameras))
    if not seqs:
        raise SystemExit('bevrender evaluate: give --world DIR or --bag/--map/--cameras')
    return seqs


def format_table(results: dict[str, dict[str, MethodRun]]) -> str:
    """The evaluation table as fixed-width text (also used in the README)."""
    head = (f'{"sequence":<14} {"method":<10} {"frames":>6} {"fixes":>6} '
            f'{"fix APE m":>15} {"match %":>8} {"filtered APE m":>15} {"match %":>8} '
            f'{"ms/frame":>9}')
    lines = [head, '-' * len(head)]
    for seq, runs in results.items():
        for method, run in runs.items():
            s = run.summary()
            fix, filt = s['fix'], s['filtered']

            def ape(d: dict) -> str:
                return '-' if d['mean_m'] is None else f'{d["mean_m"]:.2f} ± {d["std_m"]:.2f}'
            lines.append(f'{seq:<14} {method:<10} {s["frames"]:>6} {s["fixes"]:>6} '
                         f'{ape(fix):>15} {100 * fix["match_rate"]:>8.1f} '
                         f'{ape(filt):>15} {100 * filt["match_rate"]:>8.1f} '
                         f'{s["ms_per_frame_median"]:>9.1f}')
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


def run(args: argparse.Namespace) -> int:
    """Execute ``bevrender evaluate``."""
    methods = [m.strip() for m in args.method.split(',') if m.strip()]
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        print(f'bevrender evaluate: unknown method(s) {unknown}; choose from {METHODS}',
              file=sys.stderr)
        return 2
    results: dict[str, dict[str, MethodRun]] = {}
    try:
        matching = {'fusion_frames': args.fusion_frames, 'gray_weights': args.gray_weights,
                    'map_blur_m': args.map_blur_m}
        if args.network_matching:
            matching.update(NETWORK_MATCHING)
        matcher = MatcherConfig(search_m=args.search_m, method=args.ncc,
                                min_sharpness=args.min_sharpness, **matching)
        filter_config = None if args.no_filter else FilterConfig()
        for seq in _sequences(args):
            geo_map = load_map(seq.map_path)
            runs = evaluate_sequence(seq, methods, matcher_config=matcher,
                                     filter_config=filter_config, model_path=args.model,
                                     max_frames=args.frames, progress=not args.quiet,
                                     example_every=40 if args.plots else 0, geo_map=geo_map)
            results[seq.name] = runs
            if args.plots:
                _write_plots(args.plots, seq.name, runs, geo_map)
    except (BevrenderError, ValueError) as exc:  # ValueError: MatcherConfig, world.yaml checks
        print(f'bevrender evaluate: {exc}', file=sys.stderr)
        return 2
    print(format_table(results))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({
            'provenance': provenance(), 'search_m': args.search_m, 'ncc': args.ncc,
            'matcher': {'min_sharpness': matcher.min_sharpness,
                        'gray_weights': list(matcher.gray_weights),
                        'map_blur_m': matcher.map_blur_m, 'fusion_frames': matcher.fusion_frames},
            'filter': not args.no_filter,
            'sequences': {seq: {m: r.summary() for m, r in runs.items()}
                          for seq, runs in results.items()}}, indent=2))
        print(f'wrote {args.json}')
    return 0


def _write_plots(folder: Path, name: str, runs: dict[str, MethodRun], geo_map) -> None:
    from bevrender_ros.evaluation import plots
    folder.mkdir(parents=True, exist_ok=True)
    plots.plot_trajectories(folder / f'{name}_trajectories.png', runs, geo_map, name)
    plots.plot_errors(folder / f'{name}_errors.png', runs, name)
    for method, run in runs.items():
        if method != 'vio':
            plots.plot_panels(folder / f'{name}_{method}_panels.png', run, geo_map)
    print(f'wrote plots to {folder}')
