"""A world folder (``bevrender simulate --out DIR``): where its files are and what it says.

One place for the layout that the simulator writes and evaluation, training, the demo and the
bench read::

    DIR/
      map.tif        the aerial map (GeoTIFF)           WorldFolder.map_path
      dem.tif        the terrain heights (GeoTIFF)      WorldFolder.dem_path (worlds since
                     2026-12-21; a folder without one is evaluated on the base_link plane)
      cameras.yaml   the rig's calibration              WorldFolder.cameras_path
      bag/           the rosbag2 recording              WorldFolder.bag_path
      world.yaml     how the world was made + status    WorldFolder.meta_path, .meta()

``world.yaml`` says ``generator: bevrender_ros.sim`` and ``status: incomplete`` while the
simulator runs, ``status: complete`` (with preset, seed, frames, ...) when it has finished. A
folder without ``world.yaml`` (map, cameras and bag gathered by hand) is accepted as a world;
one whose ``world.yaml`` is not ``complete`` is refused, since its bag may be cut short.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from bevrender_ros.errors import WorldError

MAP_FILE = 'map.tif'
DEM_FILE = 'dem.tif'
CAMERAS_FILE = 'cameras.yaml'
BAG_DIR = 'bag'
META_FILE = 'world.yaml'
#: Files and folders of a world (only these are replaced when a world is regenerated).
WORLD_FILES = (MAP_FILE, DEM_FILE, BAG_DIR, CAMERAS_FILE, META_FILE)
#: ``generator`` in the world.yaml of a simulated world.
GENERATOR = 'bevrender_ros.sim'


@dataclass(frozen=True)
class WorldFolder:
    """The paths of one world folder; nothing is read until asked (:meth:`meta`)."""

    root: Path

    def __init__(self, root: str | Path) -> None:
        object.__setattr__(self, 'root', Path(root))

    @property
    def name(self) -> str:
        """The folder's name, used as the sequence name in reports."""
        return self.root.name

    @property
    def map_path(self) -> Path:
        """The aerial map, ``DIR/map.tif``."""
        return self.root / MAP_FILE

    @property
    def dem_path(self) -> Path:
        """The terrain heights, ``DIR/dem.tif`` (may be missing: older worlds)."""
        return self.root / DEM_FILE

    @property
    def cameras_path(self) -> Path:
        """The camera calibration, ``DIR/cameras.yaml``."""
        return self.root / CAMERAS_FILE

    @property
    def bag_path(self) -> Path:
        """The recording, ``DIR/bag``."""
        return self.root / BAG_DIR

    @property
    def meta_path(self) -> Path:
        """The world description, ``DIR/world.yaml``."""
        return self.root / META_FILE

    def has_recording(self) -> bool:
        """Whether the folder holds a bag (the cheap test of "is this a world folder")."""
        return self.bag_path.exists()

    def meta(self) -> dict[str, Any]:
        """The parsed ``world.yaml``; ``{}`` when the folder has none.

        Raises:
            WorldError: world.yaml exists but is not readable YAML holding a mapping.
        """
        if not self.meta_path.is_file():
            return {}
        try:
            data = yaml.safe_load(self.meta_path.read_text())
        except (yaml.YAMLError, OSError, UnicodeDecodeError):
            raise WorldError(f'{self.meta_path}: not a readable world description') from None
        if data is None:
            return {}
        if not isinstance(data, dict):
            raise WorldError(f'{self.meta_path}: not a readable world description')
        return data

    def is_generated(self) -> bool:
        """Whether ``bevrender simulate`` wrote this folder (its world.yaml names the
        generator), finished or not; never raises."""
        try:
            return self.meta().get('generator') == GENERATOR
        except WorldError:
            return False

    def check_complete(self) -> None:
        """Refuse a world whose simulation is still running or was interrupted.

        Raises:
            WorldError: world.yaml is unreadable, or its status is not ``complete``.
        """
        if not self.meta_path.is_file():
            return
        status = self.meta().get('status')
        if status != 'complete':
            raise WorldError(f'{self.meta_path}: status {status!r}, expected \'complete\' (is '
                             'bevrender simulate still running, or was it interrupted? run it '
                             'again)')

    def was_made_with(self, preset: str, seed: int, frames: int,
                      map_image: str | None = None) -> bool:
        """Whether this is a complete world of exactly this preset, seed and frame count, and
        with ``map_image`` (a file name) on the orthophoto of that name, with its DEM (so a run
        that needs it can reuse it instead of simulating it again); never raises."""
        try:
            meta = self.meta()
            return (meta.get('status') == 'complete' and self.dem_path.is_file()
                    and int(meta.get('seed', -1)) == seed
                    and meta.get('preset') == preset and int(meta.get('frames', -1)) == frames
                    and (map_image is None
                         or Path(str(meta.get('map_image'))).name == map_image))
        except (WorldError, TypeError, ValueError):
            return False
