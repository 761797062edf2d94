"""rosbag2 output of the simulator: every ROS message is built here, and written with rosbags.

Bags are rosbag2 version 9 (Jazzy), mcap or sqlite3 storage, with the offered QoS profiles a
live recording of these publishers would store: sensor-data QoS (best effort, keep last 5) for
images and camera infos, reliable for odometry and ground truth, reliable + transient local
(keep last 1) for ``/tf_static`` as tf2's static broadcaster offers.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np
from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness, QosReliability,
                                QosTime)
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import get_typestore, Stores

from bevrender_ros.geometry import PinholeCamera, quaternion_from_rotation, rotation_from_rpy

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
_T = TYPESTORE.types

# rmw's "infinite" duration as rosbag2 Jazzy records it.
_INFINITE = QosTime(9223372036, 854775807)


def _qos(reliability: QosReliability, depth: int,
         durability: QosDurability = QosDurability.VOLATILE) -> Qos:
    return Qos(QosHistory.KEEP_LAST, depth, reliability, durability, _INFINITE, _INFINITE,
               QosLiveliness.AUTOMATIC, _INFINITE, False)


QOS_SENSOR = _qos(QosReliability.BEST_EFFORT, 5)
QOS_RELIABLE = _qos(QosReliability.RELIABLE, 10)
QOS_STATIC = _qos(QosReliability.RELIABLE, 1, QosDurability.TRANSIENT_LOCAL)

IMAGE = 'sensor_msgs/msg/Image'
COMPRESSED_IMAGE = 'sensor_msgs/msg/CompressedImage'
#: Image formats of the bag: ``raw`` (``Image`` rgb8 on the camera topic) or ``jpeg``
#: (``CompressedImage`` on ``<camera topic>/compressed``, as image_transport records it).
IMAGE_FORMATS = ('raw', 'jpeg')
#: JPEG quality of ``jpeg`` bags (OpenCV's 0-100 scale): compressed_image_transport's default.
JPEG_QUALITY = 80
CAMERA_INFO = 'sensor_msgs/msg/CameraInfo'
ODOMETRY = 'nav_msgs/msg/Odometry'
POSE_STAMPED = 'geometry_msgs/msg/PoseStamped'
NAV_SAT_FIX = 'sensor_msgs/msg/NavSatFix'
TF_MESSAGE = 'tf2_msgs/msg/TFMessage'

TOPIC_ODOM = '/vio/odom'
TOPIC_GT_POSE = '/ground_truth/pose'
TOPIC_GT_FIX = '/ground_truth/fix'
TOPIC_TF_STATIC = '/tf_static'


def image_topic(cam: PinholeCamera) -> str:
    """Absolute image topic of a camera, e.g. ``/cam_left/image_raw``."""
    return '/' + cam.topic.lstrip('/')


def recorded_image_topic(cam: PinholeCamera, image_format: str = 'raw') -> str:
    """The topic the images of ``cam`` are recorded on: the camera topic (``raw``) or
    ``<camera topic>/compressed`` (``jpeg``), what the node subscribes to with
    ``image_transport: raw`` / ``compressed``."""
    if image_format not in IMAGE_FORMATS:
        raise ValueError(f'unknown image format {image_format!r}; choose from {IMAGE_FORMATS}')
    return image_topic(cam) + ('/compressed' if image_format == 'jpeg' else '')


def info_topic(cam: PinholeCamera) -> str:
    """The camera_info topic beside the image topic, e.g. ``/cam_left/camera_info``."""
    return image_topic(cam).rsplit('/', 1)[0] + '/camera_info'


# --- message construction ----------------------------------------------------------------------
def _header(stamp_ns: int, frame_id: str) -> Any:
    stamp = _T['builtin_interfaces/msg/Time'](sec=int(stamp_ns // 1_000_000_000),
                                              nanosec=int(stamp_ns % 1_000_000_000))
    return _T['std_msgs/msg/Header'](stamp=stamp, frame_id=frame_id)


def _pose(xyz: Sequence[float], quat: Sequence[float]) -> Any:
    return _T['geometry_msgs/msg/Pose'](
        position=_T['geometry_msgs/msg/Point'](x=float(xyz[0]), y=float(xyz[1]),
                                               z=float(xyz[2])),
        orientation=_T['geometry_msgs/msg/Quaternion'](x=float(quat[0]), y=float(quat[1]),
                                                       z=float(quat[2]), w=float(quat[3])))


def _vector3(v: Sequence[float] | np.ndarray) -> Any:
    return _T['geometry_msgs/msg/Vector3'](x=float(v[0]), y=float(v[1]), z=float(v[2]))


def quaternion_from_rpy(roll: float, pitch: float, yaw: float) -> tuple[float, ...]:
    """``(x, y, z, w)`` of the REP-103 rotation ``Rz(yaw) Ry(pitch) Rx(roll)``."""
    return quaternion_from_rotation(rotation_from_rpy(roll, pitch, yaw))


def image_msg(stamp_ns: int, frame_id: str, image: np.ndarray) -> Any:
    """``sensor_msgs/Image`` rgb8 from an ``(H, W, 3)`` uint8 RGB array."""
    h, w = image.shape[:2]
    return _T[IMAGE](header=_header(stamp_ns, frame_id), height=h, width=w, encoding='rgb8',
                     is_bigendian=0, step=3 * w,
                     data=np.ascontiguousarray(image, np.uint8).reshape(-1))


def compressed_image_msg(stamp_ns: int, frame_id: str, image: np.ndarray,
                         quality: int = JPEG_QUALITY) -> Any:
    """``sensor_msgs/CompressedImage`` (JPEG) from an ``(H, W, 3)`` uint8 RGB array; ``format``
    as compressed_image_transport writes it for an rgb8 source."""
    from bevrender_ros.images import jpeg_bytes
    data = np.frombuffer(jpeg_bytes(np.ascontiguousarray(image, np.uint8), quality), np.uint8)
    return _T[COMPRESSED_IMAGE](header=_header(stamp_ns, frame_id),
                                format='rgb8; jpeg compressed bgr8', data=data)


def camera_msg(stamp_ns: int, frame_id: str, image: np.ndarray, image_format: str = 'raw'
               ) -> tuple[Any, str]:
    """The camera message of ``image_format`` and its type: ``Image`` or ``CompressedImage``."""
    if image_format == 'jpeg':
        return compressed_image_msg(stamp_ns, frame_id, image), COMPRESSED_IMAGE
    return image_msg(stamp_ns, frame_id, image), IMAGE


def camera_info_msg(stamp_ns: int, cam: PinholeCamera) -> Any:
    """``sensor_msgs/CameraInfo``: K, P = [K | 0], R = I, plumb_bob with zero distortion."""
    k = np.asarray(cam.K, float)
    p = np.zeros((3, 4))
    p[:, :3] = k
    roi = _T['sensor_msgs/msg/RegionOfInterest'](x_offset=0, y_offset=0, height=0, width=0,
                                                 do_rectify=False)
    return _T[CAMERA_INFO](
        header=_header(stamp_ns, cam.frame_id), height=cam.height, width=cam.width,
        distortion_model='plumb_bob', d=np.zeros(5), k=k.reshape(-1), r=np.eye(3).reshape(-1),
        p=p.reshape(-1), binning_x=0, binning_y=0, roi=roi)


def odometry_msg(stamp_ns: int, position: Sequence[float], rpy: Sequence[float],
                 linear: Sequence[float], angular: Sequence[float], pose_cov: np.ndarray,
                 twist_cov: np.ndarray) -> Any:
    """``nav_msgs/Odometry`` in ``odom`` with child ``base_link`` (twist in ``base_link``)."""
    pose = _T['geometry_msgs/msg/PoseWithCovariance'](
        pose=_pose(position, quaternion_from_rpy(*rpy)),
        covariance=np.asarray(pose_cov, float).reshape(36))
    twist = _T['geometry_msgs/msg/TwistWithCovariance'](
        twist=_T['geometry_msgs/msg/Twist'](linear=_vector3(linear), angular=_vector3(angular)),
        covariance=np.asarray(twist_cov, float).reshape(36))
    return _T[ODOMETRY](header=_header(stamp_ns, 'odom'), child_frame_id='base_link', pose=pose,
                        twist=twist)


def pose_stamped_msg(stamp_ns: int, xyz: Sequence[float], rpy: Sequence[float],
                     frame_id: str = 'map') -> Any:
    """``geometry_msgs/PoseStamped`` of ``base_link`` in ``frame_id``."""
    return _T[POSE_STAMPED](header=_header(stamp_ns, frame_id),
                            pose=_pose(xyz, quaternion_from_rpy(*rpy)))


def nav_sat_fix_msg(stamp_ns: int, lat: float, lon: float, alt: float, sigma_m: float = 0.02
                    ) -> Any:
    """``sensor_msgs/NavSatFix`` (RTK-grade ground truth, diagonal known covariance)."""
    status = _T['sensor_msgs/msg/NavSatStatus'](status=0, service=1)  # STATUS_FIX, SERVICE_GPS
    cov = np.diag([sigma_m ** 2, sigma_m ** 2, (2 * sigma_m) ** 2]).reshape(-1)
    return _T[NAV_SAT_FIX](header=_header(stamp_ns, 'gps'), status=status, latitude=float(lat),
                           longitude=float(lon), altitude=float(alt), position_covariance=cov,
                           position_covariance_type=2)  # COVARIANCE_TYPE_DIAGONAL_KNOWN


def tf_static_msg(stamp_ns: int, cameras: Iterable[PinholeCamera],
                  base_frame: str = 'base_link') -> Any:
    """``tf2_msgs/TFMessage`` with ``base_link -> cam_<name>_optical`` for every camera."""
    transforms = []
    for cam in cameras:
        q = quaternion_from_rotation(cam.T_base_cam[:3, :3])
        transforms.append(_T['geometry_msgs/msg/TransformStamped'](
            header=_header(stamp_ns, base_frame), child_frame_id=cam.frame_id,
            transform=_T['geometry_msgs/msg/Transform'](
                translation=_vector3(cam.T_base_cam[:3, 3]),
                rotation=_T['geometry_msgs/msg/Quaternion'](x=q[0], y=q[1], z=q[2], w=q[3]))))
    return _T[TF_MESSAGE](transforms=transforms)


def serialize(msg: Any, msgtype: str) -> bytes:
    """CDR bytes of a message (what rclpy would put on the wire)."""
    return bytes(TYPESTORE.serialize_cdr(msg, msgtype))


# --- writing -----------------------------------------------------------------------------------
class BagWriter:
    """A rosbag2 writer with one connection per topic of the simulator.

    Args:
        path: the bag directory to create (must not exist).
        cameras: the rig (one image and one camera_info topic each).
        storage: ``'mcap'`` or ``'sqlite3'``.
        image_format: ``'raw'`` or ``'jpeg'`` (see :func:`recorded_image_topic`).
    """

    def __init__(self, path: str | Path, cameras: list[PinholeCamera], storage: str = 'mcap',
                 image_format: str = 'raw') -> None:
        plugins = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
        if storage not in plugins:
            raise ValueError(f'unknown storage {storage!r}; choose mcap or sqlite3')
        self._writer = Writer(Path(path), version=9, storage_plugin=plugins[storage])
        self._writer.open()
        self.counts: dict[str, int] = {}
        self._conns: dict[str, Any] = {}
        add = self._add
        for cam in cameras:
            add(recorded_image_topic(cam, image_format),
                COMPRESSED_IMAGE if image_format == 'jpeg' else IMAGE, QOS_SENSOR)
            add(info_topic(cam), CAMERA_INFO, QOS_SENSOR)
        add(TOPIC_ODOM, ODOMETRY, QOS_RELIABLE)
        add(TOPIC_GT_POSE, POSE_STAMPED, QOS_RELIABLE)
        add(TOPIC_GT_FIX, NAV_SAT_FIX, QOS_RELIABLE)
        add(TOPIC_TF_STATIC, TF_MESSAGE, QOS_STATIC)

    def _add(self, topic: str, msgtype: str, qos: Qos) -> None:
        self._conns[topic] = self._writer.add_connection(
            topic, msgtype, typestore=TYPESTORE, offered_qos_profiles=[qos])
        self.counts[topic] = 0

    def write(self, topic: str, log_time_ns: int, data: bytes) -> None:
        """Write serialised bytes at the recording (receive) time ``log_time_ns``."""
        self._writer.write(self._conns[topic], int(log_time_ns), data)
        self.counts[topic] += 1

    def close(self) -> None:
        """Finish the bag (writes metadata.yaml)."""
        self._writer.close()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self._writer.close()
