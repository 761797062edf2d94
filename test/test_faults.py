"""Faults over real DDS: VIO outage, forward time jump, SIGKILL + restart, corrupt images.

The node runs as its own process; the test plays the tiny world (36 frames = 12 s) with the
fault injected and checks, from the node's outputs and /diagnostics, that nothing is published
from bad input, that every frame is processed or counted as dropped, and that the node
localizes again after the fault.
"""

from __future__ import annotations

import math
from pathlib import Path
import subprocess
from typing import Any, Callable

import pytest

from bevrender_ros.calibration import load_cameras
from bevrender_ros.pipeline import localizer_status
from bevrender_ros.recording import read_frames, read_truth, RecordingTopics
from bevrender_ros.replay import message_class
from test.ros_harness import bag_messages, initialpose_msg, Peer, play, start_node, stop_node

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402

NS = 1_000_000_000
OUT = '/localizer/'
RATE = 2.0
SLOP_NS = 50_000_000
#: Node counters that, with frames_processed, add up to frames_received.
FRAME_DROPS = ('dropped_busy', 'dropped_decode', 'dropped_not_initialized', 'dropped_vio_stale',
               'dropped_error', 'dropped_reset')


@pytest.fixture(scope='module')
def world(tiny_world: Path) -> dict[str, Any]:
    cameras = load_cameras(tiny_world / 'cameras.yaml')
    topics = RecordingTopics.for_rig(cameras)
    return {'path': tiny_world, 'frames': list(read_frames(tiny_world / 'bag', topics)),
            'truth': read_truth(tiny_world / 'bag'), 'topics': topics,
            'messages': bag_messages(tiny_world / 'bag', [*topics.cameras, topics.odom])}


def stamp_of(msg: Any) -> int:
    return msg.header.stamp.sec * NS + msg.header.stamp.nanosec


class Session:
    """One node process and the test peer that plays to it and records its outputs."""

    def __init__(self, world: dict[str, Any], tmp_path: Path, **params: Any) -> None:
        self.world, self.tmp_path = world, tmp_path
        self.params = {'map_path': str(world['path'] / 'map.tif'),
                       'cameras_file': str(world['path'] / 'cameras.yaml'), **params}
        self.peer = Peer()
        for topic, kind in (('pose_fix', PoseStamped),
                            ('filtered_pose', PoseWithCovarianceStamped)):
            self.peer.listen(OUT + topic, kind)
        self.peer.listen('/diagnostics', DiagnosticArray)
        self.node: subprocess.Popen[str] | None = None
        self.start()

    @property
    def log(self) -> str:
        return (self.tmp_path / 'node.log').read_text()

    def start(self) -> None:
        """Start a node and wait for its first diagnostics (earlier ones are forgotten)."""
        self.peer.received['/diagnostics'].clear()
        self.node = start_node(self.tmp_path, **self.params)
        assert self.peer.spin_until(lambda: bool(self.peer.received['/diagnostics']), 30.0), \
            self.log

    def initialpose(self, stamp_ns: int) -> None:
        pub = self.peer.publisher('/initialpose', PoseWithCovarianceStamped)
        self.peer.spin_until(lambda: pub.get_subscription_count() > 0, 5.0)
        pub.publish(initialpose_msg(self.world['truth'].lookup(stamp_ns), stamp_ns))
        self.peer.spin(0.3)

    def play(self, transform: Callable[[str, bytes, int], tuple[str, Any] | None] | None = None,
             messages: list[Any] | None = None) -> None:
        play(self.peer, messages or self.world['messages'], RATE, transform)

    def subscriber_gids(self) -> dict[str, set[bytes]]:
        """Per input topic (cameras, odometry), the endpoint GIDs of its subscriptions as the
        peer's graph sees them."""
        topics = [*self.world['topics'].cameras, self.world['topics'].odom]
        return {t: {bytes(info.endpoint_gid)
                    for info in self.peer.node.get_subscriptions_info_by_topic(t)}
                for t in topics}

    def wait_for_new_subscribers(self, old: dict[str, set[bytes]], timeout: float = 30.0
                                 ) -> None:
        """Spin until every input topic has a subscription that ``old`` did not have: a
        restarted node's. A killed node's endpoints outlive it in the graph until their lease
        expires, so a publisher's subscription count alone does not say the new one matched."""
        assert self.peer.spin_until(
            lambda: all(gids - old[t] for t, gids in self.subscriber_gids().items()), timeout), \
            (self.subscriber_gids(), self.log)

    def latest(self) -> dict[str, int]:
        values = localizer_status(self.peer.received['/diagnostics'])
        if not values:
            raise AssertionError('no diagnostics')
        return {k: int(v) for k, v in values.items() if v.lstrip('-').isdigit()}

    def diagnostics(self, settle_s: float = 2.5) -> dict[str, int]:
        """Latest counters once the last frame was processed (none in flight)."""
        self.peer.spin(settle_s)
        self.peer.spin_until(lambda: settled(self.latest()), 8.0)
        return self.latest()

    def stamps(self, topic: str) -> list[int]:
        return [stamp_of(m) for m in self.peer.received[OUT + topic]]

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> int:
        """Stop the node and the peer; the node must have lived and logged no traceback."""
        alive = self.node is not None and self.node.poll() is None
        code = stop_node(self.node) if self.node is not None else 0
        self.peer.close()
        assert alive, f'node died (code {code}):\n{self.log}'
        assert 'Traceback' not in self.log, self.log
        return code


def settled(diag: dict[str, int]) -> bool:
    """No frame in flight between the executor and the worker."""
    return diag['frames_received'] == diag['frames_processed'] + sum(diag[k] for k in FRAME_DROPS)


def assert_accounted(diag: dict[str, int], images_sent: int | None = None) -> None:
    """processed + dropped = received, at every stage."""
    assert settled(diag), diag
    assert diag['frames_synchronised'] == (diag['frames_received'] + diag['dropped_no_odom']
                                           + diag['frames_waiting_for_vio']), diag
    assert diag['images_received'] == (3 * diag['frames_synchronised']
                                       + diag['dropped_unsynchronised']
                                       + diag['images_queued']), diag
    if images_sent is not None:
        # Images refused on arrival (not of the calibrated layout) never reach the sync.
        assert diag['images_received'] + diag['images_rejected'] == images_sent, diag


def images_in(messages: list[Any], world: dict[str, Any]) -> int:
    return sum(topic in world['topics'].cameras for topic, *_ in messages)


def restamp(raw: bytes, msgtype: str, offset_ns: int) -> Any:
    msg = deserialize_message(raw, message_class(msgtype))
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_of(msg) + offset_ns, NS)
    return msg


def max_error(world: dict[str, Any], fixes: list[Any], offset_ns: int = 0) -> float:
    truth = world['truth']
    return max(math.hypot(m.pose.position.x - truth.lookup(stamp_of(m) - offset_ns).x,
                          m.pose.position.y - truth.lookup(stamp_of(m) - offset_ns).y)
               for m in fixes)


def test_vio_outage_stops_fixes_counts_the_frames_and_fixes_resume(world: dict[str, Any],
                                                                   tmp_path: Path) -> None:
    stamps = [f.stamp_ns for f in world['frames']]
    gap0, gap1 = stamps[8], stamps[20]                        # 4 s without VIO
    odom = world['topics'].odom

    def vio_outage(topic: str, raw: bytes, t_ns: int) -> tuple[str, Any] | None:
        return None if topic == odom and gap0 <= t_ns < gap1 else (topic, raw)
    with Session(world, tmp_path) as session:
        session.initialpose(stamps[0])
        session.play(vio_outage)
        diag = session.diagnostics()
    assert_accounted(diag, images_in(world['messages'], world))
    assert diag['dropped_no_odom'] + diag['dropped_vio_stale'] >= 10, diag
    outputs = session.stamps('filtered_pose') + session.stamps('pose_fix')
    # Nothing published for frames VIO never covered (a margin of one VIO period at the edges).
    assert not [s for s in outputs if gap0 + SLOP_NS < s < gap1 - SLOP_NS]
    assert any(s < gap0 for s in session.stamps('filtered_pose'))
    after = [m for m in session.peer.received[OUT + 'pose_fix'] if stamp_of(m) >= gap1]
    assert after, 'no fixes after VIO resumed'
    assert max_error(world, after) < 10.0


def test_forward_time_jump_drops_the_frames_across_it_and_localizes_again(
        world: dict[str, Any], tmp_path: Path) -> None:
    stamps = [f.stamp_ns for f in world['frames']]
    types = {topic: msgtype for topic, msgtype, *_ in world['messages']}
    odom = world['topics'].odom
    odom_stamps = {stamp_of(deserialize_message(raw, message_class(types[topic])))
                   for topic, _, _, raw in world['messages'] if topic == odom}
    # The clock jumps 1 ms after a frame that falls between two VIO ticks: that frame's images
    # carry the old time, the VIO that would cover it the new one (by header stamp).
    straddling = next(s for s in stamps[15:] if s not in odom_stamps)
    jump_at, jump = straddling + 1_000_000, 60 * NS

    def jump_forward(topic: str, raw: bytes, _t_ns: int) -> tuple[str, Any] | None:
        msg = deserialize_message(raw, message_class(types[topic]))
        return (topic, restamp(raw, types[topic], jump)) if stamp_of(msg) >= jump_at \
            else (topic, raw)
    with Session(world, tmp_path) as session:
        session.initialpose(stamps[0])
        session.play(jump_forward)
        diag = session.diagnostics()
    assert_accounted(diag, images_in(world['messages'], world))
    assert diag['resets'] == 0, diag                   # forward: no reset, the prior carries on
    assert diag['dropped_no_odom'] >= 1, diag
    assert straddling not in session.stamps('filtered_pose')
    filtered = session.stamps('filtered_pose')
    assert not [s for s in filtered if jump_at + SLOP_NS < s < jump_at + jump - SLOP_NS]
    after = [m for m in session.peer.received[OUT + 'pose_fix'] if stamp_of(m) >= jump_at + jump]
    assert after, 'no fixes after the time jump'
    assert max_error(world, after, offset_ns=jump) < 10.0
    assert diag['frames_processed'] + diag['dropped_busy'] >= len(stamps) - 2, diag


def test_sigkill_and_restart_mid_recording_recovers_from_the_next_frames(
        world: dict[str, Any], tmp_path: Path) -> None:
    stamps = [f.stamp_ns for f in world['frames']]
    half = stamps[len(stamps) // 2]
    first = [m for m in world['messages'] if m[2] < half]
    second = [m for m in world['messages'] if m[2] >= half]
    with Session(world, tmp_path, set_initial_pose=False) as session:
        session.initialpose(stamps[0])
        session.play(messages=first)
        session.peer.spin(1.0)
        assert session.node is not None
        old_subscribers = session.subscriber_gids()
        session.node.kill()                           # SIGKILL: no shutdown handler runs
        assert session.node.wait(timeout=10) == -9
        before_kill = len(session.peer.received[OUT + 'filtered_pose'])
        assert before_kill > 0
        session.start()                               # a fresh process, no state
        session.wait_for_new_subscribers(old_subscribers)
        session.peer.spin(1.5)                        # let the new node match the publishers
        restart_frame = next(s for s in stamps if s >= half)
        session.initialpose(restart_frame)
        session.play(messages=second)
        diag = session.diagnostics()
    assert_accounted(diag)
    # Images sent while the new process was still being discovered may be lost in transport.
    assert diag['images_received'] >= images_in(second, world) - 9, diag
    assert diag['resets'] == 0, diag
    after = [m for m in session.peer.received[OUT + 'pose_fix'] if stamp_of(m) >= half]
    assert after, 'no fixes after the restart'
    assert max_error(world, after) < 10.0
    # Localizes from the next frames: (nearly) every frame after the restart has an output.
    filtered_after = [s for s in session.stamps('filtered_pose') if s >= half]
    assert len(filtered_after) >= sum(s >= half for s in stamps) - 3, diag


def test_corrupt_images_mid_stream_are_counted_and_publish_nothing(world: dict[str, Any],
                                                                   tmp_path: Path) -> None:
    front = world['topics'].cameras[1]
    types = {topic: msgtype for topic, msgtype, *_ in world['messages']}
    corrupt_at = {10: 'truncate', 16: 'encoding', 22: 'step', 28: 'size'}
    corrupted: dict[int, str] = {}
    count = {'front': 0}

    def corrupt(topic: str, raw: bytes, t_ns: int) -> tuple[str, Any] | None:
        if topic != front:
            return topic, raw
        index = count['front']
        count['front'] += 1
        how = corrupt_at.get(index)
        if how is None:
            return topic, raw
        msg = deserialize_message(raw, message_class(types[topic]))
        if how == 'truncate':
            msg.data = bytes(msg.data)[:len(msg.data) // 3]
        elif how == 'encoding':
            msg.encoding = '32FC1'
        elif how == 'step':
            msg.step = msg.width                      # smaller than width * 3
        else:                                         # decodable, but not the camera's size
            msg.height, msg.width, msg.step = 10, 10, 30
            msg.data = bytes(300)
        corrupted[stamp_of(msg)] = how
        return topic, msg
    with Session(world, tmp_path) as session:
        session.initialpose(world['frames'][0].stamp_ns)
        # play() calls the transform once per topic to create the publishers: not an image.
        count['front'] = -1
        session.play(corrupt)
        diag = session.diagnostics()
    assert_accounted(diag, images_in(world['messages'], world))
    assert len(corrupted) == 4
    # All four are refused on arrival (their layout or size does not fit the calibration), so
    # they never take the place of a frame: those frames are unsynchronised, nothing decodes.
    assert diag['images_rejected'] == 4, diag
    assert diag['dropped_decode'] == 0 and diag['dropped_error'] == 0, diag
    outputs = session.stamps('filtered_pose') + session.stamps('pose_fix')
    for bad in corrupted:
        assert not [s for s in outputs if abs(s - bad) <= SLOP_NS], (bad, corrupted[bad])
    good = len(world['frames']) - len(corrupted)
    assert diag['frames_processed'] + diag['dropped_busy'] >= good - 1, diag
    assert session.stamps('pose_fix'), 'no fixes at all'
