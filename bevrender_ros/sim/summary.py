"""What a ``bevrender simulate`` run produced: :class:`SimSummary` and the world's ``world.yaml``.

``world.yaml`` records everything that was generated, enough to reproduce it; its lengths are
metres in the ``map`` frame (x east, y north, z up, origin at the map's south-west corner),
angles degrees unless a key says otherwise, times seconds or nanoseconds as named.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from bevrender_ros.geometry import PinholeCamera
from bevrender_ros.maps import GeoMap
from bevrender_ros.sim import bagwriter as bw
from bevrender_ros.sim.objects import Objects
from bevrender_ros.sim.presets import Preset
from bevrender_ros.sim.stamps import LATENCY_NS, Stamps
from bevrender_ros.sim.styles import MapStyle
from bevrender_ros.sim.trajectory import Trajectory
from bevrender_ros.sim.world import BASE_ALTITUDE_M
from bevrender_ros.world_folder import BAG_DIR, CAMERAS_FILE, DEM_FILE, GENERATOR, MAP_FILE


@dataclass
class SimSummary:
    """What :func:`~bevrender_ros.sim.simulate.simulate` produced."""

    out_dir: Path
    preset: str
    seed: int
    frames: int
    map_path: Path
    bag_path: Path
    cameras_path: Path
    world_path: Path
    map_size_m: tuple[float, float]
    trajectory_length_m: float
    duration_s: float
    world_s: float
    render_s: float
    total_s: float
    workers: int
    message_counts: dict[str, int] = field(default_factory=dict)
    bag_bytes: int = 0

    def describe(self) -> str:
        """Human-readable lines for the CLI."""
        return '\n'.join([
            f'world: {self.out_dir} (preset {self.preset}, seed {self.seed})',
            f'  map     {self.map_path.name}: {self.map_size_m[0]:.0f} x '
            f'{self.map_size_m[1]:.0f} m',
            f'  bag     {self.bag_path.name}/: {self.frames} frames, {self.duration_s:.1f} s, '
            f'{sum(self.message_counts.values())} messages, {self.bag_bytes / 1e6:.0f} MB',
            f'  path    {self.trajectory_length_m:.0f} m',
            f'  time    world {self.world_s:.1f} s, render {self.render_s:.1f} s '
            f'({self.workers} workers), total {self.total_s:.1f} s'])


def add_map_objects_yaml(path: Path, vegetation: Any, dropped: int) -> None:
    """Record what the orthophoto's vegetation detection found (world.yaml ``map_objects``)."""
    veg, masks = vegetation
    data = yaml.safe_load(path.read_text())
    data['map_objects'] = {
        'detected_trees': int(np.count_nonzero(veg.is_tree)),
        'detected_bushes': int(np.count_nonzero(~veg.is_tree)),
        'dropped_near_path': dropped,
        'canopy_share': _r(float(masks.canopy.mean()), 4),
        'shadow_share': _r(float(masks.shadow.mean()), 4),
        'anti_sun_direction_en': None if masks.anti_sun is None
        else [_r(v, 4) for v in masks.anti_sun],
        'sun_elevation_deg': None if masks.tan_elevation is None
        else _r(math.degrees(math.atan(masks.tan_elevation)), 2),
        'heights_from_shadow': _r(float(veg.from_shadow.mean()) if len(veg) else 0.0, 3),
    }
    path.write_text(yaml.safe_dump(data, sort_keys=False))


def _r(v: float, nd: int = 4) -> float:
    return round(float(v), nd)


def write_world_yaml(summary: SimSummary, params: Preset, geo_map: GeoMap, truth: Trajectory,
                     vio: Any, stamps: Stamps, app: Any, objects: Objects,
                     cameras: list[PinholeCamera], map_image: str | Path | None,
                     storage: str, vio_drift: float | None = None,
                     image_format: str = 'raw') -> None:
    """Write ``world.yaml`` (``summary.world_path``): everything that was generated, enough to
    reproduce it: preset, seed, files, the map's georeference, objects, trajectory, VIO,
    stamps, appearance, rig, parameters, message counts and run times."""
    x0, y0, x1, y1 = geo_map.bounds_map
    edge = np.minimum.reduce([truth.x - x0, x1 - truth.x, truth.y - y0, y1 - truth.y])
    data = {
        'generator': GENERATOR,
        'status': 'complete',
        'format_version': 1,
        'preset': summary.preset,
        'seed': summary.seed,
        'frames': summary.frames,
        'storage': storage,
        'image_format': image_format,
        'map_image': None if map_image is None else str(map_image),
        'files': {'map': MAP_FILE, 'dem': DEM_FILE, 'bag': BAG_DIR, 'cameras': CAMERAS_FILE},
        'map': {
            'crs': geo_map.crs, 'resolution': geo_map.resolution,
            'corner_utm': [float(v) for v in geo_map.corner_utm],
            'origin_utm': [float(v) for v in geo_map.origin_utm],
            'size_px': [geo_map.width_px, geo_map.height_px],
            'size_m': [_r(x1 - x0, 3), _r(y1 - y0, 3)],
            'bounds_map': [_r(v, 3) for v in (x0, y0, x1, y1)],
            'sun_yaw_deg': params.world.map_sun_yaw_deg,
            'sun_elevation_deg': params.world.map_sun_elevation_deg,
            'base_altitude_m': BASE_ALTITUDE_M,
        },
        'objects': objects.counts(),
        'trajectory': {
            'length_m': _r(truth.length_m, 2),
            'duration_s': _r(stamps.duration, 3),
            'speed_min': _r(truth.speed.min(), 3), 'speed_max': _r(truth.speed.max(), 3),
            'speed_mean': _r(truth.speed.mean(), 3),
            'speed_range': list(params.trajectory.speed_range),
            'margin_m': params.trajectory.margin_m,
            'min_distance_to_edge_m': _r(edge.min(), 2),
            'start_pose_map': [_r(truth.x[0], 3), _r(truth.y[0], 3),
                               _r(float(np.mod(truth.yaw[0] + math.pi, 2 * math.pi) - math.pi),
                                  6)],
        },
        'vio': {
            'T_map_odom': {'x': _r(vio.origin_map[0], 4), 'y': _r(vio.origin_map[1], 4),
                           'z': _r(vio.origin_map[2], 4), 'yaw': 0.0},
            'drift_percent': vio_drift,
            'scale_error': _r(vio.scale_error, 6),
            'final_position_error_m': _r(vio.position_error(truth)[-1], 3),
            'final_yaw_error_deg': _r(math.degrees(vio.yaw_error[-1]), 5),
            'params': params.to_dict()['vio'],
        },
        'timing': {
            'start_time_ns': int(stamps.start_ns),
            'camera_rate_hz': params.rig.rate_hz,
            'odom_rate_hz': params.vio.rate_hz,
            'camera_offsets_ms': [_r(v, 4) for v in stamps.camera_offsets_ms],
            'max_camera_spread_ms': _r(1e3 * float(np.ptp(stamps.camera, axis=1).max()), 4),
            'latency_ns': dict(LATENCY_NS),
        },
        'appearance': app.to_dict(),
        'rig': [{'name': c.name, 'topic': bw.recorded_image_topic(c, image_format),
                 'info_topic': bw.info_topic(c),
                 'frame_id': c.frame_id} for c in cameras],
        'params': params.to_dict(),
        'topics': summary.message_counts,
        'bag_bytes': summary.bag_bytes,
        'render': {'world_s': _r(summary.world_s, 2), 'render_s': _r(summary.render_s, 2),
                   'total_s': _r(summary.total_s, 2), 'workers': summary.workers},
    }
    summary.world_path.write_text(yaml.safe_dump(data, sort_keys=False))


def add_style_yaml(path: Path, style: MapStyle) -> None:
    """Record the map style of a styled preset's world (world.yaml ``style``)."""
    data = yaml.safe_load(path.read_text())
    data['style'] = style.to_dict()
    path.write_text(yaml.safe_dump(data, sort_keys=False))
