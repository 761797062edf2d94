"""Smooth ground-vehicle trajectories over the terrain, in the ``map`` frame.

The planar path integrates a random, low-pass curvature and a smoothly varying speed, steering
back towards the centre when it nears the allowed square (every pose keeps ``margin_m`` from the
map edge) and away from water. Roll and pitch follow the terrain under the wheels plus a
roughness term; ``z`` is the terrain height under the vehicle centre (``base_link`` is on the
ground). Yaw is the ROS yaw, unwrapped (continuous) in the arrays.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from bevrender_ros.errors import TrajectoryError
from bevrender_ros.geometry import SE2, rotation_from_rpy, se3, wrap_angle
from bevrender_ros.sim.noise import noise_1d
from bevrender_ros.sim.presets import TrajectoryParams
from bevrender_ros.sim.world import Terrain

#: Integration step of the planner (s). Linear interpolation between samples is mm-accurate.
DT = 0.02
_WHEELBASE_HALF = 1.2   # m, front/back contact points for pitch
_TRACK_HALF = 0.8       # m, left/right contact points for roll


@dataclass
class Trajectory:
    """Densely sampled ground-truth motion of ``base_link`` in ``map``.

    Attributes (all ``(K,)`` float64, sampled every :data:`DT` seconds from ``t[0] = 0``):
        t: time since the start of the sequence (s).
        x, y, z: position (m).
        roll, pitch, yaw: REP-103 attitude (rad); yaw unwrapped.
        speed: forward speed (m/s).
        distance: path length travelled since ``t = 0`` (m).
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    roll: np.ndarray
    pitch: np.ndarray
    yaw: np.ndarray
    speed: np.ndarray
    distance: np.ndarray

    def sample(self, times: np.ndarray) -> dict[str, np.ndarray]:
        """Linear interpolation of every field at ``times`` (s); yaw stays unwrapped."""
        times = np.asarray(times, float)
        return {name: np.interp(times, self.t, getattr(self, name))
                for name in ('x', 'y', 'z', 'roll', 'pitch', 'yaw', 'speed', 'distance')}

    def se2_at(self, time: float) -> SE2:
        """Planar pose ``T_map_base`` at ``time``."""
        s = self.sample(np.array([time]))
        return SE2(float(s['x'][0]), float(s['y'][0]), wrap_angle(float(s['yaw'][0])))

    def matrix_at(self, time: float) -> np.ndarray:
        """4x4 ``T_map_base`` at ``time``, with the full 3D attitude."""
        s = self.sample(np.array([time]))
        rot = rotation_from_rpy(float(s['roll'][0]), float(s['pitch'][0]), float(s['yaw'][0]))
        return se3(rot, (float(s['x'][0]), float(s['y'][0]), float(s['z'][0])))

    @property
    def length_m(self) -> float:
        """Total path length (m)."""
        return float(self.distance[-1])


def _bilinear(terrain: Terrain, x: float, y: float) -> float:
    """Scalar bilinear terrain height, cheap enough for the planner's inner loop."""
    h = terrain.height
    u = (x - terrain.x0) / terrain.resolution - 0.5
    v = (terrain.y1 - y) / terrain.resolution - 0.5
    u = min(max(u, 0.0), h.shape[1] - 1.001)
    v = min(max(v, 0.0), h.shape[0] - 1.001)
    iu, iv = int(u), int(v)
    fu, fv = u - iu, v - iv
    return float((h[iv, iu] * (1 - fu) + h[iv, iu + 1] * fu) * (1 - fv)
                 + (h[iv + 1, iu] * (1 - fu) + h[iv + 1, iu + 1] * fu) * fv)


def _plan(params: TrajectoryParams, terrain: Terrain, box: tuple[float, float, float, float],
          n: int, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    x0, y0, x1, y1 = box
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    half = 0.5 * min(x1 - x0, y1 - y0)
    vmin, vmax = params.speed_range
    # Speed changes over ~10-20 s; curvature over ~10-30 m of travel.
    speed = vmin + (vmax - vmin) / (1.0 + np.exp(-1.3 * noise_1d(rng, n, 12.0 / DT)))
    kappa_noise = noise_1d(rng, n, 8.0 / DT, octaves=3)
    x, y = cx + rng.uniform(-0.4, 0.4) * half, cy + rng.uniform(-0.4, 0.4) * half
    yaw = rng.uniform(-math.pi, math.pi)
    water = terrain.water_level + 0.1
    xs, ys, yaws = np.empty(n), np.empty(n), np.empty(n)
    kmax = params.curvature_max
    for i in range(n):
        xs[i], ys[i], yaws[i] = x, y, yaw
        v = speed[i]
        kappa = params.curvature_sigma * kappa_noise[i]
        look = max(8.0, 3.0 * v)
        lx, ly = x + look * math.cos(yaw), y + look * math.sin(yaw)
        r_inf = max(abs(lx - cx), abs(ly - cy)) / half
        w = min(1.0, max(0.0, (r_inf - 0.55) / 0.3))
        if w > 0:
            err = wrap_angle(math.atan2(cy - y, cx - x) - yaw)
            kappa += w * 0.12 * err
        if math.isfinite(terrain.water_level) and _bilinear(terrain, lx, ly) < water:
            # Turn towards the higher side of the look-ahead point.
            left = _bilinear(terrain, x + look * math.cos(yaw + 0.6),
                             y + look * math.sin(yaw + 0.6))
            right = _bilinear(terrain, x + look * math.cos(yaw - 0.6),
                              y + look * math.sin(yaw - 0.6))
            kappa = kmax if left >= right else -kmax
        kappa = min(kmax, max(-kmax, kappa))
        x += v * DT * math.cos(yaw)
        y += v * DT * math.sin(yaw)
        yaw += v * DT * kappa
    return xs, ys, yaws, speed


def make_trajectory(params: TrajectoryParams, terrain: Terrain,
                    bounds: tuple[float, float, float, float], duration_s: float,
                    rng: np.random.Generator, attempts: int = 20) -> Trajectory:
    """Plan a trajectory of ``duration_s`` seconds inside ``bounds`` shrunk by the margin.

    Args:
        bounds: ``(x_min, y_min, x_max, y_max)`` of the map in ``map`` (m).

    Raises:
        TrajectoryError: the map is too small for the margin, or no attempt stayed inside.
    """
    m = params.margin_m
    box = (bounds[0] + m, bounds[1] + m, bounds[2] - m, bounds[3] - m)
    if box[2] - box[0] < 20.0 or box[3] - box[1] < 20.0:
        raise TrajectoryError(
            f'the map is {bounds[2] - bounds[0]:.0f} x {bounds[3] - bounds[1]:.0f} m; with a '
            f'margin of {m:.0f} m from the edge it needs to be at least {2 * m + 20:.0f} m square')
    n = int(math.ceil(duration_s / DT)) + 2
    for _ in range(attempts):
        xs, ys, yaws, speed = _plan(params, terrain, box, n, rng)
        inside = ((xs >= box[0]) & (xs <= box[2]) & (ys >= box[1]) & (ys <= box[3])).all()
        if inside:
            break
    else:
        raise TrajectoryError(f'no trajectory of {duration_s:.0f} s stayed {m:.0f} m inside the '
                              f'map in {attempts} attempts')
    t = np.arange(n) * DT
    dist = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(xs), np.diff(ys)))])
    c, s = np.cos(yaws), np.sin(yaws)

    def h(px: np.ndarray, py: np.ndarray) -> np.ndarray:
        return terrain.sample(px, py).astype(np.float64)

    hf = h(xs + _WHEELBASE_HALF * c, ys + _WHEELBASE_HALF * s)
    hb = h(xs - _WHEELBASE_HALF * c, ys - _WHEELBASE_HALF * s)
    hl = h(xs - _TRACK_HALF * s, ys + _TRACK_HALF * c)
    hr = h(xs + _TRACK_HALF * s, ys - _TRACK_HALF * c)
    z = 0.25 * (hf + hb + hl + hr)
    # REP-103: pitch is positive nose-down, roll positive left-side-up.
    pitch = -np.arctan((hf - hb) / (2 * _WHEELBASE_HALF))
    roll = np.arctan((hl - hr) / (2 * _TRACK_HALF))
    if params.roughness_deg > 0:
        # Roughness is a function of distance travelled: a parked vehicle does not shake.
        grid = np.arange(0.0, dist[-1] + 1.0, 0.25)
        amp = math.radians(params.roughness_deg)
        rough_r = noise_1d(rng, len(grid), 6.0, octaves=3) * amp
        rough_p = noise_1d(rng, len(grid), 8.0, octaves=3) * amp * 0.7
        roll = roll + np.interp(dist, grid, rough_r)
        pitch = pitch + np.interp(dist, grid, rough_p)
    return Trajectory(t, xs, ys, z, roll, pitch, yaws, speed, dist)
