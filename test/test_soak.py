"""Soak (opt-in, ``pytest -m slow test/test_soak.py -s``): 20+ minutes of recording at 10x.

A 600-frame offroad world (200 s) is played ``SOAK_PASSES`` times (default 6: 20 min of
recording) at ``SOAK_RATE`` x real time (default 10) through the real node over DDS, as a looping
bag: each loop is a backward time jump that resets the node, which restarts from
``initial_pose``. Checked while it runs: no queue grows (sync queue, frames waiting for VIO) and
memory stays flat; at the end every image and frame is processed or counted as dropped.

Environment: ``SOAK_WORLD`` (a world folder; default ``.cache/soak/world600``, simulated when
missing, ~4 min), ``SOAK_PASSES``, ``SOAK_RATE``, ``SOAK_JSON`` (write the figures there).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
import time
from typing import Any

import pytest

from bevrender_ros.calibration import load_cameras
from bevrender_ros.pipeline import localizer_status
from bevrender_ros.recording import read_truth, RecordingTopics
from bevrender_ros.replay import message_class
from test.ros_harness import Peer, start_node, stop_node

pytestmark = pytest.mark.slow
rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
NS = 1_000_000_000
FRAME_DROPS = ('dropped_busy', 'dropped_decode', 'dropped_not_initialized', 'dropped_vio_stale',
               'dropped_error', 'dropped_reset')


def rss_kb(pid: int) -> int:
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1])
    raise AssertionError('no VmRSS')


def latest_diag(peer: Peer) -> dict[str, str]:
    return localizer_status(peer.received['/diagnostics'])


@pytest.fixture(scope='module')
def soak_world() -> Path:
    path = Path(os.environ.get('SOAK_WORLD', ROOT / '.cache' / 'soak' / 'world600'))
    if not (path / 'bag').exists():
        from bevrender_ros.sim.simulate import simulate
        simulate(path, preset='offroad', seed=21, frames=600, progress=False)
    return path


def test_soak_replay_at_10x_memory_flat_queues_bounded_everything_counted(
        soak_world: Path, tmp_path: Path) -> None:
    from rclpy.qos import qos_profile_sensor_data
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import get_typestore, Stores
    passes = int(os.environ.get('SOAK_PASSES', '6'))
    rate = float(os.environ.get('SOAK_RATE', '10'))
    cameras = load_cameras(soak_world / 'cameras.yaml')
    topics = RecordingTopics.for_rig(cameras)
    wanted = [*topics.cameras, topics.odom]
    truth = read_truth(soak_world / 'bag')
    first = truth.oldest_stamp_ns
    start_pose = truth.lookup(first)
    node = start_node(tmp_path, map_path=str(soak_world / 'map.tif'),
                      cameras_file=str(soak_world / 'cameras.yaml'), set_initial_pose=True,
                      initial_pose=[start_pose.x, start_pose.y, start_pose.yaw])
    peer = Peer()
    peer.listen('/diagnostics', DiagnosticArray)
    peer.listen('/localizer/pose_fix', PoseStamped)
    samples: list[dict[str, Any]] = []
    sent = {'images': 0, 'odom': 0}
    try:
        assert peer.spin_until(lambda: bool(peer.received['/diagnostics']), 60.0), \
            (tmp_path / 'node.log').read_text()
        rss_start = rss_kb(node.pid)
        typestore = get_typestore(Stores.ROS2_JAZZY)
        t_wall0 = time.monotonic()
        next_sample = t_wall0
        recording_s = 0.0
        with AnyReader([soak_world / 'bag'], default_typestore=typestore) as reader:
            conns = [c for c in reader.connections if c.topic in wanted]
            pubs = {c.topic: peer.publisher(c.topic, message_class(c.msgtype),
                                            qos_profile_sensor_data) for c in conns}
            for pub in pubs.values():
                peer.spin_until(lambda p=pub: p.get_subscription_count() > 0, 10.0)
            t_bag0 = reader.start_time
            duration_ns = reader.end_time - reader.start_time
            for loop in range(passes):
                loop_wall0 = t_wall0 + loop * (duration_ns + NS) * 1e-9 / rate
                for conn, t_ns, raw in reader.messages(conns):
                    due = loop_wall0 + (t_ns - t_bag0) * 1e-9 / rate
                    while (now := time.monotonic()) < due:
                        peer.executor.spin_once(timeout_sec=max(0.0, min(0.01, due - now)))
                    pubs[conn.topic].publish(bytes(raw))
                    sent['odom' if conn.topic == topics.odom else 'images'] += 1
                    if time.monotonic() >= next_sample:
                        next_sample += 5.0
                        peer.executor.spin_once(timeout_sec=0.0)
                        diag = latest_diag(peer)
                        if diag:
                            samples.append({'wall_s': time.monotonic() - t_wall0,
                                            'rss_kb': rss_kb(node.pid),
                                            **{k: int(v) for k, v in diag.items()
                                               if v.lstrip('-').isdigit()}})
                recording_s += duration_ns * 1e-9
        wall_s = time.monotonic() - t_wall0
        peer.spin(3.0)

        def counters() -> dict[str, int]:
            return {k: int(v) for k, v in latest_diag(peer).items() if v.lstrip('-').isdigit()}
        # Wait until no frame is in flight between the executor and the worker.
        peer.spin_until(lambda: counters()['frames_received'] == counters()['frames_processed']
                        + sum(counters()[k] for k in FRAME_DROPS), 10.0)
        diag = counters()
        rss_end = rss_kb(node.pid)
        alive = node.poll()
    finally:
        code = stop_node(node)
        fixes = len(peer.received['/localizer/pose_fix'])
        peer.close()
    assert alive is None, (tmp_path / 'node.log').read_text()
    warm = [s['rss_kb'] for s in samples if s['wall_s'] >= 30.0] or [rss_start]
    figures = {
        'passes': passes, 'rate': rate, 'recording_s': round(recording_s, 1),
        'wall_s': round(wall_s, 1), 'images_sent': sent['images'], 'odom_sent': sent['odom'],
        'rss_start_mb': round(rss_start / 1024, 1), 'rss_after_30s_mb': round(warm[0] / 1024, 1),
        'rss_max_mb': round(max([s['rss_kb'] for s in samples] + [rss_end]) / 1024, 1),
        'rss_end_mb': round(rss_end / 1024, 1), 'fixes_received': fixes, 'exit_code': code,
        'max_images_queued': max([s.get('images_queued', 0) for s in samples] + [0]),
        'max_frames_waiting_for_vio': max([s.get('frames_waiting_for_vio', 0)
                                           for s in samples] + [0]),
        **diag}
    print('\nSOAK ' + json.dumps(figures))
    if os.environ.get('SOAK_JSON'):
        Path(os.environ['SOAK_JSON']).write_text(json.dumps({'figures': figures,
                                                             'samples': samples}, indent=1))
    # Every input accounted for, at every stage.
    assert diag['frames_received'] == diag['frames_processed'] + sum(diag[k] for k in FRAME_DROPS)
    assert diag['frames_synchronised'] == (diag['frames_received'] + diag['dropped_no_odom']
                                           + diag['frames_waiting_for_vio'])
    assert diag['images_received'] == (3 * diag['frames_synchronised']
                                       + diag['dropped_unsynchronised'] + diag['images_queued'])
    assert diag['images_received'] <= sent['images']
    assert diag['images_received'] >= 0.9 * sent['images'], figures   # transport losses
    assert diag['frames_processed'] > 0 and diag['fixes_published'] > 0
    assert diag['resets'] >= passes - 1                                 # one per loop
    # No queue grows: bounded by construction, checked on every sample.
    sync_queue = 3 * 5
    assert all(s.get('images_queued', 0) <= sync_queue for s in samples)
    assert all(s.get('frames_waiting_for_vio', 0) <= 3 for s in samples)
    # Memory flat: after warm-up, the end is within 10 % (or 40 MB) of the first warm sample.
    assert rss_end <= max(warm[0] * 1.10, warm[0] + 40 * 1024), figures
    assert recording_s >= 20 * 60 * (passes / 6) - 5
