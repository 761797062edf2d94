"""The node's ROS-free runtime: settings -> localizer, the frame hand-over, counters, layouts.

Kept apart from :mod:`bevrender_ros.node` (the only rclpy module besides the replayer) so that
all of it is testable without a ROS graph.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
import threading
from typing import Any, Iterable

import numpy as np

from bevrender_ros.calibration import load_cameras
from bevrender_ros.frames import Frame
from bevrender_ros.geometry import PinholeCamera, quaternion_from_yaw, SE2
from bevrender_ros.localizer import BevRenderer, Localizer
from bevrender_ros.map_loading import load_map
from bevrender_ros.maps import GeoMap
from bevrender_ros.match_covariance import UNMEASURED_VARIANCE
from bevrender_ros.params import NodeSettings
from bevrender_ros.paths import resolve_resource
from bevrender_ros.renderers import make_check_renderer, make_renderer
from bevrender_ros.terrain import ElevationModel, load_elevation
from bevrender_ros.time_policy import JUMP_NS

#: A ROS-time step backwards larger than this, on every input together, resets everything (a
#: looping bag); the rules are :mod:`bevrender_ros.time_policy`'s.
BACKWARD_JUMP_NS = JUMP_NS


@dataclass
class Counters:
    """Everything counted for /diagnostics; received = processed + dropped (+ in flight)."""

    #: Messages that reached the VIO callback (good or bad): a transport that loses VIO under
    #: load shows here against the publisher's count.
    odometry_received: int = 0
    frames_received: int = 0
    frames_processed: int = 0
    dropped_busy: int = 0
    dropped_decode: int = 0
    dropped_not_initialized: int = 0
    dropped_vio_stale: int = 0
    dropped_error: int = 0
    dropped_reset: int = 0
    dropped_stale: int = 0
    fixes: int = 0
    rejected: int = 0
    bev_images: int = 0
    resets: int = 0
    bad_odom: int = 0  # VIO with NaN/Inf or a quaternion off unit length (bad_odometry)
    #: Plausibility (``input_guard``): VIO beyond max_position_m, faster than
    #: max_vio_speed_mps, with a bad covariance; VIO re-initialisations accepted; camera
    #: images not of the calibrated size; refused initial poses.
    odometry_out_of_bounds: int = 0
    odometry_too_fast: int = 0
    odometry_bad_covariance: int = 0
    vio_jumps: int = 0
    images_rejected: int = 0
    initialpose_rejected: int = 0
    #: Time (``time_policy``): forward jumps of every input accepted.
    clock_jumps_forward: int = 0
    #: Exceptions caught at an entry point (callback, timer, worker), total and per entry.
    callback_errors: int = 0
    callback_error_sources: dict[str, int] = field(default_factory=dict)
    #: Outputs not published because a value was not finite.
    outputs_non_finite: int = 0
    #: What the last reset did with the pose ('' before any).
    last_reset: str = ''
    reasons: dict[str, int] = field(default_factory=dict)
    last_score: float = float('nan')
    latency_ms: list[float] = field(default_factory=list)


class FrameMailbox:
    """The hand-over between the executor and the worker: a queue of ``capacity`` frames.

    ``capacity`` 1 (the default): the newest frame wins, a waiting one is replaced. Larger: the
    oldest waiting frame is dropped only when the queue is full.
    """

    def __init__(self, capacity: int = 1) -> None:
        if capacity < 1:
            raise ValueError(f'capacity must be >= 1, got {capacity}')
        self._cond = threading.Condition()
        self._frames: deque[Frame] = deque()
        self.capacity = capacity
        self._closed = False

    def put(self, frame: Frame) -> bool:
        """Offer a frame; returns True when a waiting frame was dropped to make room."""
        with self._cond:
            dropped = len(self._frames) >= self.capacity
            if dropped:
                self._frames.popleft()
            self._frames.append(frame)
            self._cond.notify()
            return dropped

    def take(self, timeout: float = 0.5) -> Frame | None:
        """The oldest waiting frame; waits up to ``timeout`` s (None then, or after close)."""
        with self._cond:
            if not self._frames and not self._closed:
                self._cond.wait(timeout)
            return self._frames.popleft() if self._frames else None

    def clear(self) -> int:
        """Drop the waiting frames; returns how many there were."""
        with self._cond:
            count = len(self._frames)
            self._frames.clear()
            return count

    def close(self) -> None:
        """Wake the worker for shutdown."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()


def build_localizer(settings: NodeSettings) -> tuple[Localizer, list[PinholeCamera]]:
    """Load map, calibration and renderer, the node's way (``evaluate`` builds each method
    with this too); raises MapError/CalibrationError/ValueError."""
    origin = settings['map_origin_utm']
    cameras = load_cameras(resolve_resource(settings['cameras_file']))
    model = resolve_resource(settings['model_path']) if settings['model_path'] else None
    renderer = make_renderer(settings['renderer'], cameras, model,
                             accumulate_frames=settings['window_frames'],
                             window_seconds=settings['window_seconds'])
    # Windowed maps are read (and resampled if needed) at the BEV's resolution.
    geo_map = load_map(resolve_resource(settings['map_path']),
                       max_pixels=settings['map_max_pixels'],
                       origin_utm=None if origin == [0.0, 0.0] else (origin[0], origin[1]),
                       resolution=renderer.geometry.map_resolution,
                       cache_tiles=settings['map_cache_tiles'])
    dem = (load_elevation(resolve_resource(settings['dem_path']), geo_map)
           if settings['dem_path'] else None)
    return localizer_from_parts(settings, geo_map, renderer, terrain=dem,
                                cameras=cameras), cameras


def localizer_from_parts(settings: NodeSettings, geo_map: GeoMap, renderer: BevRenderer,
                         overlap_search: bool = True, terrain: ElevationModel | None = None,
                         cameras: list[PinholeCamera] | None = None) -> Localizer:
    """The localizer of ``settings`` (matcher, filter, supervisor) on a loaded map, DEM and
    renderer: :func:`build_localizer`'s last step, and the benchmarks' way to time their own
    renderers in the node's localizer. ``cameras``: the rig, needed by ``cross_check_cue:
    ipm``."""
    return Localizer(geo_map, renderer, settings.matcher, settings.filter,
                     overlap_search=overlap_search, supervisor_config=settings.supervisor,
                     terrain=terrain,
                     check_renderer=make_check_renderer(settings.matcher, renderer, cameras),
                     finder_config=settings.finder)


def terrain_description(settings: NodeSettings, localizer: Localizer) -> str:
    """What the renderer takes as the ground, for the node's start-up line."""
    if not settings['dem_path']:
        return 'the plane of base_link (no dem_path)'
    if localizer.terrain is None:
        return (f'the plane of base_link (renderer {settings["renderer"]} does not use '
                f'dem_path {settings["dem_path"]})')
    dem = localizer.terrain.dem
    who = ('' if getattr(localizer.renderer, 'uses_ground', False)
           else f' (for the cross-check\'s IPM; renderer {settings["renderer"]} does not use it)')
    return (f'the terrain of {settings["dem_path"]} ({dem.heights.shape[1]}x'
            f'{dem.heights.shape[0]} px at {dem.resolution:g} m) with the VIO tilt{who}')


def pose_msg_fields(pose: SE2) -> tuple[tuple[float, float, float], tuple[float, ...]]:
    """Position and quaternion of a planar pose."""
    return (pose.x, pose.y, 0.0), quaternion_from_yaw(pose.yaw)


def covariance6(cov3: np.ndarray) -> list[float]:
    """3x3 (x, y, yaw) covariance -> REP-103 row-major 6x6 (x, y, z, roll, pitch, yaw)."""
    full = np.diag([0.0, 0.0, UNMEASURED_VARIANCE, UNMEASURED_VARIANCE, UNMEASURED_VARIANCE,
                    0.0])
    idx = [0, 1, 5]
    cov3 = np.where(np.isfinite(cov3), cov3, UNMEASURED_VARIANCE)
    for i, a in enumerate(idx):
        for j, b in enumerate(idx):
            full[a, b] = cov3[i, j]
    return [float(v) for v in full.reshape(-1)]


def localizer_status(arrays: Iterable[Any]) -> dict[str, str]:
    """Key/values of the newest localizer status among ``DiagnosticArray`` messages (oldest
    first), as the node publishes them; ``{}`` when there is none."""
    for array in reversed(list(arrays)):
        for status in array.status:
            if 'localizer' in status.name:
                return {kv.key: kv.value for kv in status.values}
    return {}
