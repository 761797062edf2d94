"""The node under the upstream ROS 2 conventions: namespaces, params files, `ros2 param set`.

Over real DDS, the node as its own process: the shipped params file (keyed ``/**:``) under a
namespace, a file keyed for another node, and the SetParameters / DescribeParameters services
that ``ros2 param set|describe`` and rqt call.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bevrender_ros.calibration import load_cameras
from bevrender_ros.pipeline import localizer_status
from bevrender_ros.recording import read_frames, read_truth, RecordingTopics
from test.ros_harness import bag_messages, initialpose_msg, Peer, play, start_node, stop_node

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped  # noqa: E402
from rcl_interfaces.srv import DescribeParameters, GetParameters, SetParameters  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
NS = 1_000_000_000


@pytest.fixture(scope='module')
def world(tiny_world: Path) -> dict[str, Any]:
    """The tiny world with its frames, truth and the messages to play."""
    topics = RecordingTopics.for_rig(load_cameras(tiny_world / 'cameras.yaml'))
    return {'path': tiny_world, 'frames': list(read_frames(tiny_world / 'bag', topics)),
            'truth': read_truth(tiny_world / 'bag'),
            'messages': bag_messages(tiny_world / 'bag', [*topics.cameras, topics.odom])}


def _paths(world: dict[str, Any]) -> dict[str, str]:
    return {'map_path': str(world['path'] / 'map.tif'),
            'cameras_file': str(world['path'] / 'cameras.yaml')}


def _stamp(msg: Any) -> int:
    return msg.header.stamp.sec * NS + msg.header.stamp.nanosec


def _log(tmp_path: Path) -> str:
    return (tmp_path / 'node.log').read_text()


def _localize(peer: Peer, world: dict[str, Any], prefix: str = '') -> None:
    """Send the initial pose and play the recording into a node under ``prefix``."""
    pub = peer.publisher(prefix + '/initialpose', PoseWithCovarianceStamped)
    assert peer.spin_until(lambda: pub.get_subscription_count() > 0, 10.0)
    first = world['frames'][0].stamp_ns
    pub.publish(initialpose_msg(world['truth'].lookup(first), first))
    peer.spin(0.3)
    play(peer, world['messages'], 2.0, lambda topic, raw, _t: (prefix + topic, raw))
    peer.spin(2.5)  # the last frame, then a diagnostics period


def _call(peer: Peer, srv_type: Any, name: str, request: Any) -> Any:
    client = peer.node.create_client(srv_type, name)
    assert client.wait_for_service(timeout_sec=10.0), f'no service {name}'
    future = client.call_async(request)
    assert peer.spin_until(future.done, 10.0), f'{name} did not answer'
    return future.result()


def _set(peer: Peer, name: str, value: Any) -> Any:
    """One SetParameters call (what `ros2 param set /localizer NAME VALUE` sends)."""
    request = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
    return _call(peer, SetParameters, '/localizer/set_parameters', request).results[0]


def test_namespaced_node_with_the_shipped_params_file_localizes(world: dict[str, Any],
                                                                tmp_path: Path) -> None:
    """``-r __ns:=/ugv --params-file config/localizer.yaml``: the file applies, topics move."""
    # With the world's DEM, as its benchmark runs: the network's fused fixes are cross-checked
    # against an IPM render of the frame, which needs the terrain on this hilly world.
    # Every frame queued (frame_queue_size, the bag-replay setting): with the newest-frame
    # default the worker skipped frames under load, and some runs got no fix.
    frames = len(world['frames'])
    node = start_node(tmp_path, params_file=ROOT / 'config' / 'localizer.yaml',
                      ros_args=('-r', '__ns:=/ugv'), dem_path=str(world['path'] / 'dem.tif'),
                      frame_queue_size=frames, **_paths(world))
    peer = Peer()
    try:
        peer.listen('/ugv/localizer/pose_fix', PoseStamped)
        peer.listen('/diagnostics', DiagnosticArray)
        assert peer.spin_until(lambda: bool(peer.received['/diagnostics']), 30.0), _log(tmp_path)
        first = peer.received['/diagnostics'][0].status[0]
        # Named from the fully qualified name, and it says what it is waiting for.
        assert first.name == '/ugv/localizer: localization'
        assert first.message == 'waiting for VIO on /ugv/vio/odom'
        _localize(peer, world, '/ugv')
        assert peer.spin_until(lambda: int(localizer_status(peer.received['/diagnostics']).get(
            'frames_processed', 0)) == frames, 60.0), _log(tmp_path)
        peer.spin(1.5)  # the last fix
        diag = localizer_status(peer.received['/diagnostics'])
        assert node.poll() is None, _log(tmp_path)
    finally:
        peer.close()
        code = stop_node(node)
    fixes = peer.received['/ugv/localizer/pose_fix']
    assert diag['dropped_busy'] == '0'
    # On this 12 s drive the cross-checked fused fixes start after the first ~20 frames
    # (fusion and the estimate's confirmation).
    assert len(fixes) >= 3, str(diag)
    truth = world['truth']
    errors = [math.hypot(m.pose.position.x - truth.lookup(_stamp(m)).x,
                         m.pose.position.y - truth.lookup(_stamp(m)).y) for m in fixes]
    assert np.median(errors) < 3.0 and code == 0


def test_params_file_keyed_for_another_node_names_the_node(world: dict[str, Any],
                                                           tmp_path: Path) -> None:
    """A file keyed ``localizer:`` sets nothing for /ugv/localizer: the error says so."""
    params = tmp_path / 'old_style.yaml'
    params.write_text('localizer:\n  ros__parameters:\n' + ''.join(
        f"    {k}: '{v}'\n" for k, v in _paths(world).items()))
    node = start_node(tmp_path, params_file=params, ros_args=('-r', '__ns:=/ugv'))
    code = node.wait(timeout=60)
    log = _log(tmp_path)
    assert code == 2, log
    assert 'node /ugv/localizer got no value for it' in log and "'/**:'" in log, log
    assert 'Traceback' not in log and len(log.strip().splitlines()) == 1, log


def test_grouped_parameters_read_nested_from_a_params_file_reach_the_core(
        world: dict[str, Any], tmp_path: Path) -> None:
    """``filter:`` / ``supervisor:`` / ``matcher:`` sections, as rcl parses them, are the
    dotted parameters (``ros2 param get /localizer filter.robust``); a bad one stops start-up
    with one line naming it."""
    params = tmp_path / 'grouped.yaml'
    paths = ''.join(f"    {k}: '{v}'\n" for k, v in _paths(world).items())
    params.write_text('/**:\n  ros__parameters:\n' + paths + "    renderer: ipm\n"
                      "    filter:\n      robust: cauchy\n"
                      '    supervisor:\n      confirm_fixes: 3\n'
                      '    matcher:\n      cov_scale: 2.0\n')
    node = start_node(tmp_path, params_file=params)
    peer = Peer()
    try:
        names = ['filter.robust', 'supervisor.confirm_fixes', 'matcher.cov_scale']
        got = _call(peer, GetParameters, '/localizer/get_parameters',
                    GetParameters.Request(names=names)).values
        assert (got[0].string_value, got[1].integer_value, got[2].double_value) == \
            ('cauchy', 3, 2.0), _log(tmp_path)
    finally:
        peer.close()
        stop_node(node)
    params.write_text(params.read_text().replace('confirm_fixes: 3', 'confirm_fixes: 0'))
    bad = tmp_path / 'bad'
    bad.mkdir()
    node = start_node(bad, params_file=params)
    assert node.wait(timeout=60) == 2
    log = _log(bad)
    assert 'parameter supervisor.confirm_fixes: must be >= 1' in log, log
    assert len(log.strip().splitlines()) == 1, log


def test_diagnostics_keep_coming_while_sim_time_stands_still(world: dict[str, Any],
                                                             tmp_path: Path) -> None:
    """``use_sim_time`` with no /clock (a paused or finished bag): the status still comes once a
    period, so a node working off queued frames does not look dead."""
    node = start_node(tmp_path, ros_args=('-p', 'use_sim_time:=true'), **_paths(world))
    peer = Peer()
    try:
        peer.listen('/diagnostics', DiagnosticArray)
        assert peer.spin_until(lambda: len(peer.received['/diagnostics']) >= 2, 30.0), \
            _log(tmp_path)
    finally:
        peer.close()
        stop_node(node)


def test_set_parameters_refuses_bad_and_read_only_values_and_applies_a_live_gate(
        world: dict[str, Any], tmp_path: Path) -> None:
    node = start_node(tmp_path, **_paths(world))
    peer = Peer()
    try:
        peer.listen('/localizer/pose_fix', PoseStamped)
        peer.listen('/diagnostics', DiagnosticArray)
        assert peer.spin_until(lambda: bool(peer.received['/diagnostics']), 30.0), _log(tmp_path)
        # Descriptors carry the type, the range and whether the parameter is live.
        described = _call(peer, DescribeParameters, '/localizer/describe_parameters',
                          DescribeParameters.Request(names=['search_m', 'renderer',
                                                            'sync_queue_size'])).descriptors
        search, renderer, queue = described
        assert not search.read_only and not search.dynamic_typing
        assert (search.floating_point_range[0].from_value,
                search.floating_point_range[0].to_value) == (10.0, 2000.0)
        assert renderer.read_only and "one of 'bevrender', 'ipm', 'ipm-accum'" in \
            renderer.additional_constraints
        assert queue.read_only and (queue.integer_range[0].from_value,
                                    queue.integer_range[0].to_value) == (1, 100)
        refused = {
            ('search_m', -5.0): 'out of range',
            ('search_m', 'hello'): 'Wrong parameter type',
            ('renderer', 'foo'): 'read-only',
            ('renderer', 'ipm'): 'read-only',
            ('max_jump_m', 0.0): 'max_jump_m',  # in the range, refused by the matcher's check
        }
        for (name, value), reason in refused.items():
            result = _set(peer, name, value)
            assert not result.successful and reason in result.reason, (name, value,
                                                                       result.reason)
        # A valid gate is applied live: no IPM match on this world scores 0.99.
        assert _set(peer, 'min_score', 0.99).successful
        got = _call(peer, GetParameters, '/localizer/get_parameters',
                    GetParameters.Request(names=['min_score', 'search_m'])).values
        assert (got[0].double_value, got[1].double_value) == (0.99, 200.0)
        _localize(peer, world)
        diag = localizer_status(peer.received['/diagnostics'])
        assert node.poll() is None, _log(tmp_path)
    finally:
        peer.close()
        code = stop_node(node)
    processed = int(diag['frames_processed'])
    assert processed >= 5 and int(diag['fixes_rejected']) == processed, str(diag)
    assert peer.received['/localizer/pose_fix'] == [] and int(diag['fixes_published']) == 0
    assert 'low_score' in diag['rejection_reasons'], diag
    assert 'applied min_score=0.99' in _log(tmp_path) and code == 0
