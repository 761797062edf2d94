"""``bevrender calibrate``: the rig file (``cameras.yaml``) from a recording's calibration.

A real vehicle's calibration lives in its recordings: each camera driver publishes
``sensor_msgs/CameraInfo`` beside its images, and the robot description (or a
``static_transform_publisher``) publishes the camera mounts on ``/tf_static``. This reads the
first ``CameraInfo`` of every camera and the ``/tf_static`` transforms of a rosbag2 recording
(rosbags, no ROS graph) and writes the :mod:`bevrender_ros.calibration` format:

* ``K``, ``width``, ``height``, ``frame_id`` from ``CameraInfo`` (``--use-p``: the intrinsics of
  the projection matrix ``P``, for rectified image topics);
* ``T_base_cam``: ``base_frame <- camera frame``, composed along the ``/tf_static`` tree (any
  number of hops, e.g. ``base_link -> camera_mount -> cam_front_optical``);
* ``topic``: the image topic beside the ``camera_info`` topic (``/cam_left/image_raw`` for
  ``/cam_left/camera_info``), written relative so that namespaces and remappings apply; ``name``
  from its namespace (``cam_left`` -> ``left``).

Cameras are written in rig order: left to right, by the heading of their optical axes in
``base_frame`` (largest yaw first), unless ``--order`` names them.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
import math
from pathlib import Path
import sys
from typing import Any

import numpy as np

from bevrender_ros.errors import CalibrateError
from bevrender_ros.calibration import save_cameras
from bevrender_ros.geometry import PinholeCamera, rotation_from_quaternion, se3
from bevrender_ros.recording import open_recording, RecordingError

CAMERA_INFO = 'sensor_msgs/msg/CameraInfo'
TF_MESSAGE = 'tf2_msgs/msg/TFMessage'
IMAGE_TYPES = ('sensor_msgs/msg/Image', 'sensor_msgs/msg/CompressedImage')
#: Distortion coefficients smaller than this count as none (the node models pinhole cameras).
DISTORTION_TOLERANCE = 1e-9


@dataclass(frozen=True)
class _Info:
    topic: str
    frame_id: str
    width: int
    height: int
    K: np.ndarray
    P: np.ndarray
    D: np.ndarray


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``calibrate`` subcommand."""
    p = sub.add_parser(
        'calibrate', help="write cameras.yaml from a recording's camera_info and /tf_static",
        description="Write the rig file (cameras.yaml) from a rosbag2 recording: each camera's "
                    'first sensor_msgs/CameraInfo and the camera mounts on /tf_static.')
    p.add_argument('--bag', type=Path, required=True, help='rosbag2 recording folder')
    p.add_argument('--out', type=Path, required=True, help='cameras.yaml to write')
    p.add_argument('--base-frame', default='base_link',
                   help='vehicle frame the mounts are given in (default %(default)s)')
    p.add_argument('--order', help='comma-separated camera names in rig order (default: left '
                                   'to right by the heading of the optical axes)')
    p.add_argument('--use-p', action='store_true',
                   help='take the intrinsics from P (rectified images) instead of K; needed '
                        'when camera_info has distortion')
    p.add_argument('--force', action='store_true', help='overwrite --out if it exists')
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Execute ``bevrender calibrate``."""
    if args.out.exists() and not args.force:
        print(f'bevrender calibrate: {args.out} exists (--force overwrites it)', file=sys.stderr)
        return 2
    try:
        cameras = rig_from_recording(args.bag, args.base_frame, args.use_p)
        if args.order:
            cameras = _ordered(cameras, [n.strip() for n in args.order.split(',') if n.strip()])
    except (CalibrateError, RecordingError) as exc:
        print(f'bevrender calibrate: {exc}', file=sys.stderr)
        return 2
    args.out.parent.mkdir(parents=True, exist_ok=True)
    save_cameras(args.out, cameras, args.base_frame)
    print(f'bevrender calibrate: wrote {args.out}: ' + ', '.join(
        f'{c.name} ({c.topic}, {c.width}x{c.height})' for c in cameras))
    return 0


def rig_from_recording(bag: Path, base_frame: str = 'base_link', use_p: bool = False
                       ) -> list[PinholeCamera]:
    """The cameras of a recording, in rig order (see the module docstring)."""
    infos, transforms, image_topics = _read(Path(bag))
    if not infos:
        raise CalibrateError(f'{bag}: no {CAMERA_INFO} topic in the recording')
    cameras = []
    for info in infos:
        if not use_p and np.any(np.abs(info.D) > DISTORTION_TOLERANCE):
            raise CalibrateError(
                f'{info.topic}: distortion {info.D.tolist()}: the node needs undistorted '
                'images; rectify them (image_proc) and rerun with --use-p')
        k = info.P[:, :3] if use_p else info.K
        if not (k[0, 0] > 0 and k[1, 1] > 0 and info.width > 0 and info.height > 0):
            raise CalibrateError(f'{info.topic}: no calibration (K, width or height is 0)')
        namespace = info.topic.rsplit('/', 1)[0]
        image = next((t for t in image_topics if t.rsplit('/', 1)[0] == namespace),
                     namespace + '/image_raw')
        name = namespace.rsplit('/', 1)[-1]
        name = name[4:] if name.startswith('cam_') and len(name) > 4 else name
        t_base_cam = _chain(transforms, base_frame, info.frame_id, bag)
        cameras.append(PinholeCamera(name, info.width, info.height, k.copy(), t_base_cam,
                                     image.lstrip('/'), info.frame_id))
    names = [c.name for c in cameras]
    if len(set(names)) != len(names):
        raise CalibrateError(f'{bag}: camera names {names} are not unique')
    return sorted(cameras, key=lambda c: -_axis_yaw(c.T_base_cam))


def _read(bag: Path) -> tuple[list[_Info], dict[str, tuple[str, np.ndarray]], list[str]]:
    """First CameraInfo per topic, the /tf_static tree (child -> parent, T_parent_child) and
    the image topics (a compressed topic counts as its raw base topic)."""
    reader = open_recording(bag)
    try:
        infos: dict[str, _Info] = {}
        transforms: dict[str, tuple[str, np.ndarray]] = {}
        wanted = [c for c in reader.connections if c.msgtype == CAMERA_INFO
                  or (c.msgtype == TF_MESSAGE and c.topic == '/tf_static')]
        image_topics = [c.topic.removesuffix('/compressed') for c in reader.connections
                        if c.msgtype in IMAGE_TYPES]
        for conn, _, raw in reader.messages(connections=wanted):
            if conn.msgtype == CAMERA_INFO and conn.topic in infos:
                continue
            msg: Any = reader.deserialize(raw, conn.msgtype)
            if conn.msgtype == CAMERA_INFO:
                infos[conn.topic] = _Info(conn.topic, msg.header.frame_id, int(msg.width),
                                          int(msg.height),
                                          np.asarray(msg.k, float).reshape(3, 3),
                                          np.asarray(msg.p, float).reshape(3, 4),
                                          np.asarray(msg.d, float).reshape(-1))
                continue
            for tf in msg.transforms:
                q, t = tf.transform.rotation, tf.transform.translation
                try:
                    rot = rotation_from_quaternion(q.x, q.y, q.z, q.w)
                except ValueError as exc:
                    raise CalibrateError(f'/tf_static {tf.header.frame_id} -> '
                                         f'{tf.child_frame_id}: {exc}') from None
                transforms[tf.child_frame_id.lstrip('/')] = (
                    tf.header.frame_id.lstrip('/'), se3(rot, [t.x, t.y, t.z]))
        return list(infos.values()), transforms, image_topics
    finally:
        reader.close()


def _chain(transforms: dict[str, tuple[str, np.ndarray]], base: str, frame: str,
           bag: Path) -> np.ndarray:
    """``T_base_frame`` composed along the tree from ``frame`` up to ``base``."""
    t = np.eye(4)
    current, seen = frame.lstrip('/'), set()
    while current != base:
        if current not in transforms or current in seen:
            raise CalibrateError(
                f'{bag}: no /tf_static path from {base} to {frame} (known: '
                + ', '.join(f'{p} -> {c}' for c, (p, _) in sorted(transforms.items())) + ')')
        seen.add(current)
        parent, t_parent_child = transforms[current]
        t = t_parent_child @ t
        current = parent
    return t


def _axis_yaw(t_base_cam: np.ndarray) -> float:
    """Heading (rad, about base z) of a camera's optical axis (its z axis)."""
    axis = t_base_cam[:3, 2]
    return math.atan2(axis[1], axis[0])


def _ordered(cameras: list[PinholeCamera], names: list[str]) -> list[PinholeCamera]:
    by_name = {c.name: c for c in cameras}
    if sorted(names) != sorted(by_name):
        raise CalibrateError(f'--order {names} must name each camera once: {sorted(by_name)}')
    return [by_name[n] for n in names]
