"""Map size: node memory, start-up and per-frame cost with 1, 4 and 10 km maps (issue 17).

Builds, tile by tile (bounded memory, :func:`bevrender_ros.map_writers.write_geotiff_tiles`),
square maps of ``--sizes-km`` around the 700 m map of a simulated world: the world's own map
pixels at the centre (so the node localizes on them exactly as on the world's map) inside a
*synthetic* texture (per 256 px tile, 6 x 6 flat blocks of random colour: cheap to make and to
compress; it only has to exist, the drive never leaves the world's part). The largest size is
also written as a folder of GeoTIFF tiles (``--folder-tile-m``) with identical pixels.

Then it starts the real node (the ``localizer`` console script, its own process, IPM renderer
with the matcher settings tuned for it on the validation world,
:mod:`test.ros_harness` via ``bench/bench_node.py``) once per map, with ``map_origin_utm`` set
to the world's map frame, sets the initial pose and replays the first ``--frames`` camera
frames (+ VIO) at ``--rate`` Hz, and reports per map: the node's peak and final RSS, its
start-up (process start to the first /diagnostics), the in-process ``load_map`` time, the
median per-frame latency (/diagnostics), CPU ms per frame, and the fixes published. The world's
own map runs first and last (two baselines: the spread is the machine's noise).

    .venv/bin/python bench/bench_maps.py --world .cache/demo_world [--sizes-km 1 4 10]
        [--frames 60] [--rate 3] [--maps-dir .cache/bigmaps] [--json OUT]

JSON (with command, git revision, CPU, date) goes to ``bench/results/maps-<date>.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path
import sys
import tempfile
import time
from typing import Any, Callable

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))  # for bench.bench_node and test.ros_harness as a script

from bench.bench_node import (proc_memory_mb, run_rate, select_messages,  # noqa: E402
                              write_record)
from bevrender_ros.map_loading import load_map  # noqa: E402
from bevrender_ros.map_writers import write_geotiff_tiles  # noqa: E402
from bevrender_ros.maps import GeoMap  # noqa: E402
from bevrender_ros.provenance import provenance  # noqa: E402
from bevrender_ros.world_folder import WorldFolder  # noqa: E402

#: Issue 17 targets.
TARGET_RSS_DELTA_MB = 100.0
TARGET_STARTUP_S = 5.0
#: The IPM matcher settings tuned on the validation world (Makefile IPM_MATCHING).
IPM_TUNED = {'gray_weights': [1.0, 0.0, 0.0], 'fusion_frames': 40.0}
#: Side of the synthetic texture's random fields (px) and their detail (cells per field).
SYNTH_TILE = 256
SYNTH_CELLS = 6


def synthetic_window(v0: int, v1: int, u0: int, u1: int, seed: int = 17) -> np.ndarray:
    """RGB of working rows ``v0:v1``, columns ``u0:u1`` of the synthetic texture.

    Each :data:`SYNTH_TILE` tile of the global grid is :data:`SYNTH_CELLS` squared flat blocks
    of random colour from its own seed ``(seed, row, column)``: any window is the same whatever
    writes it.
    """
    out = np.empty((v1 - v0, u1 - u0, 3), np.uint8)
    t = SYNTH_TILE
    for ty in range(v0 // t, (v1 - 1) // t + 1):
        for tx in range(u0 // t, (u1 - 1) // t + 1):
            rng = np.random.default_rng([seed, ty, tx])
            low = rng.integers(40, 216, (SYNTH_CELLS, SYNTH_CELLS, 3), dtype=np.uint8)
            field = cv2.resize(low, (t, t), interpolation=cv2.INTER_NEAREST)
            a0, a1 = max(v0, ty * t), min(v1, (ty + 1) * t)
            b0, b1 = max(u0, tx * t), min(u1, (tx + 1) * t)
            out[a0 - v0:a1 - v0, b0 - u0:b1 - u0] = field[a0 - ty * t:a1 - ty * t,
                                                          b0 - tx * t:b1 - tx * t]
    return out


def big_map_source(world_map: GeoMap, size_m: float
                   ) -> tuple[int, tuple[float, float], Callable[..., np.ndarray]]:
    """Side (px), north-west corner (UTM) and window function of a ``size_m`` map with the
    world's map at its centre, pixel-aligned with it."""
    res = world_map.resolution
    n = int(math.ceil(size_m / res))
    off_u = (n - world_map.width_px) // 2
    off_v = (n - world_map.height_px) // 2
    corner = (world_map.corner_utm[0] - off_u * res, world_map.corner_utm[1] + off_v * res)
    h, w = world_map.height_px, world_map.width_px

    def window(v0: int, v1: int, u0: int, u1: int) -> np.ndarray:
        out = synthetic_window(v0, v1, u0, u1)
        a0, a1 = max(v0, off_v), min(v1, off_v + h)
        b0, b1 = max(u0, off_u), min(u1, off_u + w)
        if a1 > a0 and b1 > b0:
            out[a0 - v0:a1 - v0, b0 - u0:b1 - u0] = world_map.image[
                a0 - off_v:a1 - off_v, b0 - off_u:b1 - off_u]
        return out

    return n, corner, window


def write_big_map(world_map: GeoMap, size_m: float, path: Path,
                  folder_tile_m: float | None = None) -> dict[str, Any]:
    """Write the map (or, with ``folder_tile_m``, a folder of tiles); returns what it cost."""
    t0 = time.perf_counter()
    n, corner, window = big_map_source(world_map, size_m)
    res = world_map.resolution
    tmp = path.with_name(path.name + '.partial')
    if folder_tile_m is None:
        write_geotiff_tiles(tmp, n, n, window, res, corner, world_map.crs, level=1)
    else:
        tmp.mkdir(parents=True, exist_ok=True)
        step = int(round(folder_tile_m / res))
        for v0 in range(0, n, step):
            for u0 in range(0, n, step):
                v1, u1 = min(n, v0 + step), min(n, u0 + step)

                def part(a0: int, a1: int, b0: int, b1: int, v0: int = v0, u0: int = u0
                         ) -> np.ndarray:
                    return window(v0 + a0, v0 + a1, u0 + b0, u0 + b1)

                write_geotiff_tiles(tmp / f'tile_r{v0 // step:03d}_c{u0 // step:03d}.tif',
                                    v1 - v0, u1 - u0, part, res,
                                    (corner[0] + u0 * res, corner[1] - v0 * res), world_map.crs,
                                    level=1)
    tmp.rename(path)
    size = (sum(p.stat().st_size for p in path.iterdir()) if path.is_dir()
            else path.stat().st_size)
    stats = {'path': str(path), 'side_px': n, 'side_m': n * res,
             'write_s': time.perf_counter() - t0, 'disk_mb': size / 1e6,
             'writer_peak_rss_mb': proc_memory_mb(os.getpid())['VmHWM'],
             'provenance': provenance()}
    _stats_path(path).write_text(json.dumps(stats, indent=2) + '\n')
    return stats


def _stats_path(path: Path) -> Path:
    return path.with_name(path.name + '.json')


def ensure_big_map(world_map: GeoMap, size_m: float, path: Path,
                   folder_tile_m: float | None = None) -> dict[str, Any]:
    """The map's writing stats, writing it first when it is missing."""
    if path.exists() and _stats_path(path).is_file():
        return json.loads(_stats_path(path).read_text())
    print(f'writing {path} ...', flush=True)
    stats = write_big_map(world_map, size_m, path, folder_tile_m)
    print(f'  {stats["side_px"]} px square, {stats["write_s"]:.0f} s, {stats["disk_mb"]:.0f} MB '
          f'on disk, writer peak RSS {stats["writer_peak_rss_mb"]:.0f} MB', flush=True)
    return stats


def open_cost(path: Path) -> dict[str, float]:
    """``load_map`` time and RSS growth in this process (headers only: no pixels)."""
    before = proc_memory_mb(os.getpid())['VmRSS']
    t0 = time.perf_counter()
    geo = load_map(path, resolution=0.229)
    open_s = time.perf_counter() - t0
    return {'load_map_s': open_s, 'load_map_rss_mb': proc_memory_mb(os.getpid())['VmRSS'] -
            before, 'width_px': geo.width_px, 'height_px': geo.height_px}


def map_side_cost(geo_map: GeoMap, priors: list[Any]) -> dict[str, float]:
    """The matcher's per-frame map side (crop of the 200 m search region + its spectra,
    :meth:`~bevrender_ros.registration.MapMatcher.prepare`) along the drive, in this process:
    the first frame (cold cache) and the median of the rest (ms)."""
    from bevrender_ros.geometry import BevGeometry
    from bevrender_ros.matcher_config import MatcherConfig
    from bevrender_ros.registration import MapMatcher
    matcher = MapMatcher(geo_map, MatcherConfig(), BevGeometry())
    times = []
    for prior in priors:
        t0 = time.perf_counter()
        matcher.prepare(prior)
        times.append(1e3 * (time.perf_counter() - t0))
    return {'map_side_ms_first': times[0], 'map_side_ms_median': float(np.median(times[1:]))}


_READER_PROBE = r"""
import sys, time
import numpy as np
def rss():
    return int(open('/proc/self/statm').read().split()[1]) * 4096 / 1e6
path, which = sys.argv[1], sys.argv[2]
r0 = rss()
t0 = time.perf_counter()
if which == 'rasterio':
    import os
    os.environ.setdefault('GDAL_CACHEMAX', '16')
    import rasterio
    from rasterio.windows import Window
    src = rasterio.open(path)
    n, t = src.width, 256
    def tile(ty, tx):
        return src.read(window=Window(tx * t, ty * t, min(t, n - tx * t), min(t, n - ty * t)))
else:
    import tifffile
    tif = tifffile.TiffFile(path)
    page = tif.pages[0]
    n, t = page.imagewidth, page.tilewidth
    per_row = -(-n // t)
    def tile(ty, tx):
        i = ty * per_row + tx
        tif.filehandle.seek(page.dataoffsets[i])
        return page.decode(tif.filehandle.read(page.databytecounts[i]), i)[0]
open_s = time.perf_counter() - t0
rng = np.random.default_rng(0)
tiles = [(int(a), int(b)) for a, b in rng.integers(0, n // 256, (200, 2))]
t0 = time.perf_counter()
for ty, tx in tiles:
    tile(ty, tx)
print(open_s, (time.perf_counter() - t0) / len(tiles) * 1e3, rss() - r0)
"""


def compare_readers(path: Path) -> dict[str, dict[str, float]]:
    """rasterio (GDAL) vs tifffile on one tiled GeoTIFF, each in a fresh process: import +
    open time, ms per random 256 px tile decoded, RSS growth (MB)."""
    import subprocess
    out = {}
    for which in ('rasterio', 'tifffile'):
        res = subprocess.run([sys.executable, '-c', _READER_PROBE, str(path), which],
                             capture_output=True, text=True, check=True)
        open_s, tile_ms, rss_mb = (float(v) for v in res.stdout.split())
        out[which] = {'import_open_s': open_s, 'ms_per_tile': tile_ms, 'rss_mb': rss_mb}
    return out


def main(argv: list[str] | None = None) -> int:
    """Run the map-size bench; returns the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--world', type=Path, default=ROOT / '.cache' / 'demo_world',
                        help='a simulated world (its 700 m map is the baseline)')
    parser.add_argument('--sizes-km', type=float, nargs='+', default=[1.0, 4.0, 10.0])
    parser.add_argument('--folder-tile-m', type=float, default=2000.0,
                        help='tile side of the folder version of the largest map (m)')
    parser.add_argument('--frames', type=int, default=60, help='camera frames replayed per map')
    parser.add_argument('--rate', type=float, default=3.0, help='camera rate replayed (Hz)')
    parser.add_argument('--maps-dir', type=Path, default=ROOT / '.cache' / 'bigmaps',
                        help='where the big maps are written (reused when present)')
    parser.add_argument('--json', type=Path, help='output (default bench/results/maps-...json)')
    parser.add_argument('--write-only', action='store_true', help='only write the maps')
    args = parser.parse_args(argv)
    world = args.world.resolve()
    layout = WorldFolder(world)
    world_map = load_map(layout.map_path)
    args.maps_dir.mkdir(parents=True, exist_ok=True)

    maps: list[tuple[str, Path]] = [('world 700 m', layout.map_path)]
    written = {}
    largest = max(args.sizes_km)
    for km in args.sizes_km:
        path = args.maps_dir / f'{world.name}-{km:g}km.tif'
        written[path.name] = ensure_big_map(world_map, km * 1000.0, path)
        maps.append((f'{km:g} km GeoTIFF', path))
    folder = args.maps_dir / f'{world.name}-{largest:g}km-tiles'
    written[folder.name] = ensure_big_map(world_map, largest * 1000.0, folder,
                                          args.folder_tile_m)
    if args.write_only:
        return 0
    maps.append((f'{largest:g} km folder of {args.folder_tile_m:g} m tiles', folder))
    maps.append(('world 700 m (again)', layout.map_path))

    readers = compare_readers(args.maps_dir / f'{world.name}-{largest:g}km.tif')
    print(f'readers on the {largest:g} km map: {readers}', flush=True)
    origin = list(world_map.origin_utm)
    messages, native_hz, first = select_messages(world, args.frames)
    n_frames = sum(1 for m in messages if m[0].endswith('image_raw')) // 3
    print(f'{n_frames} frames of {world.name} at {args.rate:g} Hz per map', flush=True)
    from bevrender_ros.recording import read_truth
    truth = read_truth(layout.bag_path)
    stamps = sorted({t for topic, _, t, _ in messages if topic.endswith('image_raw')})
    priors = [p for p in (truth.lookup(t) for t in stamps[::3]) if p is not None]
    in_memory = GeoMap.create(np.asarray(world_map.image), world_map.resolution,
                              world_map.corner_utm, world_map.crs)
    reference = {'map': 'world 700 m held in memory (before issue 17)',
                 **map_side_cost(in_memory, priors)}
    print(f'  map side in memory: {reference}', flush=True)
    load_before = os.getloadavg()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, (label, path) in enumerate(maps):
            params = {'map_path': str(path), 'cameras_file': str(layout.cameras_path),
                      'renderer': 'ipm', 'map_origin_utm': origin, **IPM_TUNED}
            row = {'map': label, 'path': str(path), **open_cost(path)}
            geo = load_map(path, origin_utm=world_map.origin_utm, resolution=0.229)
            row.update(map_side_cost(geo, priors))
            del geo
            row.update(run_rate(world, messages, native_hz, first, args.rate, params,
                                Path(tmp) / f'map{i}'))
            diag = row.pop('diagnostics', {})
            row['fixes_rejected'] = diag.get('fixes_rejected')
            row['rejection_reasons'] = diag.get('rejection_reasons')
            rows.append(row)
            print(f'  {label:<34} peak RSS {row["peak_rss_mb"]:6.0f} MB, start-up '
                  f'{row["startup_s"]:5.2f} s (load_map {row["load_map_s"]:.3f} s), latency '
                  f'{row["latency_ms_median"]:6.1f} ms, {row["cpu_ms_per_frame"]:5.0f} CPU '
                  f'ms/frame, fixes {row["fixes_published"]}; map side '
                  f'{row["map_side_ms_median"]:.1f} ms (first {row["map_side_ms_first"]:.0f})',
                  flush=True)
    load_after = os.getloadavg()
    base = [r for r in rows if r['map'].startswith('world')]
    base_rss = max(r['peak_rss_mb'] for r in base)
    base_lat = float(np.mean([r['latency_ms_median'] for r in base]))
    big = [r for r in rows if r['map'].startswith(f'{largest:g} km')]
    targets = {
        f'{largest:g} km peak RSS within {TARGET_RSS_DELTA_MB:.0f} MB of the world map': {
            'delta_mb': [r['peak_rss_mb'] - base_rss for r in big],
            'met': all(r['peak_rss_mb'] - base_rss <= TARGET_RSS_DELTA_MB for r in big)},
        f'start-up under {TARGET_STARTUP_S:g} s': {
            'startup_s': [r['startup_s'] for r in rows],
            'met': all(r['startup_s'] < TARGET_STARTUP_S for r in rows)},
        'per-frame latency vs the world map (ratio)': {
            'ratio': [r['latency_ms_median'] / base_lat for r in rows],
            'baseline_spread_ms': [r['latency_ms_median'] for r in base]},
    }
    record = {'benchmark': 'maps', 'provenance': provenance(), 'world': str(world),
              'frames': n_frames, 'rate_hz': args.rate, 'renderer': 'ipm',
              'node_params': IPM_TUNED,
              'texture': 'world map at the centre of a synthetic blocky random-colour texture',
              'written': written, 'loadavg_before': load_before, 'loadavg_after': load_after,
              'readers': readers, 'map_side_in_memory': reference, 'maps': rows,
              'targets': targets}
    for key, value in targets.items():
        met = value.get('met')
        print(f'target {key}: {"" if met is None else ("met" if met else "NOT met")} {value}')
    write_record(record, args.json, 'maps', load_before, load_after)
    return 0


if __name__ == '__main__':
    sys.exit(main())
