"""Per-frame cost of the node's localization path, by stage, on this machine.

What is timed (wall clock, ms): :meth:`bevrender_ros.localizer.Localizer.process` on recorded
frames of a world, exactly as the node's worker thread calls it (decode the raw
``sensor_msgs/Image`` messages, render the BEV, NCC search around the prior, gate + correction
filter), with the node's default parameters (:func:`bevrender_ros.params.settings_from_values`)
apart from the renderer, the search size and the cameras of each case. Publishing is not part
of the core; ``bench/bench_node.py`` measures the running node, publish included.

Cases, all timed round-robin (each round gives every case the same next frame, one call each,
in a new seeded random order every round), so that noise from other processes on shared cores
hits them alike and ratios between cases hold on a loaded machine:

* ``ipm`` with 3 cameras at 100 / 200 / 400 m search, and 1 / 2 cameras at 200 m;
* ``bevrender`` (the exported model, ``--model`` or ``models/bevrender_offroad.pt``) the same;
  with 1 / 2 cameras an untrained network of the model's configuration stands in (an exported
  model takes exactly its rig's views; the cost does not depend on the weights);
* ``naive-window``: the paper's formulation, which recomputes the whole 6-frame window (6
  network steps from an empty state) every frame, against the node's incremental path (one
  recurrent step per frame); the naive renderer keeps the already preprocessed input tensors
  of the window, so only the network is repeated and its ratio is a lower bound (by
  construction at most 6x for the network, less end to end, where decode and NCC are shared:
  the issue's 20x is out of reach of this comparison; it compares with the reference code's
  2.3 s per window, not with a re-run of this network);
* ``bevrender 3cam 200m fused``: the network with its matcher settings
  (:data:`~bevrender_ros.params.NETWORK_MATCHING`: red channel, NCC surfaces fused over 20
  frames); ``bevrender 3cam 200m checked``: the network's node defaults, its fused fixes also
  cross-checked by an IPM render of the frame (``NETWORK_CROSS_CHECK``), what
  ``config/localizer.yaml`` runs; ``bevrender 3cam 200m unconfirmed``: the same started 80 m
  ahead of the truth, so that no fix confirms the estimate and the IPM view searches on its own
  (``find``: its render and a 200 m NCC) on every frame whose network peak is no fix, what the
  node pays until a start is confirmed (the ratio ``unconfirmed_over_checked_total``);
* ``... serial``: the 200 m cases with the map side of the search run in line after the
  render instead of in a second thread during it (``Localizer(overlap_search=False)``), the
  before/after of that optimisation; ``search_prep`` is the overlapped part's own time;
* ``matcher-only``: one ``MapMatcher.register`` call at 200 m on an ideal BEV (the all-valid
  map crop at the true pose) around the IPM case's prior: the floor of the network path,
  whose BEV is all valid (IPM's masked BEV is matched on the bounding box of its valid
  pixels, a smaller template, so its NCC can be cheaper than this).

A near-constant BEV (an untrained network, or one early in training) is rejected by the
matcher as ``featureless`` before any NCC, so such a case's ``match`` stage is ~0 ms; the
``match_outcomes`` of each row say so, and the matcher-only row gives the NCC cost to add.

Without a model the network cases use an untrained network of the default configuration
(marked ``weights: untrained``): timings only. Training throughput is measured by
``bench/bench_training.py`` (one training step by stage), not here.

Results: a table on stdout, JSON with provenance in ``bench/results/bench-<date>.json`` (and
``--json PATH``). Statistics per stage: median and 95th percentile over the timed rounds.

    .venv/bin/python bench/bench_pipeline.py [--world .cache/worlds/offroad-11] [--model PT]
        [--quick] [--rounds 40] [--warmup 6] [--no-network] [--cases "ipm 3cam 200m"]
        [--json OUT] [--no-results]
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
from pathlib import Path
import resource
import sys
import time
from typing import Any, Callable, Sequence

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))  # the package of this checkout when run as a script

from bevrender_ros.calibration import load_cameras  # noqa: E402
from bevrender_ros.errors import BevrenderError  # noqa: E402
from bevrender_ros.evaluation.cli import param_assignment  # noqa: E402
from bevrender_ros.frames import Frame  # noqa: E402
from bevrender_ros.geometry import PinholeCamera, SE2  # noqa: E402
from bevrender_ros.localizer import DEFAULT_INITIAL_SIGMAS  # noqa: E402
from bevrender_ros.map_loading import load_map  # noqa: E402
from bevrender_ros.maps import crop_heading_up  # noqa: E402
from bevrender_ros.provenance import provenance  # noqa: E402
from bevrender_ros.recording import read_frames, read_truth, RecordingTopics  # noqa: E402
from bevrender_ros.runtime import configure_process  # noqa: E402
from bevrender_ros.world_folder import WorldFolder  # noqa: E402

DEFAULT_WORLD = ROOT / '.cache' / 'worlds' / 'offroad-11'
DEFAULT_MODEL = ROOT / 'models' / 'bevrender_offroad.pt'
RESULTS_DIR = ROOT / 'bench' / 'results'
#: Columns of the timing table, in order (ms): wall time per stage, the total wall time of
#: ``Localizer.process``, and ``cpu``: the process's CPU time (all threads) during it, which a
#: loaded machine inflates far less than the wall time (it does not count waiting for a core).
STAGES = ('decode', 'preprocess', 'network', 'render', 'check_render', 'search_prep', 'match',
          'find', 'filter', 'total', 'cpu')
#: Targets of issue 6 (2 cores, 3 cameras, 200 m).
TARGET_TOTAL_MS = 50.0
TARGET_NAIVE_RATIO = 20.0


from bench.pipeline_cases import (build_cases, Case, make_matcher_case, NAIVE_WINDOW,  # noqa: E402
                                  node_settings)


def load_frames(world: Path, cameras: list[PinholeCamera], count: int
                ) -> tuple[list[Frame], list[SE2]]:
    """The first ``count`` frames of the world's bag with ground truth, and that truth."""
    truth = read_truth(WorldFolder(world).bag_path)
    frames, poses = [], []
    for frame in read_frames(WorldFolder(world).bag_path, RecordingTopics.for_rig(cameras)):
        gt = truth.lookup(frame.stamp_ns)
        if gt is None:
            continue
        frames.append(frame)
        poses.append(gt)
        if len(frames) >= count:
            break
    if not frames:
        raise ValueError(f'{world}: no frames with ground truth')
    return frames, poses


# --- the run ------------------------------------------------------------------------------------
def run_bench(world: Path, model: Path | None = None, *, quick: bool = False,
              network: bool = True, warmup: int | None = None, rounds: int | None = None,
              progress: bool = True, log: Callable[[str], None] | None = None,
              only: Sequence[str] | None = None,
              params: dict[str, Any] | None = None) -> dict[str, Any]:
    """Time every case over ``rounds`` frames after ``warmup`` frames; returns the JSON record.

    Args:
        world: a ``bevrender simulate`` folder (bag/, map.tif, cameras.yaml).
        model: exported TorchScript model, or None (untrained stand-in for the network cases).
        quick: few rounds, no 400 m case, only the 3-camera 200 m network case (smoke test,
            not a measurement).
        network: include the network cases (bevrender, naive window).
        warmup: untimed rounds (default 6 = a full naive window, and past TorchScript's
            profiling runs, which make the first 2-3 calls several times slower; 3 with
            ``quick``).
        rounds: timed rounds (default 40; 4 with ``quick``).
        progress: tqdm bar on stderr; log: line logger (default: stderr).
        only: keep just the cases whose name contains one of these strings (the matcher-only
            case always runs). Fewer interleaved cases give lower absolute times (each case
            has its own model and map copies, which compete for the CPU caches); the full
            set is for ratios.
    """
    from tqdm import tqdm
    say = log or (lambda m: print(m, file=sys.stderr, flush=True))
    warmup = (3 if quick else NAIVE_WINDOW) if warmup is None else warmup
    rounds = (4 if quick else 40) if rounds is None else rounds
    world = Path(world)
    t_setup = time.perf_counter()
    settings = node_settings(world, 200.0)
    cameras = load_cameras(WorldFolder(world).cameras_path)
    if len(cameras) != 3:
        raise ValueError(f'{world}: the bench expects a 3-camera rig, got {len(cameras)}')
    origin = settings['map_origin_utm']
    geo_map = load_map(WorldFolder(world).map_path, max_pixels=settings['map_max_pixels'],
                       origin_utm=None if origin == [0.0, 0.0] else (origin[0], origin[1]))
    cases = build_cases(world, cameras, geo_map, model, quick, network, say, params or {})
    source = next(c for c in cases if c.name == 'ipm 3cam 200m')
    if only:
        cases = [c for c in cases if any(part in c.name for part in only)]
        if not cases:
            raise ValueError(f'no bench case matches {list(only)}')
    # The matcher's floor: the full NCC path on an ideal, all-valid BEV (the map crop at the
    # true pose) around the prior. A network BEV is no good here: one that is near-constant
    # (untrained, or early in training) is rejected as featureless at once.
    assert source.localizer is not None
    matcher_case = make_matcher_case(world, geo_map, source.localizer.geometry,
                                     'map crop at the true pose (ideal BEV, all valid)')
    frames, truth = load_frames(world, cameras, warmup + rounds)
    g = source.localizer.geometry
    ideal = [crop_heading_up(geo_map, gt, g.render_size, g.map_resolution) for gt in truth]
    setup_s = time.perf_counter() - t_setup
    cov0 = np.diag(np.square(DEFAULT_INITIAL_SIGMAS))
    load_before = os.getloadavg()
    say(f'{len(cases) + 1} cases, {warmup} warm-up + {rounds} timed rounds over '
        f'{len(frames)} frames of {world.name} (set-up {setup_s:.1f} s)')
    bar = tqdm(total=warmup + rounds, desc='bench', unit='round', disable=not progress,
               file=sys.stderr, dynamic_ncols=True)
    accepted: dict[str, int] = {c.name: 0 for c in cases}
    reasons: dict[str, dict[str, int]] = {c.name: {} for c in cases}
    order_rng = np.random.default_rng(0)
    for r in range(warmup + rounds):
        i = r % len(frames)
        frame, gt = frames[i], truth[i]
        timed = r >= warmup
        prior = gt  # the IPM case's prior replaces it when that case runs
        # A new (seeded) order every round: the case after a heavy one finds cold caches and
        # sleeping worker threads; shuffling spreads that over all cases.
        for case in [cases[k] for k in order_rng.permutation(len(cases))]:
            loc = case.localizer
            assert loc is not None
            if i == 0:  # start (or a wrap-around of a short world): initial pose at the truth,
                # or the case's start_offset_m ahead of it
                loc.set_pose(gt @ SE2(case.start_offset_m, 0.0, 0.0), frame.odom_pose, cov0)
            sub = Frame(frame.stamp_ns, [frame.images[k] for k in case.cameras],
                        frame.odom_pose, frame.odom_tilt)
            c0, t0 = time.process_time(), time.perf_counter()
            result = loc.process(sub)
            total = 1e3 * (time.perf_counter() - t0)
            cpu = 1e3 * (time.process_time() - c0)
            if case is source:
                prior = result.prior
            if timed:
                timings = dict(result.timings_ms, total=total, cpu=cpu)
                timings.update(getattr(loc.renderer, 'last', {}))
                window = timings.pop('window_frames', None)  # a count, not a time
                if window is not None:
                    case.extra['min_window_frames'] = int(min(
                        window, case.extra.get('min_window_frames', window)))
                case.add(timings)
                accepted[case.name] += int(result.fix is not None)
                reason = result.match.reason if result.match is not None else 'no match'
                reasons[case.name][reason] = reasons[case.name].get(reason, 0) + 1
        assert matcher_case.matcher is not None
        c0, t0 = time.process_time(), time.perf_counter()
        matcher_case.matcher.register(ideal[i][0], ideal[i][1], prior)
        wall, cpu = 1e3 * (time.perf_counter() - t0), 1e3 * (time.process_time() - c0)
        if timed:
            matcher_case.add({'match': wall, 'total': wall, 'cpu': cpu})
        bar.update(1)
        if not progress and (r + 1) % 10 == 0:
            say(f'bench: round {r + 1}/{warmup + rounds}')
    bar.close()
    load_after = os.getloadavg()
    rows = []
    for case in cases:
        row = case.summary()
        row['fixes_accepted'] = accepted[case.name]
        row['match_outcomes'] = reasons[case.name]  # '' = accepted, else the gate's reasons
        rows.append(row)
    rows.append(matcher_case.summary())
    record = {
        'benchmark': 'bench', 'provenance': provenance(),
        'loadavg_before': load_before, 'loadavg_after': load_after,
        'setup': {'world': str(world), 'model': str(model) if model else None,
                  'frames': len(frames), 'warmup_rounds': warmup, 'timed_rounds': rounds,
                  'quick': quick, 'torch_threads': _torch_threads(),
                  'env': {k: os.environ.get(k) for k in ('OMP_WAIT_POLICY', 'GOMP_SPINCOUNT',
                                                         'OMP_NUM_THREADS')},
                  'map_px': [geo_map.width_px, geo_map.height_px],
                  'map_resolution_m': geo_map.resolution,
                  'note': 'per-frame Localizer.process (the node worker path without '
                          'publishing); round-robin over cases; ms wall clock'},
        'cases': rows,
        'ratios': ratios(cases, matcher_case),
        'training': {'skipped': 'measured by bench/bench_training.py (one training step by '
                                'stage, both supervision modes)'},
        'peak_rss_mb': resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }
    record['targets'] = targets(record)
    return record


def _torch_threads() -> int | None:
    if 'torch' not in sys.modules:
        return None
    return int(sys.modules['torch'].get_num_threads())


def _paired(a: Case, b: Case, key_a: str, key_b: str) -> float:
    """Median over rounds of ``a[key_a] / b[key_b]`` (same-round pairs: robust to load)."""
    xa, xb = a.samples.get(key_a, []), b.samples.get(key_b, [])
    n = min(len(xa), len(xb))
    if n == 0:
        return float('nan')
    return float(np.median(np.asarray(xa[:n]) / np.maximum(np.asarray(xb[:n]), 1e-9)))


def ratios(cases: list[Case], matcher: Case) -> dict[str, float]:
    """Same-round ratios: naive window vs incremental, incremental vs the matcher alone."""
    by = {c.name: c for c in cases}
    out: dict[str, float] = {}
    naive = by.get(f'naive-window x{NAIVE_WINDOW} 200m')
    inc = by.get('bevrender 3cam 200m')
    if naive is not None and inc is not None:
        out['naive_over_incremental_total'] = _paired(naive, inc, 'total', 'total')
        out['naive_over_incremental_network'] = _paired(naive, inc, 'network', 'network')
        out['incremental_over_matcher_only'] = _paired(inc, matcher, 'total', 'total')
    for name in ('bevrender 3cam 200m', 'ipm 3cam 200m'):
        serial, overlapped = by.get(name + ' serial'), by.get(name)
        if serial is not None and overlapped is not None:
            out[f'{name.split()[0]}_serial_over_overlapped'] = _paired(serial, overlapped,
                                                                       'total', 'total')
    checked, unconfirmed = by.get('bevrender 3cam 200m checked'), by.get(
        'bevrender 3cam 200m unconfirmed')
    if checked is not None and unconfirmed is not None:
        out['unconfirmed_over_checked_total'] = _paired(unconfirmed, checked, 'total', 'total')
    ipm = by.get('ipm 3cam 200m')
    if ipm is not None:
        out['ipm_over_matcher_only'] = _paired(ipm, matcher, 'total', 'total')
        for search in (100, 400):
            other = by.get(f'ipm 3cam {search}m')
            if other is not None:
                out[f'ipm_{search}m_over_200m'] = _paired(other, ipm, 'total', 'total')
    return out


def targets(record: dict[str, Any]) -> dict[str, Any]:
    """The issue's per-frame targets against this run (the node bench covers the others)."""
    rows = {r['name']: r for r in record['cases']}
    out: dict[str, Any] = {}
    for name in ('bevrender 3cam 200m', 'ipm 3cam 200m'):
        if name in rows:
            med = rows[name]['stages']['total']['median_ms']
            out[f'{name}: total <= {TARGET_TOTAL_MS:.0f} ms'] = {
                'value_ms': med, 'met': bool(med <= TARGET_TOTAL_MS),
                'weights': rows[name]['weights']}
    ratio = record['ratios'].get('naive_over_incremental_total')
    if ratio is not None:
        out[f'naive / incremental >= {TARGET_NAIVE_RATIO:.0f}x'] = {
            'value': ratio, 'met': bool(ratio >= TARGET_NAIVE_RATIO)}
    return out


def format_table(record: dict[str, Any]) -> str:
    """The human-readable table: median (p95) ms per stage per case, ratios, targets."""
    cols = STAGES
    lines = [f'{"case":28s} {"weights":9s} ' + ' '.join(f'{c:>11s}' for c in cols)
             + f' {"p95 total":>10s} {"fixes":>6s}']
    for row in record['cases']:
        st = row['stages']
        cells = [f'{st[c]["median_ms"]:11.1f}' if c in st else f'{"-":>11s}' for c in cols]
        lines.append(f'{row["name"]:28s} {row["weights"]:9s} ' + ' '.join(cells)
                     + f' {st["total"]["p95_ms"]:10.1f} {row.get("fixes_accepted", "-"):>6}')
    lines.append('(median ms per frame, wall clock; cpu: CPU time of all threads; p95 of the '
                 'total; fixes: accepted matches of the timed frames)')
    for key, value in record['ratios'].items():
        lines.append(f'ratio {key}: {value:.2f}')
    for key, value in record['targets'].items():
        shown = value.get('value_ms', value.get('value'))
        lines.append(f'target {key}: {shown:.1f} -> {"met" if value["met"] else "NOT met"}')
    lines.append(f'training throughput: skipped ({record["training"]["skipped"]})')
    la, lb = record['loadavg_before'], record['loadavg_after']
    prov = record['provenance']
    lines.append(f'{prov["cpu"]}, {prov["cores"]} cores, load average {la[0]:.2f} -> '
                 f'{lb[0]:.2f}, git {prov["git_revision"]}, peak RSS '
                 f'{record["peak_rss_mb"]:.0f} MB')
    return '\n'.join(lines)


def write_record(record: dict[str, Any], json_out: Path | None,
                 results_dir: Path | None = RESULTS_DIR) -> list[Path]:
    """Write ``bench-<date>.json`` (unless ``results_dir`` is None) and ``json_out``."""
    text = json.dumps(record, indent=2, default=float) + '\n'
    paths = []
    if results_dir is not None:
        today = datetime.datetime.now(datetime.timezone.utc).date().isoformat()
        paths.append(Path(results_dir) / f'bench-{today}.json')
    if json_out is not None:
        paths.append(Path(json_out))
    for path in paths:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return paths


# --- command line -------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    """The options of ``python bench/bench_pipeline.py``."""
    p = argparse.ArgumentParser(
        prog='bench_pipeline.py',
        description='Time Localizer.process (decode, preprocess, network, NCC, gate/filter) '
                    'on recorded frames: ipm and bevrender at 100/200/400 m search and with '
                    '1/2/3 cameras, the naive 6-frame window recompute against the incremental '
                    'step, and one matcher call at 200 m, round-robin so that ratios hold on a '
                    'loaded machine. Writes bench/results/bench-<date>.json with provenance.')
    p.add_argument('--world', type=Path, default=DEFAULT_WORLD,
                   help='simulated world folder (default: %(default)s)')
    p.add_argument('--model', type=Path, default=None,
                   help=f'exported TorchScript model (default: {DEFAULT_MODEL} if it exists; '
                        'else an untrained network stands in for timing)')
    p.add_argument('--json', type=Path, default=None, help='also write the JSON here')
    p.add_argument('--quick', action='store_true', help='few rounds, fewer cases (smoke test)')
    p.add_argument('--rounds', type=int, default=None, help='timed rounds (default 40; quick 4)')
    p.add_argument('--warmup', type=int, default=None, help='warm-up rounds (default 6)')
    p.add_argument('--no-network', action='store_true', help='IPM and matcher cases only')
    p.add_argument('--cases', default=None,
                   help='comma-separated parts of case names to run, e.g. "bevrender 3cam 200m" '
                        '(also matches its serial twin); the matcher-only case always runs')
    p.add_argument('--param', action='append', default=[], metavar='NAME=VALUE',
                   type=param_assignment,
                   help='a node parameter for every case (repeatable; YAML value, as '
                        'bevrender evaluate --param), e.g. --param gray_chromaticity=false')
    p.add_argument('--no-results', action='store_true',
                   help='do not write bench/results/bench-<date>.json (only --json)')
    return p


def run_cli(args: argparse.Namespace) -> int:
    """Run the bench from parsed arguments; returns the exit code (2: bad input, one line)."""
    model = args.model
    if model is None and DEFAULT_MODEL.is_file():
        model = DEFAULT_MODEL
    if model is not None and not Path(model).is_file():
        print(f'bench_pipeline: model {model} does not exist', file=sys.stderr)
        return 2
    if not WorldFolder(args.world).has_recording():
        print(f'bench_pipeline: {args.world} is not a world folder (bevrender simulate --out '
              'DIR)', file=sys.stderr)
        return 2
    only = [c.strip() for c in args.cases.split(',')] if args.cases else None
    try:
        record = run_bench(args.world, model, quick=args.quick, network=not args.no_network,
                           warmup=args.warmup, rounds=args.rounds,
                           progress=sys.stderr.isatty(), only=only, params=dict(args.param))
    except (BevrenderError, ValueError) as exc:
        print(f'bench_pipeline: {exc}', file=sys.stderr)
        return 2
    print(format_table(record))
    for path in write_record(record, args.json, None if args.no_results else RESULTS_DIR):
        print(f'wrote {path}')
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python bench/bench_pipeline.py [options]``; returns the exit code."""
    configure_process()  # before torch loads, as the node and the ``bevrender`` command do
    return run_cli(build_parser().parse_args(argv))


if __name__ == '__main__':
    sys.exit(main())
