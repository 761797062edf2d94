"""Nothing raised at an entry point ends the node: exceptions injected into every callback, the
timer and the worker of an in-process node, fed over DDS, are caught, counted and logged.

The node class runs in this process (its own executor), so its internals can be patched to
raise; the messages still arrive over DDS from a second node.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
import time
from typing import Any, Callable, Iterator

import pytest

from bevrender_ros.calibration import load_cameras
from bevrender_ros.params import yaml_template
from test.ros_harness import DOMAIN_ID, initialpose_msg

rclpy = pytest.importorskip('rclpy')

from geometry_msgs.msg import PoseWithCovarianceStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from sensor_msgs.msg import Image  # noqa: E402

from bevrender_ros.geometry import SE2  # noqa: E402
from bevrender_ros.node import LocalizerNode  # noqa: E402

NS = 1_000_000_000
T0 = 1_700_000_000 * NS


class Harness:
    """An in-process localizer node and a publisher node on one context."""

    def __init__(self, world: Path, tmp_path: Path) -> None:
        params = tmp_path / 'localizer.yaml'
        params.write_text(yaml_template({'renderer': 'ipm', 'map_path': str(world / 'map.tif'),
                                         'cameras_file': str(world / 'cameras.yaml')}))
        os.environ['ROS_DOMAIN_ID'] = DOMAIN_ID
        self.context = rclpy.context.Context()
        rclpy.init(args=['--ros-args', '--params-file', str(params)], context=self.context,
                   domain_id=int(DOMAIN_ID))
        self.node = LocalizerNode(context=self.context)
        self.peer = rclpy.create_node('injector', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.peer)
        self.cameras = load_cameras(world / 'cameras.yaml')
        self.pubs = {
            'image': self.peer.create_publisher(Image, self.cameras[0].topic,
                                                rclpy.qos.qos_profile_sensor_data),
            'odom': self.peer.create_publisher(Odometry, 'vio/odom',
                                               rclpy.qos.qos_profile_sensor_data),
            'initialpose': self.peer.create_publisher(PoseWithCovarianceStamped, 'initialpose',
                                                      10)}
        assert self.spin_until(lambda: all(p.get_subscription_count() for p in
                                           self.pubs.values()), 10.0)
        self.k = 0

    def spin_until(self, condition: Callable[[], bool], timeout: float) -> bool:
        """Spin both nodes (exceptions from callbacks would come out here)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end and not condition():
            self.executor.spin_once(timeout_sec=0.02)
        return condition()

    def odom(self) -> Odometry:
        self.k += 1
        msg = Odometry()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(T0 + self.k * NS // 20, NS)
        msg.pose.pose.position.x = 0.1 * self.k
        msg.pose.pose.orientation.w = 1.0
        return msg

    def image(self) -> Image:
        cam = self.cameras[0]
        msg = Image(height=cam.height, width=cam.width, encoding='rgb8', step=cam.width * 3)
        msg.data = bytes(cam.height * cam.width * 3)
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(T0 + self.k * NS // 20, NS)
        return msg

    def close(self) -> None:
        self.node.shutdown()
        self.executor.shutdown()
        self.node.destroy_node()
        self.peer.destroy_node()
        rclpy.shutdown(context=self.context)


@pytest.fixture()
def harness(tiny_world: Path, tmp_path: Path) -> Iterator[Harness]:
    h = Harness(tiny_world, tmp_path)
    yield h
    h.close()


def boom(*_args: Any, **_kwargs: Any) -> Any:
    raise RuntimeError('injected fault')


def test_exceptions_at_every_entry_point_are_caught_counted_and_the_node_goes_on(
        harness: Harness, monkeypatch: pytest.MonkeyPatch) -> None:
    node, c = harness.node, harness.node.counters
    # Warm up: VIO and images flow (the input clock starts on two streams).
    for _ in range(6):
        harness.pubs['odom'].publish(harness.odom())
        harness.pubs['image'].publish(harness.image())
        harness.spin_until(lambda: False, 0.05)
    assert harness.spin_until(lambda: len(node.assembler.odom) > 0, 5.0)
    cases: list[tuple[str, str, str, str, Callable[[], None]]] = [
        # (entry, patched object, attribute, callback_error_sources key, trigger)
        ('image', 'assembler', 'add_image', harness.cameras[0].topic,
         lambda: harness.pubs['image'].publish(harness.image())),
        ('odom', 'speed_gate', 'check', 'vio/odom',
         lambda: harness.pubs['odom'].publish(harness.odom())),
        ('initialpose', 'localizer', 'set_pose', 'initialpose',
         lambda: harness.pubs['initialpose'].publish(
             initialpose_msg(SE2(100.0, 100.0, 0.0), 0))),
        ('timer', 'node', '_publish_diagnostics', 'diagnostics timer', lambda: None),
        ('worker', 'node', '_process', 'worker',
         lambda: node.mailbox.put(_frame())),
        ('clock', 'input_clock', 'restart_at', '/clock', lambda: node._on_clock_jump(None)),
    ]
    for entry, owner, attribute, source, trigger in cases:
        target = node if owner == 'node' else getattr(node, owner)
        with monkeypatch.context() as patch:
            patch.setattr(target, attribute, boom)
            before = (c.callback_errors,)
            trigger()
            assert harness.spin_until(lambda: c.callback_errors > before[0], 5.0), entry
            assert c.callback_error_sources.get(source, 0) >= 1, (entry, c)
        assert node.context.ok()
    # Refusals log at two severities through one guard (rclpy's logger is strict about that).
    bad = harness.odom()
    bad.pose.pose.position.x = math.nan
    harness.pubs['odom'].publish(bad)
    wrong = initialpose_msg(SE2(100.0, 100.0, 0.0), 0)
    wrong.header.frame_id = 'odom'
    harness.pubs['initialpose'].publish(wrong)
    assert harness.spin_until(lambda: c.bad_odom >= 1 and c.initialpose_rejected >= 1, 5.0)
    assert c.callback_errors == len(cases), c.callback_error_sources
    # Unpatched again: the same callbacks work.
    n = len(node.assembler.odom)
    harness.pubs['odom'].publish(harness.odom())
    assert harness.spin_until(lambda: len(node.assembler.odom) > n, 5.0)
    assert node._worker.is_alive()
    # The /clock evidence (use_sim_time) resets through the same path as a jump of every input.
    resets = c.resets
    node._on_clock_jump(None)
    assert c.resets == resets + 1 and c.last_reset, c
    assert len(node.assembler.odom) == 0 and not node.localizer.initialized
    assert math.isfinite(float(c.callback_errors))


def _frame() -> Any:
    from bevrender_ros.frames import Frame
    return Frame(T0, [], SE2())


def test_renderer_bevrender_alone_brings_the_networks_model_and_matching(
        tiny_world: Path) -> None:
    """``-p renderer:=bevrender`` and nothing else: the node runs the shipped model with the
    matching chosen for it (params.DEPENDENT_DEFAULTS), and an explicit value still wins."""
    from bevrender_ros.params import NETWORK_MATCHING, SHIPPED_MODEL
    context = rclpy.context.Context()
    rclpy.init(args=['--ros-args', '-p', f'map_path:={tiny_world / "map.tif"}',
                     '-p', f'cameras_file:={tiny_world / "cameras.yaml"}',
                     '-p', 'renderer:=bevrender', '-p', 'map_blur_m:=0.5'],
               context=context, domain_id=int(DOMAIN_ID))
    try:
        node = LocalizerNode(context=context)
        try:
            assert node.get_parameter('model_path').value == SHIPPED_MODEL
            assert node.get_parameter('gray_weights').value == NETWORK_MATCHING['gray_weights']
            assert node.get_parameter('fusion_frames').value == NETWORK_MATCHING['fusion_frames']
            assert node.get_parameter('map_blur_m').value == 0.5  # given: kept
            assert node.settings.matcher.gray_weights == (1.0, 0.0, 0.0)
        finally:
            node.shutdown()
            node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
