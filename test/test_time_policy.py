"""The node's time rules, without DDS: stray stamps, jumps that need evidence, initial poses."""

from __future__ import annotations

from hypothesis import given, HealthCheck, settings, strategies as st
import numpy as np
import pytest

from bevrender_ros.geometry import SE2
from bevrender_ros.sync import PoseBuffer
from bevrender_ros.time_policy import (after_reset, anchor_odom, HOLD_MAX, InitialPoseRequest,
                                       InputClock, JUMP_NS, late_vio_warning, STREAM_ACTIVE_S)

NS = 1_000_000_000
MS = 1_000_000
T0 = 1_700_000_000 * NS
CAMS, ODOM = (0, 1, 2), 3


class Feed:
    """Plays a 3-camera (3 Hz) + VIO (20 Hz) recording into an InputClock, wall = bag time."""

    def __init__(self) -> None:
        self.clock = InputClock(4)
        self.used: list[tuple[int, int]] = []
        self.kinds: list[str] = []
        self.dropped = 0

    def offer(self, stream: int, stamp: int, wall: float) -> str:
        d = self.clock.offer(stream, stamp, None, wall)
        self.used += [(m.stream, m.stamp_ns) for m in d.release]
        self.kinds.append(d.kind)
        self.dropped += d.dropped
        return d.kind

    def play(self, t_from: float, t_to: float, offset_ns: int = 0, wall0: float = 0.0) -> None:
        """Messages of bag time [t_from, t_to) s, stamped T0 + t + offset, at wall0 + t."""
        events = [(t, ODOM) for t in np.arange(0, 60, 0.05) if t_from <= t < t_to]
        events += [(t + 0.002 * c, c) for t in np.arange(0, 60, 1 / 3) for c in CAMS
                   if t_from <= t < t_to]
        for t, stream in sorted(events):
            self.offer(stream, T0 + int(t * NS) + offset_ns, wall0 + t)


def test_a_clean_recording_passes_through_in_order() -> None:
    feed = Feed()
    feed.play(0.0, 10.0)
    assert feed.kinds.count('start') == 1 and 'jump_back' not in feed.kinds
    assert feed.dropped == 0 and feed.clock.held == 0
    assert len(feed.used) == 200 + 90
    assert feed.clock.first_stamp_ns == T0


@pytest.mark.parametrize('offset_s', [-3.0, -30.0, 3600.0, 2.0, -1e6])
@pytest.mark.parametrize('stream', [0, ODOM])
def test_one_stray_stamp_neither_resets_nor_moves_the_clock(offset_s: float, stream: int) -> None:
    feed = Feed()
    feed.play(0.0, 5.0)
    clock = feed.clock.clock_ns()
    assert feed.offer(stream, T0 + int((5.0 + offset_s) * NS), 5.0) == 'hold'
    assert feed.clock.clock_ns() == clock
    feed.play(5.0, 10.0)
    assert 'jump_back' not in feed.kinds and 'jump_forward' not in feed.kinds
    assert feed.dropped == 1 and feed.clock.held == 0       # dropped by the stream's next message
    assert all(abs(s - T0 - 7.5 * NS) < 3 * NS for _, s in feed.used[-10:])


def test_a_stray_on_every_stream_at_once_is_still_not_enough_while_they_keep_coming() -> None:
    feed = Feed()
    feed.play(0.0, 5.0)
    for stream in (0, 1, ODOM):          # three streams, but camera 2 keeps its clock
        feed.offer(stream, T0 - 100 * NS, 5.0)
    feed.play(5.0, 8.0)
    assert 'jump_back' not in feed.kinds and feed.dropped == 3


def test_every_stream_going_back_together_is_a_backward_jump() -> None:
    feed = Feed()
    feed.play(0.0, 20.0)
    used_before = len(feed.used)
    feed.play(0.0, 5.0, wall0=20.5)      # the bag loops
    assert feed.kinds.count('jump_back') == 1
    jump = feed.kinds.index('jump_back')
    assert feed.kinds[jump - 1] == 'hold'
    # Nothing of the new pass is lost: every message was held, then released in order.
    assert len(feed.used) - used_before == 100 + 45 and feed.dropped == 0
    assert feed.used[used_before][1] == T0


def test_a_silent_camera_does_not_block_a_jump_once_it_is_inactive() -> None:
    feed = Feed()
    feed.play(0.0, 20.0)
    # Pass two without camera 2: it was active at the loop, so the jump waits STREAM_ACTIVE_S.
    events = [(t, ODOM) for t in np.arange(0, 4, 0.05)]
    events += [(t, c) for t in np.arange(0, 4, 1 / 3) for c in (0, 1)]
    for t, stream in sorted(events):
        feed.offer(stream, T0 + int(t * NS), 20.0 + t)
    jump_at = feed.kinds.index('jump_back')
    assert jump_at > len(feed.kinds) - len(events)
    assert sorted(events)[jump_at - (len(feed.kinds) - len(events))][0] >= STREAM_ACTIVE_S - 0.35
    assert feed.dropped == 0 and feed.clock.held == 0


def test_every_stream_going_forward_together_moves_the_clock_without_loss() -> None:
    feed = Feed()
    feed.play(0.0, 10.0)
    n = len(feed.used)
    feed.play(10.0, 15.0, offset_ns=60 * NS, wall0=0.0)
    assert feed.kinds.count('jump_forward') == 1 and 'jump_back' not in feed.kinds
    assert len(feed.used) - n == 100 + 45 and feed.dropped == 0


def test_restart_at_takes_the_clock_to_the_new_time_and_releases_what_fits() -> None:
    feed = Feed()
    feed.play(0.0, 10.0)
    feed.offer(ODOM, T0 + 50 * MS, 10.0)           # already on the new timeline: held
    d = feed.clock.restart_at(T0, 10.01)
    assert d.kind == 'jump_back' and [m.stamp_ns for m in d.release] == [T0 + 50 * MS]
    assert feed.offer(0, T0 + 100 * MS, 10.1) == 'accept'


def test_held_messages_are_bounded() -> None:
    clock = InputClock(4)
    for k in range(3 * HOLD_MAX):                  # a single stream: never a consensus
        clock.offer(0, T0 + k * MS, None, 0.0)
    assert clock.held == HOLD_MAX
    assert clock.stats.dropped_stray == 2 * HOLD_MAX


STAMPS = st.one_of(st.integers(-10**12, 10**19), st.integers(T0 - 20 * NS, T0 + 20 * NS))


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(events=st.lists(st.tuples(st.integers(0, 3), STAMPS, st.floats(0.0, 0.1)), max_size=120))
def test_every_offered_message_is_used_dropped_or_held(
        events: list[tuple[int, int, float]]) -> None:
    clock = InputClock(4)
    wall = 0.0
    used = dropped = 0
    for count, (stream, stamp, dt) in enumerate(events, 1):
        wall += dt
        d = clock.offer(stream, stamp, None, wall)
        used += len(d.release)
        dropped += d.dropped
        assert used + dropped + clock.held == count
    assert clock.stats.dropped_stray == dropped


# --- initial poses ---------------------------------------------------------------------------
def buffer(start_s: float, end_s: float) -> PoseBuffer:
    buf = PoseBuffer(max_extrapolation_ns=0)
    for t in np.arange(start_s, end_s, 0.05):
        buf.add(T0 + int(round(t * NS)), SE2(float(t), 0.0, 0.0))
    return buf


def request(anchor: str, stamp_ns: int = 0) -> InitialPoseRequest:
    return InitialPoseRequest(SE2(10.0, 20.0, 0.0), np.eye(3), anchor,  # type: ignore[arg-type]
                              stamp_ns)


def test_an_initial_pose_holds_at_its_stamp_not_at_the_first_vio_pose() -> None:
    buf = buffer(0.0, 3.0)
    out = anchor_odom(request('first_image'), buf, T0 + 1_025 * MS)
    assert out is not None and out.odom.x == pytest.approx(1.025) and out.warning is None
    out = anchor_odom(request('stamp', T0 + 2 * NS), buf, None)
    assert out is not None and out.odom.x == pytest.approx(2.0)
    assert anchor_odom(request('first_image'), buf, None) is None       # no image yet
    assert anchor_odom(request('stamp', T0 + 4 * NS), buf, None) is None  # VIO not there yet
    out = anchor_odom(request('newest'), buf, None)
    assert out is not None and out.odom.x == pytest.approx(2.95)
    out = anchor_odom(request('stamp', T0 + 3600 * NS), buf, None)       # another clock
    assert out is not None and out.odom.x == pytest.approx(2.95) and 'another clock' in \
        str(out.warning)


def test_vio_starting_late_anchors_at_its_first_pose_and_says_by_how_much() -> None:
    out = anchor_odom(request('first_image'), buffer(2.0, 5.0), T0)
    assert out is not None and out.odom.x == pytest.approx(2.0)
    assert out.warning is not None and '2.00 s late' in out.warning
    assert late_vio_warning(T0, T0 + 2 * NS) is not None
    assert late_vio_warning(T0, T0 + 100 * MS) is None
    assert late_vio_warning(T0 + NS, T0) is None


def test_after_a_reset_initial_pose_returns_only_when_the_recording_restarted() -> None:
    sig = np.array([3.0, 3.0, 0.05])
    configured = request('first_image')
    last = (SE2(500.0, 40.0, 1.0), np.diag([1.0, 1.0, 0.01]))
    # Back to the start: the configured pose, never the last filtered one.
    out, line = after_reset(T0 + 200 * MS, T0, configured, last, None, sig)
    assert out is configured and 'restarted' in line
    out, line = after_reset(T0 - 5 * NS, T0, None, last, None, sig)
    assert out is None and 'waiting for initialpose' in line
    # Back, but not to the start: keep the last filtered pose, covariance grown.
    out, line = after_reset(T0 + 30 * NS, T0, configured, last, None, sig)
    assert out is not None and out.pose == last[0] and out.anchor == 'newest'
    np.testing.assert_allclose(np.diag(out.covariance), [10.0, 10.0, 0.01 + 0.0025])
    assert 'keeping the last filtered pose' in line
    out, _ = after_reset(T0 + 30 * NS, T0, configured, None, configured, sig)
    assert out is configured
    out, _ = after_reset(T0 + 30 * NS, T0, None, None, None, sig)
    assert out is None
    assert JUMP_NS == NS
