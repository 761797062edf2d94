"""DDS settings for camera images: the packaged Fast DDS profile with a large SHM segment.

Fast DDS's default 512 KB shared-memory segment cannot hold a burst of three camera images, and
best-effort subscribers then lose most frames (measured: 61 of 180 640x400 RGB images arrived
at 6 Hz; 176 of 180 with this profile, the rest lost during discovery). The node and the
replayer apply the profile to their own process unless the user chose one.
"""

from __future__ import annotations

import os
from pathlib import Path

PROFILE_NAME = 'fastdds_large_images.xml'
ENV_VAR = 'FASTRTPS_DEFAULT_PROFILES_FILE'


def profile_path() -> Path | None:
    """The packaged profile: the install's share folder, or the source tree's config/."""
    try:
        from ament_index_python.packages import get_package_share_directory
        shared = Path(get_package_share_directory('bevrender_ros')) / 'config' / PROFILE_NAME
        if shared.is_file():
            return shared
    except (ImportError, LookupError, OSError, ValueError):
        pass
    source = Path(__file__).resolve().parents[1] / 'config' / PROFILE_NAME
    return source if source.is_file() else None


def use_large_image_profile() -> str | None:
    """Point Fast DDS at the profile (before ``rclpy.init``) unless a profile is already set or
    another RMW is selected; returns the profile used, or None."""
    if os.environ.get(ENV_VAR) or os.environ.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp') \
            != 'rmw_fastrtps_cpp':
        return os.environ.get(ENV_VAR)
    path = profile_path()
    if path is not None:
        os.environ[ENV_VAR] = str(path)
    return str(path) if path else None
