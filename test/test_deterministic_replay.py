"""Replaying a world into the node gives the same fixes every time (issue 15, point 5).

``bevrender replay --wait-for`` loses no message to discovery, and ``initial_pose`` holds at a
stamp (the first image's, or ``initial_pose_stamp``) instead of at whichever VIO message came
first. Three replays of the tiny world: two into one node (the second is a backward jump, a
restart of the recording, so ``initial_pose`` is re-applied) and one into a fresh node:
identical fixes, stamp for stamp, the initial pose anchored at the first image every time,
every VIO message of the bag received in every pass (``odometry_received``: a message lost
under load would change the interpolated VIO poses, CI stop 32).
"""

from __future__ import annotations

import os
from pathlib import Path
import subprocess
from typing import Any

import pytest

from bevrender_ros.calibration import load_cameras
from bevrender_ros.pipeline import localizer_status
from bevrender_ros.recording import open_recording, read_frames, read_truth, RecordingTopics
from test.ros_harness import Peer, ros_env, start_node, stop_node, VENV_BIN

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402

NS = 1_000_000_000
FIX = '/localizer/pose_fix'
#: Replay speed; real time, or slower on a machine too loaded for the worker to keep up.
RATE = os.environ.get('REPLAY_TEST_RATE', '1')


def replay(world: Path, topics: list[str]) -> None:
    result = subprocess.run(
        [str(VENV_BIN / 'bevrender'), 'replay', str(world / 'bag'), '--rate', RATE,
         '--wait-for', *topics, '--wait-timeout', '60'],
        env=ros_env(), capture_output=True, text=True, timeout=180)
    assert result.returncode == 0, result.stdout + result.stderr
    assert 'playing anyway' not in result.stderr, result.stderr


def fixes(peer: Peer, since: int) -> list[tuple[int, float, float]]:
    return [(m.header.stamp.sec * NS + m.header.stamp.nanosec, m.pose.position.x,
             m.pose.position.y) for m in peer.received[FIX][since:]]


def message_count(bag: Path, topic: str) -> int:
    """Messages of ``topic`` in the recording ``bag``."""
    reader = open_recording(bag)
    try:
        return sum(c.msgcount for c in reader.connections if c.topic == topic)
    finally:
        reader.close()


def settle(peer: Peer) -> dict[str, str]:
    """Spin until every received frame was processed or dropped."""
    def done() -> bool:
        d = localizer_status(peer.received['/diagnostics'])
        return bool(d) and int(d['frames_received']) == int(d['frames_processed']) + sum(
            int(d[k]) for k in d if k.startswith('dropped_') and k not in (
                'dropped_no_odom', 'dropped_unsynchronised', 'dropped_stale'))
    peer.spin(2.0)
    peer.spin_until(done, 10.0)
    return localizer_status(peer.received['/diagnostics'])


def test_replaying_a_world_twice_gives_identical_fixes(tiny_world: Path, tmp_path: Path) -> None:
    cameras = load_cameras(tiny_world / 'cameras.yaml')
    rec = RecordingTopics.for_rig(cameras)
    topics = [*rec.cameras, rec.odom]
    frames = list(read_frames(tiny_world / 'bag', rec))
    # initial_pose holds at the first image's stamp (the earliest camera of the first frame).
    first = min(m.header.stamp.sec * NS + m.header.stamp.nanosec for m in frames[0].images)
    gt = read_truth(tiny_world / 'bag').lookup(first)
    vio_sent = message_count(tiny_world / 'bag', rec.odom)
    params: dict[str, Any] = {'map_path': str(tiny_world / 'map.tif'),
                              'cameras_file': str(tiny_world / 'cameras.yaml'),
                              'set_initial_pose': True, 'initial_pose': [gt.x, gt.y, gt.yaw],
                              # Every frame waits for the worker, however loaded the machine.
                              'frame_queue_size': 2 * len(frames)}
    peer = Peer()
    peer.listen(FIX, PoseStamped)
    peer.listen('/diagnostics', DiagnosticArray)
    runs: list[list[tuple[int, float, float]]] = []
    try:
        for node_params, passes in ((params, 2), (params, 1)):
            node_dir = tmp_path / f'node{len(runs)}'
            node_dir.mkdir()
            peer.received['/diagnostics'].clear()
            node = start_node(node_dir, **node_params)
            try:
                assert peer.spin_until(lambda: bool(peer.received['/diagnostics']), 30.0), \
                    (node_dir / 'node.log').read_text()
                vio_before = 0
                for _ in range(passes):
                    since = len(peer.received[FIX])
                    replay(tiny_world, topics)
                    diag = settle(peer)
                    runs.append(fixes(peer, since))
                    # Identical fixes need identical inputs: no VIO message lost on the way.
                    vio = int(diag['odometry_received'])
                    assert vio - vio_before == vio_sent, (vio - vio_before, vio_sent)
                    vio_before = vio
                    # Identical fixes need every frame processed: the queue holds them all.
                    assert int(diag['dropped_busy']) == 0, diag
                log = (node_dir / 'node.log').read_text()
                assert node.poll() is None, log
            finally:
                stop_node(node)
        assert int(diag['frames_received']) == len(frames), diag
    finally:
        peer.close()
    assert len(runs[0]) > len(frames) // 3
    # Every run anchored at the first image (checked first: another anchor moves every fix).
    anchors = [line.rsplit(' at ', 1)[1] for node in ('node0', 'node2')
               for line in (tmp_path / node / 'node.log').read_text().splitlines()
               if 'initial pose set' in line]
    assert anchors == [f'{first * 1e-9:.3f} s'] * 3, anchors
    # The same node after the loop, and a fresh node: bit for bit (to 1e-6 m).
    for index, run in enumerate(runs[1:], 1):
        assert [s for s, *_ in run] == [s for s, *_ in runs[0]], index
        worst = max(max(abs(x - x0), abs(y - y0))
                    for (_, x, y), (_, x0, y0) in zip(run, runs[0]))
        assert worst <= 1e-6, (index, worst)
    assert 'the recording restarted: re-applying initial_pose' in \
        (tmp_path / 'node0' / 'node.log').read_text()
