"""The /diagnostics status of the node, computed without ROS (bevrender_ros.diagnostics)."""

from __future__ import annotations

from dataclasses import dataclass, field

from bevrender_ros.diagnostics import status_report
from bevrender_ros.frames import FrameAssembler
from bevrender_ros.geometry import SE2
from bevrender_ros.pipeline import Counters
from bevrender_ros.time_policy import InputClock


@dataclass
class _Localizer:
    """What the report reads of a localizer."""

    initialized: bool = True
    state: str = 'localizing'
    state_reason: str = 'fixes agree with VIO'
    extra: dict[str, str] = field(default_factory=lambda: {'state': 'localizing'})

    def diagnostics(self) -> dict[str, str]:
        return self.extra


def _report(localizer: _Localizer, with_odom: bool = True, **counts: int):
    assembler = FrameAssembler(3, 50_000_000)
    if with_odom:
        assembler.add_odom(1_000_000_000, SE2(0.0, 0.0, 0.0))
    counters = Counters(**counts)
    counters.reasons = {'not_sharp': 2}
    return status_report(counters, assembler, InputClock(4), localizer, '/ugv/vio/odom')


def test_level_and_message_follow_the_inputs_then_the_integrity_state() -> None:
    waiting = _report(_Localizer(), with_odom=False)
    assert (waiting.level, waiting.message) == ('WARN', 'waiting for VIO on /ugv/vio/odom')
    no_pose = _report(_Localizer(initialized=False))
    assert (no_pose.level, no_pose.message) == ('WARN', 'waiting for an initial pose')
    stale = _report(_Localizer(), dropped_vio_stale=3)
    assert (stale.level, stale.message) == ('WARN', 'VIO stale')
    assert _report(_Localizer()).level == 'OK'
    lost = _report(_Localizer(state='lost', state_reason='6 fixes rejected'))
    assert (lost.level, lost.message) == ('ERROR', 'lost: 6 fixes rejected')
    assert _report(_Localizer(state='degraded')).level == 'WARN'


def test_values_are_strings_with_the_counters_and_the_localizers_own() -> None:
    report = _report(_Localizer(), frames_received=7, frames_processed=5, dropped_busy=2)
    values = report.values
    assert all(isinstance(v, str) for v in values.values())
    assert (values['frames_received'], values['frames_processed'], values['dropped_busy']) == \
        ('7', '5', '2')
    assert values['rejection_reasons'] == 'not_sharp: 2' and values['state'] == 'localizing'
    assert values['latency_ms_median'] == 'n/a' and values['messages_held_off_clock'] == '0'
