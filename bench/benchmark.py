"""The held-out closed-loop benchmark: node configs on worlds that informed no decision.

Every world is simulated from a held-out seed (1-20 are refused by training; none of them was
used to tune matcher settings, gates or filter noise) and evaluated with ``bevrender evaluate
--params CONFIG``, i.e. exactly what the node runs with that parameter file (the method is the
config's renderer, beside VIO alone):

=========  ===============================================================================
suite      worlds
=========  ===============================================================================
short      offroad, seeds 1-10, 150 frames (50 s), raw images (the issue's setting)
hard       hard preset, seeds 1-5, 150 frames
long       offroad, seeds 16-18, 3600 frames (20 min, about 3.6 km) on a 1000 m map,
           ``--vio-drift 2``, JPEG (``CompressedImage``)
ortho      worlds on a real orthophoto (``simulate --map-image``), seeds 19, 21-27, 600 frames,
           ``--vio-drift 2``, JPEG; needs ``--ortho FILE`` or ``BENCH_ORTHO=FILE`` and is
           skipped (with a note in the JSON) without one. ``--ortho-world DIR`` instead
           evaluates a finished world made on a real orthophoto by other tooling (e.g.
           ``bevrender orthophotos worlds``), as it is. These worlds are matched against
           their map with its shadows lifted (``bevrender lift-shadows``, what the README
           asks of a real orthophoto; written to ``<worlds>/lifted/``) unless
           ``--ortho-map as-simulated``. Seeds 19 and 21-23 have informed decisions since
           2026-12-24 (development data; the JSON marks them), 24-27 are held out
=========  ===============================================================================

::

    python bench/benchmark.py --suite short --suite long          # or: make benchmark
    python bench/benchmark.py --suite short --config config/localizer_ipm.yaml --frames 30
    python bench/benchmark.py --table bench/results/benchmark-localizer.json  # README table

Worlds go to ``--worlds`` (default ``$BENCH_WORLDS`` or ``.cache/benchmark``) and are made when
missing or unfinished (``bevrender simulate``, its exact command recorded). Results go to
``bench/results/benchmark-<config stem>.json`` (one per config; every world's entry is written
as soon as it is evaluated, so an interrupted run keeps what it finished and ``--resume`` skips
those): the provenance (command, git revision, CPU, date), the config's node parameters, and
per world its simulate command, length, duration, VIO drift and ``bevrender evaluate``'s
summary per method (APE mean/median/max, share of time under 2/5/10 m, NEES of fixes and of the
filtered pose).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, replace
import json
import os
from pathlib import Path
import shlex
import subprocess
import sys
import time
from typing import Any

from bevrender_ros.errors import WorldError
from bevrender_ros.evaluation.cli import evaluation_values
from bevrender_ros.evaluation.runner import EvalSequence, evaluate_sequence, FILE_PARAMETERS
from bevrender_ros.map_loading import load_map
from bevrender_ros.params import SPECS
from bevrender_ros.provenance import provenance
from bevrender_ros.shadow_lifting import map_anti_sun, write_lifted_map
from bevrender_ros.world_folder import WorldFolder

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CONFIGS = ('config/localizer_ipm.yaml', 'config/localizer.yaml')
RESULTS = ROOT / 'bench' / 'results'


@dataclass(frozen=True)
class WorldSpec:
    """One benchmark world: its name and the ``bevrender simulate`` arguments that make it."""

    suite: str
    name: str
    args: tuple[str, ...]
    path: Path | None = None  # a finished world made elsewhere: evaluated as it is


def suite_worlds(suite: str, ortho: str | None = None,
                 ortho_worlds: tuple[Path, ...] = ()) -> list[WorldSpec]:
    """The worlds of a suite (see the module docstring)."""
    if suite == 'short':
        return [WorldSpec(suite, f'offroad-{s}', ('--preset', 'offroad', '--seed', str(s),
                                                  '--frames', '150')) for s in range(1, 11)]
    if suite == 'hard':
        return [WorldSpec(suite, f'hard-{s}', ('--preset', 'hard', '--seed', str(s),
                                               '--frames', '150')) for s in range(1, 6)]
    if suite == 'long':
        return [WorldSpec(suite, f'long-{s}', ('--preset', 'offroad', '--seed', str(s),
                                               '--frames', '3600', '--map-size', '1000',
                                               '--vio-drift', '2', '--image-format', 'jpeg'))
                for s in (16, 17, 18)]
    if suite == 'ortho':
        given = [WorldSpec(suite, Path(w).name, (), Path(w)) for w in ortho_worlds]
        if not ortho:
            return given
        made = [WorldSpec(suite, f'ortho-{s}', ('--map-image', str(ortho), '--seed', str(s),
                                                '--frames', '600', '--vio-drift', '2',
                                                '--image-format', 'jpeg'))
                for s in ORTHO_SEEDS]
        return [*given, *made]
    raise ValueError(f'unknown suite {suite!r}; choose from {SUITES}')


SUITES = ('short', 'hard', 'long', 'ortho')
#: The ortho suite's seeds (19 alone until 2026-12-24: one world hid how much worlds differ).
#: 19 and 21-23 are development data since 2026-12-24 (their results, run once each, led to
#: the map's relighting and the network's finding rule); 24-27 were held out from those.
ORTHO_SEEDS = (19, 21, 22, 23, 24, 25, 26, 27)
ORTHO_DEVELOPMENT_SEEDS = (19, 21, 22, 23)


def _complete(world: Path, needs_dem: bool = True) -> bool:
    """A finished world (with its DEM, unless ``needs_dem`` is False: worlds made elsewhere)."""
    folder = WorldFolder(world)
    try:
        return folder.meta().get('status') == 'complete' and (
            folder.dem_path.is_file() or not needs_dem)
    except WorldError:
        return False


def simulate_command(spec: WorldSpec, world: Path) -> list[str]:
    """The ``bevrender simulate`` command line of a world (run with this Python)."""
    return [sys.executable, '-m', 'bevrender_ros.cli', 'simulate', *spec.args, '--quiet',
            '--out', str(world)]


def ensure_world(spec: WorldSpec, world: Path) -> dict[str, Any]:
    """Simulate the world unless it is complete; returns what the JSON records about it."""
    command = simulate_command(spec, world)
    if spec.path is not None and not _complete(world, needs_dem=False):
        raise SystemExit(f'benchmark: {world} is not a finished world (world.yaml status)')
    if not _complete(world):
        print(f'simulating {spec.name}: {shlex.join(command[1:])}', flush=True)
        subprocess.run(command, check=True, cwd=ROOT)
    meta = WorldFolder(world).meta()
    development = spec.suite == 'ortho' and spec.path is None and meta.get('seed') in \
        ORTHO_DEVELOPMENT_SEEDS
    return {'suite': spec.suite, 'path': str(world), 'development_data': development,
            'simulate': ('bevrender ' + shlex.join(command[3:])) if spec.path is None
            else f'made elsewhere (see {WorldFolder(world).meta_path})',
            'preset': meta.get('preset'), 'seed': meta.get('seed'), 'frames': meta.get('frames'),
            'map_image': meta.get('map_image'), 'image_format': meta.get('image_format', 'raw'),
            'length_m': meta['trajectory']['length_m'],
            'duration_s': meta['trajectory']['duration_s'],
            'vio_drift_percent': meta['vio'].get('drift_percent'),
            'vio_final_error_m': meta['vio']['final_position_error_m'],
            'bag_bytes': meta.get('bag_bytes'),
            'dem': WorldFolder(world).dem_path.is_file()}


def lifted_map(spec: WorldSpec, seq: EvalSequence, worlds_dir: Path) -> tuple[Path, str]:
    """The world's map with its shadows lifted (``<worlds>/lifted/<name>.tif``, made anew each
    run: a few seconds, and never a stale copy of an older lifting) and what the JSON records
    about it; the map as it is where it shows no cast shadows."""
    out = worlds_dir / 'lifted' / f'{spec.name}.tif'
    geo_map = load_map(seq.map_path)
    anti_sun = map_anti_sun(geo_map)
    if anti_sun is None:
        return seq.map_path, 'as simulated (no cast shadows found to lift)'
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = out.with_suffix(f'.{os.getpid()}.partial.tif')  # two configs may run at once
    write_lifted_map(geo_map, partial, anti_sun)
    partial.replace(out)
    return out, f'shadows lifted ({out})'


def results_path(config: str) -> Path:
    """``bench/results/benchmark-<config stem>.json``."""
    return RESULTS / f'benchmark-{Path(config).stem}.json'


def run_config(config: str, specs: list[WorldSpec], worlds_dir: Path, frames: int | None,
               resume: bool, out: Path, notes: list[str], use_dem: bool = True,
               lift_ortho: bool = True) -> None:
    """Evaluate every world with one params file; the JSON is rewritten after each world.
    ``use_dem`` False: on the plane of base_link although the worlds have a DEM.
    ``lift_ortho``: the ortho suite's worlds on their map with its shadows lifted."""
    values = evaluation_values(Path(config))
    renderer = str(values.get('renderer', SPECS['renderer'].default))
    node_parameters = {k: v for k, v in values.items() if k not in FILE_PARAMETERS}
    record: dict[str, Any] = {}
    if resume and out.is_file():
        record = json.loads(out.read_text())
        if record.get('node_parameters') != node_parameters:
            # e.g. a params file renamed or edited since: its worlds ran another localizer.
            raise SystemExit(f'benchmark: {out} was made with other node parameters than '
                             f'{config} sets now; --resume would mix them (use --out)')
    record.update({'provenance': provenance(), 'config': config,
                   'node_parameters': node_parameters,
                   'methods': [renderer, 'vio'], 'frames_limit': frames,
                   'use_dem': use_dem, 'notes': notes})
    record.setdefault('worlds', {})
    for spec in specs:
        if resume and spec.name in record['worlds']:
            print(f'{config}: {spec.name} already evaluated, skipped (--resume)', flush=True)
            continue
        world = spec.path or worlds_dir / spec.name
        info = ensure_world(spec, world)
        t0 = time.perf_counter()
        started = provenance()  # of this world's evaluation (--resume adds worlds)
        seq = EvalSequence.from_world(world)
        if not use_dem:
            seq = replace(seq, dem_path=None)
        info['dem'] = seq.dem_path is not None
        if spec.suite == 'ortho' and lift_ortho:
            map_path, info['map'] = lifted_map(spec, seq, worlds_dir)
            seq = replace(seq, map_path=map_path)
        else:
            info['map'] = 'as simulated'
        runs = evaluate_sequence(seq, [renderer, 'vio'],
                                 max_frames=frames, progress=False, node_values=values)
        info['evaluate_s'] = round(time.perf_counter() - t0, 1)
        info['provenance'] = started
        info['methods'] = {m: r.summary() for m, r in runs.items()}
        record['worlds'][spec.name] = info
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(record, indent=2))
        s = info['methods'][renderer]
        print(f'{config}: {spec.name}: filtered APE {s["filtered"]["mean_m"]:.2f} m '
              f'(VIO {info["methods"]["vio"]["filtered"]["mean_m"]:.2f} m) in '
              f'{info["evaluate_s"]:.0f} s -> {out}', flush=True)


# --- the README table -------------------------------------------------------------------------
def _f(value: float | None, fmt: str = '.2f') -> str:
    return '-' if value is None else format(value, fmt)


def _nees(d: dict[str, Any]) -> str:
    if d.get('nees_mean') is None:
        return '-'
    return f'{d["nees_mean"]:.1f} ({100 * d["nees_inside_95"]:.0f} %)'


def table_rows(record: dict[str, Any]) -> list[str]:
    """Markdown rows, one per world, and a worst / mean row per suite."""
    renderer = record['methods'][0]
    rows = []
    by_suite: dict[str, list[tuple[float, float, float]]] = {}
    for name, w in record['worlds'].items():
        m, vio = w['methods'][renderer], w['methods']['vio']['filtered']
        filt, fix = m['filtered'], m['fix']
        delta = filt['mean_m'] - vio['mean_m']
        dev = ' (development data)' if w.get('development_data') else ''
        by_suite.setdefault(w['suite'] + dev, []).append((filt['mean_m'], vio['mean_m'], delta))
        rows.append(
            f'| {name}{dev} | {w["length_m"]:.0f} m, {w["duration_s"] / 60:.1f} min | '
            f'{_f(vio["mean_m"])} / {_f(vio["max_m"])} | {m["fixes"]} / {m["frames"]} | '
            f'{_f(fix["mean_m"])} / {_f(fix["median_m"])} | '
            f'**{_f(filt["mean_m"])}** / {_f(filt["max_m"])} | {delta:+.2f} | '
            + ' / '.join(_f(None if filt[f'under_{t}m'] is None else 100 * filt[f'under_{t}m'],
                            '.0f') for t in (2, 5, 10))
            + f' | {_nees(fix)} | {_nees(filt)} |')
    for suite, values in by_suite.items():
        worst = max(values, key=lambda v: v[2])
        mean = [sum(v[i] for v in values) / len(values) for i in range(3)]
        rows.append(f'| {suite}: mean of {len(values)} | | {mean[1]:.2f} | | | **{mean[0]:.2f}** '
                    f'| {mean[2]:+.2f} | | | |')
        rows.append(f'| {suite}: worst (filtered - VIO) | | {worst[1]:.2f} | | | '
                    f'**{worst[0]:.2f}** | {worst[2]:+.2f} | | | |')
    return rows


def render_table(record: dict[str, Any]) -> str:
    """The README table of one results file, with its provenance line."""
    p = record['provenance']
    head = ['| world | path | VIO alone mean / max (m) | fixes / frames | fix APE mean / '
            'median (m) | filtered APE mean / max (m) | filtered - VIO (m) | time under '
            '2 / 5 / 10 m (%) | fix NEES mean (inside 95 %) | filtered NEES mean (inside '
            '95 %) |', '|---|---|---|---|---|---|---|---|---|---|']
    foot = (f'\n`{record["config"]}` ({record["methods"][0]}), git {p["git_revision"]}, '
            f'{p["cpu"]}, {p["date"][:10]}; `{p["command"]}`'
            + (f'; first {record["frames_limit"]} frames' if record.get('frames_limit') else ''))
    return '\n'.join(head + table_rows(record)) + '\n' + foot


def main(argv: list[str] | None = None) -> int:
    """Run the suites (or print the README table of a results file)."""
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--suite', action='append', choices=(*SUITES, 'all'),
                   help='suites to run (repeatable; default: all)')
    p.add_argument('--config', action='append',
                   help=f'node params files (repeatable; default: {", ".join(DEFAULT_CONFIGS)})')
    p.add_argument('--worlds', type=Path,
                   default=Path(os.environ.get('BENCH_WORLDS', ROOT / '.cache' / 'benchmark')),
                   help='folder of the benchmark worlds (default: $BENCH_WORLDS or '
                        '.cache/benchmark)')
    p.add_argument('--ortho', default=os.environ.get('BENCH_ORTHO'),
                   help='real orthophoto (GeoTIFF, or PNG+YAML) of the ortho suite (default: '
                        '$BENCH_ORTHO)')
    p.add_argument('--ortho-world', action='append', type=Path, default=[],
                   help='a finished world on a real orthophoto made elsewhere (repeatable; '
                        'evaluated as it is in the ortho suite)')
    p.add_argument('--ortho-map', choices=('lifted', 'as-simulated'), default='lifted',
                   help="the ortho suite's map: with its cast shadows lifted (bevrender "
                        'lift-shadows, the default, what a user of a real orthophoto runs) or '
                        'as the simulator wrote it')
    p.add_argument('--world', action='append', default=[],
                   help='only these worlds of the suites, by name (e.g. offroad-3, long-16)')
    p.add_argument('--frames', type=int, help='evaluate only the first N frames of each world')
    p.add_argument('--resume', action='store_true',
                   help='keep the worlds already in the results file and skip them')
    p.add_argument('--out', type=Path, help='results file (only with one --config)')
    p.add_argument('--no-dem', action='store_true',
                   help="project onto the plane of base_link, ignoring the worlds' DEMs "
                        '(the IPM before terrain support)')
    p.add_argument('--table', type=Path, metavar='JSON',
                   help='print the README table of a results file and exit')
    args = p.parse_args(argv)
    if args.table:
        print(render_table(json.loads(args.table.read_text())))
        return 0
    suites = SUITES if not args.suite or 'all' in args.suite else tuple(args.suite)
    configs = args.config or list(DEFAULT_CONFIGS)
    if args.out and len(configs) > 1:
        p.error('--out needs exactly one --config')
    notes = []
    if 'ortho' in suites and not args.ortho and not args.ortho_world:
        notes.append('ortho suite skipped: no real orthophoto given (--ortho or BENCH_ORTHO)')
        print(notes[-1], file=sys.stderr)
    specs = [w for s in suites for w in suite_worlds(s, args.ortho, tuple(args.ortho_world))]
    if args.world:
        specs = [w for w in specs if w.name in args.world]
    for config in configs:
        run_config(config, specs, args.worlds, args.frames, args.resume,
                   args.out or results_path(config), notes, use_dem=not args.no_dem,
                   lift_ortho=args.ortho_map == 'lifted')
    return 0


if __name__ == '__main__':
    sys.exit(main())
