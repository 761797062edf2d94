"""The figure of ``bevrender demo``: where the estimates went, how far off they were, and what
the node saw.

Three parts, one PNG:

* trajectories over the aerial map: ground truth, VIO alone, the node's fixes and filtered
  pose, and the comparison renderer's filtered pose;
* error over time (m against ground truth) of the same, with the fixes' 2-sigma radius as a
  band: a fix below its band is where its covariance says it is;
* one frame as the node saw it: the three cameras, the node's BEV and the map crop under the
  vehicle at the true pose (heading-up, the BEV's own geometry).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from bevrender_ros.calibration import load_cameras
from bevrender_ros.geometry import BevGeometry, SE2
from bevrender_ros.images import decode_any
from bevrender_ros.map_loading import load_map
from bevrender_ros.maps import crop_heading_up
from bevrender_ros.world_folder import WorldFolder

NS = 1_000_000_000
#: Colour of each estimate in both panels (by the start of its name).
COLOURS = {'node fixes': 'tab:green', 'node filtered': 'tab:blue', 'VIO alone': 'tab:red'}
BASELINE_COLOUR = 'tab:orange'


def _colour(name: str) -> str:
    return next((c for key, c in COLOURS.items() if name.startswith(key)), BASELINE_COLOUR)


def plot_demo(path: Path, world: Path, frames: list[Any], truth: Any, correction: SE2,
              fixes: dict[int, tuple[SE2, np.ndarray]], estimates: dict[str, dict[int, SE2]],
              bev: tuple[int, np.ndarray] | None,
              geometry: BevGeometry | None = None) -> None:
    """Write the demo figure to ``path``.

    Args:
        world: the world folder (its map).
        frames: the recording's frames (stamps, images, VIO poses), in order.
        truth: the ground-truth lookup (``lookup(stamp_ns) -> SE2 | None``).
        correction: ``T_map_odom`` that puts VIO on the truth at the first frame.
        fixes: stamp (ns) -> (fix ``T_map_base``, ``(2, 2)`` x/y covariance, m^2).
        estimates: name -> stamp (ns) -> ``T_map_base``; names starting ``node fixes`` are
            drawn as points, the others as lines.
        bev: (stamp, ``(N, N, 3)`` RGB) of the node's BEV for the bottom row, or None.
        geometry: the BEV's geometry (resolution, forward offset) for the map crop; default
            224 px at the map's resolution, centred on the vehicle.
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    geo_map = load_map(WorldFolder(world).map_path)
    stamps = [f.stamp_ns for f in frames]
    gt = {s: p for s in stamps if (p := truth.lookup(s)) is not None}
    fig = plt.figure(figsize=(15, 9.5))
    grid = fig.add_gridspec(2, 1, height_ratios=[2.6, 1.0], hspace=0.2)
    top = grid[0].subgridspec(1, 2, width_ratios=[1.0, 1.35], wspace=0.16)
    _trajectories(fig.add_subplot(top[0]), geo_map, gt, estimates)
    _errors(fig.add_subplot(top[1]), stamps, gt, fixes, estimates)
    cameras = load_cameras(WorldFolder(world).cameras_path)
    _frame_row(fig, grid[1].subgridspec(1, 5, wspace=0.06), frames, gt, bev, geo_map, geometry,
               [c.name for c in cameras])
    fig.suptitle('bevrender demo: the localizer node on a replayed synthetic world')
    fig.subplots_adjust(left=0.05, right=0.98, top=0.95, bottom=0.02)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _xy(poses: Any) -> np.ndarray:
    return np.array([[p.x, p.y] for p in poses]).reshape(-1, 2)


def _trajectories(ax: Any, geo_map: Any, gt: dict[int, SE2],
                  estimates: dict[str, dict[int, SE2]]) -> None:
    truth_xy = _xy(gt.values())
    allxy = np.vstack([truth_xy, _xy(estimates.get('VIO alone', {}).values())])
    x0, y0 = allxy.min(axis=0) - 40
    x1, y1 = allxy.max(axis=0) + 40
    (u0, v1), (u1, v0) = geo_map.map_to_pixel(np.array([[x0, y0], [x1, y1]]))
    u0, v0 = max(int(u0), 0), max(int(v0), 0)
    ax.imshow(geo_map.image[v0:int(v1) + 1, u0:int(u1) + 1], extent=(x0, x1, y0, y1))
    ax.plot(truth_xy[:, 0], truth_xy[:, 1], 'k-', lw=2, label='ground truth')
    for name, poses in estimates.items():
        xy = _xy(p for _, p in sorted(poses.items()))
        if name.startswith('node fixes'):
            ax.scatter(xy[:, 0], xy[:, 1], s=5, c=_colour(name), label=name, zorder=3)
        else:
            ax.plot(xy[:, 0], xy[:, 1], '--' if name == 'VIO alone' else '-', c=_colour(name),
                    lw=1.3, label=name)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_xlabel('map x (m, east)')
    ax.set_ylabel('map y (m, north)')
    ax.set_aspect('equal')
    ax.legend(loc='best', fontsize=8)


def _errors(ax: Any, stamps: list[int], gt: dict[int, SE2],
            fixes: dict[int, tuple[SE2, np.ndarray]],
            estimates: dict[str, dict[int, SE2]]) -> None:
    t0 = stamps[0]
    fix_stamps = sorted(s for s in fixes if s in gt)
    if fix_stamps:
        t = (np.array(fix_stamps) - t0) / NS
        two_sigma = [2.0 * float(np.sqrt(max(np.linalg.eigvalsh(fixes[s][1]).max(), 0.0)))
                     for s in fix_stamps]
        ax.fill_between(t, 0.0, two_sigma, step='mid', color=COLOURS['node fixes'], alpha=0.18,
                        lw=0, label="fixes' 2-sigma radius")
    for name, poses in estimates.items():
        pts = [((s - t0) / NS, poses[s].distance_to(gt[s])) for s in sorted(poses) if s in gt]
        if not pts:
            continue
        arr = np.array(pts)
        if name.startswith('node fixes'):
            ax.scatter(arr[:, 0], arr[:, 1], s=6, c=_colour(name), label=name, zorder=3)
        else:
            ax.plot(arr[:, 0], arr[:, 1], '--' if name == 'VIO alone' else '-',
                    c=_colour(name), lw=1.3, label=name)
    ax.set_xlabel('time since the start (s)')
    ax.set_ylabel('position error against ground truth (m)')
    ax.set_ylim(bottom=0.0)
    ax.grid(alpha=0.3)
    ax.legend(loc='upper left', fontsize=8)


def _frame_row(fig: Any, grid: Any, frames: list[Any], gt: dict[int, SE2],
               bev: tuple[int, np.ndarray] | None, geo_map: Any,
               geometry: BevGeometry | None, camera_names: list[str]) -> None:
    stamp = bev[0] if bev is not None else frames[len(frames) // 2].stamp_ns
    frame = min(frames, key=lambda f: abs(f.stamp_ns - stamp))
    for col, (name, msg) in enumerate(list(zip(camera_names, frame.images))[:3]):
        ax = fig.add_subplot(grid[0, col])
        ax.imshow(decode_any(msg))
        ax.set_title(name, fontsize=9)
        ax.axis('off')
    ax = fig.add_subplot(grid[0, 3])
    if bev is not None:
        ax.imshow(bev[1])
    ax.set_title("the node's BEV" if bev is not None else 'BEV not received', fontsize=9)
    ax.axis('off')
    ax = fig.add_subplot(grid[0, 4])
    pose = gt.get(frame.stamp_ns)
    if pose is not None:
        size = bev[1].shape[0] if bev is not None else 224
        geom = geometry or BevGeometry(map_resolution=geo_map.resolution)
        crop, _ = crop_heading_up(geo_map, pose, size, geom.map_resolution,
                                  centre_offset_m=(float(geom.forward_offset_m), 0.0))
        ax.imshow(crop)
    ax.set_title('map under the vehicle (truth)', fontsize=9)
    ax.axis('off')


__all__ = ['plot_demo']
