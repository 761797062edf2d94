"""``bevrender demo``: the whole product on the bundled synthetic world, as separate processes.

1. Generate (once, cached) a synthetic off-road world: aerial map, calibration, rosbag2 bag
   with JPEG images (``DEMO_FRAMES`` frames at ``DEMO_CAMERA_RATE_HZ``, VIO drifting
   ``DEMO_VIO_DRIFT`` % of the distance).
2. Start the ``localizer`` node (the shipped network by default) and ``bevrender replay`` as two
   processes that talk over DDS on a private ROS domain; this process records the node's
   outputs. Frames queue for the node, which catches up after the replay. Meanwhile a
   spawned process runs the other renderer (IPM beside the network) offline through the same
   core, on the other core of a 2-core machine.
3. Stop everything cleanly, score everything against the ground truth of the bag, print the
   table and write the figure (:mod:`bevrender_ros.demo_plot`).
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor
import json
import multiprocessing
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
from bevrender_ros.geometry import BevGeometry, SE2
from bevrender_ros.images import decode_image
from bevrender_ros.messages import pose_to_se2
from bevrender_ros.pipeline import localizer_status
from bevrender_ros.sync import stamp_to_ns
from bevrender_ros.params import SHIPPED_MODEL, yaml_template
from bevrender_ros.paths import resolve_resource, resource_arg
from bevrender_ros.world_folder import WorldFolder

DEMO_SEED = 7
#: The demo world: 160 s of driving (about 500 m) with VIO drifting 2 % of the distance
#: (``simulate --vio-drift``), the cameras at 1.5 Hz (240 frames; the node's 5 s window then
#: holds 8 of them), on a 500 m map with JPEG images, so that a fresh clone makes it in about
#: 75 s on 2 cores and the node works the frames off in about 80 s.
DEMO_FRAMES = 240
DEMO_CAMERA_RATE_HZ = 1.5
DEMO_VIO_DRIFT = 2.0
DEMO_MAP_SIZE_M = 500.0
DEMO_IMAGE_FORMAT = 'jpeg'
#: Replay speed (frames queue for the node, which catches up after the replay).
DEMO_RATE = 4.0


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
    p.add_argument('--renderer', default='bevrender', choices=('ipm', 'ipm-accum', 'bevrender'),
                   help='BEV renderer of the node (default %(default)s: the shipped network; '
                        'the table adds the other of ipm / bevrender, run offline)')
    p.add_argument('--model', type=resource_arg, default=None,
                   help='TorchScript model for --renderer bevrender (absolute, '
                        f'package://PKG/PATH or relative; default {SHIPPED_MODEL})')
    p.add_argument('--vio-drift', type=float, default=DEMO_VIO_DRIFT,
                   help='VIO drift of a new world, %% of distance (default %(default)s)')
    p.add_argument('--camera-rate', type=float, default=DEMO_CAMERA_RATE_HZ,
                   help='camera frame rate of a new world, Hz (default %(default)s)')
    p.add_argument('--rate', type=float, default=DEMO_RATE,
                   help='replay speed (default %(default)sx)')
    p.add_argument('--no-baseline', action='store_true',
                   help='skip the other renderer, run offline on the same world for the table')
    p.add_argument('--domain-id', type=int, default=None,
                   help='ROS_DOMAIN_ID for the demo (default: a free one from the PID)')
    p.add_argument('--out', type=Path, default=None,
                   help='folder for the results (default: WORLD/demo_results)')
    p.set_defaults(func=run)


#: What :func:`_ensure_world` compares, in the order of :func:`_world_settings`.
WORLD_SETTINGS = ('seed', 'frames', 'vio_drift_percent', 'camera_rate_hz', 'image_format')


def _world_settings(meta: dict[str, Any]) -> tuple[Any, ...]:
    """What a world was made with (:data:`WORLD_SETTINGS`), from its ``world.yaml``."""
    return (meta.get('seed'), meta.get('frames'), (meta.get('vio') or {}).get('drift_percent'),
            (meta.get('timing') or {}).get('camera_rate_hz'), meta.get('image_format', 'raw'))


def _ensure_world(world: Path, frames: int, seed: int, vio_drift: float,
                  camera_rate_hz: float) -> None:
    """Make the demo world unless the folder holds one made with these settings."""
    folder = WorldFolder(world)
    wanted = (seed, frames, vio_drift, camera_rate_hz, DEMO_IMAGE_FORMAT)
    if folder.has_recording() and folder.map_path.exists():
        meta = folder.meta()
        made = _world_settings(meta)
        if not meta or (made == wanted and folder.dem_path.is_file()):
            print(f'demo: using the cached world in {world}')
            return
        if made == wanted:
            print(f'demo: the world in {world} has no DEM (made before 2026-12-21); making it '
                  'anew')
        else:
            print(f'demo: the world in {world} was made with seed, frames, drift, rate, format '
                  f'{made}; making it anew')
    from bevrender_ros.sim.simulate import simulate
    print(f'demo: generating a synthetic world in {world} ({frames} frames at '
          f'{camera_rate_hz:g} Hz, seed {seed}, VIO drift {vio_drift:g} %), once')
    simulate(world, preset='offroad', seed=seed, frames=frames, vio_drift=vio_drift,
             camera_rate_hz=camera_rate_hz, map_size_m=DEMO_MAP_SIZE_M,
             image_format=DEMO_IMAGE_FORMAT)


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


def _node_values(world: Path, renderer: str, model: Path | str, start: SE2,
                 first_stamp_ns: int) -> dict[str, Any]:
    """The node's parameters for the demo with ``renderer``; the rest are its defaults."""
    folder = WorldFolder(world)
    jpeg = folder.meta().get('image_format') == 'jpeg'
    return {
        'map_path': str(folder.map_path.resolve()),
        'cameras_file': str(folder.cameras_path.resolve()),
        'dem_path': str(folder.dem_path.resolve()) if folder.dem_path.is_file() else '',
        'image_transport': 'compressed' if jpeg else 'raw',
        'renderer': renderer, 'model_path': str(model),
        'set_initial_pose': True, 'initial_pose': [start.x, start.y, start.yaw],
        'initial_pose_stamp': first_stamp_ns * 1e-9,  # the truth's stamp, not the first image's
    }  # the rest, matching included, are the node's defaults for the renderer


def run(args: argparse.Namespace) -> int:
    """Execute ``bevrender demo``."""
    from bevrender_ros.calibration import load_cameras
    from bevrender_ros.recording import (read_frames, read_truth, recorded_camera_topic,
                                         RecordingTopics)
    from bevrender_ros.sim.simulate import SimError
    world = args.world
    try:
        _ensure_world(world, args.frames, args.seed, args.vio_drift, args.camera_rate)
    except SimError as exc:
        print(f'demo: {exc}', file=sys.stderr)
        return 2
    folder = WorldFolder(world)
    out = args.out or world / 'demo_results'
    out.mkdir(parents=True, exist_ok=True)
    truth = read_truth(folder.bag_path)
    first_stamp = truth.oldest_stamp_ns
    start = truth.lookup(first_stamp) if first_stamp is not None else None
    if start is None or first_stamp is None:
        print('demo: the world has no ground truth', file=sys.stderr)
        return 2
    topics = RecordingTopics.for_rig(load_cameras(folder.cameras_path))
    frames = list(read_frames(folder.bag_path, topics))
    panel_stamp = frames[len(frames) // 2].stamp_ns  # the frame shown as cameras | BEV | map
    params = out / 'localizer.yaml'
    # Every frame waits for the worker (a bag replay faster than the node: it catches up
    # after the replay instead of dropping frames; a live vehicle keeps the default of 1).
    params.write_text(yaml_template({**_node_values(world, args.renderer, _model(args), start,
                                                    first_stamp),
                                     'frame_queue_size': len(frames)}))
    # The other renderer runs offline meanwhile, in its own (spawned: no rclpy, no fork of
    # this process's threads) process, on the second core of a 2-core machine.
    baseline_pool = None if args.no_baseline else ProcessPoolExecutor(
        1, mp_context=multiprocessing.get_context('spawn'))
    baseline_job = None if baseline_pool is None else baseline_pool.submit(
        _baseline, world, args.renderer, args.model, start, first_stamp)
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(args.domain_id if args.domain_id is not None
                               else 100 + os.getpid() % 100)
    env.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    use_large_image_profile()  # this process records the outputs over DDS too
    env.update({k: v for k, v in os.environ.items() if k == 'FASTRTPS_DEFAULT_PROFILES_FILE'})
    node = subprocess.Popen([_executable('localizer'), '--ros-args', '--params-file',
                             str(params), '-p', 'use_sim_time:=true'], env=env)
    try:
        recorder = _Recorder(env['ROS_DOMAIN_ID'], panel_stamp)
        # The node subscribes to its inputs once it has loaded the map (and model): frames
        # played before that are lost, and a loaded machine can take longer than a fixed wait.
        recorded = set(folder.meta().get('topics') or ())
        inputs = [*(recorded_camera_topic(recorded, t) for t in topics.cameras), topics.odom]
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
        replay = subprocess.Popen([_executable('bevrender'), 'replay', str(folder.bag_path),
                                   '--clock', '--rate', str(args.rate),
                                   '--wait-for', *inputs], env=env)
        while replay.poll() is None:
            recorder.spin(0.2)
        if replay.returncode != 0:
            print(f'demo: the replayer failed with code {replay.returncode}', file=sys.stderr)
            return 2
        recorder.wait_until_idle(len(frames))  # the node works off the frames still queued
        wall = time.monotonic() - t0
        recorder.close()
    finally:
        if node.poll() is None:
            node.send_signal(signal.SIGINT)
            try:
                node.wait(timeout=10)
            except subprocess.TimeoutExpired:
                node.kill()
        if baseline_pool is not None:
            if baseline_job is not None and not baseline_job.done():
                print('demo: waiting for the offline baseline')
            baseline_pool.shutdown(wait=True, cancel_futures=True)
    baseline = None
    if baseline_job is not None:
        other, poses = baseline_job.result()
        baseline = other, {stamp: SE2(*pose) for stamp, pose in poses.items()}
    from bevrender_ros.renderers import make_renderer
    model = _model(args)
    geometry = make_renderer(args.renderer, load_cameras(folder.cameras_path),
                             Path(model) if model else None).geometry
    return _report(recorder, baseline, truth, frames, world, out, wall, args.renderer, geometry)


def _baseline(world: Path, renderer: str, model: Path | str | None, start: SE2,
              first_stamp_ns: int) -> tuple[str, dict[int, tuple[float, float, float]]]:
    """The other renderer than ``renderer`` over the same world, offline through the node's
    core (the same localizer the node builds, from the same initial pose): its name and its
    filtered pose ``(x, y, yaw)`` per frame stamp (ns)."""
    from bevrender_ros.evaluation.runner import EvalSequence, evaluate_sequence
    other = 'ipm' if renderer == 'bevrender' else 'bevrender'
    model = model or resolve_resource(SHIPPED_MODEL)
    print(f'demo: {other} over the same world, offline, for comparison (beside the node)')
    values = _node_values(world, other, model, start, first_stamp_ns)
    runs = evaluate_sequence(EvalSequence.from_world(world), [other], node_values=values,
                             progress=False)
    print(f'demo: {other} done')
    return other, {r.stamp_ns: r.filtered.as_tuple() for r in runs[other].records}


class _Recorder:
    """Subscribes to the node's outputs in this process (its own rclpy context): fixes with
    their covariance, the filtered pose, the last diagnostics and one BEV image."""

    def __init__(self, domain_id: str, panel_stamp_ns: int) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseWithCovarianceStamped
        from sensor_msgs.msg import Image
        self._rclpy = rclpy
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context, domain_id=int(domain_id))
        self.node = rclpy.create_node('bevrender_demo_recorder', context=self.context)
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.last_diagnostics: dict[str, str] = {}
        #: stamp (ns) -> (fix ``T_map_base``, its ``(2, 2)`` x/y covariance in m^2).
        self.fixes: dict[int, tuple[SE2, np.ndarray]] = {}
        #: stamp (ns) -> filtered ``T_map_base``.
        self.filtered: dict[int, SE2] = {}
        #: The node's BEV of the frame nearest ``panel_stamp_ns``: (stamp, (N, N, 3) RGB).
        self.bev: tuple[int, np.ndarray] | None = None
        self._panel_stamp = panel_stamp_ns
        self.node.create_subscription(PoseWithCovarianceStamped, '/localizer/pose_fix_cov',
                                      self._on_fix, 50)
        self.node.create_subscription(PoseWithCovarianceStamped, '/localizer/filtered_pose',
                                      self._on_filtered, 50)
        self.node.create_subscription(Image, '/localizer/bev_image', self._on_bev, 5)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 10)

    def _on_fix(self, msg: Any) -> None:
        cov = np.asarray(msg.pose.covariance, float).reshape(6, 6)[:2, :2]
        self.fixes[stamp_to_ns(msg.header.stamp)] = (pose_to_se2(msg.pose.pose), cov)

    def _on_filtered(self, msg: Any) -> None:
        self.filtered[stamp_to_ns(msg.header.stamp)] = pose_to_se2(msg.pose.pose)

    def _on_bev(self, msg: Any) -> None:
        stamp = stamp_to_ns(msg.header.stamp)
        best = None if self.bev is None else abs(self.bev[0] - self._panel_stamp)
        if best is None or abs(stamp - self._panel_stamp) < best:
            self.bev = (stamp, decode_image(msg))

    def wait_until_idle(self, frames: int, quiet_s: float = 3.0, limit_s: float = 300.0
                        ) -> None:
        """Spin until the node has published a filtered pose for all ``frames`` frames, or none
        arrived for ``quiet_s`` (it dropped some), at most ``limit_s``; then until the
        diagnostics that follow the last frame."""
        end = time.monotonic() + limit_s
        count, since = -1, time.monotonic()
        while time.monotonic() < end and time.monotonic() - since < quiet_s \
                and len(self.filtered) < frames:
            self.spin(0.2)
            if len(self.filtered) != count:
                count, since = len(self.filtered), time.monotonic()
        self.spin(1.5)  # diagnostics after the last frame (published every second)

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


def _report(recorder: _Recorder, baseline: tuple[str, dict[int, SE2]] | None, truth: Any,
            frames: list[Any], world: Path, out: Path, wall_s: float, renderer: str,
            geometry: BevGeometry) -> int:
    """Score per camera frame, as evaluate does (frames without an estimate count as misses),
    print the table, write the JSON and the figure; 0 when the node published fixes."""
    gt0 = truth.lookup(frames[0].stamp_ns)
    correction = gt0 @ frames[0].odom_pose.inverse()
    fixes = {s: pose for s, (pose, _) in recorder.fixes.items()}
    estimates: dict[str, dict[int, SE2]] = {
        f'node fixes ({renderer})': fixes, f'node filtered ({renderer})': recorder.filtered}
    if baseline is not None:
        estimates[f'{baseline[0]} filtered (offline)'] = baseline[1]
    estimates['VIO alone'] = {f.stamp_ns: correction @ f.odom_pose for f in frames}
    errors: dict[str, list[float | None]] = {name: [] for name in estimates}
    for frame in frames:
        gt = truth.lookup(frame.stamp_ns)
        if gt is None:
            continue
        for name, poses in estimates.items():
            pose = poses.get(frame.stamp_ns)
            errors[name].append(pose.distance_to(gt) if pose else None)
    print()
    print(f'{"estimate":<28} {"frames":>6} {"published":>9} {"APE mean ± std (m)":>19} '
          f'{"median":>7} {"max":>6}')
    summary = {}
    for name, errs in errors.items():
        st = error_stats(errs)
        summary[name] = st.to_dict()
        mean = '-' if st.estimates == 0 else f'{st.mean_m:.2f} ± {st.std_m:.2f}'
        median = '-' if st.estimates == 0 else f'{st.median_m:.2f}'
        worst = '-' if st.estimates == 0 else f'{st.max_m:.2f}'
        print(f'{name:<28} {st.frames:>6} {st.estimates:>9} {mean:>19} {median:>7} {worst:>6}')
    diagnostics = recorder.last_diagnostics
    print(f'\nreplay + localization took {wall_s:.1f} s wall; node diagnostics: '
          + ', '.join(f'{k}={v}' for k, v in diagnostics.items()
                      if k.startswith(('frames', 'dropped', 'fixes', 'latency', 'state'))))
    plot = out / 'demo_trajectory.png'
    from bevrender_ros.demo_plot import plot_demo
    plot_demo(plot, world, frames, truth, correction, recorder.fixes, estimates, recorder.bev,
              geometry)
    from bevrender_ros.provenance import provenance
    (out / 'demo_results.json').write_text(json.dumps(
        {'provenance': provenance(),
         'world': {'path': str(world), **dict(zip(WORLD_SETTINGS, _world_settings(
             WorldFolder(world).meta())))},
         'summary': summary, 'wall_s': wall_s, 'diagnostics': diagnostics}, indent=2))
    print(f'figure: {plot}\nresults: {out / "demo_results.json"}')
    return 0 if fixes else 1
