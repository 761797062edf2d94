"""A picture of one frame of a world: the three cameras and the map around the vehicle.

The panel is ``left | front | right | map``: the camera images as recorded in the bag, and the
heading-up map crop (:func:`~bevrender_ros.maps.crop_heading_up`) at the ground-truth pose of
that frame, 102.6 m square, with the vehicle, the cameras' viewing directions and the 51.3 m
BEV square drawn in.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from bevrender_ros.calibration import load_cameras
from bevrender_ros.geometry import BevGeometry, SE2, yaw_from_quaternion
from bevrender_ros.images import decode_any
from bevrender_ros.map_loading import load_map
from bevrender_ros.maps import crop_heading_up
from bevrender_ros.recording import recorded_camera_topic
from bevrender_ros.sim.simulate import is_world_dir, SimError
from bevrender_ros.world_folder import WorldFolder


def read_frame(world_dir: str | Path, frame: int | None = None
               ) -> tuple[list[np.ndarray], SE2, int, int]:
    """Images of one frame (rig order) and the ground-truth pose at the first camera's stamp.

    Returns:
        ``(images, pose, frame, stamp_ns)``; ``frame`` None means the middle frame.
    """
    from rosbags.highlevel import AnyReader
    from bevrender_ros.sim.bagwriter import TOPIC_GT_POSE, TYPESTORE
    world = Path(world_dir)
    folder = WorldFolder(world)
    cameras = load_cameras(folder.cameras_path)
    with AnyReader([folder.bag_path], default_typestore=TYPESTORE) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        topics = [recorded_camera_topic(counts, '/' + c.topic.lstrip('/')) for c in cameras]
        n = min(counts.get(t, 0) for t in topics)
        if n == 0:
            raise SimError(f'{world}: the bag has no images on {topics}')
        k = n // 2 if frame is None else int(frame)
        if not 0 <= k < n:
            raise SimError(f'frame {k} is outside 0..{n - 1}')
        images: dict[str, np.ndarray] = {}
        seen = {t: 0 for t in topics}
        poses: list[tuple[int, SE2]] = []
        conns = [c for c in reader.connections if c.topic in topics + [TOPIC_GT_POSE]]
        stamp_ns = None
        for conn, _t, raw in reader.messages(connections=conns):
            msg: Any = reader.deserialize(raw, conn.msgtype)
            ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            if conn.topic == TOPIC_GT_POSE:
                q = msg.pose.orientation
                poses.append((ns, SE2(msg.pose.position.x, msg.pose.position.y,
                                      yaw_from_quaternion(q.x, q.y, q.z, q.w))))
                if stamp_ns is not None and ns > stamp_ns and len(images) == len(topics):
                    break
                continue
            if seen[conn.topic] == k:
                images[conn.topic] = decode_any(msg)
                if conn.topic == topics[0]:
                    stamp_ns = ns
            seen[conn.topic] += 1
    if stamp_ns is None or len(images) < len(topics):
        raise SimError(f'{world}: frame {k} is incomplete in the bag')
    pose = _interpolate(poses, stamp_ns)
    return [images[t] for t in topics], pose, k, stamp_ns


def _interpolate(poses: list[tuple[int, SE2]], stamp_ns: int) -> SE2:
    from bevrender_ros.geometry import interpolate_se2
    for (t0, p0), (t1, p1) in zip(poses, poses[1:]):
        if t0 <= stamp_ns <= t1:
            return interpolate_se2(p0, p1, (stamp_ns - t0) / max(1, t1 - t0))
    return min(poses, key=lambda tp: abs(tp[0] - stamp_ns))[1]


def save_preview(world_dir: str | Path, png_path: str | Path, frame: int | None = None,
                 crop_px: int = 448) -> Path:
    """Save the ``left | front | right | map`` panel of one frame as a PNG; returns its path.

    Raises:
        SimError: the directory holds no (complete) world, or the frame does not exist.
    """
    world = Path(world_dir)
    if not is_world_dir(world):
        raise SimError(f'{world} holds no world from bevrender simulate')
    images, pose, k, _ = read_frame(world, frame)
    geo_map = load_map(WorldFolder(world).map_path)
    cameras = load_cameras(WorldFolder(world).cameras_path)
    res = geo_map.resolution
    crop, _valid = crop_heading_up(geo_map, pose, crop_px, res)
    crop = np.ascontiguousarray(crop)
    geometry = BevGeometry(map_resolution=res)
    centre = (crop_px - 1) / 2.0
    # The BEV render's square (51.3 m) and the viewing directions of the cameras.
    half = geometry.render_extent_m / 2.0 / res
    cv2.rectangle(crop, (int(centre - half), int(centre - half)),
                  (int(centre + half), int(centre + half)), (255, 255, 255), 1, cv2.LINE_AA)
    colours = [(255, 80, 80), (255, 230, 60), (80, 160, 255)]
    for cam, colour in zip(cameras, colours):
        axis = cam.T_base_cam[:3, 2]
        yaw = math.atan2(axis[1], axis[0])
        hfov = 2.0 * math.atan((cam.width / 2.0) / cam.K[0, 0])
        for side in (-0.5, 0.5):
            a = yaw + side * hfov
            # Heading-up: forward is up (-v), left is left (-u).
            end = (int(centre - 25.0 / res * math.sin(a)), int(centre - 25.0 / res * math.cos(a)))
            cv2.line(crop, (int(centre), int(centre)), end, colour, 1, cv2.LINE_AA)
    cv2.circle(crop, (int(centre), int(centre)), 4, (255, 0, 0), -1, cv2.LINE_AA)
    h = images[0].shape[0]
    tiles = []
    for cam, img in zip(cameras, images):
        tile = img.copy()
        _label(tile, cam.name)
        tiles.append(tile)
    map_tile = cv2.resize(crop, (h, h), interpolation=cv2.INTER_AREA)
    _label(map_tile, f'map, heading-up, {crop_px * res:.0f} m')
    panel = np.hstack(tiles + [map_tile])
    out = Path(png_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), cv2.cvtColor(panel, cv2.COLOR_RGB2BGR)):
        raise SimError(f'could not write {out}')
    return out


def _label(img: np.ndarray, text: str) -> None:
    cv2.putText(img, text, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(img, text, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1,
                cv2.LINE_AA)
