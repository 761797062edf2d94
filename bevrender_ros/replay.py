"""``bevrender replay``: play a rosbag2 recording into the ROS graph (where ros2 bag is missing).

Reads with rosbags, publishes the recorded CDR bytes unchanged through rclpy (no
deserialisation), keeps the recorded timing (scaled by ``--rate``), offers each topic with its
recorded QoS where the bag says it, and publishes ``/clock`` with ``--clock`` so that nodes with
``use_sim_time`` follow the recording. ``--loop`` starts over at the end (a backward time jump).
Into the localizer, always with ``--wait-for`` (messages sent before discovery has matched the
node are lost, so a replay without it gives a different number of fixes from run to run)::

    bevrender replay W/bag --clock \
        --wait-for /cam_left/image_raw /cam_front/image_raw /cam_right/image_raw /vio/odom
"""

from __future__ import annotations

import argparse
import importlib
from pathlib import Path
import signal
import sys
import time
from typing import Any

import yaml

#: /clock publication rate while waiting between messages (Hz), as ``ros2 bag play --clock``.
CLOCK_HZ = 40.0


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``replay`` subcommand."""
    p = sub.add_parser(
        'replay', help='play a rosbag2 recording into the ROS graph',
        description='Play a rosbag2 recording (sqlite3 or mcap) into the ROS graph with its '
                    'recorded timing, like `ros2 bag play`, using rosbags + rclpy.')
    p.add_argument('bag', type=Path, help='rosbag2 folder')
    p.add_argument('--rate', type=float, default=1.0, help='playback speed factor (default 1)')
    p.add_argument('--clock', action='store_true',
                   help=f'publish /clock ({CLOCK_HZ:.0f} Hz and with every message)')
    p.add_argument('--loop', action='store_true', help='start over at the end, until Ctrl-C')
    p.add_argument('--topics', nargs='+', help='play only these topics')
    p.add_argument('--exclude', nargs='+', default=[], help='do not play these topics')
    p.add_argument('--delay', type=float, default=0.5,
                   help='seconds to wait after creating publishers, for discovery')
    p.add_argument('--wait-for', nargs='+', default=[], metavar='TOPIC',
                   help='before playing, wait until each of these (played) topics has a '
                        'subscriber, up to --wait-timeout seconds: messages sent before '
                        'discovery completes are lost')
    p.add_argument('--wait-timeout', type=float, default=30.0,
                   help='seconds --wait-for waits at most (default 30), then plays anyway')
    p.add_argument('--remap', nargs='+', default=[], metavar='FROM:=TO',
                   help='publish a recorded topic under another name')
    p.set_defaults(func=run)


def message_class(msgtype: str) -> Any:
    """``'sensor_msgs/msg/Image'`` -> the rclpy message class."""
    package, _, name = msgtype.split('/')
    return getattr(importlib.import_module(f'{package}.msg'), name)


def recorded_qos(offered: str | list[Any] | None, default_depth: int = 10) -> Any:
    """The QoS to offer: the recorded profile (first one) when the bag has it, else reliable."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    profiles: Any = offered
    if isinstance(offered, str):
        try:
            profiles = yaml.safe_load(offered) if offered.strip() else None
        except yaml.YAMLError:
            profiles = None
    qos = QoSProfile(depth=default_depth)
    if isinstance(profiles, list) and profiles and isinstance(profiles[0], dict):
        first = profiles[0]
        rel = first.get('reliability')
        dur = first.get('durability')
        # rosbag2 writes enum values (1 = reliable / transient_local, 2 = best effort /
        # volatile) or names, depending on the version.
        if rel in (2, 'best_effort', 'BEST_EFFORT'):
            qos.reliability = ReliabilityPolicy.BEST_EFFORT
        if dur in (1, 'transient_local', 'TRANSIENT_LOCAL'):
            qos.durability = DurabilityPolicy.TRANSIENT_LOCAL
        depth = first.get('depth')
        if isinstance(depth, int) and depth > 0:
            qos.depth = depth
    return qos


def run(args: argparse.Namespace) -> int:
    """Execute ``bevrender replay``."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import get_typestore, Stores
    import rclpy
    from rclpy.executors import ExternalShutdownException

    if args.rate <= 0:
        print('bevrender replay: --rate must be > 0', file=sys.stderr)
        return 2
    if not args.bag.exists():
        print(f'bevrender replay: {args.bag} does not exist', file=sys.stderr)
        return 2
    remap = dict(r.split(':=', 1) for r in args.remap if ':=' in r)
    from bevrender_ros.dds import use_large_image_profile
    use_large_image_profile()  # before the first participant exists
    # Only the program name: the rest of sys.argv (FROM:=TO of --remap) would reach rcl as
    # deprecated legacy remapping rules. No rclpy signal handler: it shuts the context down
    # from inside the signal, so a publish in progress fails instead of the loop ending; with
    # Python's, Ctrl-C and SIGTERM end the playback at the next instruction, context intact.
    from rclpy.signals import SignalHandlerOptions
    rclpy.init(args=[sys.argv[0] if sys.argv else 'bevrender'],
               signal_handler_options=SignalHandlerOptions.NO)
    # Installed explicitly: a process started in the background of a script inherits SIGINT
    # ignored, and Python then leaves it so.
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, signal.default_int_handler)
    node = rclpy.create_node('bevrender_replay')
    played = [0]  # counted as messages go out, so an interrupted replay reports the truth
    try:
        with AnyReader([args.bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
            conns = [c for c in reader.connections if (not args.topics or c.topic in args.topics)
                     and c.topic not in args.exclude]
            publishers = {}
            playable = []
            for c in conns:
                try:
                    cls = message_class(c.msgtype)
                except (ImportError, AttributeError, ValueError):
                    # e.g. tf2_msgs where only the common interfaces are installed
                    node.get_logger().warning(f'skipping {c.topic}: message type {c.msgtype} '
                                              'is not installed here')
                    continue
                offered = getattr(c.ext, 'offered_qos_profiles', None)
                publishers[c.id] = node.create_publisher(cls, remap.get(c.topic, c.topic),
                                                         recorded_qos(offered))
                playable.append(c)
            conns = playable
            clock_pub = None
            if args.clock:
                from rclpy.qos import QoSProfile
                from rosgraph_msgs.msg import Clock
                clock_pub = node.create_publisher(Clock, '/clock', QoSProfile(depth=1))
            _wait_for_subscribers(node, publishers, conns, remap, args.wait_for,
                                  args.wait_timeout)
            node.get_logger().info(f'playing {args.bag} ({len(conns)} topics) at {args.rate}x')
            time.sleep(args.delay)
            while True:
                _play_once(reader, conns, publishers, clock_pub, args.rate, played)
                if not args.loop or not rclpy.ok():
                    break
                node.get_logger().info('looping: starting over')
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.get_logger().info(f'played {played[0]} messages')
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def _wait_for_subscribers(node: Any, publishers: dict[int, Any], conns: list[Any],
                          remap: dict[str, str], topics: list[str], timeout_s: float) -> None:
    """Block until each of ``topics`` (as published, after remapping) has a subscriber."""
    if not topics:
        return
    by_topic = {remap.get(c.topic, c.topic): publishers[c.id] for c in conns}
    unknown = [t for t in topics if t not in by_topic]
    if unknown:
        node.get_logger().warning(f'--wait-for: not played, not waited for: {unknown}')
    waiting = [by_topic[t] for t in topics if t in by_topic]
    end = time.monotonic() + timeout_s
    while any(pub.get_subscription_count() == 0 for pub in waiting):
        if time.monotonic() > end:
            missing = [pub.topic_name for pub in waiting if pub.get_subscription_count() == 0]
            node.get_logger().warning(f'no subscriber after {timeout_s:g} s on {missing}; '
                                      'playing anyway')
            return
        time.sleep(0.05)


def _play_once(reader: Any, conns: list[Any], publishers: dict[int, Any], clock_pub: Any,
               rate: float, played: list[int]) -> None:
    """Play the recording once; ``played[0]`` counts every message published."""
    from rosgraph_msgs.msg import Clock
    wall0 = time.monotonic()
    bag0: int | None = None

    def publish_clock(t_ns: int) -> None:
        if clock_pub is not None:
            msg = Clock()
            msg.clock.sec, msg.clock.nanosec = divmod(t_ns, 1_000_000_000)
            clock_pub.publish(msg)

    for conn, t_ns, raw in reader.messages(connections=conns):
        if bag0 is None:
            bag0 = t_ns
        due = wall0 + (t_ns - bag0) * 1e-9 / rate
        while True:
            left = due - time.monotonic()
            if left <= 0:
                break
            if clock_pub is not None:
                # Keep sim time moving between sparse messages.
                now_bag = bag0 + int((time.monotonic() - wall0) * rate * 1e9)
                publish_clock(min(now_bag, t_ns))
                time.sleep(min(left, 1.0 / CLOCK_HZ))
            else:
                time.sleep(left)
        publish_clock(t_ns)
        publishers[conn.id].publish(bytes(raw))
        played[0] += 1
