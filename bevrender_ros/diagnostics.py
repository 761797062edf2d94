"""What the node's ``/diagnostics`` status says: its level, message and key/values, ROS-free.

The node turns a :class:`StatusReport` into one ``diagnostic_msgs/DiagnosticStatus``. The
counters add up (the comments in :func:`status_report`), so a user can tell where every image
went; the integrity state of :mod:`bevrender_ros.integrity` decides the level once the node
localizes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from bevrender_ros.frames import FrameAssembler
from bevrender_ros.localizer import Localizer
from bevrender_ros.pipeline import Counters
from bevrender_ros.time_policy import InputClock

#: The levels of ``diagnostic_msgs/DiagnosticStatus`` used, by name.
LEVELS = ('OK', 'WARN', 'ERROR')
#: The level of each integrity state.
STATE_LEVELS = {'localizing': 'OK', 'degraded': 'WARN', 'lost': 'ERROR'}


@dataclass(frozen=True)
class StatusReport:
    """One diagnostics status: ``level`` one of :data:`LEVELS`, a short message, key/values."""

    level: str
    message: str
    values: dict[str, str]


def _counts(counts: dict[str, int]) -> str:
    return ', '.join(f'{k}: {v}' for k, v in counts.items())


def status_report(counters: Counters, assembler: FrameAssembler, input_clock: InputClock,
                  localizer: Localizer, odom_topic: str) -> StatusReport:
    """The status of a node with these counters and parts; ``odom_topic`` as resolved (named
    in the message while no VIO has arrived)."""
    c = counters
    if assembler.odom.newest_stamp_ns is None:
        level, message = 'WARN', f'waiting for VIO on {odom_topic}'
    elif not localizer.initialized:
        level, message = 'WARN', 'waiting for an initial pose'
    elif c.dropped_vio_stale and c.frames_processed == 0:
        level, message = 'WARN', 'VIO stale'
    else:  # the integrity state: localizing / degraded / lost
        state = localizer.state
        level = STATE_LEVELS.get(state, 'ERROR')
        message = state if state == 'localizing' else f'{state}: {localizer.state_reason}'
    lat = sorted(c.latency_ms)
    sync = assembler.sync
    values: dict[str, Any] = {
        # Inputs: images_received = 3 * frames_synchronised + dropped_unsynchronised +
        # images_queued; frames_synchronised = frames_received + dropped_no_odom +
        # frames_waiting_for_vio; frames_received = frames_processed + dropped_*.
        'images_received': sync.stats.received,
        'frames_synchronised': sync.stats.matched_sets,
        'images_queued': sync.queued,
        'frames_waiting_for_vio': assembler.pending,
        'frames_received': c.frames_received, 'frames_processed': c.frames_processed,
        'dropped_busy': c.dropped_busy, 'dropped_decode': c.dropped_decode,
        'dropped_not_initialized': c.dropped_not_initialized,
        'dropped_vio_stale': c.dropped_vio_stale, 'dropped_error': c.dropped_error,
        'dropped_reset': c.dropped_reset, 'dropped_stale': c.dropped_stale,
        'dropped_unsynchronised': sync.stats.dropped_unmatched,
        'dropped_no_odom': assembler.stats.dropped_no_odom,
        'odometry_received': c.odometry_received,
        'bad_odometry': c.bad_odom, 'fixes_published': c.fixes,
        'fixes_rejected': c.rejected, 'resets': c.resets,
        'bev_images_published': c.bev_images,
        'last_score': f'{c.last_score:.3f}',
        'latency_ms_median': f'{lat[len(lat) // 2]:.1f}' if lat else 'n/a',
        'rejection_reasons': _counts(c.reasons),
        # Hostile input and stray stamps (input_guard, time_policy).
        'messages_held_off_clock': input_clock.held,
        'clock_jumps_forward': c.clock_jumps_forward,
        'images_rejected': c.images_rejected,
        'odometry_out_of_order': assembler.stats.odom_rejected,
        'odometry_out_of_bounds': c.odometry_out_of_bounds,
        'odometry_too_fast': c.odometry_too_fast,
        'odometry_bad_covariance': c.odometry_bad_covariance,
        'vio_jumps': c.vio_jumps, 'initialpose_rejected': c.initialpose_rejected,
        'outputs_non_finite': c.outputs_non_finite,
        'callback_errors': c.callback_errors,
        'callback_error_sources': _counts(c.callback_error_sources),
        'last_reset': c.last_reset,
        # Integrity: state, reason, fixes fused / gated / inconsistent, re-acquisitions.
        **localizer.diagnostics(),
    }
    return StatusReport(level, message, {k: str(v) for k, v in values.items()})
