"""Camera synchronisation and VIO interpolation."""

from __future__ import annotations

import math

import pytest

from bevrender_ros.geometry import SE2
from bevrender_ros.sync import ApproximateSync, PoseBuffer

MS = 1_000_000


def test_three_cameras_with_jitter_fire_once_per_frame() -> None:
    sync: ApproximateSync[str] = ApproximateSync(3, slop_ns=50 * MS)
    fired = []
    for frame in range(10):
        base = frame * 333 * MS
        for cam, jitter in ((0, 3), (2, -4), (1, 1)):
            out = sync.add(cam, base + jitter * MS, f'{frame}-{cam}')
            if out:
                fired.append(out)
    assert [items for _, items in fired] == [[f'{f}-0', f'{f}-1', f'{f}-2'] for f in range(10)]
    assert fired[0][0] == 3 * MS  # the newest stamp of the set
    assert sync.stats.dropped_unmatched == 0 and sync.stats.received == 30


def test_a_missing_camera_drops_and_counts_old_frames() -> None:
    sync: ApproximateSync[int] = ApproximateSync(3, slop_ns=50 * MS, queue_size=3)
    for frame in range(6):  # camera 2 is silent
        sync.add(0, frame * 333 * MS, frame)
        sync.add(1, frame * 333 * MS, frame)
    assert sync.stats.matched_sets == 0
    assert sync.stats.dropped_unmatched == 6  # queue of 3 per stream; 3 evicted from each
    out = sync.add(2, 5 * 333 * MS, 5)
    assert out is not None and out[1] == [5, 5, 5]
    assert sync.stats.dropped_unmatched == 6 + 4  # the 2 stale frames left in streams 0 and 1
    s = sync.stats
    assert s.received == s.matched_sets * 3 + s.dropped_unmatched


def test_stamps_outside_the_slop_never_match() -> None:
    sync: ApproximateSync[int] = ApproximateSync(2, slop_ns=10 * MS)
    assert sync.add(0, 0, 0) is None
    assert sync.add(1, 20 * MS, 1) is None


def test_out_of_order_message_in_one_stream_is_dropped() -> None:
    sync: ApproximateSync[int] = ApproximateSync(2, slop_ns=10 * MS)
    sync.add(0, 100 * MS, 0)
    assert sync.add(0, 50 * MS, 1) is None
    assert sync.stats.dropped_unmatched == 1


def test_pose_buffer_interpolates_and_bounds_extrapolation() -> None:
    buf = PoseBuffer(max_age_ns=1000 * MS, max_extrapolation_ns=50 * MS)
    buf.add(0, SE2(0.0, 0.0, 0.0))
    buf.add(100 * MS, SE2(1.0, 2.0, math.radians(10)))
    mid = buf.lookup(25 * MS)
    assert mid is not None and mid.as_tuple() == pytest.approx((0.25, 0.5, math.radians(2.5)))
    assert buf.lookup(-1) is None
    assert buf.lookup(140 * MS) == SE2(1.0, 2.0, math.radians(10))
    assert buf.lookup(200 * MS) is None
    assert not buf.add(50 * MS, SE2())  # not newer: ignored
    buf.add(2000 * MS, SE2())
    assert len(buf) == 1  # the old ones aged out


def test_pose_buffer_never_interpolates_across_a_vio_gap() -> None:
    buf = PoseBuffer(max_gap_ns=1000 * MS)
    buf.add(0, SE2(0.0, 0.0, 0.0))
    buf.add(5000 * MS, SE2(10.0, 0.0, 0.0))  # VIO was out (or time jumped) for 5 s
    assert buf.lookup(2500 * MS) is None
