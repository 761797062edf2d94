"""Choose the matcher's settings for a renderer on a validation world (never a held-out one).

Runs ``bevrender evaluate``'s core (:func:`~bevrender_ros.evaluation.runner.evaluate_sequence`,
200 m search) once per combination of the matched channel weights, the map's low-pass, the
temporal fusion of NCC surfaces and the floor of the fixes' standard deviation, and reports per
combination the share of frames whose NCC peak is within 10 m (the paper's match rate), the
share with an accepted fix within 10 m, the median peak error and the filtered pose's mean
error. Without ``--filter`` every search is centred on the VIO prior (the paper) and the best
row is the one with the most matches; with it the node's filter runs (searches around the
filtered pose, the node's closed loop) and the best row has the smallest filtered error.

    python bench/tune_matching.py --world .cache/worlds/offroad-107 --method bevrender \\
        --model models/bevrender_offroad.pt --weights luma 1,0,0 --blur 0 2 3 --fusion 1 10 20
    python bench/tune_matching.py --world .cache/worlds/offroad-107 --method bevrender \\
        --model models/bevrender_offroad.pt --weights 1,0,0 --fusion 20 --min-sigma 0.5 1 2 \\
        --filter

JSON (command, git revision, CPU, date) goes to
``bench/results/tune-matching-<method>-<world>[-filtered]-<date>.json`` unless ``--json`` is
given.
"""

from __future__ import annotations

import argparse
import datetime
import itertools
import json
from pathlib import Path
import time

from bevrender_ros.evaluation.runner import EvalSequence, evaluate_sequence
from bevrender_ros.filtering import FilterConfig
from bevrender_ros.images import LUMA_WEIGHTS
from bevrender_ros.map_loading import load_map
from bevrender_ros.matcher_config import MatcherConfig
from bevrender_ros.provenance import provenance
from bevrender_ros.runtime import configure_process


def _weights(text: str) -> tuple[float, float, float]:
    if text == 'luma':
        return LUMA_WEIGHTS
    r, g, b = (float(v) for v in text.split(','))
    return (r, g, b)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--world', type=Path, required=True, help='validation world folder')
    p.add_argument('--method', required=True, help='bevrender, ipm or ipm-accum')
    p.add_argument('--model', type=Path, help='exported model (method bevrender)')
    p.add_argument('--weights', nargs='+', default=['luma'], help="'luma' or R,G,B per entry")
    p.add_argument('--blur', nargs='+', type=float, default=[0.0], help='map_blur_m values')
    p.add_argument('--fusion', nargs='+', type=float, default=[1.0], help='fusion_frames values')
    p.add_argument('--min-sigma', nargs='+', type=float, default=[MatcherConfig.min_sigma_m],
                   help="min_sigma_m values: floor of the fixes' standard deviation (m)")
    p.add_argument('--filter', action='store_true',
                   help="run the node's filter (closed loop) and rank by the filtered error")
    p.add_argument('--min-sharpness', type=float, default=MatcherConfig.min_sharpness)
    p.add_argument('--search-m', type=float, default=200.0)
    p.add_argument('--json', type=Path)
    args = p.parse_args()
    configure_process()
    seq = EvalSequence.from_world(args.world)
    geo_map = load_map(seq.map_path)
    rows = []
    grid = list(itertools.product(args.weights, args.blur, args.fusion, args.min_sigma))
    for k, (weights, blur, fusion, sigma) in enumerate(grid, 1):
        cfg = MatcherConfig(search_m=args.search_m, min_sharpness=args.min_sharpness,
                            gray_weights=_weights(weights), map_blur_m=blur,
                            fusion_frames=fusion, min_sigma_m=sigma)
        t0 = time.perf_counter()
        run = evaluate_sequence(seq, [args.method], matcher_config=cfg,
                                filter_config=FilterConfig() if args.filter else None,
                                model_path=args.model, progress=False,
                                geo_map=geo_map)[args.method]
        s = run.summary()
        row = {'weights': weights, 'map_blur_m': blur, 'fusion_frames': fusion,
               'min_sigma_m': sigma, 'peak_match': s['peak']['match_rate'],
               'fix_match': s['fix']['match_rate'], 'fixes': s['fixes'],
               'peak_median_m': s['peak']['median_m'], 'filtered_mean_m': s['filtered']['mean_m'],
               'seconds': time.perf_counter() - t0}
        rows.append(row)
        print(f'[{k}/{len(grid)}] weights {weights:>11} blur {blur:4.1f} m fusion {fusion:5.1f} '
              f'min sigma {sigma:4.1f} m: peak within 10 m {100 * row["peak_match"]:5.1f} %, fix '
              f'within 10 m {100 * row["fix_match"]:5.1f} % ({row["fixes"]} fixes), peak median '
              f'{row["peak_median_m"]:.1f} m, filtered {row["filtered_mean_m"]:.2f} m',
              flush=True)
    if args.filter:
        best = min(rows, key=lambda r: r['filtered_mean_m'])
    else:
        best = max(rows, key=lambda r: (r['peak_match'], r['fix_match']))
    print(f'best: {best}')
    out = args.json or Path('bench/results') / (
        f'tune-matching-{args.method}-{seq.name}{"-filtered" if args.filter else ""}-'
        f'{datetime.date.today().isoformat()}.json')
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({'provenance': provenance(), 'world': str(args.world),
                               'method': args.method, 'search_m': args.search_m,
                               'min_sharpness': args.min_sharpness, 'filter': args.filter,
                               'rows': rows, 'best': best}, indent=2))
    print(f'wrote {out}')


if __name__ == '__main__':
    main()
