"""Evaluation plots (PNG): trajectories over the map, error over time, qualitative panels."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use('Agg')  # files only; never needs a display
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from bevrender_ros.evaluation.metrics import MATCH_THRESHOLD_M, sigma_radius  # noqa: E402
from bevrender_ros.evaluation.runner import MethodRun  # noqa: E402
from bevrender_ros.maps import crop_heading_up, GeoMap  # noqa: E402

COLOURS = {'bevrender': 'tab:green', 'ipm': 'tab:orange', 'ipm-accum': 'tab:purple',
           'vio': 'tab:red'}


def _xy(poses: list) -> np.ndarray:
    return np.array([[p.x, p.y] for p in poses]) if poses else np.zeros((0, 2))


def _map_background(ax: plt.Axes, geo_map: GeoMap, xy: np.ndarray, margin_m: float = 40.0
                    ) -> None:
    """Draw the part of the map under the trajectory (north up, map metres on the axes)."""
    x0, y0 = xy.min(axis=0) - margin_m
    x1, y1 = xy.max(axis=0) + margin_m
    bx0, by0, bx1, by1 = geo_map.bounds_map
    x0, y0, x1, y1 = max(x0, bx0), max(y0, by0), min(x1, bx1), min(y1, by1)
    (u0, v1), (u1, v0) = geo_map.map_to_pixel(np.array([[x0, y0], [x1, y1]]))
    u0, v0, u1, v1 = int(max(u0, 0)), int(max(v0, 0)), int(u1) + 1, int(v1) + 1
    step = max(1, int(max(u1 - u0, v1 - v0) / 1500))  # keep the PNG small
    ax.imshow(geo_map.image[v0:v1:step, u0:u1:step], extent=(x0, x1, y0, y1), origin='upper',
              alpha=0.8)


def plot_trajectories(path: Path, runs: dict[str, MethodRun], geo_map: GeoMap, title: str
                      ) -> None:
    """One panel per method: truth, VIO, per-frame fixes and the filtered track over the map."""
    methods = [m for m in runs if m != 'vio'] or list(runs)
    fig, axes = plt.subplots(1, len(methods), figsize=(6.5 * len(methods), 6.5), squeeze=False)
    any_run = next(iter(runs.values()))
    truth = _xy([r.truth for r in any_run.records])
    vio = _xy([r.vio for r in any_run.records])
    for ax, method in zip(axes[0], methods):
        run = runs[method]
        _map_background(ax, geo_map, np.vstack([truth, vio]))
        ax.plot(truth[:, 0], truth[:, 1], 'k-', lw=2, label='ground truth')
        ax.plot(vio[:, 0], vio[:, 1], '--', color=COLOURS['vio'], lw=1.5, label='VIO alone')
        if method != 'vio':
            fixes = _xy([r.fix for r in run.records if r.fix is not None])
            filtered = _xy([r.filtered for r in run.records])
            if len(fixes):
                ax.scatter(fixes[:, 0], fixes[:, 1], s=6, color=COLOURS.get(method, 'tab:green'),
                           label=f'{method} fixes')
            ax.plot(filtered[:, 0], filtered[:, 1], '-', color='tab:blue', lw=1.2,
                    label='filtered')
        ax.set_title(f'{title}: {method}')
        ax.set_xlabel('map x (m, east)')
        ax.set_ylabel('map y (m, north)')
        ax.set_aspect('equal')
        ax.legend(loc='best', fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_errors(path: Path, runs: dict[str, MethodRun], title: str) -> None:
    """Position error over time: per-frame fixes (dots), filtered estimates (lines), VIO.

    Under each fix a vertical bar up to its 2-sigma radius (the semi-major axis of the fix
    covariance's 2-sigma ellipse), and a shaded band up to the filtered pose's: an error above
    its bar or band is one the covariance does not admit (about 14 % of consistent 2-D errors
    fall outside the 2-sigma ellipse, fewer outside its semi-major axis).
    """
    fig, ax = plt.subplots(figsize=(11, 4.5))
    for method, run in runs.items():
        if not run.records:
            continue
        t0 = run.records[0].stamp_ns
        t = np.array([(r.stamp_ns - t0) * 1e-9 for r in run.records])
        colour = COLOURS.get(method, 'tab:gray')
        if method == 'vio':
            ax.plot(t, [r.filtered_error_m for r in run.records], '--', color=colour,
                    label='VIO alone')
            continue
        fix_t = [ti for ti, r in zip(t, run.records)
                 if r.fix is not None and r.fix_error_m is not None]
        fix_e = [float(r.fix_error_m) for r in run.records
                 if r.fix is not None and r.fix_error_m is not None]
        fix_cov = [r.fix_cov for r in run.records if r.fix is not None]
        if fix_cov and all(c is not None for c in fix_cov):
            ax.vlines(fix_t, 0.0, sigma_radius(np.array(fix_cov)), color=colour, lw=0.6,
                      alpha=0.3, label=f'{method} fix 2-sigma')
        filt_cov = [r.filtered_cov for r in run.records]
        if all(c is not None for c in filt_cov):
            ax.fill_between(t, 0.0, sigma_radius(np.array(filt_cov)), color=colour, alpha=0.1,
                            lw=0, label=f'{method} filtered 2-sigma')
        ax.scatter(fix_t, fix_e, s=5, color=colour, label=f'{method} fixes')
        ax.plot(t, [r.filtered_error_m for r in run.records], '-', color=colour, lw=1,
                alpha=0.7, label=f'{method} filtered')
    ax.axhline(MATCH_THRESHOLD_M, color='k', lw=0.8, ls=':', label='10 m (match threshold)')
    ax.set_yscale('symlog', linthresh=1.0)
    ax.set_ylim(bottom=0.0)
    ax.set_xlabel('time (s)')
    ax.set_ylabel('absolute position error (m)')
    ax.set_title(title)
    ax.legend(loc='upper left', fontsize=8, ncol=3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_panels(path: Path, run: MethodRun, geo_map: GeoMap, max_rows: int = 4) -> None:
    """Qualitative rows, as in the paper: camera views | BEV | map crop with found position."""
    examples = run.examples[:max_rows]
    if not examples or run.geometry is None:
        return
    geometry = run.geometry
    n_cams = len(examples[0][0])
    size_in = (3.2 * (n_cams + 2), 3.0 * len(examples))
    fig, axes = plt.subplots(len(examples), n_cams + 2, figsize=size_in, squeeze=False)
    records = {r.stamp_ns: r for r in run.records}
    size, res = geometry.render_size, geometry.map_resolution
    for row, (images, result) in zip(axes, examples):
        for ax, image in zip(row[:n_cams], images):
            ax.imshow(image)
        record = records[result.stamp_ns]
        bev = result.bev.copy()
        bev[~result.bev_valid] = 40
        row[n_cams].imshow(bev)
        row[n_cams].set_title(f'{run.method} BEV (score {result.score:.2f})', fontsize=9)
        crop, _ = crop_heading_up(geo_map, record.truth, size, res,
                                  (geometry.forward_offset_m, 0.0))
        row[n_cams + 1].imshow(crop)
        centre = geometry.map_to_bev_pixel(np.array([record.truth.x, record.truth.y]),
                                           record.truth)
        row[n_cams + 1].plot(*centre, 'w+', ms=12, mew=2, label='truth')
        if record.peak is not None:
            found = geometry.map_to_bev_pixel(np.array([record.peak.x, record.peak.y]),
                                              record.truth)
            marker = 'g^' if record.fix is not None else 'rx'
            row[n_cams + 1].plot(*found, marker, ms=10, mew=2,
                                 label='fix' if record.fix is not None else 'rejected')
        row[n_cams + 1].set_xlim(0, size - 1)
        row[n_cams + 1].set_ylim(size - 1, 0)
        row[n_cams + 1].set_title('map crop at truth', fontsize=9)
        row[n_cams + 1].legend(loc='lower right', fontsize=7)
        for ax in row:
            ax.set_xticks([])
            ax.set_yticks([])
    fig.tight_layout()
    fig.savefig(path, dpi=70)
    plt.close(fig)
