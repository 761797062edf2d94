"""Time alignment of the inputs: approximate synchronisation of the cameras, VIO interpolation.

message_filters is not on PyPI, and its Python ``ApproximateTimeSynchronizer`` costs
``queue_size^(N-1)`` per message; this module does the same job in ``O(N * queue_size)``. Stamps
are integer nanoseconds (ROS ``header.stamp`` as ``sec * 1e9 + nanosec``).
"""

from __future__ import annotations

from bisect import bisect_left
from collections import deque
from dataclasses import dataclass
from typing import Generic, TypeVar

from bevrender_ros.geometry import interpolate_se2, SE2, Tilt

T = TypeVar('T')


def stamp_to_ns(stamp: object) -> int:
    """``builtin_interfaces/Time`` (``sec``, ``nanosec``) -> integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)  # type: ignore[attr-defined]


@dataclass
class SyncStats:
    """Counts for diagnostics: every message added ends up matched or dropped (or still queued)."""

    received: int = 0
    matched_sets: int = 0
    dropped_unmatched: int = 0


class ApproximateSync(Generic[T]):
    """Group messages from ``n_inputs`` streams whose stamps lie within ``slop_ns`` of each other.

    On each arrival the newest message of the arriving stream is paired with the nearest-stamped
    message of every other stream; the set fires when all stamps lie within the slop. Messages
    older than a fired set can never match any more and are dropped (and counted).

    Args:
        n_inputs: number of streams (cameras).
        slop_ns: largest allowed spread of stamps in one set (ns); about half a frame period.
        queue_size: messages kept per stream while waiting for partners.
    """

    def __init__(self, n_inputs: int, slop_ns: int, queue_size: int = 5) -> None:
        if n_inputs < 1 or slop_ns < 0 or queue_size < 1:
            raise ValueError(f'bad sync settings: n_inputs={n_inputs}, slop_ns={slop_ns}, '
                             f'queue_size={queue_size}')
        self.n_inputs = n_inputs
        self.slop_ns = slop_ns
        self._queues: list[deque[tuple[int, T]]] = [deque() for _ in range(n_inputs)]
        self.queue_size = queue_size
        self.stats = SyncStats()

    @property
    def queued(self) -> int:
        """Messages waiting for partners, all streams together (at most n * queue_size)."""
        return sum(len(queue) for queue in self._queues)

    def reset(self) -> None:
        """Drop everything queued (counted as dropped), e.g. after a time jump."""
        for queue in self._queues:
            self.stats.dropped_unmatched += len(queue)
            queue.clear()

    def add(self, index: int, stamp_ns: int, item: T) -> tuple[int, list[T]] | None:
        """Add a message of stream ``index``; return ``(set_stamp_ns, items)`` when a set fires.

        ``set_stamp_ns`` is the newest stamp in the set; ``items`` are in stream order.
        """
        self.stats.received += 1
        queue = self._queues[index]
        if queue and stamp_ns <= queue[-1][0]:
            # Out of order or duplicate within one stream: keep the stream sorted by dropping it.
            self.stats.dropped_unmatched += 1
            return None
        queue.append((stamp_ns, item))
        if len(queue) > self.queue_size:
            queue.popleft()
            self.stats.dropped_unmatched += 1
        chosen: list[int] = []
        for i, other in enumerate(self._queues):
            if i == index:
                chosen.append(len(queue) - 1)
                continue
            if not other:
                return None
            stamps = [s for s, _ in other]
            j = bisect_left(stamps, stamp_ns)
            candidates = [k for k in (j - 1, j) if 0 <= k < len(stamps)]
            chosen.append(min(candidates, key=lambda k: abs(stamps[k] - stamp_ns)))
        picked = [self._queues[i][k][0] for i, k in enumerate(chosen)]
        if max(picked) - min(picked) > self.slop_ns:
            return None
        items = [self._queues[i][k][1] for i, k in enumerate(chosen)]
        for i, k in enumerate(chosen):
            # Everything older than the matched message of each stream is now unmatched forever.
            for _ in range(k + 1):
                self._queues[i].popleft()
            self.stats.dropped_unmatched += k
        self.stats.matched_sets += 1
        return max(picked), items


class PoseBuffer:
    """A short, time-ordered buffer of planar poses, interpolated at arbitrary stamps.

    Used for the VIO odometry (``T_odom_base``) looked up at the camera stamp; each pose may
    carry the VIO's roll and pitch (:class:`~bevrender_ros.geometry.Tilt`), looked up alike.

    Args:
        max_age_ns: poses older than the newest by more than this are discarded.
        max_extrapolation_ns: a query up to this far past the newest pose returns the newest pose
            (cameras and VIO are not perfectly aligned); beyond it, ``None``.
        max_gap_ns: never interpolate across a gap in the VIO longer than this (a VIO outage or
            a forward time jump): such stamps get ``None``.
    """

    def __init__(self, max_age_ns: int = 10_000_000_000,
                 max_extrapolation_ns: int = 100_000_000,
                 max_gap_ns: int = 1_000_000_000) -> None:
        self.max_age_ns = max_age_ns
        self.max_extrapolation_ns = max_extrapolation_ns
        self.max_gap_ns = max_gap_ns
        self._stamps: deque[int] = deque()
        self._poses: deque[SE2] = deque()
        self._tilts: deque[Tilt | None] = deque()

    def __len__(self) -> int:
        return len(self._stamps)

    def clear(self) -> None:
        """Forget all poses."""
        self._stamps.clear()
        self._poses.clear()
        self._tilts.clear()

    @property
    def oldest_stamp_ns(self) -> int | None:
        """Stamp of the oldest pose, or None when empty."""
        return self._stamps[0] if self._stamps else None

    @property
    def newest_stamp_ns(self) -> int | None:
        """Stamp of the newest pose, or None when empty."""
        return self._stamps[-1] if self._stamps else None

    @property
    def newest_pose(self) -> SE2 | None:
        """The newest pose, or None when empty."""
        return self._poses[-1] if self._poses else None

    def add(self, stamp_ns: int, pose: SE2, tilt: Tilt | None = None) -> bool:
        """Append a pose (and its tilt, if known); returns False (and ignores it) when it is not
        newer than the last."""
        if self._stamps and stamp_ns <= self._stamps[-1]:
            return False
        self._stamps.append(stamp_ns)
        self._poses.append(pose)
        self._tilts.append(tilt)
        while self._stamps and self._stamps[0] < stamp_ns - self.max_age_ns:
            self._stamps.popleft()
            self._poses.popleft()
            self._tilts.popleft()
        return True

    def _bracket(self, stamp_ns: int) -> tuple[int, int, float] | None:
        """The buffer indices ``(i, j)`` around ``stamp_ns`` and the fraction of the way from
        ``i`` to ``j`` (``i == j`` at a stored stamp or within the extrapolation past the
        newest); None when the stamp is not covered (before the oldest, too far past the
        newest, or across a gap longer than ``max_gap_ns``)."""
        if not self._stamps or stamp_ns < self._stamps[0]:
            return None
        last = len(self._stamps) - 1
        if stamp_ns >= self._stamps[last]:
            ok = stamp_ns - self._stamps[last] <= self.max_extrapolation_ns
            return (last, last, 0.0) if ok else None
        j = bisect_left(self._stamps, stamp_ns)
        if self._stamps[j] == stamp_ns:
            return j, j, 0.0
        t0, t1 = self._stamps[j - 1], self._stamps[j]
        if t1 - t0 > self.max_gap_ns:
            return None
        return j - 1, j, (stamp_ns - t0) / (t1 - t0)

    def lookup(self, stamp_ns: int) -> SE2 | None:
        """Pose at ``stamp_ns`` by interpolation, or None when the stamp is not covered."""
        bracket = self._bracket(stamp_ns)
        if bracket is None:
            return None
        i, j, f = bracket
        return self._poses[i] if i == j else interpolate_se2(self._poses[i], self._poses[j], f)

    def lookup_tilt(self, stamp_ns: int) -> Tilt | None:
        """Tilt at ``stamp_ns`` (linear in roll and pitch), or None when the stamp is not covered
        or a pose it needs came without one."""
        bracket = self._bracket(stamp_ns)
        if bracket is None:
            return None
        i, j, f = bracket
        a, b = self._tilts[i], self._tilts[j]
        if a is None or b is None:
            return None
        return Tilt(a.roll + f * (b.roll - a.roll), a.pitch + f * (b.pitch - a.pitch))
