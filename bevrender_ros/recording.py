"""Offline access to rosbag2 recordings (rosbags, no ROS graph): frames and ground truth.

Messages are read in recording order and fed to the same :class:`FrameAssembler` the node uses.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Collection, Iterator

from rosbags.highlevel import AnyReader
from rosbags.typesys import get_typestore, Stores

from bevrender_ros.errors import RecordingError
from bevrender_ros.frames import Frame, FrameAssembler
from bevrender_ros.geometry import PinholeCamera
from bevrender_ros.messages import MessageError, pose_tilt, pose_to_se2
from bevrender_ros.sync import PoseBuffer, stamp_to_ns

DEFAULT_ODOM_TOPIC = '/vio/odom'
DEFAULT_TRUTH_TOPIC = '/ground_truth/pose'


@dataclass(frozen=True)
class RecordingTopics:
    """Absolute topic names in the recording."""

    cameras: tuple[str, ...]
    odom: str = DEFAULT_ODOM_TOPIC
    truth: str = DEFAULT_TRUTH_TOPIC

    @staticmethod
    def for_rig(cameras: list[PinholeCamera], odom: str = DEFAULT_ODOM_TOPIC,
                truth: str = DEFAULT_TRUTH_TOPIC) -> RecordingTopics:
        """Camera topics from the calibration (relative names are taken as global)."""
        return RecordingTopics(tuple('/' + c.topic.lstrip('/') for c in cameras), odom, truth)


def recorded_camera_topic(recorded: Collection[str], topic: str) -> str:
    """The topic a camera's images are recorded on: ``topic`` itself (``sensor_msgs/Image``), or
    else ``<topic>/compressed`` (``CompressedImage``, image_transport's name) when only that is
    in ``recorded``; ``topic`` when neither is (the caller reports it missing)."""
    compressed = topic.rstrip('/') + '/compressed'
    return compressed if topic not in recorded and compressed in recorded else topic


def open_recording(path: Path) -> AnyReader:
    """Open a rosbag2 recording with the Jazzy typestore; :class:`RecordingError` if unreadable."""
    if not path.exists():
        raise RecordingError(f'{path}: recording does not exist')
    try:
        reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY))
        reader.open()
    except Exception as exc:  # rosbags raises several unrelated error types
        raise RecordingError(f'{path}: cannot read rosbag2 recording ({exc})') from None
    return reader


def read_truth(path: str | Path, topic: str = DEFAULT_TRUTH_TOPIC) -> PoseBuffer:
    """All ground-truth poses (``PoseStamped`` in ``map``) of a recording, for lookup by stamp."""
    path = Path(path)
    reader = open_recording(path)
    try:
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:
            raise RecordingError(f'{path}: no ground-truth topic {topic}; topics: '
                                 f'{sorted({c.topic for c in reader.connections})}')
        truth = PoseBuffer(max_age_ns=2**62, max_extrapolation_ns=0)
        for conn, _, raw in reader.messages(connections=conns):
            msg: Any = reader.deserialize(raw, conn.msgtype)
            truth.add(stamp_to_ns(msg.header.stamp), pose_to_se2(msg.pose, topic))
        return truth
    finally:
        reader.close()


def read_frames(path: str | Path, topics: RecordingTopics, slop_ns: int = 50_000_000,
                assembler: FrameAssembler | None = None) -> Iterator[Frame]:
    """Yield the localizer frames of a recording, in order, as the node would assemble them.

    Camera messages stay raw (``sensor_msgs/Image`` or ``CompressedImage`` objects): a camera
    topic that the recording lacks is read from ``<topic>/compressed`` when that is recorded
    (:func:`recorded_camera_topic`); decode them with :func:`bevrender_ros.images.decode_any`.
    """
    path = Path(path)
    reader = open_recording(path)
    assembler = assembler or FrameAssembler(len(topics.cameras), slop_ns)
    try:
        by_topic = {c.topic: c for c in reader.connections}
        cameras = [recorded_camera_topic(by_topic, t) for t in topics.cameras]
        missing = [t for t in (*cameras, topics.odom) if t not in by_topic]
        if missing:
            raise RecordingError(f'{path}: missing topics {missing}; recording has '
                                 f'{sorted(by_topic)}')
        index = {t: i for i, t in enumerate(cameras)}
        conns = [by_topic[t] for t in (*cameras, topics.odom)]
        for conn, _, raw in reader.messages(connections=conns):
            msg: Any = reader.deserialize(raw, conn.msgtype)
            stamp = stamp_to_ns(msg.header.stamp)
            if conn.topic == topics.odom:
                try:
                    frames = assembler.add_odom(stamp, pose_to_se2(msg.pose.pose, conn.topic),
                                                pose_tilt(msg.pose.pose))
                except MessageError:
                    assembler.stats.odom_rejected += 1
                    continue
            else:
                frames = assembler.add_image(index[conn.topic], stamp, msg)
            yield from frames
    finally:
        reader.close()
