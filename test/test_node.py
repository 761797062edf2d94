"""The localizer node over real DDS: replayed synthetic recordings in, fixes out.

The node runs as its own process (the console script), the test is a second rclpy participant
on a private ROS_DOMAIN_ID that plays the bag and records the outputs.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bevrender_ros.calibration import load_cameras
from bevrender_ros.evaluation.runner import EvalSequence, evaluate_sequence
from bevrender_ros.images import decode_image, jpeg_bytes
from bevrender_ros.params import IPM_MATCHING
from bevrender_ros.pipeline import localizer_status
from bevrender_ros.recording import read_frames, read_truth, RecordingTopics
from test.conftest import installed_env
from test.ros_harness import bag_messages, initialpose_msg, Peer, play, start_node, stop_node

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped  # noqa: E402
from sensor_msgs.msg import CompressedImage, Image  # noqa: E402
from std_msgs.msg import Float32  # noqa: E402

NS = 1_000_000_000
OUT = '/localizer/'


@pytest.fixture(scope='module')
def world(tiny_world: Path) -> dict[str, Any]:
    """The tiny world with its frames, truth and the messages to play."""
    cameras = load_cameras(tiny_world / 'cameras.yaml')
    topics = RecordingTopics.for_rig(cameras)
    frames = list(read_frames(tiny_world / 'bag', topics))
    truth = read_truth(tiny_world / 'bag')
    return {'path': tiny_world, 'frames': frames, 'truth': truth, 'topics': topics,
            'messages': bag_messages(tiny_world / 'bag', [*topics.cameras, topics.odom])}


def _params(world: dict[str, Any], **extra: Any) -> dict[str, Any]:
    return {'map_path': str(world['path'] / 'map.tif'),
            'cameras_file': str(world['path'] / 'cameras.yaml'), **extra}


def _stamp(msg: Any) -> int:
    return msg.header.stamp.sec * NS + msg.header.stamp.nanosec


def _diag(peer: Peer) -> dict[str, str]:
    return localizer_status(peer.received.get('/diagnostics', []))


#: The frame-level outcomes besides frames_processed (pipeline.Counters).
FRAME_DROPS = ('dropped_busy', 'dropped_decode', 'dropped_not_initialized', 'dropped_vio_stale',
               'dropped_error', 'dropped_reset')


def _worked_off(diag: dict[str, str]) -> bool:
    """Every frame received so far was processed or dropped (none waits in the queue)."""
    if not diag:
        return False
    handled = int(diag['frames_processed']) + sum(int(diag[k]) for k in FRAME_DROPS)
    return handled >= int(diag['frames_received'])


def _run(world: dict[str, Any], tmp_path: Path, *, rate: float = 2.0, listen_bev: bool = False,
         transform: Any = None, passes: int = 1, initialpose: bool = True,
         executable: Path | None = None, params_file: Path | None = None,
         env: dict[str, str] | None = None, **params: Any
         ) -> tuple[Peer, dict[str, str], int | None]:
    """Start a node, play the recording ``passes`` times, return the peer and diagnostics."""
    node = start_node(tmp_path, executable, params_file, env, **_params(world, **params))
    peer = Peer()
    try:
        for topic, kind in (('pose_fix', PoseStamped), ('match_score', Float32),
                            ('pose_fix_cov', PoseWithCovarianceStamped),
                            ('filtered_pose', PoseWithCovarianceStamped)):
            peer.listen(OUT + topic, kind)
        if listen_bev:
            peer.listen(OUT + 'bev_image', Image)
        peer.listen('/diagnostics', DiagnosticArray)
        assert peer.spin_until(lambda: bool(peer.received['/diagnostics']), 30.0), \
            (tmp_path / 'node.log').read_text()
        for _ in range(passes):
            if initialpose:
                pub = peer.publisher('/initialpose', PoseWithCovarianceStamped)
                peer.spin_until(lambda: pub.get_subscription_count() > 0, 5.0)
                first = world['frames'][0].stamp_ns
                pub.publish(initialpose_msg(world['truth'].lookup(first), first))
                peer.spin(0.3)
            play(peer, world['messages'], rate, transform)
        # Let the worker work off queued frames (slow on a loaded machine), then one more
        # diagnostics period so that the last outputs and counts have arrived.
        peer.spin(1.5)
        peer.spin_until(lambda: _worked_off(_diag(peer)), 60.0)
        peer.spin(1.5)
        diag = _diag(peer)
        alive = node.poll()
    except BaseException:
        peer.close()
        stop_node(node)
        raise
    code = stop_node(node)
    peer.close()
    assert alive is None, f'node died (code {code}):\n' + (tmp_path / 'node.log').read_text()
    return peer, diag, code


def test_fixes_on_every_topic_match_offline_evaluation(world: dict[str, Any],
                                                       tmp_path: Path) -> None:
    # frame_queue_size: every frame waits for the worker (the same frames as offline, however
    # loaded the machine); the default newest-wins hand-over is tested below. On the world's
    # DEM, as evaluate runs a world: the VIO tilt reaches the renderer from the odometry
    # messages as from the bag.
    # And with the IPM's own matching (its cross-check on the green share).
    peer, diag, _ = _run(world, tmp_path, frame_queue_size=2 * len(world['frames']),
                         dem_path=str(world['path'] / 'dem.tif'), **IPM_MATCHING)
    fixes = peer.received[OUT + 'pose_fix']
    covs = peer.received[OUT + 'pose_fix_cov']
    scores = peer.received[OUT + 'match_score']
    filtered = peer.received[OUT + 'filtered_pose']
    frame_stamps = [f.stamp_ns for f in world['frames']]
    assert int(diag['frames_processed']) == len(frame_stamps), diag
    assert int(diag['terrain_frames']) == len(frame_stamps) and diag['flat_ground_frames'] == '0'
    assert 'ground the terrain of' in (tmp_path / 'node.log').read_text()
    assert int(diag['dropped_busy']) == 0 and int(diag['bev_images_published']) == 0
    assert len(fixes) == len(covs) == len(scores) == int(diag['fixes_published']) > 0
    assert [_stamp(m) for m in filtered] == frame_stamps
    assert [_stamp(m) for m in fixes] == [_stamp(m) for m in covs]
    assert all(m.header.frame_id == 'map' for m in fixes + covs + filtered)
    assert all(np.isfinite(m.pose.covariance).all() and m.pose.covariance[0] > 0 for m in covs)
    # Same core, same frames: the node's fixes are what `bevrender evaluate` computes.
    runs = evaluate_sequence(EvalSequence.from_world(world['path']), ['ipm'], progress=False,
                             node_values={})  # the node's defaults for renderer ipm
    offline = {r.stamp_ns: r for r in runs['ipm'].records}
    offline_fixes = {s: r.fix for s, r in offline.items() if r.fix is not None}
    assert sorted(offline_fixes) == [_stamp(m) for m in fixes]
    for msg, score in zip(fixes, scores):
        ref = offline[_stamp(msg)]
        assert msg.pose.position.x == pytest.approx(ref.fix.x, abs=1e-6)
        assert msg.pose.position.y == pytest.approx(ref.fix.y, abs=1e-6)
        assert score.data == pytest.approx(ref.score, abs=1e-5)
    for msg in filtered:
        ref = offline[_stamp(msg)].filtered
        assert (msg.pose.pose.position.x, msg.pose.pose.position.y) == pytest.approx(
            (ref.x, ref.y), abs=1e-6)
    # Accurate, as evaluate says.
    errors = [offline[_stamp(m)].truth.distance_to(offline[_stamp(m)].fix) for m in fixes]
    assert np.median(errors) < 3.0


def test_compressed_images_and_bev_image_on_demand(world: dict[str, Any],
                                                   tmp_path: Path) -> None:
    def compress(topic: str, raw: bytes, _t_ns: int) -> tuple[str, Any] | None:
        if 'image_raw' not in topic:
            return topic, raw
        from rclpy.serialization import deserialize_message
        image = deserialize_message(raw, Image)
        out = CompressedImage(header=image.header, format='jpeg')
        out.data = jpeg_bytes(decode_image(image), 95)
        return topic + '/compressed', out
    # Real time (3 Hz): JPEG decoding and the BEV image cost more per frame.
    peer, diag, _ = _run(world, tmp_path, rate=1.0, listen_bev=True, transform=compress,
                         image_transport='compressed')
    # Every frame is processed or counted (a busy worker may drop one on a loaded machine).
    processed, busy = int(diag['frames_processed']), int(diag['dropped_busy'])
    assert processed + busy == int(diag['frames_received']) == len(world['frames'])
    assert processed >= 0.75 * len(world['frames'])
    assert len(peer.received[OUT + 'pose_fix']) > 0
    bevs = peer.received[OUT + 'bev_image']
    assert bevs and bevs[0].encoding == 'rgb8' and bevs[0].header.frame_id == 'base_link'
    assert (bevs[0].height, bevs[0].width) == (224, 224)
    assert int(diag['bev_images_published']) == len(bevs)


def test_missing_camera_is_reported_then_recovers_and_loop_resets(world: dict[str, Any],
                                                                  tmp_path: Path) -> None:
    half = world['frames'][len(world['frames']) // 2].stamp_ns
    silent = world['topics'].cameras[2]

    def drop_right_camera_early(topic: str, raw: bytes, t_ns: int) -> tuple[str, Any] | None:
        return None if topic == silent and t_ns < half else (topic, raw)

    gt = world['truth'].lookup(world['frames'][0].stamp_ns)
    peer, diag, code = _run(world, tmp_path, transform=drop_right_camera_early, passes=2,
                            initialpose=False, set_initial_pose=True,
                            initial_pose=[gt.x, gt.y, gt.yaw],
                            frame_queue_size=2 * len(world['frames']))
    assert int(diag['dropped_unsynchronised']) > 0, diag
    assert int(diag['resets']) >= 1, diag  # the second pass jumps back in time
    truth = world['truth']
    filtered = peer.received[OUT + 'filtered_pose']
    stamps = [_stamp(m) for m in filtered]
    loop = next(i for i in range(1, len(stamps)) if stamps[i] < stamps[i - 1])
    first, second = filtered[:loop], filtered[loop:]
    # Until the right camera starts there are no frames; from then on, every frame.
    assert min(_stamp(m) for m in first) >= half
    assert len(first) == sum(f.stamp_ns >= half for f in world['frames'])
    # The loop reset is clean: the second pass reproduces the first exactly.
    assert [_stamp(m) for m in second] == [_stamp(m) for m in first]
    for a, b in zip(first, second):
        assert (a.pose.pose.position.x, a.pose.pose.position.y) == pytest.approx(
            (b.pose.pose.position.x, b.pose.pose.position.y), abs=1e-6)
    fixes = peer.received[OUT + 'pose_fix']
    assert any(_stamp(m) >= half for m in fixes), 'no fixes after the camera came back'

    def error(m: Any) -> float:
        gt = truth.lookup(_stamp(m))
        return math.hypot(m.pose.pose.position.x - gt.x, m.pose.pose.position.y - gt.y)
    # Still localized (the paper's match threshold); accuracy itself is the first test's job.
    assert max(error(m) for m in first) < 10.0
    assert code == 0


def test_installed_localizer_with_the_shipped_config_localizes(
        world: dict[str, Any], colcon_install: Path, tmp_path: Path) -> None:
    """After colcon build: install/.../lib/bevrender_ros/localizer + share/.../localizer.yaml."""
    exe = colcon_install / 'bevrender_ros' / 'lib' / 'bevrender_ros' / 'localizer'
    shipped = colcon_install / 'bevrender_ros' / 'share' / 'bevrender_ros' / 'config' / \
        'localizer.yaml'
    # frame_queue_size: every frame waits for the worker. The shipped network takes about
    # 160 ms a frame here and more on a loaded CI machine: with the newest-wins hand-over of
    # the shipped file most frames were dropped busy there, and the fused surface with them.
    # With the world's DEM, as its benchmark runs: the network's fused fixes are cross-checked
    # against an IPM render of the frame, which needs the terrain on this hilly world; on this
    # 12 s drive they start after the first ~20 frames (fusion and the estimate's confirmation).
    peer, diag, code = _run(world, tmp_path, executable=exe, params_file=shipped,
                            env=installed_env(colcon_install),
                            frame_queue_size=2 * len(world['frames']),
                            dem_path=str(world['path'] / 'dem.tif'))
    fixes = peer.received[OUT + 'pose_fix']
    assert int(diag['frames_processed']) == int(diag['frames_received']) == len(world['frames'])
    assert len(fixes) >= 3, str(diag)
    # Every frame without a fix is counted under a named reason (the supervisor's included).
    reasons = dict(item.split(': ') for item in diag['rejection_reasons'].split(', ') if item)
    assert all(reasons) and sum(map(int, reasons.values())) == int(diag['fixes_rejected'])
    assert len(fixes) + int(diag['fixes_rejected']) == len(world['frames'])
    truth = world['truth']
    errors = [math.hypot(m.pose.position.x - truth.lookup(_stamp(m)).x,
                         m.pose.position.y - truth.lookup(_stamp(m)).y) for m in fixes]
    assert np.median(errors) < 3.0 and code == 0


@pytest.mark.parametrize('override, message', [
    ({'map_path': '/nonexistent/map.tif'}, 'map file does not exist'),
    ({'dem_path': '/nonexistent/dem.tif'}, 'DEM file does not exist'),
    ({'search_m': 'far'}, 'parameter search_m: expected a number'),
    ({'renderer': 'bevrender', 'model_path': '/nonexistent/model.pt'}, 'model.pt'),
])
def test_bad_configuration_stops_start_up_with_one_line(world: dict[str, Any], tmp_path: Path,
                                                        override: dict[str, Any],
                                                        message: str) -> None:
    node = start_node(tmp_path, **_params(world, **override))
    code = node.wait(timeout=60)
    log = (tmp_path / 'node.log').read_text()
    assert code == 2, log
    assert message in log and 'Traceback' not in log, log
