"""A seeded fuzz over real DDS: a hostile publisher on every input topic while a bag replays.

The node runs as its own process. While the tiny world (36 frames, 12 s) plays at real time (a
new frame only once the node's worker is idle, so a loaded machine does not drop frames), a
second participant publishes malformed messages on the node's own input topics: lying image
sizes, odd encodings, zero step, empty data, noise images, stamps seconds in the past, an hour
in the future or with nanosec beyond a second; VIO with NaN / Inf / 1e300, teleports, zero or
long quaternions, broken covariances, stray stamps; initial poses with NaN, a zero quaternion,
another frame, outside the map or with a broken covariance. Every class is drawn at random
(seeded), HOSTILE_HZ messages per second of recording, interleaved with the replay. The node
must stay up, publish nothing non-finite, count every class, and keep at least 90 % of the
fixes it gives without the attack (the same node on the same frames is exactly ``bevrender
evaluate``, see test_node.py), as accurately.

The opt-in variant (``pytest -m slow test/test_hostile.py``) does the same over a 50 s replay
(``HOSTILE_WORLD``, default ``.cache/hostile/world150``, simulated when missing).
"""

from __future__ import annotations

from dataclasses import replace

import math
import os
from pathlib import Path
import random
import time
from typing import Any

import numpy as np
import pytest

from bevrender_ros.calibration import load_cameras
from bevrender_ros.evaluation.runner import EvalSequence, evaluate_sequence
from bevrender_ros.recording import read_frames, read_truth, RecordingTopics
from test.ros_harness import bag_messages, DOMAIN_ID, ROS_TEST_PARAMS
from test.test_faults import Session, settled, stamp_of

rclpy = pytest.importorskip('rclpy')

from geometry_msgs.msg import PoseWithCovarianceStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.qos import qos_profile_sensor_data  # noqa: E402
from sensor_msgs.msg import Image  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
NS = 1_000_000_000
OUT = '/localizer/'
HOSTILE_HZ = 4.0
SEED = 14

IMAGE_CLASSES = ('lying_size', 'odd_encoding', 'zero_step', 'empty_data', 'noise', 'past',
                 'future', 'bad_nanosec')
ODOM_CLASSES = ('nan', 'inf', 'huge', 'teleport', 'zero_quaternion', 'long_quaternion',
                'bad_covariance', 'nan_covariance', 'past', 'future')
INITIAL_CLASSES = ('nan', 'zero_quaternion', 'wrong_frame', 'outside_map', 'huge_covariance')


class Hostile:
    """A second participant that publishes random malformed messages on the node's inputs."""

    def __init__(self, cameras: list[Any], seed: int) -> None:
        os.environ['ROS_DOMAIN_ID'] = DOMAIN_ID
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context, domain_id=int(DOMAIN_ID))
        self.node = rclpy.create_node('hostile', context=self.context)
        self.cameras = cameras
        self.rng = random.Random(seed)
        self.np_rng = np.random.default_rng(seed)
        self.images = [self.node.create_publisher(Image, c.topic, qos_profile_sensor_data)
                       for c in cameras]
        self.odom = self.node.create_publisher(Odometry, 'vio/odom', qos_profile_sensor_data)
        self.initial = self.node.create_publisher(PoseWithCovarianceStamped, 'initialpose', 10)
        self.now_ns = 0          # the bag time the replay reached (set by the replay)
        self.sent: dict[str, int] = {}
        self._next_ns: int | None = None

    def _stamp(self, msg: Any, offset_ns: int = 0) -> None:
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(self.now_ns + offset_ns, NS)

    def image(self, kind: str) -> Any:
        cam = self.cameras[self.rng.randrange(len(self.cameras))]
        h, w = cam.height, cam.width
        msg = Image(height=h, width=w, encoding='rgb8', step=w * 3)
        data = self.np_rng.integers(0, 256, h * w * 3, dtype=np.uint8).tobytes()
        self._stamp(msg)
        if kind == 'lying_size':
            msg.height, msg.width, msg.step = h * 40, w * 40, w * 120
        elif kind == 'odd_encoding':
            msg.encoding = self.rng.choice(['32FC1', 'bayer_rggb8', 'yuv422x', ''])
        elif kind == 'zero_step':
            msg.step = 0
        elif kind == 'empty_data':
            data = b''
        elif kind == 'past':
            self._stamp(msg, -int(self.rng.uniform(2.0, 10.0) * NS))
        elif kind == 'future':
            self._stamp(msg, 3600 * NS)
        elif kind == 'bad_nanosec':
            msg.header.stamp.nanosec = 1_500_000_000
        msg.data = data
        return self.images[self.cameras.index(cam)], msg

    def odometry(self, kind: str) -> Any:
        msg = Odometry()
        msg.header.frame_id, msg.child_frame_id = 'odom', 'base_link'
        self._stamp(msg)
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        p.x, p.y, q.w = self.rng.uniform(-50, 50), self.rng.uniform(-50, 50), 1.0
        if kind == 'nan':
            p.x = math.nan
        elif kind == 'inf':
            p.y = -math.inf
        elif kind == 'huge':
            p.x = 1e300
        elif kind == 'teleport':
            p.x += 5000.0
        elif kind == 'zero_quaternion':
            q.w = 0.0
        elif kind == 'long_quaternion':
            q.z = 1.5
        elif kind == 'bad_covariance':
            cov = np.eye(6)
            cov[0, 1] = cov[1, 0] = 3.0
            msg.pose.covariance = list(cov.reshape(-1))
        elif kind == 'nan_covariance':
            msg.pose.covariance = [math.nan] * 36
        elif kind == 'past':
            self._stamp(msg, -int(self.rng.uniform(2.0, 10.0) * NS))
        elif kind == 'future':
            self._stamp(msg, 3600 * NS)
        return self.odom, msg

    def initialpose(self, kind: str) -> Any:
        msg = PoseWithCovarianceStamped()
        msg.header.frame_id = 'map'
        self._stamp(msg)
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        p.x, p.y, q.w = 100.0, 100.0, 1.0
        cov = [0.0] * 36
        cov[0] = cov[7] = 4.0
        cov[35] = 0.01
        if kind == 'nan':
            p.x = math.nan
        elif kind == 'zero_quaternion':
            q.w = 0.0
        elif kind == 'wrong_frame':
            msg.header.frame_id = 'odom'
        elif kind == 'outside_map':
            p.x = 1e4
        elif kind == 'huge_covariance':
            cov[0] = 1e300
        msg.pose.covariance = cov
        return self.initial, msg

    def one(self) -> None:
        """Publish one random malformed message."""
        topic = self.rng.choice(['image', 'image', 'odom', 'odom', 'initialpose'])
        if topic == 'image':
            kind = self.rng.choice(IMAGE_CLASSES)
            pub, msg = self.image(kind)
        elif topic == 'odom':
            kind = self.rng.choice(ODOM_CLASSES)
            pub, msg = self.odometry(kind)
        else:
            kind = self.rng.choice(INITIAL_CLASSES)
            pub, msg = self.initialpose(kind)
        pub.publish(msg)
        self.sent[f'{topic}:{kind}'] = self.sent.get(f'{topic}:{kind}', 0) + 1

    def follow(self, t_ns: int, hz: float) -> None:
        """The replay reached bag time ``t_ns``: publish the messages due by then, ``hz`` per
        second of bag time (so the attack does not depend on the machine's speed)."""
        self.now_ns = t_ns
        if self._next_ns is None:
            self._next_ns = t_ns
        while self._next_ns <= t_ns:
            self.one()
            self._next_ns += int(NS / hz)

    def close(self) -> None:
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


def load_world(path: Path) -> dict[str, Any]:
    cameras = load_cameras(path / 'cameras.yaml')
    topics = RecordingTopics.for_rig(cameras)
    return {'path': path, 'cameras': cameras, 'frames': list(read_frames(path / 'bag', topics)),
            'truth': read_truth(path / 'bag'), 'topics': topics,
            'messages': bag_messages(path / 'bag', [*topics.cameras, topics.odom])}


def finite(msg: Any) -> bool:
    pose = msg.pose.pose if hasattr(msg.pose, 'pose') else msg.pose
    values = [pose.position.x, pose.position.y, pose.position.z, pose.orientation.x,
              pose.orientation.y, pose.orientation.z, pose.orientation.w]
    values += list(getattr(msg.pose, 'covariance', []))
    return all(math.isfinite(v) for v in values)


def run_attack(world: dict[str, Any], tmp_path: Path, rate: float,
               seed: int = SEED) -> dict[str, Any]:
    """Replay ``world`` at ``rate`` under attack; compare with the clean (offline) fixes."""
    # The node runs IPM on the plane of base_link (no dem_path), on the harness's parameters:
    # the same offline.
    plane = replace(EvalSequence.from_world(world['path']), dem_path=None)
    clean = evaluate_sequence(plane, ['ipm'], progress=False,
                              node_values=dict(ROS_TEST_PARAMS))['ipm'].records
    clean_fixes = {r.stamp_ns: r for r in clean if r.fix is not None}
    hostile = Hostile(world['cameras'], seed)
    try:
        with Session(world, tmp_path, diagnostics_period_s=0.1) as session:
            session.peer.listen(OUT + 'pose_fix_cov', PoseWithCovarianceStamped)
            session.initialpose(world['frames'][0].stamp_ns)
            cameras = set(world['topics'].cameras)
            last_image = [0]

            def idle(since_ns: int) -> bool:
                diags = session.peer.received['/diagnostics']
                return bool(diags) and stamp_of(diags[-1]) >= since_ns and \
                    settled(session.latest())

            def follow(topic: str, raw: bytes, t_ns: int) -> tuple[str, Any] | None:
                if topic in cameras and t_ns - last_image[0] > 150_000_000:
                    # Paced by the node: a new frame only once its worker is idle (by a status
                    # published after the last message), so that on a loaded machine frames
                    # are lost to the attack, not to a busy worker.
                    since = time.time_ns()
                    session.peer.spin_until(lambda: idle(since), 5.0)
                if topic in cameras:
                    last_image[0] = t_ns
                hostile.follow(t_ns, HOSTILE_HZ)
                return topic, raw
            from test import ros_harness
            ros_harness.play(session.peer, world['messages'], rate, follow)
            diag = session.diagnostics()
            received = {k: list(v) for k, v in session.peer.received.items()}
            alive = session.node is not None and session.node.poll() is None
    finally:
        hostile.close()
    fixes = received[OUT + 'pose_fix']
    truth = world['truth']

    def error(m: Any) -> float:
        gt = truth.lookup(stamp_of(m))
        return math.hypot(m.pose.position.x - gt.x, m.pose.position.y - gt.y)
    clean_errors = [r.truth.distance_to(r.fix) for r in clean_fixes.values()]
    return {'diag': diag, 'received': received, 'alive': alive, 'sent': hostile.sent,
            'fixes': len(fixes), 'clean_fixes': len(clean_fixes),
            'median_error': float(np.median([error(m) for m in fixes])) if fixes else math.inf,
            'max_error': max((error(m) for m in fixes), default=math.inf),
            'clean_median_error': float(np.median(clean_errors)),
            'clean_max_error': max(clean_errors)}


def check_attack(out: dict[str, Any], expect_every_class: bool) -> None:
    diag, received = out['diag'], out['received']
    assert out['alive']
    for topic in ('pose_fix', 'pose_fix_cov', 'filtered_pose'):
        assert all(finite(m) for m in received[OUT + topic]), topic
    summary = {k: out[k] for k in ('fixes', 'clean_fixes', 'median_error', 'max_error',
                                   'clean_median_error', 'clean_max_error')}
    print('\nhostile:', summary, 'sent', sum(out['sent'].values()), 'messages')
    print('counters:', {k: diag[k] for k in sorted(diag)})
    # A noise image with a valid header is a plausible image, which no check can refuse: its
    # frame renders noise, and the supervisor's window then differs for a few frames (tiny
    # world, seed 14: 3 noise images, 3 fixes lost and 1 gained, all in frames 2-5). Each may
    # cost one fix; beyond that, 10 %.
    plausible = out['sent'].get('image:noise', 0)
    assert out['fixes'] >= out['clean_fixes'] - max(0.1 * out['clean_fixes'], plausible), \
        (summary, diag)
    assert out['median_error'] <= out['clean_median_error'] * 1.1 + 0.25, (summary, diag)
    assert out['max_error'] <= max(10.0, out['clean_max_error'] * 1.1 + 0.5), summary
    assert diag['resets'] == 0 and diag['callback_errors'] == 0, diag
    assert diag['clock_jumps_forward'] == 0 and diag['outputs_non_finite'] == 0, diag
    # Every class that was sent was counted somewhere precise.
    sent = {k.split(':')[0] for k in out['sent']}
    assert 'odom' in sent and 'image' in sent
    assert diag['bad_odometry'] > 0 and diag['odometry_bad_covariance'] > 0, diag
    assert diag['images_rejected'] + diag['dropped_decode'] > 0, diag
    assert diag['dropped_stale'] > 0 and diag['initialpose_rejected'] > 0, diag
    if expect_every_class:
        assert diag['odometry_out_of_bounds'] > 0 and diag['odometry_too_fast'] > 0, diag


@pytest.fixture(scope='module')
def tiny(tiny_world: Path) -> dict[str, Any]:
    return load_world(tiny_world)


def test_hostile_publisher_on_every_input_during_a_replay(tiny: dict[str, Any],
                                                          tmp_path: Path) -> None:
    out = run_attack(tiny, tmp_path, rate=1.0)
    check_attack(out, expect_every_class=False)
    assert sum(out['sent'].values()) >= 40


@pytest.mark.slow
def test_hostile_publisher_soak_over_a_50_s_replay(tmp_path: Path) -> None:
    path = Path(os.environ.get('HOSTILE_WORLD', ROOT / '.cache' / 'hostile' / 'world150'))
    if not (path / 'bag').exists():
        from bevrender_ros.sim.simulate import simulate
        simulate(path, preset='offroad', seed=22, frames=150, map_size_m=500.0, progress=False)
    out = run_attack(load_world(path), tmp_path, rate=1.0, seed=SEED + 1)
    check_attack(out, expect_every_class=True)
    assert sum(out['sent'].values()) >= 180
