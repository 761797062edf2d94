"""Assemble localizer frames (synchronised camera set + VIO pose at the image stamp).

The node and the offline evaluation feed the same :class:`FrameAssembler` with the messages they
receive, so both see exactly the same frames. Camera messages are kept raw until a frame is
complete; decoding happens later, only for frames that are processed.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any

from bevrender_ros.geometry import SE2, Tilt
from bevrender_ros.sync import ApproximateSync, PoseBuffer


@dataclass(frozen=True)
class Frame:
    """One synchronised camera set with the VIO pose at its stamp.

    Attributes:
        stamp_ns: the newest camera stamp of the set (ns); fixes carry this stamp.
        images: raw camera messages in rig order (decode with :mod:`bevrender_ros.images`).
        odom_pose: ``T_odom_base`` interpolated at ``stamp_ns``.
        odom_tilt: the VIO's roll and pitch at ``stamp_ns``; None when the odometry did not
            give them (the ground is then taken as the plane of ``base_link``).
    """

    stamp_ns: int
    images: list[Any]
    odom_pose: SE2
    odom_tilt: Tilt | None = None


@dataclass
class AssemblerStats:
    """Counts for diagnostics."""

    frames: int = 0
    dropped_no_odom: int = 0
    odom_rejected: int = 0


class FrameAssembler:
    """Camera sync + VIO interpolation, tolerant of VIO arriving after the images.

    Args:
        n_cameras: number of camera streams.
        slop_ns: camera sync slop (ns).
        queue_size: per-camera sync queue.
        max_pending: synchronised sets waiting for VIO to reach their stamp, at most; older ones
            are dropped (and counted) so a stopped VIO cannot grow a queue.
        odom_buffer: the VIO buffer (default: 10 s history, no extrapolation).

    A frame is released only once VIO has passed its stamp, so its pose is always interpolated
    between two VIO poses: the result does not depend on the order in which the transport
    delivers images and odometry (the node and the offline evaluation agree exactly), at the
    cost of one VIO period of latency.
    """

    def __init__(self, n_cameras: int, slop_ns: int, queue_size: int = 5,
                 max_pending: int = 3, odom_buffer: PoseBuffer | None = None) -> None:
        self.sync: ApproximateSync[Any] = ApproximateSync(n_cameras, slop_ns, queue_size)
        self.odom = odom_buffer if odom_buffer is not None else PoseBuffer(
            max_extrapolation_ns=0)
        self.max_pending = max_pending
        self._pending: deque[tuple[int, list[Any]]] = deque()
        self.stats = AssemblerStats()

    @property
    def pending(self) -> int:
        """Synchronised sets waiting for VIO to pass their stamp (at most ``max_pending``)."""
        return len(self._pending)

    def reset(self) -> None:
        """Forget queued messages and VIO history (time jump); queued sets count as dropped."""
        self.sync.reset()
        self.stats.dropped_no_odom += len(self._pending)
        self._pending.clear()
        self.odom.clear()

    def add_image(self, index: int, stamp_ns: int, msg: Any) -> list[Frame]:
        """Add a camera message; returns the frames that became complete (usually 0 or 1)."""
        synced = self.sync.add(index, stamp_ns, msg)
        if synced is not None:
            self._pending.append(synced)
            while len(self._pending) > self.max_pending:
                # VIO is late or stopped: keep the newest sets, count the others.
                self._pending.popleft()
                self.stats.dropped_no_odom += 1
        return self._release()

    def add_odom(self, stamp_ns: int, pose: SE2, tilt: Tilt | None = None) -> list[Frame]:
        """Add a VIO pose (``T_odom_base``) and its roll/pitch if known; returns frames that
        became complete."""
        if not self.odom.add(stamp_ns, pose, tilt):
            self.stats.odom_rejected += 1
        return self._release()

    def _release(self) -> list[Frame]:
        out: list[Frame] = []
        while self._pending:
            stamp, images = self._pending[0]
            pose = self.odom.lookup(stamp)
            if pose is not None:
                self._pending.popleft()
                out.append(Frame(stamp, images, pose, self.odom.lookup_tilt(stamp)))
                self.stats.frames += 1
                continue
            oldest, newest = self.odom.oldest_stamp_ns, self.odom.newest_stamp_ns
            if oldest is not None and newest is not None and (stamp < oldest or stamp <= newest):
                # VIO history starts after this stamp, or has a gap across it (outage, forward
                # time jump): it will never be covered.
                self._pending.popleft()
                self.stats.dropped_no_odom += 1
                continue
            break  # VIO has not reached this stamp yet
        return out
