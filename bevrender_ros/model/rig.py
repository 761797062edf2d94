"""An example trinocular rig (left / front / right) for tests, benchmarks and parameter counts.

The product's rig comes from ``cameras.yaml`` (:mod:`bevrender_ros.calibration`); this one only
has to be realistic: 640 x 400 pinhole cameras, fx = fy = 320 px (90 deg horizontal field of
view), mounted 1.8 m above ``base_link`` at yaws +60 / 0 / -60 deg, pitched 12 deg down.
"""

from __future__ import annotations

import math

import numpy as np

from bevrender_ros.geometry import camera_mount, PinholeCamera


def trinocular_rig(width: int = 640, height: int = 400, focal_px: float = 320.0,
                   mount_height_m: float = 1.8, side_yaw_deg: float = 60.0,
                   pitch_deg: float = 12.0) -> list[PinholeCamera]:
    """Return ``[left, front, right]`` cameras (native resolution, optical frames)."""
    k = np.array([[focal_px, 0.0, (width - 1) / 2.0],
                  [0.0, focal_px, (height - 1) / 2.0],
                  [0.0, 0.0, 1.0]])
    cams = []
    for name, yaw in (('left', side_yaw_deg), ('front', 0.0), ('right', -side_yaw_deg)):
        t = camera_mount((0.0, 0.0, mount_height_m), math.radians(yaw), math.radians(pitch_deg))
        cams.append(PinholeCamera(name, width, height, k.copy(), t, f'cam_{name}/image_raw',
                                  f'cam_{name}_optical'))
    return cams
