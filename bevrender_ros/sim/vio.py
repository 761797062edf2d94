"""A visual-inertial odometry drift model: what ``/vio/odom`` reports for a true trajectory.

The ``odom`` frame is gravity-aligned with east/north axes (heading from the VIO's compass /
the paper's accurate-heading assumption) and its origin at the vehicle's start position, so
``T_map_odom`` is a pure translation ``(x0, y0, z0)`` (stored in world.yaml). Errors:

* scale: every displacement is scaled by ``1 + s`` (``|s|`` drawn in ``scale_error_range``,
  random sign), the dominant long-range error of monocular/stereo VIO;
* position random walk: white noise of std ``position_rw * sqrt(ds)`` per axis per step of
  ``ds`` metres;
* heading random walk of ``yaw_rw_deg_per_sqrt_min`` (about 0.1 deg after a minute), zero mean;
  displacements are integrated with the drifted heading, as a real VIO does;
* roll/pitch: truth plus small smooth noise (a VIO observes gravity).

Realistic drift (``bevrender simulate --vio-drift P``, ``drift_percent=P``): real VIO on rough
ground drifts 1-3 % of the distance travelled, with heading. With ``P`` given, the preset's scale
error is replaced by one of magnitude ``P / 100 / sqrt(2)`` (random sign, along-track error), and
a heading random walk in *distance* is added, of ``sigma_psi = (P / 100) * sqrt(3 / 2) /
sqrt(1000 m)`` rad per sqrt(m): integrated along the path it gives a cross-track error whose RMS is
``P / 100 / sqrt(2)`` of the distance after 1 km. Together the RMS position error is ``P %`` of
the distance travelled at 1 km (less before, from ~``0.7 P %`` at short range, and more after: the
cross-track part grows as ``d^1.5``, e.g. ``~1.3 P %`` at 3 km), and the heading is off by
``sigma_psi * sqrt(d)`` (1.4 deg after 1 km at ``P = 2``). Everything else (position and
time-based heading random walks, attitude noise) is the preset's and draws the same random
numbers: the heading walk in distance comes from a child stream (``Generator.spawn``), so the
default (``P`` not given) is exactly the preset's model, bit for bit.

Covariances grow with distance travelled; twists are in ``base_link`` (child frame).
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from bevrender_ros.sim.noise import noise_1d
from bevrender_ros.sim.presets import VioParams
from bevrender_ros.sim.trajectory import Trajectory

#: Distance at which the ``--vio-drift`` heading walk's cross-track error matches its share (m).
DRIFT_REFERENCE_M = 1000.0


@dataclass
class VioTrack:
    """Odometry samples at ``K`` stamps.

    Attributes:
        times: ``(K,)`` seconds since the sequence start.
        position: ``(K, 3)`` ``base_link`` in ``odom`` (m).
        rpy: ``(K, 3)`` roll, pitch, yaw (rad) in ``odom``; yaw unwrapped.
        linear: ``(K, 3)`` velocity in ``base_link`` (m/s); ``angular``: ``(K, 3)`` (rad/s).
        pose_cov, twist_cov: ``(K, 36)`` row-major 6x6 covariances (x y z roll pitch yaw).
        origin_map: ``(3,)`` the odom origin in ``map`` (``T_map_odom`` translation, m).
        scale_error: the drawn scale error ``s``.
        yaw_error: ``(K,)`` heading error (odom yaw - true yaw, rad).
    """

    times: np.ndarray
    position: np.ndarray
    rpy: np.ndarray
    linear: np.ndarray
    angular: np.ndarray
    pose_cov: np.ndarray
    twist_cov: np.ndarray
    origin_map: np.ndarray
    scale_error: float
    yaw_error: np.ndarray

    def position_error(self, truth: Trajectory) -> np.ndarray:
        """``(K,)`` planar distance between odom (moved into ``map``) and the truth (m)."""
        s = truth.sample(self.times)
        return np.hypot(self.position[:, 0] + self.origin_map[0] - s['x'],
                        self.position[:, 1] + self.origin_map[1] - s['y'])


def drift_heading_sigma(drift_percent: float) -> float:
    """Heading random walk of ``--vio-drift P`` (rad per sqrt(m) travelled), see the module."""
    return drift_percent / 100.0 * math.sqrt(1.5) / math.sqrt(DRIFT_REFERENCE_M)


def simulate_vio(truth: Trajectory, times: np.ndarray, params: VioParams,
                 rng: np.random.Generator, drift_percent: float | None = None) -> VioTrack:
    """Run the drift model over ``truth`` at the odometry ``times`` (s, increasing).

    Args:
        drift_percent: ``None`` for the preset's model; otherwise the realistic drift of ``P``
            percent of the distance travelled with its heading random walk (module docstring).
    """
    if drift_percent is not None and not (math.isfinite(drift_percent) and drift_percent >= 0):
        raise ValueError(f'VIO drift must be a finite percentage >= 0, got {drift_percent}')
    times = np.asarray(times, float)
    k = len(times)
    s = truth.sample(times)
    pos = np.stack([s['x'], s['y'], s['z']], axis=1)
    lo, hi = params.scale_error_range
    scale_error = float(rng.uniform(lo, hi) * rng.choice([-1.0, 1.0]))
    dt = np.diff(times, prepend=times[0])
    sigma_yaw = math.radians(params.yaw_rw_deg_per_sqrt_min) / math.sqrt(60.0)
    yaw_error = np.cumsum(rng.standard_normal(k) * sigma_yaw * np.sqrt(dt))
    d_true = np.diff(pos, axis=0, prepend=pos[:1])
    ds = np.hypot(d_true[:, 0], d_true[:, 1])
    sigma_psi = 0.0
    if drift_percent is not None:
        scale_error = math.copysign(drift_percent / 100.0 / math.sqrt(2.0), scale_error)
        sigma_psi = drift_heading_sigma(drift_percent)
        (child,) = rng.spawn(1)  # leaves rng's own draws as in the preset's model
        yaw_error = yaw_error + np.cumsum(child.standard_normal(k) * sigma_psi * np.sqrt(ds))
    c, sn = np.cos(yaw_error), np.sin(yaw_error)
    d_odom = np.empty_like(d_true)
    d_odom[:, 0] = c * d_true[:, 0] - sn * d_true[:, 1]
    d_odom[:, 1] = sn * d_true[:, 0] + c * d_true[:, 1]
    d_odom[:, 2] = d_true[:, 2]
    d_odom *= 1.0 + scale_error
    d_odom += rng.standard_normal((k, 3)) * (params.position_rw * np.sqrt(ds))[:, None] \
        * np.array([1.0, 1.0, 0.5])
    position = np.cumsum(d_odom, axis=0)
    position -= position[0]
    att = math.radians(params.attitude_noise_deg)
    rpy = np.stack([s['roll'] + att * noise_1d(rng, k, 20.0),
                    s['pitch'] + att * noise_1d(rng, k, 20.0),
                    s['yaw'] + yaw_error], axis=1)
    # Twist in base_link: forward speed as the VIO measures it (scaled), yaw rate.
    span = np.maximum(np.gradient(times), 1e-6)
    vel_odom = np.gradient(position, axis=0) / span[:, None]
    cy, sy = np.cos(rpy[:, 2]), np.sin(rpy[:, 2])
    linear = np.stack([cy * vel_odom[:, 0] + sy * vel_odom[:, 1],
                       -sy * vel_odom[:, 0] + cy * vel_odom[:, 1], vel_odom[:, 2]], axis=1)
    angular = np.gradient(rpy, axis=0) / span[:, None]
    dist = s['distance'] - s['distance'][0]
    sigma_scale = 0.5 * (lo + hi)  # the typical |scale error|
    var_xy = 0.05 ** 2 + params.position_rw ** 2 * dist + (sigma_scale * dist) ** 2
    var_yaw = math.radians(0.1) ** 2 + sigma_yaw ** 2 * (times - times[0])
    if drift_percent is not None:
        # Per axis: half of the (P % of distance)^2 budget; the heading walk's variance.
        var_xy = (0.05 ** 2 + params.position_rw ** 2 * dist
                  + 0.5 * (drift_percent / 100.0 * dist) ** 2)
        var_yaw = var_yaw + sigma_psi ** 2 * dist
    pose_cov = np.zeros((k, 36))
    pose_cov[:, 0] = pose_cov[:, 7] = var_xy
    pose_cov[:, 14] = 2.0 * var_xy
    pose_cov[:, 21] = pose_cov[:, 28] = att ** 2 + math.radians(0.05) ** 2
    pose_cov[:, 35] = var_yaw
    twist_cov = np.zeros((k, 36))
    twist_cov[:, 0] = twist_cov[:, 7] = twist_cov[:, 14] = 0.05 ** 2
    twist_cov[:, 21] = twist_cov[:, 28] = twist_cov[:, 35] = 0.01 ** 2
    return VioTrack(times, position, rpy, linear, angular, pose_cov, twist_cov, pos[0].copy(),
                    scale_error, yaw_error)
