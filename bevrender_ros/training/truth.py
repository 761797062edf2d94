"""Ground truth of a recording: ``T_map_base`` by stamp, from PoseStamped, Odometry or NavSatFix.

Supported message types on the ground-truth topic (all poses are taken to be in ``map``):

* ``geometry_msgs/msg/PoseStamped`` and ``PoseWithCovarianceStamped``: the pose.
* ``nav_msgs/msg/Odometry``: ``pose.pose``.
* ``sensor_msgs/msg/NavSatFix``: latitude / longitude (WGS84) projected into the map's CRS with
  pyproj, minus the map's ``origin_utm``; a fix has no heading, so the yaw is the direction of
  travel (central differences over positions >= ``min_step_m`` apart, held while standing).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from bevrender_ros.geometry import SE2
from bevrender_ros.maps import GeoMap
from bevrender_ros.messages import MessageError, pose_to_se2
from bevrender_ros.recording import open_recording, RecordingError
from bevrender_ros.sync import PoseBuffer, stamp_to_ns

POSE_TYPES = ('geometry_msgs/msg/PoseStamped', 'geometry_msgs/msg/PoseWithCovarianceStamped',
              'nav_msgs/msg/Odometry')
FIX_TYPE = 'sensor_msgs/msg/NavSatFix'
#: Topics tried, in order, when none is configured.
DEFAULT_TRUTH_TOPICS = ('/ground_truth/pose', '/ground_truth/odom', '/ground_truth/fix')


def topic_types(path: str | Path) -> dict[str, str]:
    """``{topic: msgtype}`` of a recording."""
    reader = open_recording(Path(path))
    try:
        return {c.topic: c.msgtype for c in reader.connections}
    finally:
        reader.close()


def pick_truth_topic(types: dict[str, str], topic: str | None, where: str) -> str:
    """The configured ground-truth topic (checked), or the first default one present."""
    usable = POSE_TYPES + (FIX_TYPE,)
    if topic:
        if topic not in types:
            raise RecordingError(f'{where}: no ground-truth topic {topic}; recording has '
                                 f'{sorted(types)}')
        if types[topic] not in usable:
            raise RecordingError(f'{where}: ground-truth topic {topic} is {types[topic]}; '
                                 f'supported: {", ".join(usable)}')
        return topic
    for cand in DEFAULT_TRUTH_TOPICS:
        if types.get(cand) in usable:
            return cand
    raise RecordingError(f'{where}: no ground-truth topic (tried {list(DEFAULT_TRUTH_TOPICS)}); '
                         f'recording has {sorted(types)}')


def read_truth_any(path: str | Path, topic: str | None, geo_map: GeoMap | None = None
                   ) -> tuple[PoseBuffer, str]:
    """Read the ground truth of a recording; returns ``(buffer of T_map_base, topic used)``.

    Args:
        path: the rosbag2 folder.
        topic: ground-truth topic, or None to pick one of :data:`DEFAULT_TRUTH_TOPICS`.
        geo_map: needed for NavSatFix (its CRS and origin).
    """
    path = Path(path)
    reader = open_recording(path)
    try:
        types = {c.topic: c.msgtype for c in reader.connections}
        topic = pick_truth_topic(types, topic, str(path))
        conns = [c for c in reader.connections if c.topic == topic]
        msgtype = types[topic]
        stamps: list[int] = []
        poses: list[SE2] = []
        fixes: list[tuple[float, float]] = []
        for conn, _, raw in reader.messages(connections=conns):
            msg: Any = reader.deserialize(raw, conn.msgtype)
            stamp = stamp_to_ns(msg.header.stamp)
            if msgtype == FIX_TYPE:
                if int(msg.status.status) < 0 or not (math.isfinite(msg.latitude)
                                                      and math.isfinite(msg.longitude)):
                    continue  # STATUS_NO_FIX or garbage
                fixes.append((float(msg.latitude), float(msg.longitude)))
                stamps.append(stamp)
                continue
            pose = msg.pose.pose if msgtype != 'geometry_msgs/msg/PoseStamped' else msg.pose
            try:
                poses.append(pose_to_se2(pose, topic))
            except MessageError:
                continue
            stamps.append(stamp)
    finally:
        reader.close()
    if msgtype == FIX_TYPE:
        if geo_map is None:
            raise RecordingError(f'{path}: {topic} is NavSatFix; a map (CRS) is needed')
        poses = fixes_to_poses(np.asarray(fixes, dtype=float).reshape(-1, 2), geo_map)
    buffer = PoseBuffer(max_age_ns=2**62, max_extrapolation_ns=0)
    for stamp, pose in sorted(zip(stamps, poses), key=lambda sp: sp[0]):
        buffer.add(stamp, pose)
    if len(buffer) == 0:
        raise RecordingError(f'{path}: ground-truth topic {topic} has no usable message')
    return buffer, topic


def fixes_to_poses(lat_lon: np.ndarray, geo_map: GeoMap, min_step_m: float = 0.2) -> list[SE2]:
    """``(N, 2)`` WGS84 (lat, lon) degrees -> ``map`` poses with the travel direction as yaw."""
    import pyproj
    transformer = pyproj.Transformer.from_crs('EPSG:4326', geo_map.crs, always_xy=True)
    east, north = transformer.transform(lat_lon[:, 1], lat_lon[:, 0])
    xy = np.stack([np.asarray(east), np.asarray(north)], axis=-1) - np.asarray(geo_map.origin_utm)
    yaw = travel_yaw(xy, min_step_m)
    return [SE2(float(p[0]), float(p[1]), float(a)) for p, a in zip(xy, yaw)]


def travel_yaw(xy: np.ndarray, min_step_m: float = 0.2) -> np.ndarray:
    """Yaw (rad, ROS) of the direction of travel at each of ``(N, 2)`` positions.

    For each point, the chord from the last point at least ``min_step_m / 2`` behind to the first
    at least that far ahead; points where the vehicle stands keep the last known heading.
    """
    n = len(xy)
    yaw = np.zeros(n)
    if n < 2:
        return yaw
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    half = min_step_m / 2.0
    lo = np.searchsorted(arc, arc - half, side='right') - 1
    hi = np.searchsorted(arc, arc + half, side='left')
    lo = np.clip(lo, 0, n - 1)
    hi = np.clip(hi, 0, n - 1)
    d = xy[hi] - xy[lo]
    moving = np.linalg.norm(d, axis=1) > 1e-6
    last = math.atan2(*(xy[-1] - xy[0])[::-1]) if not moving.any() else None
    for i in range(n):
        if moving[i]:
            yaw[i] = math.atan2(d[i, 1], d[i, 0])
            last = yaw[i]
        elif last is not None:
            yaw[i] = last
    first = int(np.argmax(moving)) if moving.any() else 0
    yaw[:first] = yaw[first]
    return yaw
