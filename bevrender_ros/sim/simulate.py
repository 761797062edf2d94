"""Orchestration of ``bevrender simulate``: world -> trajectory -> map -> VIO -> rendered bag.

Output directory layout::

    map.tif        georeferenced aerial map (GeoTIFF, UTM); the map frame is its SW corner
    dem.tif        the terrain heights (float32 GeoTIFF, same CRS): the world's DEM
    bag/           rosbag2 (mcap or sqlite3): cameras (raw Image, or JPEG CompressedImage on
                   <camera topic>/compressed), camera infos, /vio/odom, ground truth, tf
    cameras.yaml   the rig (calibration.save_cameras), read by the node and by training
    world.yaml     everything that was generated, enough to reproduce it

Randomness: one ``numpy.random.SeedSequence(seed)`` spawns independent streams for the world,
the trajectory, the objects, the appearance, the VIO and the stamps; every image has its own
stream from ``(seed, frame, camera)``. Same seed and parameters -> byte-identical images,
whatever the number of render workers.
"""

from __future__ import annotations

from dataclasses import replace
import math
import multiprocessing
import os
from pathlib import Path
import shutil
import time
from typing import Any, Callable, Iterator

import cv2
import numpy as np
import yaml

from bevrender_ros.calibration import save_cameras
from bevrender_ros.errors import SimError
from bevrender_ros.geometry import camera_mount, PinholeCamera, rotation_from_rpy, se3
from bevrender_ros.map_loading import load_map
from bevrender_ros.map_writers import save_dem_geotiff, save_geotiff
from bevrender_ros.maps import GeoMap, MapError
from bevrender_ros.sim import bagwriter as bw
from bevrender_ros.sim import styles
from bevrender_ros.sim.aerial import render_aerial, sun_vector
from bevrender_ros.sim.appearance import draw_appearance, ground_texture
from bevrender_ros.canopy import detect_vegetation
from bevrender_ros.sim.image_world import ground_from_image, objects_from_vegetation
from bevrender_ros.sim.noise import noise_1d
from bevrender_ros.sim.objects import Objects, place_objects
from bevrender_ros.sim.presets import get_preset, Preset, RigParams, STYLED_PRESETS
from bevrender_ros.sim.render import Renderer
from bevrender_ros.sim.stamps import LATENCY_NS, make_stamps, Stamps
from bevrender_ros.sim.summary import (add_map_objects_yaml, add_style_yaml, SimSummary,
                                       write_world_yaml)
from bevrender_ros.sim.trajectory import make_trajectory, Trajectory, TrajectoryError
from bevrender_ros.sim.vio import simulate_vio
from bevrender_ros.sim.world import BASE_ALTITUDE_M, generate_ground, Terrain
from bevrender_ros.world_folder import GENERATOR, WORLD_FILES, WorldFolder


# --- the rig -----------------------------------------------------------------------------------
def build_cameras(rig: RigParams) -> list[PinholeCamera]:
    """The rig's pinhole cameras (``T_base_cam`` from the mounts; square pixels)."""
    f = (rig.width / 2.0) / math.tan(math.radians(rig.hfov_deg) / 2.0)
    k = np.array([[f, 0.0, (rig.width - 1) / 2.0], [0.0, f, (rig.height - 1) / 2.0],
                  [0.0, 0.0, 1.0]])
    return [PinholeCamera(m.name, rig.width, rig.height, k.copy(),
                          camera_mount(m.xyz, math.radians(m.yaw_deg), math.radians(m.pitch_deg)),
                          f'cam_{m.name}/image_raw', f'cam_{m.name}_optical')
            for m in rig.mounts]


# --- output directory --------------------------------------------------------------------------
def is_world_dir(path: Path) -> bool:
    """Whether ``path`` holds a world written by this generator (its world.yaml says so)."""
    return WorldFolder(path).is_generated()


def prepare_output(out_dir: Path) -> None:
    """Create ``out_dir``, or clear a previous world in it; refuse anything else non-empty."""
    if out_dir.exists() and not out_dir.is_dir():
        raise SimError(f'{out_dir} exists and is not a directory')
    if out_dir.is_dir() and any(out_dir.iterdir()):
        if not is_world_dir(out_dir):
            raise SimError(f'{out_dir} is not empty and holds no previous world (no world.yaml '
                           'from bevrender simulate); choose a new or empty --out directory')
        for name in WORLD_FILES:
            target = out_dir / name
            if target.is_dir():
                shutil.rmtree(target)
            elif target.exists():
                target.unlink()
    out_dir.mkdir(parents=True, exist_ok=True)
    # Mark the directory at once, so that a rerun may replace an interrupted world.
    WorldFolder(out_dir).meta_path.write_text(yaml.safe_dump({'generator': GENERATOR,
                                                              'status': 'incomplete'}))


# --- rendering, possibly in worker processes ---------------------------------------------------
_WORKER: dict[str, Any] = {}


def _render_frame(task: tuple[int, list[np.ndarray], list[float]]) -> list[np.ndarray]:
    frame, poses, gains = task
    renderer: Renderer = _WORKER['renderer']
    seed: int = _WORKER['seed']
    return [renderer.render(c, poses[c], gains[c], np.random.default_rng([seed, 99, frame, c]))
            for c in range(len(poses))]


def _frames(renderer: Renderer, seed: int, tasks: list[tuple[int, list[np.ndarray], list[float]]],
            workers: int) -> Iterator[list[np.ndarray]]:
    """Rendered images per frame, in order; forked workers share the renderer's memory.

    OpenCV's own threads are limited to one while the workers run: each process then uses one
    core, and (unlike calling ``cv2.setNumThreads`` in a forked child) it cannot deadlock.
    """
    _WORKER['renderer'], _WORKER['seed'] = renderer, seed
    if workers <= 1 or len(tasks) < 8:
        for task in tasks:
            yield _render_frame(task)
        return
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        ctx = multiprocessing.get_context('fork')
        with ctx.Pool(workers) as pool:
            yield from pool.imap(_render_frame, tasks, chunksize=2)
    finally:
        cv2.setNumThreads(threads)


def default_workers() -> int:
    """Render processes: one per available core, at most 4."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cores = os.cpu_count() or 1
    return max(1, min(4, cores))


# --- the whole run -----------------------------------------------------------------------------
def _pose_matrix(s: dict[str, np.ndarray], i: int) -> np.ndarray:
    rot = rotation_from_rpy(float(s['roll'][i]), float(s['pitch'][i]), float(s['yaw'][i]))
    return se3(rot, (float(s['x'][i]), float(s['y'][i]), float(s['z'][i])))


def simulate(out_dir: str | Path, preset: str = 'offroad', seed: int = 0, frames: int = 600,
             map_image: str | Path | None = None, storage: str = 'mcap', *,
             map_size_m: float | None = None, workers: int | None = None,
             vio_drift: float | None = None, image_format: str = 'raw',
             camera_rate_hz: float | None = None, progress: bool = True,
             log: Callable[[str], None] | None = None, map_objects: bool = True) -> SimSummary:
    """Generate a synthetic world and its camera/odometry bag into ``out_dir``.

    Args:
        out_dir: new or empty directory, or one holding a previous world (replaced).
        preset: ``easy``, ``offroad`` or ``hard`` (see :mod:`bevrender_ros.sim.presets`).
        seed: everything random derives from it.
        frames: camera frames (each: three images), at the rig rate (``camera_rate_hz``).
        map_image: a GeoTIFF or PNG+YAML orthophoto to use as the ground instead of a
            generated world (gentle relief; its trees and bushes in 3D, see ``map_objects``).
            A map smaller than the preset's margin allows gets the largest margin that
            leaves a 40 m square to drive in (at least :data:`MIN_MAP_MARGIN_M`).
        storage: rosbag2 storage plugin, ``mcap`` or ``sqlite3``.
        map_size_m: side of the generated map (default: the preset's, 700 m); must leave room
            for the trajectory margin (170 m each side).
        workers: render processes (default: one per core, at most 4).
        vio_drift: VIO drift in percent of the distance travelled, with its heading random walk
            (:mod:`bevrender_ros.sim.vio`); None (default) keeps the preset's drift model, and
            with it every existing seed's odometry, bit for bit.
        image_format: ``raw`` (``sensor_msgs/Image`` rgb8 on the camera topics, default) or
            ``jpeg`` (``CompressedImage`` on ``<camera topic>/compressed``, quality
            :data:`~bevrender_ros.sim.bagwriter.JPEG_QUALITY`: about 10x smaller).
        camera_rate_hz: frames per second of the rig (default: the preset's, 3 Hz); the drive
            lasts ``frames / camera_rate_hz`` seconds, VIO keeps its own rate.
        progress: show a tqdm progress bar while rendering.
        log: where to report stages (default: nowhere).
        map_objects: with ``map_image``: detect the orthophoto's trees and bushes
            (:mod:`bevrender_ros.canopy`) and stand them in 3D where they are (False:
            the image is draped flat, nothing stands on it).

    Raises:
        SimError: bad output directory, map image or parameters (a one-line message).
    """
    t_start = time.perf_counter()
    say = log or (lambda _msg: None)
    out = Path(out_dir)
    folder = WorldFolder(out)
    if frames < 1:
        raise SimError(f'--frames must be at least 1, got {frames}')
    if storage not in ('mcap', 'sqlite3'):
        raise SimError(f'unknown storage {storage!r}; choose mcap or sqlite3')
    if image_format not in bw.IMAGE_FORMATS:
        raise SimError(f'unknown image format {image_format!r}; choose from '
                       f'{", ".join(bw.IMAGE_FORMATS)}')
    if vio_drift is not None and not (math.isfinite(vio_drift) and 0.0 <= vio_drift <= 100.0):
        raise SimError(f'--vio-drift must be a percentage in 0..100, got {vio_drift}')
    if camera_rate_hz is not None and not (math.isfinite(camera_rate_hz)
                                           and 0.1 <= camera_rate_hz <= 30.0):
        raise SimError(f'--camera-rate must be 0.1..30 Hz, got {camera_rate_hz}')
    try:
        overrides = {} if map_size_m is None else {'size_m': float(map_size_m)}
        params = get_preset(preset, **overrides)
    except KeyError as exc:
        raise SimError(str(exc.args[0])) from None
    if camera_rate_hz is not None:
        params = replace(params, rig=replace(params.rig, rate_hz=float(camera_rate_hz)))
    margin = params.trajectory.margin_m
    if map_image is None and params.world.size_m < 2 * margin + 20.0:
        raise SimError(f'a {params.world.size_m:.0f} m map is too small for the trajectory margin '
                       f'of {margin:.0f} m; use --map-size {2 * margin + 20:.0f} or more')
    user_map: GeoMap | None = None
    if map_image is not None:
        try:
            user_map = load_map(map_image)
        except MapError as exc:
            raise SimError(f'--map-image: {exc}') from None
    if user_map is not None:
        params = fit_margin(params, user_map)
    style = styles.draw_style(seed) if preset in STYLED_PRESETS and user_map is None else None
    if style is not None:
        params = replace(params, world=styles.style_world_params(params.world, style))
    prepare_output(out)
    streams = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(7)]
    rng_world, rng_traj, rng_obj, rng_app, rng_vio, rng_time, rng_aerial = streams
    cameras = build_cameras(params.rig)

    # World, path, objects, aerial map.
    say('generating the world')
    vegetation = None
    if user_map is None:
        ground = generate_ground(params.world, rng_world)
        if style is not None:
            styles.apply_ground_style(ground, style, styles.style_rng(seed, 1))
    else:
        if map_objects and params.world.objects_3d:
            say('finding trees and bushes in the orthophoto')
            vegetation = detect_vegetation(np.asarray(user_map.image), user_map.resolution)
        ground = ground_from_image(user_map, params.world, rng_world,
                                   None if vegetation is None else vegetation[1])
    stamps = make_stamps(params, frames, seed, rng_time)
    bounds = ground.geo_map.bounds_map
    try:
        truth = make_trajectory(params.trajectory, ground.terrain, bounds, stamps.duration,
                                rng_traj)
    except TrajectoryError as exc:
        raise SimError(str(exc)) from None
    objects = Objects.empty()
    dropped = 0
    if user_map is None and params.world.objects_3d:
        path_xy = np.stack([truth.x, truth.y], axis=1)[::5]
        objects = place_objects(ground, params.world, rng_obj, path_xy)
        if style is not None:
            styles.apply_object_style(objects, style, styles.style_rng(seed, 2))
    elif vegetation is not None:
        path_xy = np.stack([truth.x, truth.y], axis=1)[::5]
        objects, dropped = objects_from_vegetation(
            vegetation[0], ground, rng_obj, path_xy, params.world.path_clearance_m)
    map_sun = sun_vector(params.world.map_sun_yaw_deg,
                         params.world.map_sun_elevation_deg)
    if user_map is None:
        aerial = render_aerial(ground, objects, map_sun, rng_aerial)
    else:
        aerial = np.asarray(ground.geo_map.image)
    geo_map = GeoMap.create(aerial, ground.geo_map.resolution, ground.geo_map.corner_utm,
                            ground.geo_map.crs, source=str(folder.map_path))
    save_geotiff(folder.map_path, geo_map)
    save_terrain_dem(folder.dem_path, ground.terrain, geo_map)
    save_cameras(folder.cameras_path, cameras)
    app = draw_appearance(params.appearance, params.world.map_sun_yaw_deg,
                          params.world.map_sun_elevation_deg, len(cameras), rng_app)
    texture = ground_texture(ground, objects, aerial, app)
    renderer = Renderer(cameras, texture, geo_map, ground.terrain, objects, app, seed)
    del texture
    vio = simulate_vio(truth, stamps.odom, params.vio, rng_vio, drift_percent=vio_drift)
    world_s = time.perf_counter() - t_start

    # Exposure per camera and frame: fixed offset plus a slow drift.
    log_gain = np.array(app.camera_log_gain)[None, :] + app.exposure_drift * np.stack(
        [noise_1d(rng_app, frames, 6.0) if frames > 1 else np.zeros(frames)
         for _ in cameras], axis=1)
    cam_samples = [truth.sample(stamps.camera[:, c]) for c in range(len(cameras))]
    tasks = [(k, [_pose_matrix(cam_samples[c], k) for c in range(len(cameras))],
              [float(log_gain[k, c]) for c in range(len(cameras))]) for k in range(frames)]

    # Small messages first (serialised up front), merged with the images in log-time order.
    small = _small_messages(truth, vio, stamps, geo_map, cameras)
    n_workers = default_workers() if workers is None else max(1, int(workers))
    say(f'rendering {frames} frames x {len(cameras)} cameras')
    t_render = time.perf_counter()
    bag_path = folder.bag_path
    with bw.BagWriter(bag_path, cameras, storage, image_format) as writer:
        pending = iter(small)
        nxt = next(pending, None)
        bar = _progress(frames, progress)
        for k, images in enumerate(_frames(renderer, seed, tasks, n_workers)):
            image_msgs = []
            for c, (cam, image) in enumerate(zip(cameras, images)):
                stamp = int(stamps.ns(stamps.camera[k, c]))
                log_ns = stamp + LATENCY_NS['image']
                image_msgs.append((log_ns, bw.recorded_image_topic(cam, image_format),
                                   bw.serialize(*bw.camera_msg(stamp, cam.frame_id, image,
                                                               image_format))))
                image_msgs.append((log_ns, bw.info_topic(cam),
                                   bw.serialize(bw.camera_info_msg(stamp, cam), bw.CAMERA_INFO)))
            image_msgs.sort(key=lambda m: m[0])
            while nxt is not None and nxt[0] <= image_msgs[0][0]:
                writer.write(nxt[1], nxt[0], nxt[2])
                nxt = next(pending, None)
            for log_ns, topic, data in image_msgs:
                writer.write(topic, log_ns, data)
            if bar is not None:
                bar.update(1)
        while nxt is not None:
            writer.write(nxt[1], nxt[0], nxt[2])
            nxt = next(pending, None)
        if bar is not None:
            bar.close()
    render_s = time.perf_counter() - t_render
    counts = dict(writer.counts)
    total_s = time.perf_counter() - t_start
    x0, y0, x1, y1 = geo_map.bounds_map
    summary = SimSummary(out, preset, int(seed), int(frames), folder.map_path, bag_path,
                         folder.cameras_path, folder.meta_path, (x1 - x0, y1 - y0),
                         truth.length_m, stamps.duration, world_s, render_s, total_s,
                         n_workers, counts,
                         sum(f.stat().st_size for f in bag_path.rglob('*') if f.is_file()))
    write_world_yaml(summary, params, geo_map, truth, vio, stamps, app, objects, cameras,
                     map_image, storage, vio_drift, image_format)
    if vegetation is not None:
        add_map_objects_yaml(summary.world_path, vegetation, dropped)
    if style is not None:
        add_style_yaml(summary.world_path, style)
    return summary


#: The smallest trajectory margin a map image may get (m): the rendered BEV (51.3 m square)
#: turned by any heading stays inside the map.
MIN_MAP_MARGIN_M = 38.0


def save_terrain_dem(path: Path, terrain: Terrain, geo_map: GeoMap) -> None:
    """Write the world's terrain as its DEM (``dem.tif``: heights above the ellipsoid, m, on
    the heightfield's own grid, in the map's CRS), what a user's DTM is to the node."""
    corner = (geo_map.origin_utm[0] + terrain.x0, geo_map.origin_utm[1] + terrain.y1)
    save_dem_geotiff(path, terrain.height + np.float32(BASE_ALTITUDE_M), terrain.resolution,
                     corner, geo_map.crs)


def fit_margin(params: Preset, user_map: GeoMap) -> Preset:
    """The preset with the trajectory margin shrunk to fit a small map image (if needed)."""
    side = min(user_map.width_px, user_map.height_px) * user_map.resolution
    fit = max(MIN_MAP_MARGIN_M, (side - 40.0) / 2.0)
    if fit >= params.trajectory.margin_m:
        return params
    return replace(params, trajectory=replace(params.trajectory, margin_m=round(fit, 1)))


def _progress(total: int, enabled: bool) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm
    return tqdm(total=total, unit='frame', desc='rendering', dynamic_ncols=True)


def _small_messages(truth: Trajectory, vio: Any, stamps: Stamps, geo_map: GeoMap,
                    cameras: list[PinholeCamera]) -> list[tuple[int, str, bytes]]:
    """tf_static, odometry, ground-truth pose and fix, sorted by log time."""
    import pyproj
    msgs: list[tuple[int, str, bytes]] = [
        (stamps.start_ns, bw.TOPIC_TF_STATIC,
         bw.serialize(bw.tf_static_msg(stamps.start_ns, cameras), bw.TF_MESSAGE))]
    odom_ns = stamps.ns(stamps.odom)
    gt = truth.sample(stamps.odom)
    utm = geo_map.map_to_utm(np.stack([gt['x'], gt['y']], axis=1))
    to_wgs84 = pyproj.Transformer.from_crs(geo_map.crs, 'EPSG:4326', always_xy=True)
    lon, lat = to_wgs84.transform(utm[:, 0], utm[:, 1])
    for i, stamp in enumerate(odom_ns):
        stamp = int(stamp)
        msgs.append((stamp + LATENCY_NS['odom'], bw.TOPIC_ODOM, bw.serialize(bw.odometry_msg(
            stamp, vio.position[i], vio.rpy[i], vio.linear[i], vio.angular[i], vio.pose_cov[i],
            vio.twist_cov[i]), bw.ODOMETRY)))
        xyz = (gt['x'][i], gt['y'][i], gt['z'][i])
        rpy = (gt['roll'][i], gt['pitch'][i], gt['yaw'][i])
        msgs.append((stamp + LATENCY_NS['gt'], bw.TOPIC_GT_POSE,
                     bw.serialize(bw.pose_stamped_msg(stamp, xyz, rpy), bw.POSE_STAMPED)))
        msgs.append((stamp + LATENCY_NS['gt'], bw.TOPIC_GT_FIX, bw.serialize(
            bw.nav_sat_fix_msg(stamp, lat[i], lon[i], BASE_ALTITUDE_M + gt['z'][i]),
            bw.NAV_SAT_FIX)))
    msgs.sort(key=lambda m: m[0])
    return msgs
