"""``bevrender demo``: the whole product on the bundled synthetic world, as separate processes.

1. Generate (once, cached) a synthetic off-road world: aerial map, calibration, rosbag2 bag.
2. Start the ``localizer`` node and ``bevrender replay`` as two processes that talk over DDS on a
   private ROS domain; this process records the node's outputs.
3. Stop everything cleanly, score the fixes against the ground truth of the bag, print the
   table (node vs VIO alone) and write a trajectory plot.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import time
from typing import Any

import numpy as np

from bevrender_ros.dds import use_large_image_profile
from bevrender_ros.evaluation.metrics import error_stats
from bevrender_ros.geometry import SE2
from bevrender_ros.pipeline import localizer_status
from bevrender_ros.params import NETWORK_MATCHING, yaml_template
from bevrender_ros.paths import resolve_resource, resource_arg
from bevrender_ros.world_folder import WorldFolder

DEMO_SEED = 7
DEMO_FRAMES = 300
#: The network the package ships (resolved by :func:`bevrender_ros.paths.resolve_resource`).
SHIPPED_MODEL = 'package://bevrender_ros/models/bevrender_offroad.pt'


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``demo`` subcommand."""
    p = sub.add_parser(
        'demo', help='simulate a world, run node + replayer over DDS, print the metrics',
        description='Run the localizer node on a synthetic off-road world: the world is made '
                    'once (cached), the node and the bag replayer run as separate processes '
                    'on a private ROS_DOMAIN_ID, and the fixes are scored against ground truth.')
    p.add_argument('--world', type=Path, default=Path('.cache/demo_world'),
                   help='where the demo world is (made if missing; default %(default)s)')
    p.add_argument('--frames', type=int, default=DEMO_FRAMES, help='frames of a new world')
    p.add_argument('--seed', type=int, default=DEMO_SEED, help='seed of a new world')
    p.add_argument('--renderer', default='ipm', choices=('ipm', 'ipm-accum', 'bevrender'),
                   help='BEV renderer of the node (default %(default)s)')
    p.add_argument('--model', type=resource_arg, default=None,
                   help='TorchScript model for --renderer bevrender (absolute, '
                        f'package://PKG/PATH or relative; default {SHIPPED_MODEL})')
    p.add_argument('--rate', type=float, default=2.0, help='replay speed (default 2x)')
    p.add_argument('--domain-id', type=int, default=None,
                   help='ROS_DOMAIN_ID for the demo (default: a free one from the PID)')
    p.add_argument('--out', type=Path, default=None,
                   help='folder for the results (default: WORLD/demo_results)')
    p.set_defaults(func=run)


def _ensure_world(world: Path, frames: int, seed: int) -> None:
    if WorldFolder(world).has_recording() and WorldFolder(world).map_path.exists():
        print(f'demo: using the cached world in {world}')
        return
    from bevrender_ros.sim.simulate import simulate
    print(f'demo: generating a synthetic world in {world} ({frames} frames, seed {seed})')
    simulate(world, preset='offroad', seed=seed, frames=frames)


#: How long the demo waits for the node to load the map (and model) and subscribe.
NODE_START_TIMEOUT_S = 60.0


def _executable(name: str) -> str:
    """A console script of this environment (the venv's bin, next to the interpreter)."""
    candidate = Path(sys.executable).parent / name
    return str(candidate) if candidate.exists() else name


def _model(args: argparse.Namespace) -> Path | str:
    """The model the node loads: --model, the shipped one for the network, else none."""
    if args.model is not None:
        return args.model
    return resolve_resource(SHIPPED_MODEL) if args.renderer == 'bevrender' else ''


def run(args: argparse.Namespace) -> int:
    """Execute ``bevrender demo``."""
    from bevrender_ros.calibration import load_cameras
    from bevrender_ros.recording import read_truth, RecordingTopics
    from bevrender_ros.sim.simulate import SimError
    world = args.world
    try:
        _ensure_world(world, args.frames, args.seed)
    except SimError as exc:
        print(f'demo: {exc}', file=sys.stderr)
        return 2
    out = args.out or world / 'demo_results'
    out.mkdir(parents=True, exist_ok=True)
    truth = read_truth(WorldFolder(world).bag_path)
    first_stamp = truth.oldest_stamp_ns
    start = truth.lookup(first_stamp) if first_stamp is not None else None
    if start is None or first_stamp is None:
        print('demo: the world has no ground truth', file=sys.stderr)
        return 2
    params = out / 'localizer.yaml'
    params.write_text(yaml_template({
        'map_path': str(WorldFolder(world).map_path.resolve()),
        'cameras_file': str(WorldFolder(world).cameras_path.resolve()),
        'renderer': args.renderer, 'model_path': str(_model(args)),
        'set_initial_pose': True, 'initial_pose': [start.x, start.y, start.yaw],
        'initial_pose_stamp': first_stamp * 1e-9,  # the truth's stamp, not the first image's
        # The network is matched with the settings chosen for it (localizer_bevrender.yaml).
        **(NETWORK_MATCHING if args.renderer == 'bevrender' else {})}))
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(args.domain_id if args.domain_id is not None
                               else 100 + os.getpid() % 100)
    env.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    use_large_image_profile()  # this process records the outputs over DDS too
    env.update({k: v for k, v in os.environ.items() if k == 'FASTRTPS_DEFAULT_PROFILES_FILE'})
    node = subprocess.Popen([_executable('localizer'), '--ros-args', '--params-file',
                             str(params), '-p', 'use_sim_time:=true'], env=env)
    records: dict[str, list[tuple[int, SE2]]] = {'fix': [], 'filtered': []}
    try:
        recorder = _Recorder(env['ROS_DOMAIN_ID'], records)
        # The node subscribes to its inputs once it has loaded the map (and model): frames
        # played before that are lost, and a loaded machine can take longer than a fixed wait.
        topics = RecordingTopics.for_rig(load_cameras(WorldFolder(world).cameras_path))
        inputs = [*topics.cameras, topics.odom]
        deadline = time.monotonic() + NODE_START_TIMEOUT_S
        while not recorder.subscribed(inputs) and node.poll() is None \
                and time.monotonic() < deadline:
            recorder.spin(0.2)
        if node.poll() is not None:
            print(f'demo: the localizer exited with code {node.returncode}', file=sys.stderr)
            return 2
        if not recorder.subscribed(inputs):
            print(f'demo: the localizer did not subscribe to {inputs} within '
                  f'{NODE_START_TIMEOUT_S:.0f} s', file=sys.stderr)
            return 2
        t0 = time.monotonic()
        replay = subprocess.Popen([_executable('bevrender'), 'replay',
                                   str(WorldFolder(world).bag_path),
                                   '--clock', '--rate', str(args.rate),
                                   '--wait-for', *inputs], env=env)
        while replay.poll() is None:
            recorder.spin(0.2)
        if replay.returncode != 0:
            print(f'demo: the replayer failed with code {replay.returncode}', file=sys.stderr)
            return 2
        recorder.spin(2.0)  # the last frames are still being processed
        wall = time.monotonic() - t0
        diagnostics = recorder.last_diagnostics
        recorder.close()
    finally:
        if node.poll() is None:
            node.send_signal(signal.SIGINT)
            try:
                node.wait(timeout=10)
            except subprocess.TimeoutExpired:
                node.kill()
    return _report(records, truth, world, out, wall, diagnostics)


class _Recorder:
    """Subscribes to the node's outputs in this process (its own rclpy context)."""

    def __init__(self, domain_id: str, records: dict[str, list[tuple[int, SE2]]]) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseWithCovarianceStamped
        from bevrender_ros.messages import pose_to_se2
        from bevrender_ros.sync import stamp_to_ns
        self._rclpy = rclpy
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context, domain_id=int(domain_id))
        self.node = rclpy.create_node('bevrender_demo_recorder', context=self.context)
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.last_diagnostics: dict[str, str] = {}

        def keep(name: str) -> Any:
            return lambda msg: records[name].append((stamp_to_ns(msg.header.stamp),
                                                     pose_to_se2(msg.pose.pose)))
        self.node.create_subscription(PoseWithCovarianceStamped, '/localizer/pose_fix_cov',
                                      keep('fix'), 50)
        self.node.create_subscription(PoseWithCovarianceStamped, '/localizer/filtered_pose',
                                      keep('filtered'), 50)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 10)

    def subscribed(self, topics: list[str]) -> bool:
        """Whether every topic has a subscriber in the ROS graph (the node's, once it is up)."""
        return all(self.node.count_subscribers(t) > 0 for t in topics)

    def _on_diag(self, msg: Any) -> None:
        self.last_diagnostics = localizer_status([msg]) or self.last_diagnostics

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self._rclpy.shutdown(context=self.context)


def _report(records: dict[str, list[tuple[int, SE2]]], truth: Any, world: Path, out: Path,
            wall_s: float, diagnostics: dict[str, str]) -> int:
    from bevrender_ros.maps import load_map
    from bevrender_ros.recording import read_frames, RecordingTopics
    from bevrender_ros.calibration import load_cameras
    # Score per camera frame, as evaluate does: frames without a fix count as misses.
    cameras = load_cameras(WorldFolder(world).cameras_path)
    frames = list(read_frames(WorldFolder(world).bag_path, RecordingTopics.for_rig(cameras)))
    fixes = dict(records['fix'])
    filtered = dict(records['filtered'])
    gt0 = truth.lookup(frames[0].stamp_ns)
    correction = gt0 @ frames[0].odom_pose.inverse()
    rows: dict[str, list[float | None]] = {'node fixes': [], 'node filtered': [], 'VIO alone': []}
    for frame in frames:
        gt = truth.lookup(frame.stamp_ns)
        if gt is None:
            continue
        fix, filt = fixes.get(frame.stamp_ns), filtered.get(frame.stamp_ns)
        rows['node fixes'].append(fix.distance_to(gt) if fix else None)
        rows['node filtered'].append(filt.distance_to(gt) if filt else None)
        rows['VIO alone'].append((correction @ frame.odom_pose).distance_to(gt))
    print()
    print(f'{"estimate":<15} {"frames":>6} {"published":>9} {"APE mean ± std (m)":>19} '
          f'{"median":>7} {"match %":>8}')
    summary = {}
    for name, errors in rows.items():
        s = error_stats(errors)
        summary[name] = s.to_dict()
        mean = '-' if s.estimates == 0 else f'{s.mean_m:.2f} ± {s.std_m:.2f}'
        median = '-' if s.estimates == 0 else f'{s.median_m:.2f}'
        print(f'{name:<15} {s.frames:>6} {s.estimates:>9} {mean:>19} {median:>7} '
              f'{100 * s.match_rate:>8.1f}')
    print(f'\nreplay + localization took {wall_s:.1f} s wall; node diagnostics: '
          + ', '.join(f'{k}={v}' for k, v in diagnostics.items()
                      if k.startswith(('frames', 'dropped', 'fixes', 'latency'))))
    plot = out / 'demo_trajectory.png'
    _plot(plot, load_map(WorldFolder(world).map_path), frames, truth, correction, fixes, filtered)
    (out / 'demo_results.json').write_text(json.dumps(
        {'summary': summary, 'wall_s': wall_s, 'diagnostics': diagnostics}, indent=2))
    print(f'trajectory plot: {plot}\nresults: {out / "demo_results.json"}')
    return 0 if rows['node fixes'] and any(e is not None for e in rows['node fixes']) else 1


def _plot(path: Path, geo_map: Any, frames: list[Any], truth: Any, correction: SE2,
          fixes: dict[int, SE2], filtered: dict[int, SE2]) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    gt = np.array([[p.x, p.y] for p in (truth.lookup(f.stamp_ns) for f in frames) if p])
    vio = np.array([[p.x, p.y] for p in (correction @ f.odom_pose for f in frames)])
    fx = np.array([[p.x, p.y] for p in fixes.values()]).reshape(-1, 2)
    fl = np.array([[p.x, p.y] for _, p in sorted(filtered.items())]).reshape(-1, 2)
    allxy = np.vstack([gt, vio])
    x0, y0 = allxy.min(axis=0) - 40
    x1, y1 = allxy.max(axis=0) + 40
    (u0, v1), (u1, v0) = geo_map.map_to_pixel(np.array([[x0, y0], [x1, y1]]))
    u0, v0 = max(int(u0), 0), max(int(v0), 0)
    fig, ax = plt.subplots(figsize=(8, 8))
    ax.imshow(geo_map.image[v0:int(v1) + 1, u0:int(u1) + 1], extent=(x0, x1, y0, y1))
    ax.plot(gt[:, 0], gt[:, 1], 'k-', lw=2, label='ground truth')
    ax.plot(vio[:, 0], vio[:, 1], 'r--', lw=1.5, label='VIO alone')
    ax.scatter(fx[:, 0], fx[:, 1], s=6, c='tab:green', label='node: per-frame fixes')
    ax.plot(fl[:, 0], fl[:, 1], '-', c='tab:blue', lw=1.2, label='node: filtered')
    ax.set_xlabel('map x (m, east)')
    ax.set_ylabel('map y (m, north)')
    ax.set_title('bevrender demo: localizer node on a replayed synthetic world')
    ax.legend(loc='best')
    ax.set_aspect('equal')
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
