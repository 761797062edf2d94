"""Frame assembly: synchronised cameras wait for VIO; nothing is lost without being counted."""

from __future__ import annotations

import pytest

from bevrender_ros.frames import Frame, FrameAssembler
from bevrender_ros.geometry import SE2
from bevrender_ros.pipeline import FrameMailbox

MS = 1_000_000


def feed_cameras(asm: FrameAssembler, stamp: int) -> list:
    out = []
    for cam in range(3):
        out += asm.add_image(cam, stamp + cam * MS, f'img{cam}@{stamp}')
    return out


def test_frames_wait_for_vio_to_pass_their_stamp_and_get_interpolated_poses() -> None:
    asm = FrameAssembler(3, slop_ns=20 * MS)
    asm.add_odom(0, SE2(0.0, 0.0, 0.0))
    assert feed_cameras(asm, 25 * MS) == []  # VIO has not reached 27 ms yet
    frames = asm.add_odom(50 * MS, SE2(1.0, 0.0, 0.0))
    assert len(frames) == 1
    assert frames[0].stamp_ns == 27 * MS and frames[0].odom_pose.x == 27 / 50
    assert frames[0].images == ['img0@25000000', 'img1@25000000', 'img2@25000000']


def test_stopped_vio_drops_and_counts_frames_instead_of_queueing() -> None:
    asm = FrameAssembler(3, slop_ns=20 * MS, max_pending=2)
    asm.add_odom(0, SE2())
    for k in range(1, 6):
        feed_cameras(asm, k * 333 * MS)
    assert asm.stats.dropped_no_odom == 3 and asm.stats.frames == 0
    # VIO comes back after an outage: frames across the gap are dropped, later ones flow.
    assert asm.add_odom(2000 * MS, SE2(5.0, 0.0, 0.0)) == []
    assert asm.stats.dropped_no_odom == 5
    feed_cameras(asm, 2010 * MS)
    frames = asm.add_odom(2050 * MS, SE2(5.2, 0.0, 0.0))
    assert len(frames) == 1 and asm.stats.frames == 1


def test_reset_counts_what_was_queued() -> None:
    asm = FrameAssembler(3, slop_ns=20 * MS)
    asm.add_odom(0, SE2())
    feed_cameras(asm, 100 * MS)
    asm.add_image(0, 433 * MS, 'lonely')
    asm.reset()
    assert asm.stats.dropped_no_odom == 1 and asm.sync.stats.dropped_unmatched == 1
    assert len(asm.odom) == 0


def _frame(stamp: int) -> Frame:
    return Frame(stamp, [], SE2())


def test_mailbox_newest_wins_or_queues_up_to_its_capacity() -> None:
    live = FrameMailbox()
    assert live.put(_frame(1)) is False and live.put(_frame(2)) is True  # 1 replaced
    taken = live.take(0.0)
    assert taken is not None and taken.stamp_ns == 2 and live.take(0.0) is None
    replay = FrameMailbox(3)
    assert [replay.put(_frame(s)) for s in (1, 2, 3, 4)] == [False, False, False, True]
    assert [f.stamp_ns for f in iter(lambda: replay.take(0.0), None)] == [2, 3, 4]  # in order
    replay.put(_frame(5))
    replay.put(_frame(6))
    assert replay.clear() == 2 and replay.take(0.0) is None
    replay.close()
    assert replay.take(5.0) is None  # closed: no wait
    with pytest.raises(ValueError, match='capacity'):
        FrameMailbox(0)
