"""Helpers for tests that run the real node over DDS: a world, a node process, a test peer.

Each test run uses its own ROS_DOMAIN_ID so parallel runs on one machine do not meet.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
import os
from pathlib import Path
import signal
import subprocess
import sys
import time
from typing import Any, Callable

from bevrender_ros.dds import use_large_image_profile
from bevrender_ros.geometry import SE2
from bevrender_ros.localizer import DEFAULT_INITIAL_SIGMAS
from bevrender_ros.params import yaml_template

VENV_BIN = Path(sys.executable).parent
DOMAIN_ID = str(150 + os.getpid() % 80)
# The test process is a DDS participant too: give it the same large-image profile as the node.
use_large_image_profile()


def ros_env() -> dict[str, str]:
    """Environment for node subprocesses on the private domain."""
    env = dict(os.environ, ROS_DOMAIN_ID=DOMAIN_ID, RMW_IMPLEMENTATION='rmw_fastrtps_cpp',
               PYTHONUNBUFFERED='1')
    env.setdefault('AMENT_PREFIX_PATH', str(VENV_BIN.parent))
    return env


def initialpose_msg(pose: SE2, stamp_ns: int) -> Any:
    """An ``/initialpose`` message (``map`` frame) at ``pose`` with the default initial sigmas."""
    from geometry_msgs.msg import PoseWithCovarianceStamped
    msg = PoseWithCovarianceStamped()
    msg.header.frame_id = 'map'
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
    msg.pose.pose.position.x, msg.pose.pose.position.y = pose.x, pose.y
    msg.pose.pose.orientation.z = math.sin(pose.yaw / 2)
    msg.pose.pose.orientation.w = math.cos(pose.yaw / 2)
    cov = [0.0] * 36
    cov[0], cov[7], cov[35] = (s * s for s in DEFAULT_INITIAL_SIGMAS)  # x, y, yaw
    msg.pose.covariance = cov
    return msg


def _ros_arg(value: Any) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, list):
        return '[' + ', '.join(repr(float(v)) for v in value) + ']'
    return str(value)


#: What a params file written by :func:`start_node` holds unless the test says otherwise: the
#: IPM renderer (fast), without its cross-check on the green share, which on the tiny world's
#: 12 s leaves too few fixes for tests of the node's ROS behaviour (test_node runs it on).
ROS_TEST_PARAMS: dict[str, Any] = {'renderer': 'ipm', 'matcher.cross_check_m': 0.0}


def start_node(params_dir: Path, executable: Path | None = None, params_file: Path | None = None,
               env: dict[str, str] | None = None, ros_args: tuple[str, ...] = (),
               **overrides: Any) -> subprocess.Popen[str]:
    """Start the localizer; output goes to ``params_dir/node.log``.

    Without ``params_file`` a params file holding ``overrides`` is written, on
    :data:`ROS_TEST_PARAMS` unless they say otherwise (the tests of the node's ROS behaviour
    need a fast renderer; the default network runs in the tests that use the shipped file);
    with one, the overrides
    go on the command line (``-p name:=value``) on top of it, as a user would.
    ``ros_args`` go after ``--ros-args`` first (e.g. ``-r __ns:=/ugv``).
    """
    args = list(ros_args)
    if params_file is None:
        params_file = params_dir / 'localizer.yaml'
        params_file.write_text(yaml_template({**ROS_TEST_PARAMS, **overrides}))
    else:
        for name, value in overrides.items():
            args += ['-p', f'{name}:={_ros_arg(value)}']
    log = open(params_dir / 'node.log', 'w')  # noqa: SIM115 - closed with the process
    exe = executable or VENV_BIN / 'localizer'
    return subprocess.Popen([str(exe), '--ros-args', '--params-file', str(params_file), *args],
                            env={**ros_env(), **(env or {})}, stdout=log,
                            stderr=subprocess.STDOUT, text=True)


def stop_node(proc: subprocess.Popen[str]) -> int:
    """SIGINT, then wait; returns the exit code."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


@dataclass
class Peer:
    """A test-side rclpy node on the private domain that records what it hears."""

    received: dict[str, list[Any]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        os.environ['ROS_DOMAIN_ID'] = DOMAIN_ID
        self.rclpy = rclpy
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context, domain_id=int(DOMAIN_ID))
        self.node = rclpy.create_node('test_peer', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._publishers: dict[str, Any] = {}

    def listen(self, topic: str, msg_type: Any, qos: Any = 50) -> None:
        """Record every message on ``topic``."""
        self.received.setdefault(topic, [])
        self.node.create_subscription(msg_type, topic, self.received[topic].append, qos)

    def publisher(self, topic: str, msg_type: Any, qos: Any = 10) -> Any:
        """A (cached) publisher."""
        if topic not in self._publishers:
            self._publishers[topic] = self.node.create_publisher(msg_type, topic, qos)
        return self._publishers[topic]

    def spin(self, seconds: float) -> None:
        """Process callbacks for ``seconds``."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.02)

    def spin_until(self, condition: Callable[[], bool], timeout: float) -> bool:
        """Spin until ``condition()`` or the timeout; returns the condition."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if condition():
                return True
            self.executor.spin_once(timeout_sec=0.02)
        return condition()

    def close(self) -> None:
        """Shut the context down."""
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.context)


def bag_messages(bag: Path, topics: list[str] | None = None) -> list[tuple[str, str, int, bytes]]:
    """(topic, msgtype, log time ns, raw CDR) of a recording, in order."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import get_typestore, Stores
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        return [(c.topic, c.msgtype, t, bytes(raw)) for c, t, raw in reader.messages(conns)]


def play(peer: Peer, messages: list[tuple[str, str, int, bytes]], rate: float,
         transform: Callable[[str, bytes, int], tuple[str, Any] | None] | None = None) -> None:
    """Publish recorded messages with their timing scaled by ``rate``, spinning in between.

    ``transform(topic, raw, log_time_ns)`` may rename a topic, replace the payload (bytes or a
    message), or drop the message (None).
    """
    from rclpy.qos import qos_profile_sensor_data
    from bevrender_ros.replay import message_class
    # Create every publisher first and wait until the node has matched it: messages sent during
    # discovery are lost, and the test must not depend on that race. A topic whose first
    # messages the transform drops gets its publisher from the first message it keeps.
    ready: set[str] = set()
    for topic, msgtype, t_ns, raw in messages:
        if topic in ready:
            continue
        out = transform(topic, raw, t_ns) if transform is not None else (topic, raw)
        if out is not None:
            ready.add(topic)
            cls = message_class(msgtype) if isinstance(out[1], bytes) else type(out[1])
            pub = peer.publisher(out[0], cls, qos_profile_sensor_data)
            peer.spin_until(lambda: pub.get_subscription_count() > 0, 10.0)
    peer.spin(0.2)  # the subscriber's side of the match may complete a little later
    t0_bag, t0 = messages[0][2], time.monotonic()
    for topic, msgtype, t_ns, raw in messages:
        payload: Any = raw
        msg_cls = message_class(msgtype)
        if transform is not None:
            out = transform(topic, raw, t_ns)
            if out is None:
                continue
            topic, payload = out
            if not isinstance(payload, bytes):
                msg_cls = type(payload)
        due = t0 + (t_ns - t0_bag) * 1e-9 / rate
        while time.monotonic() < due:
            peer.executor.spin_once(timeout_sec=max(0.0, min(0.01, due - time.monotonic())))
        peer.publisher(topic, msg_cls, qos_profile_sensor_data).publish(payload)
