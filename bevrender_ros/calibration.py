"""Camera calibration files (``cameras.yaml``): the rig the node, the simulator and training share.

Format::

    base_frame: base_link
    cameras:
      - name: front                       # left / front / right for the trinocular rig
        topic: cam_front/image_raw
        frame_id: cam_front_optical
        width: 640
        height: 400
        K: [fx, 0, cx, 0, fy, cy, 0, 0, 1]   # row-major 3x3, pixels
        T_base_cam: [16 numbers]            # row-major 4x4, optical frame -> base_link

Optionally a camera may give ``mount: {xyz: [x, y, z], yaw: .., pitch: .., roll: ..}`` (radians,
see :func:`bevrender_ros.geometry.camera_mount`) instead of ``T_base_cam``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import yaml

from bevrender_ros.errors import CalibrationError
from bevrender_ros.geometry import PinholeCamera, camera_mount


def load_cameras(path: str | Path) -> list[PinholeCamera]:
    """Read ``cameras.yaml``; raises :class:`CalibrationError` naming the file and field."""
    path = Path(path)
    if not path.is_file():
        raise CalibrationError(f'{path}: camera calibration file does not exist')
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise CalibrationError(f'{path}: invalid YAML ({exc})') from None
    cameras = data.get('cameras') if isinstance(data, dict) else None
    if not isinstance(cameras, list) or not cameras:
        raise CalibrationError(f'{path}: expected a non-empty list under "cameras"')
    return [_camera_from_dict(entry, f'{path}: cameras[{i}]')
            for i, entry in enumerate(data['cameras'])]


def _camera_from_dict(entry: Any, where: str) -> PinholeCamera:
    if not isinstance(entry, dict):
        raise CalibrationError(f'{where}: expected a mapping')
    for key in ('name', 'width', 'height', 'K'):
        if key not in entry:
            raise CalibrationError(f'{where}: missing "{key}"')
    name = str(entry['name'])
    try:
        width, height = int(entry['width']), int(entry['height'])
        k = np.asarray(entry['K'], dtype=float).reshape(3, 3)
    except (TypeError, ValueError) as exc:
        raise CalibrationError(f'{where} ({name}): bad width/height/K ({exc}); K needs 9 '
                               'numbers') from None
    if width <= 0 or height <= 0 or k[0, 0] <= 0 or k[1, 1] <= 0:
        raise CalibrationError(f'{where} ({name}): width, height, fx, fy must be positive')
    if 'T_base_cam' in entry:
        try:
            t = np.asarray(entry['T_base_cam'], dtype=float).reshape(4, 4)
        except (TypeError, ValueError) as exc:
            raise CalibrationError(f'{where} ({name}): T_base_cam needs 16 numbers ({exc})') \
                from None
        rot = t[:3, :3]
        if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-5) or np.linalg.det(rot) < 0:
            raise CalibrationError(f'{where} ({name}): T_base_cam rotation is not orthonormal')
    elif 'mount' in entry:
        m = entry['mount']
        try:
            t = camera_mount(m['xyz'], float(m.get('yaw', 0.0)), float(m.get('pitch', 0.0)),
                             float(m.get('roll', 0.0)))
        except (KeyError, TypeError, ValueError) as exc:
            raise CalibrationError(f'{where} ({name}): bad mount ({exc})') from None
    else:
        raise CalibrationError(f'{where} ({name}): give T_base_cam or mount')
    topic = str(entry.get('topic', f'cam_{name}/image_raw'))
    return PinholeCamera(name, width, height, k, t, topic,
                         str(entry.get('frame_id', f'cam_{name}_optical')))


def save_cameras(path: str | Path, cameras: list[PinholeCamera], base_frame: str = 'base_link'
                 ) -> None:
    """Write ``cameras.yaml`` (explicit ``K`` and ``T_base_cam``)."""
    Path(path).write_text(yaml.safe_dump({'base_frame': base_frame, 'cameras': [
        {'name': c.name, 'topic': c.topic, 'frame_id': c.frame_id, 'width': c.width,
         'height': c.height, 'K': [round(float(v), 9) for v in c.K.reshape(-1)],
         'T_base_cam': [round(float(v), 9) for v in c.T_base_cam.reshape(-1)]}
        for c in cameras]}, sort_keys=False, default_flow_style=None))


def cameras_to_dict(cameras: list[PinholeCamera]) -> list[dict[str, Any]]:
    """Plain-data form of a rig (for model metadata and comparisons)."""
    return [{'name': c.name, 'width': c.width, 'height': c.height,
             'K': c.K.reshape(-1).tolist(), 'T_base_cam': c.T_base_cam.reshape(-1).tolist()}
            for c in cameras]
