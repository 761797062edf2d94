"""The running ``localizer`` node under camera load: latency, memory, drops, CPU share.

Starts the real node (the console script, its own process) on a private ROS_DOMAIN_ID with the
Fast DDS large-image profile (:mod:`test.ros_harness`), sets its initial pose on
``initialpose``, and replays the first ``--frames`` camera frames (+ VIO) of a world over DDS at
each ``--rates`` camera rate (Hz; the recording's own rate is 3 Hz, so 10 Hz replays it 3.3x
faster). Per rate it reports:

* ``latency_ms_median``: the node's own per-frame latency from /diagnostics (worker: decode,
  render, NCC, gate/filter, publish);
* ``frames_received`` / ``frames_processed`` / ``dropped_busy`` (a frame replaced while the
  worker was busy) from /diagnostics, and the fixes published;
* ``peak_rss_mb``: VmHWM of the node process (/proc/<pid>/status) at the end, and VmRSS;
* ``cpu_cores``: CPU time of the node process (utime + stime, /proc/<pid>/stat) over the
  playback divided by its wall time (1.0 = one core busy); ``duty_cycle``: median latency x
  rate, the share of the time the worker is busy (< 1: it keeps up); ``cpu_ms_per_frame``: the
  node's CPU time from the start of the replay to the end of the drain over the frames it
  processed (its cost per frame without the waiting for a core that a loaded machine adds).

    .venv/bin/python bench/bench_node.py [--world .cache/worlds/offroad-11] [--frames 60]
        [--rates 3 10] [--renderer ipm|bevrender] [--model PATH] [--json OUT]

JSON (with command, git revision, CPU, date) goes to ``bench/results/node-<renderer>-<date>.json``
unless ``--json`` is given. The replaying process shares the machine's cores with the node.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
from pathlib import Path
import sys
import tempfile
import time
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))  # for test.ros_harness when run as a script

from bevrender_ros.calibration import load_cameras  # noqa: E402
from bevrender_ros.pipeline import localizer_status  # noqa: E402
from bevrender_ros.provenance import provenance  # noqa: E402
from bevrender_ros.recording import read_truth, RecordingTopics  # noqa: E402
from bevrender_ros.world_folder import WorldFolder  # noqa: E402
from test.ros_harness import (bag_messages, initialpose_msg, Peer, play,  # noqa: E402
                              start_node, stop_node)

NS = 1_000_000_000
CLOCK_TICKS = os.sysconf('SC_CLK_TCK')
#: Issue 6 targets for the node.
TARGET_PEAK_MB = 800.0


def proc_cpu_s(pid: int) -> float:
    """User + system CPU time of a process (s), from /proc/<pid>/stat."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS  # utime, stime (fields 14, 15)


def proc_memory_mb(pid: int) -> dict[str, float]:
    """VmHWM (peak resident) and VmRSS of a process (MB), from /proc/<pid>/status."""
    out = {}
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        key, _, value = line.partition(':')
        if key in ('VmHWM', 'VmRSS'):
            out[key] = int(value.split()[0]) / 1024.0  # kB -> MB
    return out


def _diag(peer: Peer) -> dict[str, str]:
    return localizer_status(peer.received.get('/diagnostics', []))


def select_messages(world: Path, frames: int) -> tuple[list[tuple[str, str, int, bytes]],
                                                       float, int]:
    """Camera + VIO messages of the first ``frames`` camera frames; the recording's camera rate
    (Hz) and the first camera stamp (ns)."""
    cameras = load_cameras(WorldFolder(world).cameras_path)
    topics = RecordingTopics.for_rig(cameras)
    messages = bag_messages(WorldFolder(world).bag_path, [*topics.cameras, topics.odom])
    first_cam = [t for topic, _, t, _ in messages if topic == topics.cameras[0]]
    if len(first_cam) < 2:
        raise ValueError(f'{world}: fewer than 2 camera frames')
    frames = min(frames, len(first_cam))
    end = first_cam[frames - 1] + (first_cam[1] - first_cam[0]) // 2
    native_hz = (len(first_cam) - 1) / ((first_cam[-1] - first_cam[0]) / NS)
    return [m for m in messages if m[2] <= end], native_hz, first_cam[0]


def run_rate(world: Path, messages: list[tuple[str, str, int, bytes]], native_hz: float,
             first_stamp: int, hz: float, params: dict[str, Any], workdir: Path) -> dict[str, Any]:
    """Start a node, replay at ``hz`` camera frames per second, return its measurements."""
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
    workdir.mkdir(parents=True, exist_ok=True)
    t_start = time.monotonic()
    node = start_node(workdir, **params)
    peer = Peer()
    try:
        peer.listen('/diagnostics', DiagnosticArray)
        peer.listen('/localizer/pose_fix', PoseStamped)
        if not peer.spin_until(lambda: bool(peer.received['/diagnostics']), 120.0):
            raise RuntimeError('node did not come up:\n' + (workdir / 'node.log').read_text())
        startup_s = time.monotonic() - t_start
        pub = peer.publisher('/initialpose', PoseWithCovarianceStamped)
        peer.spin_until(lambda: pub.get_subscription_count() > 0, 10.0)
        truth = read_truth(WorldFolder(world).bag_path)
        pub.publish(initialpose_msg(truth.lookup(first_stamp), first_stamp))
        peer.spin(0.5)
        cpu0, wall0 = proc_cpu_s(node.pid), time.monotonic()
        play(peer, messages, hz / native_hz)
        cpu1, wall1 = proc_cpu_s(node.pid), time.monotonic()
        peer.spin(3.0)  # the last frame, then a fresh /diagnostics
        cpu2 = proc_cpu_s(node.pid)
        memory = proc_memory_mb(node.pid)
        diag = _diag(peer)
        alive = node.poll() is None
        fixes = len(peer.received['/localizer/pose_fix'])
    finally:
        peer.close()
        code = stop_node(node)
    if not alive:
        raise RuntimeError(f'node died (code {code}):\n' + (workdir / 'node.log').read_text())

    def num(key: str) -> float:
        try:
            return float(diag[key])
        except (KeyError, ValueError):
            return float('nan')
    cores = (cpu1 - cpu0) / max(1e-9, wall1 - wall0)
    latency = num('latency_ms_median')
    return {
        'rate_hz': hz, 'replay_speed': hz / native_hz, 'playback_s': wall1 - wall0,
        'startup_s': startup_s, 'latency_ms_median': latency,
        'frames_received': int(num('frames_received')),
        'frames_processed': int(num('frames_processed')),
        'dropped_busy': int(num('dropped_busy')),
        'dropped_other': {k: int(float(v)) for k, v in diag.items()
                          if k.startswith('dropped_') and k != 'dropped_busy'},
        'fixes_published': fixes, 'peak_rss_mb': memory.get('VmHWM', float('nan')),
        'rss_mb_end': memory.get('VmRSS', float('nan')), 'cpu_cores': cores,
        'cpu_share_of_machine': cores / (os.cpu_count() or 1),
        'duty_cycle': latency * hz / 1e3,
        'cpu_ms_per_frame': 1e3 * (cpu2 - cpu0) / max(1, int(num('frames_processed'))),
        'diagnostics': diag,
    }


def write_record(record: dict[str, Any], out: Path | None, stem: str,
                 load_before: tuple[float, ...], load_after: tuple[float, ...]) -> Path:
    """Print the machine's load and write ``record`` as JSON to ``out``, by default
    ``bench/results/<stem>-<date>.json``; returns the path."""
    print(f'load average {load_before[0]:.2f} -> {load_after[0]:.2f} on {os.cpu_count()} cores')
    today = datetime.datetime.now(datetime.timezone.utc).date().isoformat()
    path = out or ROOT / 'bench' / 'results' / f'{stem}-{today}.json'
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record, indent=2) + '\n')
    print(f'wrote {path}')
    return path


def main(argv: list[str] | None = None) -> int:
    """Run the node bench; returns the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--world', type=Path, default=ROOT / '.cache' / 'worlds' / 'offroad-11')
    parser.add_argument('--frames', type=int, default=60, help='camera frames replayed per rate')
    parser.add_argument('--rates', type=float, nargs='+', default=[3.0, 10.0],
                        help='camera rates to replay at (Hz)')
    parser.add_argument('--renderer', choices=('ipm', 'bevrender'), default='ipm')
    parser.add_argument('--model', type=Path, help='exported model (renderer bevrender)')
    parser.add_argument('--search-m', type=float, default=200.0)
    parser.add_argument('--json', type=Path, help='output (default bench/results/node-...json)')
    args = parser.parse_args(argv)
    if args.renderer == 'bevrender' and not (args.model and args.model.is_file()):
        parser.error('--renderer bevrender needs --model PATH (an exported model)')
    world = args.world.resolve()
    params: dict[str, Any] = {'map_path': str(WorldFolder(world).map_path),
                              'cameras_file': str(WorldFolder(world).cameras_path),
                              'renderer': args.renderer, 'search_m': args.search_m}
    if args.model:
        params['model_path'] = str(args.model.resolve())
    messages, native_hz, first = select_messages(world, args.frames)
    n_frames = sum(1 for m in messages if m[0].endswith('image_raw')) // 3
    print(f'{args.renderer}: {n_frames} frames of {world.name} (recorded at {native_hz:.2f} Hz)'
          f', rates {args.rates} Hz', flush=True)
    load_before = os.getloadavg()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for hz in args.rates:
            print(f'  replaying at {hz:g} Hz ...', flush=True)
            rows.append(run_rate(world, messages, native_hz, first, hz, params,
                                 Path(tmp) / f'{hz:g}hz'))
            r = rows[-1]
            print(f'  {hz:5.1f} Hz: latency median {r["latency_ms_median"]:.1f} ms, received '
                  f'{r["frames_received"]}, processed {r["frames_processed"]}, dropped busy '
                  f'{r["dropped_busy"]}, peak RSS {r["peak_rss_mb"]:.0f} MB, CPU '
                  f'{r["cpu_cores"]:.2f} cores, {r["cpu_ms_per_frame"]:.0f} CPU ms/frame, '
                  f'duty cycle {r["duty_cycle"]:.2f}', flush=True)
    load_after = os.getloadavg()
    peak = max(r['peak_rss_mb'] for r in rows)
    fastest = max(rows, key=lambda r: r['rate_hz'])
    record = {
        'benchmark': 'node', 'provenance': provenance(), 'renderer': args.renderer,
        'model': params.get('model_path'), 'world': str(world), 'frames': n_frames,
        'recorded_hz': native_hz, 'search_m': args.search_m,
        'loadavg_before': load_before, 'loadavg_after': load_after, 'rates': rows,
        'targets': {
            f'peak memory <= {TARGET_PEAK_MB:.0f} MB': {'value_mb': peak,
                                                        'met': bool(peak <= TARGET_PEAK_MB)},
            f'no drops at {fastest["rate_hz"]:g} Hz': {
                'dropped_busy': fastest['dropped_busy'],
                'met': bool(fastest['dropped_busy'] == 0)}},
    }
    print(f'{"rate":>6} {"latency":>9} {"recv":>5} {"proc":>5} {"drop":>5} {"fixes":>6} '
          f'{"peak MB":>8} {"CPU cores":>9} {"CPU ms/fr":>9} {"duty":>5}')
    for r in rows:
        print(f'{r["rate_hz"]:4.0f}Hz {r["latency_ms_median"]:7.1f}ms {r["frames_received"]:5d} '
              f'{r["frames_processed"]:5d} {r["dropped_busy"]:5d} {r["fixes_published"]:6d} '
              f'{r["peak_rss_mb"]:8.0f} {r["cpu_cores"]:9.2f} {r["cpu_ms_per_frame"]:9.0f} '
              f'{r["duty_cycle"]:5.2f}')
    for key, value in record['targets'].items():
        print(f'target {key}: {"met" if value["met"] else "NOT met"} ({value})')
    write_record(record, args.json, f'node-{args.renderer}', load_before, load_after)
    return 0


if __name__ == '__main__':
    sys.exit(main())
