"""Latency of one full ``MapMatcher.register()`` call (crop, NCC, peak, covariance, gates).

Usage::

    .venv/bin/python bench/bench_registration.py [--runs 30] [--out bench/results/...json]

Prints a table and writes JSON to ``bench/results/registration-<date>.json`` with the command,
git revision, CPU model, load average and library versions. The map is synthetic texture at the
paper's 0.229 m/px; the BEV is a 224 px (51.3 m) heading-up crop at the true pose, the prior
up to 10 m off. Each case: 3 warm-up calls, then the median and 90th percentile of ``--runs``.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
from pathlib import Path
import platform
import sys
import time

import cv2
import numpy as np
import scipy

from bevrender_ros.geometry import SE2
from bevrender_ros.maps import crop_heading_up, GeoMap
from bevrender_ros.matcher_config import MatcherConfig
from bevrender_ros.provenance import cpu_model, git_revision
from bevrender_ros.registration import MapMatcher

RES = 0.229
BEV_PX = 224


def texture(n: int, seed: int) -> np.ndarray:
    """Multi-octave blurred noise, ``(n, n)`` uint8."""
    rng = np.random.default_rng(seed)
    img = np.zeros((n, n), np.float32)
    for o in (1, 2, 4, 8, 16, 32):
        img += o * cv2.GaussianBlur(rng.standard_normal((n, n)).astype(np.float32), (0, 0),
                                    o / 2.0)
    img = (img - img.mean()) / img.std()
    return np.clip(128 + 40 * img, 0, 255).astype(np.uint8)


def wedge_mask(n: int) -> np.ndarray:
    """Return a front-camera-like validity mask, a 140 deg wedge ahead, ``(n, n)`` bool."""
    c = (n - 1) / 2.0
    v, u = np.mgrid[0:n, 0:n]
    ang = np.degrees(np.arctan2(c - u, c - v))  # 0 = straight ahead (row 0), + = left
    return (np.abs(ang) <= 70.0) & (v <= c)


def run_case(geo_map: GeoMap, config: MatcherConfig, masked: bool, runs: int, seed: int
             ) -> dict[str, object]:
    rng = np.random.default_rng(seed)
    matcher = MapMatcher(geo_map, config)
    x0, y0, x1, y1 = geo_map.bounds_map
    centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
    mask = wedge_mask(BEV_PX) if masked else None
    frames = []
    for _ in range(runs + 3):
        true = SE2(*(centre + rng.uniform(-20, 20, 2)), rng.uniform(-math.pi, math.pi))
        bev, valid = crop_heading_up(geo_map, true, BEV_PX, RES)
        if mask is not None:
            valid = valid & mask
        prior = SE2(true.x + rng.uniform(-10, 10), true.y + rng.uniform(-10, 10), true.yaw)
        frames.append((true, bev, valid, prior))
    times, errors, accepted = [], [], 0
    for i, (true, bev, valid, prior) in enumerate(frames):
        t0 = time.perf_counter()
        result = matcher.register(bev, valid, prior)
        dt = time.perf_counter() - t0
        if i < 3:
            continue  # warm-up: caches, page faults, FFT plans
        times.append(dt * 1e3)
        errors.append(result.pose.distance_to(true))
        accepted += int(result.accepted)
    return {
        'search_m': config.search_m, 'search_px': matcher.search_size_px,
        'backend': config.backend, 'method': config.method, 'masked': masked,
        'yaw_candidates': len(config.yaw_offsets_rad), 'runs': runs,
        'median_ms': float(np.median(times)), 'p90_ms': float(np.percentile(times, 90)),
        'min_ms': float(np.min(times)), 'median_error_m': float(np.median(errors)),
        'accepted': accepted,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--runs', type=int, default=30, help='timed calls per case (>= 20)')
    parser.add_argument('--out', type=Path, default=None, help='JSON output path')
    args = parser.parse_args(argv)
    if args.runs < 20:
        parser.error('--runs must be at least 20')
    # 2400 px = 550 m: room for the 400 m search at any heading around the centre.
    gray = texture(2400, seed=1)
    geo_map = GeoMap.create(np.ascontiguousarray(np.stack([gray] * 3, axis=-1)), RES,
                            (589000.0, 4477000.0), 'EPSG:32617')
    cases = [
        (MatcherConfig(search_m=100.0), False),
        (MatcherConfig(search_m=200.0), False),
        (MatcherConfig(search_m=400.0), False),
        (MatcherConfig(search_m=200.0), True),
        (MatcherConfig(search_m=200.0, backend='opencv'), False),
        (MatcherConfig(search_m=200.0, backend='opencv'), True),
        (MatcherConfig(search_m=200.0, method='ccorr_normed'), False),
        (MatcherConfig(search_m=200.0, yaw_search_deg=3.0, yaw_step_deg=1.0), False),
    ]
    load_before = os.getloadavg()
    rows = [run_case(geo_map, cfg, masked, args.runs, seed=i) for i, (cfg, masked)
            in enumerate(cases)]
    load_after = os.getloadavg()
    header = (f'{"search":>7} {"px":>5} {"backend":>7} {"method":>13} {"mask":>6} {"yaws":>4} '
              f'{"median":>8} {"p90":>8} {"min":>8} {"err":>7}')
    print(header)
    for r in rows:
        print(f'{r["search_m"]:>5.0f} m {r["search_px"]:>5} {r["backend"]:>7} '
              f'{r["method"]:>13} {"wedge" if r["masked"] else "full":>6} '
              f'{r["yaw_candidates"]:>4} {r["median_ms"]:>5.1f} ms {r["p90_ms"]:>5.1f} ms '
              f'{r["min_ms"]:>5.1f} ms {r["median_error_m"]:>5.3f} m')
    print(f'load average before/after: {load_before[0]:.2f} / {load_after[0]:.2f} '
          f'(2 cores; other processes inflate the numbers)')
    today = datetime.date.today().isoformat()
    out = args.out or Path(__file__).resolve().parent / 'results' / f'registration-{today}.json'
    out.parent.mkdir(parents=True, exist_ok=True)
    record = {
        'benchmark': 'registration', 'date': datetime.datetime.now().isoformat(timespec='seconds'),
        'command': ' '.join([Path(sys.executable).name] + sys.argv),
        'git_revision': git_revision(), 'cpu_model': cpu_model(), 'cpu_count': os.cpu_count(),
        'loadavg_before': load_before, 'loadavg_after': load_after,
        'versions': {'python': platform.python_version(), 'numpy': np.__version__,
                     'opencv': cv2.__version__, 'scipy': scipy.__version__},
        'setup': {'map_px': gray.shape[0], 'map_resolution_m': RES, 'bev_px': BEV_PX,
                  'prior_offset_m': 'uniform +-10 per axis', 'warmup_calls': 3},
        'cases': rows,
    }
    out.write_text(json.dumps(record, indent=2) + '\n')
    print(f'wrote {out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
