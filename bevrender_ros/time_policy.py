"""Which message stamps the node believes, when it resets, and where an initial pose anchors.

ROS-free; the node feeds it header stamps (integer ns) and the wall time (s).

**The input clock.** Every camera and the VIO are *streams*. The clock is the (upper) median of
the newest accepted stamps of the streams that delivered recently, so one stray stream cannot
move it. A message within :data:`JUMP_NS` of the clock is passed on. Any other message is *held*
(not used, not dropped yet): a stray stamp (seconds in the past, an hour in the future) is
dropped, and counted, as soon as its stream delivers a message on the clock again. Only
evidence moves the clock past a jump: every stream that delivered in the last
:data:`STREAM_ACTIVE_S` wall seconds (at least two) holds messages of one consistent timeline.
Then the held messages are released in arrival order: a *backward* jump resets the node (a
looping bag, a restarted source), a *forward* jump only moves the clock (the prior carries on).
The other evidence is ``/clock`` going back under ``use_sim_time``
(:meth:`InputClock.restart_at`).

**After a reset** (:func:`after_reset`): ``initial_pose`` is re-applied only when the recording
restarted, i.e. time went back to within :data:`RESTART_NEAR_NS` of the first stamp the node saw;
otherwise the node keeps its last filtered pose with the covariance grown by
``initial_pose_sigma`` (and says so), or waits for ``initialpose``.

**Anchoring an initial pose** (:func:`anchor_odom`): the pose holds at a stamp (the
``initialpose`` message's, ``initial_pose_stamp``, or the first image's), so it is tied to the
VIO pose at that stamp, not to whichever VIO message happened to come first.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
import math
from typing import Any, Literal

import numpy as np

from bevrender_ros.geometry import SE2
from bevrender_ros.sync import PoseBuffer

#: A stamp this far (ns) from the input clock is off the clock: held until confirmed.
JUMP_NS = 1_000_000_000
#: A stream that delivered within this many wall seconds must take part in a jump.
STREAM_ACTIVE_S = 1.5
#: Held messages per stream at most, and their span of stamps at most (ns).
HOLD_MAX = 256
HOLD_SPAN_NS = 10_000_000_000
#: The newest held stamps of all streams of a new timeline lie within this of each other (ns).
TIMELINE_SPREAD_NS = 2_000_000_000
#: A backward jump to within this of the first stamp seen (or before it) is a restart (ns).
RESTART_NEAR_NS = 1_000_000_000
#: A stamp this far past the newest VIO pose is from another clock (wall vs bag): "now" (ns).
OTHER_CLOCK_NS = 5_000_000_000
#: The first VIO pose this long after the first image (ns) is worth a warning.
LATE_VIO_NS = 500_000_000

Kind = Literal['accept', 'hold', 'start', 'jump_back', 'jump_forward']


@dataclass
class Held:
    """A message held off the clock."""

    seq: int
    stream: int
    stamp_ns: int
    payload: Any


@dataclass
class Decision:
    """What to do after offering a message.

    Attributes:
        kind: ``accept`` (use ``release``: the message itself), ``hold`` (nothing to use yet),
            ``start`` (the clock was established), ``jump_back`` (reset, then use ``release``),
            ``jump_forward`` (use ``release``; no reset).
        release: messages to use now, in arrival order.
        dropped: messages discarded as strays by this call.
        jump_ns: new timeline start minus the old clock (``jump_*`` only).
        start_ns: the new timeline's first stamp (``start`` and ``jump_*``).
    """

    kind: Kind
    release: list[Held] = field(default_factory=list)
    dropped: int = 0
    jump_ns: int = 0
    start_ns: int | None = None


@dataclass
class ClockStats:
    """Counts for diagnostics."""

    dropped_stray: int = 0
    jumps_back: int = 0
    jumps_forward: int = 0


class InputClock:
    """The input clock with held messages; see the module docstring.

    Args:
        n_streams: number of input streams (cameras + VIO).
    """

    def __init__(self, n_streams: int) -> None:
        if n_streams < 1:
            raise ValueError(f'n_streams must be >= 1, got {n_streams}')
        self.n_streams = n_streams
        self._newest: list[int | None] = [None] * n_streams
        self._wall: list[float] = [-math.inf] * n_streams
        self._held: list[deque[Held]] = [deque() for _ in range(n_streams)]
        self._seq = 0
        #: First stamp of the first timeline (restart detection); None before the start.
        self.first_stamp_ns: int | None = None
        self.stats = ClockStats()

    @property
    def held(self) -> int:
        """Messages held off the clock, all streams together."""
        return sum(len(q) for q in self._held)

    def clock_ns(self, wall_s: float | None = None) -> int | None:
        """The input clock: upper median of the streams' newest accepted stamps (those active at
        ``wall_s`` when given and any are), or None before the start."""
        known = [(s, w) for s, w in zip(self._newest, self._wall) if s is not None]
        if not known:
            return None
        if wall_s is not None:
            active = [s for s, w in known if wall_s - w <= STREAM_ACTIVE_S]
            stamps = sorted(active or [s for s, _ in known])
        else:
            stamps = sorted(s for s, _ in known)
        return stamps[len(stamps) // 2]

    def offer(self, stream: int, stamp_ns: int, payload: Any, wall_s: float) -> Decision:
        """File one message of ``stream``; returns what to use now."""
        self._wall[stream] = wall_s
        self._seq += 1
        msg = Held(self._seq, stream, stamp_ns, payload)
        clock = self.clock_ns(wall_s)
        if clock is not None and abs(stamp_ns - clock) <= JUMP_NS:
            dropped = len(self._held[stream])
            self._held[stream].clear()
            self.stats.dropped_stray += dropped
            newest = self._newest[stream]
            self._newest[stream] = stamp_ns if newest is None else max(newest, stamp_ns)
            return Decision('accept', [msg], dropped)
        queue = self._held[stream]
        dropped = 0
        if queue and not queue[-1].stamp_ns < stamp_ns <= queue[-1].stamp_ns + JUMP_NS:
            dropped += len(queue)  # not a continuation of what this stream held: those were strays
            queue.clear()
        queue.append(msg)
        while len(queue) > HOLD_MAX or queue[-1].stamp_ns - queue[0].stamp_ns > HOLD_SPAN_NS:
            queue.popleft()
            dropped += 1
        self.stats.dropped_stray += dropped
        decision = self._consensus(wall_s, clock)
        decision.dropped += dropped
        return decision

    def restart_at(self, stamp_ns: int, wall_s: float) -> Decision:
        """Evidence from outside (``/clock`` went back to ``stamp_ns``): the clock restarts there.

        Returns ``jump_back`` releasing the held messages that fit the new clock (the rest are
        dropped as strays).
        """
        old = self.clock_ns()
        self._newest = [None] * self.n_streams
        release: list[Held] = []
        dropped = 0
        for stream, queue in enumerate(self._held):
            fits = [m for m in queue if abs(m.stamp_ns - stamp_ns) <= HOLD_SPAN_NS]
            dropped += len(queue) - len(fits)
            release += fits
            queue.clear()
            if fits:
                self._newest[stream] = fits[-1].stamp_ns
        if not any(s is not None for s in self._newest):
            self._newest = [stamp_ns] * self.n_streams
            self._wall = [wall_s] * self.n_streams
        self.stats.dropped_stray += dropped
        self.stats.jumps_back += 1
        release.sort(key=lambda m: m.seq)
        start = min([m.stamp_ns for m in release] + [stamp_ns])
        return Decision('jump_back', release, dropped, start - (old if old is not None else start),
                        start)

    def _consensus(self, wall_s: float, clock: int | None) -> Decision:
        held = [s for s in range(self.n_streams) if self._held[s]]
        active = {s for s in range(self.n_streams) if wall_s - self._wall[s] <= STREAM_ACTIVE_S}
        if len(held) < min(2, self.n_streams) or not active <= set(held):
            return Decision('hold')
        newest = [self._held[s][-1].stamp_ns for s in held]
        if max(newest) - min(newest) > TIMELINE_SPREAD_NS:
            return Decision('hold')
        start = min(self._held[s][0].stamp_ns for s in held)
        release = sorted((m for s in held for m in self._held[s]), key=lambda m: m.seq)
        for s in range(self.n_streams):
            self._newest[s] = self._held[s][-1].stamp_ns if s in held else None
            self._held[s].clear()
        if clock is None:
            self.first_stamp_ns = start
            return Decision('start', release, start_ns=start)
        kind: Kind = 'jump_back' if start < clock else 'jump_forward'
        if kind == 'jump_back':
            self.stats.jumps_back += 1
        else:
            self.stats.jumps_forward += 1
        return Decision(kind, release, jump_ns=start - clock, start_ns=start)


# --- initial poses -----------------------------------------------------------------------------
Anchor = Literal['stamp', 'first_image', 'newest']


@dataclass(frozen=True)
class InitialPoseRequest:
    """A pose to (re-)initialise from, and the instant it holds at.

    Attributes:
        pose: ``T_map_base``.
        covariance: ``(3, 3)`` (x, y, yaw), finite and positive definite.
        anchor: ``stamp`` (at ``stamp_ns``), ``first_image`` (at the first camera stamp of the
            current timeline) or ``newest`` (at the newest VIO pose: "now").
        stamp_ns: for ``stamp``.
        source: for log lines (``initialpose``, ``initial_pose``, ``last filtered pose``).
    """

    pose: SE2
    covariance: np.ndarray
    anchor: Anchor
    stamp_ns: int = 0
    source: str = 'initial_pose'


@dataclass(frozen=True)
class AnchorResult:
    """The VIO pose an initial pose is tied to, and a warning when it is not at its stamp."""

    odom: SE2
    stamp_ns: int
    warning: str | None = None


def anchor_odom(request: InitialPoseRequest, buffer: PoseBuffer,
                first_image_ns: int | None) -> AnchorResult | None:
    """The VIO pose ``request`` holds at, or None while it is not known yet.

    * ``newest``: the newest VIO pose.
    * ``stamp`` / ``first_image``: the VIO pose interpolated at that stamp; None until VIO has
      reached it (and, for ``first_image``, until an image came). A stamp more than
      :data:`OTHER_CLOCK_NS` past the newest VIO pose is from another clock: the newest. When the
      VIO history starts after the stamp (lost messages, VIO started late), the oldest VIO pose,
      with a warning saying by how much.
    """
    newest, oldest = buffer.newest_stamp_ns, buffer.oldest_stamp_ns
    if newest is None or oldest is None or buffer.newest_pose is None:
        return None
    if request.anchor == 'newest':
        return AnchorResult(buffer.newest_pose, newest)
    target = request.stamp_ns if request.anchor == 'stamp' else first_image_ns
    if target is None:
        return None
    if target - newest > OTHER_CLOCK_NS:
        return AnchorResult(buffer.newest_pose, newest,
                            f'{request.source}: stamp {target * 1e-9:.3f} s is '
                            f'{(target - newest) * 1e-9:.1f} s past the newest VIO pose (another '
                            'clock?): anchored at the newest VIO pose')
    if target < oldest:
        pose = buffer.lookup(oldest)
        assert pose is not None
        late = (oldest - target) * 1e-9
        warning = (f'{request.source}: VIO starts {late:.2f} s after the stamp '
                   f'{target * 1e-9:.3f} s it holds at: anchored at the first VIO pose, '
                   f'{late:.2f} s late') if oldest - target > LATE_VIO_NS else None
        return AnchorResult(pose, oldest, warning)
    pose = buffer.lookup(target)
    if pose is None:
        if target <= newest:  # a VIO gap across the stamp: it will never be covered
            return AnchorResult(buffer.newest_pose, newest,
                                f'{request.source}: VIO has a gap at {target * 1e-9:.3f} s: '
                                'anchored at the newest VIO pose')
        return None  # VIO has not reached the stamp yet
    return AnchorResult(pose, target)


def late_vio_warning(first_image_ns: int, first_odom_ns: int) -> str | None:
    """A warning when the first VIO pose came well after the first image (its frames and an
    initial pose tied to them cannot be placed until VIO starts)."""
    late = first_odom_ns - first_image_ns
    if late <= LATE_VIO_NS:
        return None
    return (f'the first VIO pose ({first_odom_ns * 1e-9:.3f} s) comes {late * 1e-9:.2f} s after '
            f'the first image ({first_image_ns * 1e-9:.3f} s): frames before it are dropped, and '
            'an initial pose tied to the first image is anchored late (start the VIO first, '
            'or replay with --wait-for)')


def grown(covariance: np.ndarray, sigmas: np.ndarray) -> np.ndarray:
    """``covariance`` (3, 3) plus ``diag(sigmas^2)``; non-finite input -> ``diag(sigmas^2)``."""
    extra = np.diag(np.asarray(sigmas, float) ** 2)
    cov = np.asarray(covariance, float)
    if cov.shape != (3, 3) or not np.all(np.isfinite(cov)):
        return extra
    return 0.5 * (cov + cov.T) + extra


def after_reset(start_ns: int | None, first_stamp_ns: int | None,
                configured: InitialPoseRequest | None,
                last_filtered: tuple[SE2, np.ndarray] | None,
                pending: InitialPoseRequest | None,
                sigmas: np.ndarray) -> tuple[InitialPoseRequest | None, str]:
    """The initial pose to wait for after a backward jump, and the line that says why.

    Args:
        start_ns: the new timeline's first stamp.
        first_stamp_ns: the first stamp the node saw.
        configured: ``initial_pose`` as a request (None without ``set_initial_pose``).
        last_filtered: the last filtered ``T_map_base`` and its (3, 3) covariance, if any.
        pending: the request that was still waiting when time jumped, if any.
        sigmas: ``initial_pose_sigma`` (x, y m; yaw rad): what the covariance grows by.
    """
    restarted = (start_ns is not None and first_stamp_ns is not None
                 and start_ns - first_stamp_ns <= RESTART_NEAR_NS)
    if restarted:
        if configured is not None:
            return configured, 'the recording restarted: re-applying initial_pose'
        return None, 'the recording restarted: waiting for initialpose'
    if last_filtered is not None:
        pose, cov = last_filtered
        request = InitialPoseRequest(pose, grown(cov, sigmas), 'newest',
                                     source='last filtered pose')
        return request, (f'time went back, not to the start of the recording: keeping the last '
                         f'filtered pose x={pose.x:.2f} y={pose.y:.2f} with its covariance grown '
                         'by initial_pose_sigma')
    if pending is not None:
        return pending, f'time went back before any fix: still waiting to apply {pending.source}'
    return None, 'time went back: waiting for initialpose'
