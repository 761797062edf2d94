"""Rigid-body geometry, the heading convention, pinhole cameras and the one BEV geometry object.

Conventions (REP-103/REP-105), used by every module of the package:

* ``map``: local ENU frame of the aerial map, metres; x east, y north, z up.
* ``odom``: the VIO frame (drifts); same axes as ``map``.
* ``base_link``: x forward, y left, z up; origin on the ground under the vehicle centre.
* Camera frames are optical frames: z forward, x right, y down. ``T_base_cam`` maps points from
  the camera frame into ``base_link`` (``p_base = T_base_cam @ p_cam``).
* Yaw is ROS yaw everywhere: radians, counter-clockwise from east (map x). No azimuths.
* Pixel coordinates ``(u, v)`` = (column, row), pixel centres at integers, origin top-left.
* BEV images are heading-up: vehicle at the centre, row 0 farthest ahead, column 0 on the left.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple, Sequence

import numpy as np


def wrap_angle(angle: float) -> float:
    """Wrap an angle in radians to ``[-pi, pi)``."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Return the ROS yaw (rotation about z, radians) of a quaternion ``(x, y, z, w)``.

    The quaternion need not be unit length; a zero quaternion raises ``ValueError``.
    """
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if not math.isfinite(norm) or norm < 1e-9:
        raise ValueError(f'quaternion ({x}, {y}, {z}, {w}) is not a rotation')
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class Tilt(NamedTuple):
    """Roll and pitch of ``base_link`` against gravity (REP-103, radians): what the VIO's
    orientation says beside its yaw. ``Tilt(0, 0)``: level."""

    roll: float
    pitch: float


def tilt_from_quaternion(x: float, y: float, z: float, w: float) -> Tilt:
    """Roll and pitch of a quaternion ``(x, y, z, w)`` (``Rz(yaw) Ry(pitch) Rx(roll)``, the
    convention of :func:`rotation_from_rpy`); a zero quaternion raises ``ValueError``."""
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if not math.isfinite(norm) or norm < 1e-9:
        raise ValueError(f'quaternion ({x}, {y}, {z}, {w}) is not a rotation')
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    return Tilt(roll, pitch)


def quaternion_from_yaw(yaw: float) -> tuple[float, float, float, float]:
    """Return the quaternion ``(x, y, z, w)`` of a pure rotation by ``yaw`` about z."""
    return (0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0))


def rotation_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Return the 3x3 rotation ``Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (fixed axes x, y, z; REP-103)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def quaternion_from_rotation(rot: np.ndarray) -> tuple[float, float, float, float]:
    """Return the unit quaternion ``(x, y, z, w)`` of a 3x3 rotation matrix."""
    m = np.asarray(rot, dtype=float)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * math.sqrt(trace + 1.0)
        w, x = 0.25 * s, (m[2, 1] - m[1, 2]) / s
        y, z = (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        w, x = (m[2, 1] - m[1, 2]) / s, 0.25 * s
        y, z = (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        w, x = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s
        y, z = 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        w, x = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s
        y, z = (m[1, 2] + m[2, 1]) / s, 0.25 * s
    return (float(x), float(y), float(z), float(w))


def rotation_from_quaternion(x: float, y: float, z: float, w: float) -> np.ndarray:
    """Return the 3x3 rotation of a quaternion ``(x, y, z, w)`` (normalised first)."""
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not n > 0 or not math.isfinite(n):
        raise ValueError(f'not a rotation quaternion: {(x, y, z, w)}')
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def se3(rotation: np.ndarray, translation: Sequence[float]) -> np.ndarray:
    """Return the 4x4 homogeneous transform with the given 3x3 rotation and translation."""
    t = np.eye(4)
    t[:3, :3] = rotation
    t[:3, 3] = translation
    return t


def se3_inverse(t: np.ndarray) -> np.ndarray:
    """Return the inverse of a 4x4 rigid transform (no general matrix inversion)."""
    rot = t[:3, :3]
    return se3(rot.T, -rot.T @ t[:3, 3])


def transform_points(t: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 rigid transform to points of shape ``(..., 3)``; returns ``(..., 3)``."""
    return points @ t[:3, :3].T + t[:3, 3]


# The optical frame seen from a camera body frame that looks along x (x fwd, y left, z up):
# optical z = body x, optical x = -body y, optical y = -body z.
_BODY_FROM_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def camera_mount(xyz: Sequence[float], yaw: float, pitch: float = 0.0,
                 roll: float = 0.0) -> np.ndarray:
    """Return ``T_base_cam`` for an optical camera frame mounted on ``base_link``.

    Args:
        xyz: camera centre in ``base_link`` (m).
        yaw: heading of the optical axis, CCW from the vehicle's x axis (rad); +pi/2 looks left.
        pitch: tilt of the optical axis about the camera's left axis (rad); positive looks down.
        roll: rotation about the optical axis (rad).
    """
    # ROS pitch is positive nose-down about y, which is what "positive looks down" means here.
    body = rotation_from_rpy(roll, pitch, yaw)
    return se3(body @ _BODY_FROM_OPTICAL, xyz)


@dataclass(frozen=True)
class SE2:
    """A planar rigid transform / pose: translation ``(x, y)`` in metres, ``yaw`` in rad (ROS).

    As a pose ``T_a_b`` it maps points from frame b into frame a: ``p_a = T_a_b * p_b``.
    """

    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0

    @staticmethod
    def from_matrix(m: np.ndarray) -> SE2:
        """Build from a 3x3 homogeneous matrix."""
        return SE2(float(m[0, 2]), float(m[1, 2]), math.atan2(m[1, 0], m[0, 0]))

    def matrix(self) -> np.ndarray:
        """Return the 3x3 homogeneous matrix."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([[c, -s, self.x], [s, c, self.y], [0.0, 0.0, 1.0]])

    def __matmul__(self, other: SE2) -> SE2:
        """Compose: ``(self @ other)`` applies ``other`` first, then ``self``."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return SE2(self.x + c * other.x - s * other.y, self.y + s * other.x + c * other.y,
                   wrap_angle(self.yaw + other.yaw))

    def inverse(self) -> SE2:
        """Return the inverse transform."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return SE2(-(c * self.x + s * self.y), s * self.x - c * self.y, wrap_angle(-self.yaw))

    def between(self, other: SE2) -> SE2:
        """Return ``self^-1 @ other``: ``other`` expressed in the frame of ``self``."""
        return self.inverse() @ other

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Transform points of shape ``(..., 2)`` from the child frame into the parent frame."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        pts = np.asarray(points, dtype=float)
        return np.stack([self.x + c * pts[..., 0] - s * pts[..., 1],
                         self.y + s * pts[..., 0] + c * pts[..., 1]], axis=-1)

    def distance_to(self, other: SE2) -> float:
        """Return the Euclidean distance between the two translations (m)."""
        return math.hypot(self.x - other.x, self.y - other.y)

    def as_tuple(self) -> tuple[float, float, float]:
        """Return ``(x, y, yaw)``."""
        return (self.x, self.y, self.yaw)


def interpolate_se2(a: SE2, b: SE2, fraction: float) -> SE2:
    """Linear interpolation of position and shortest-arc interpolation of yaw."""
    dyaw = wrap_angle(b.yaw - a.yaw)
    return SE2(a.x + fraction * (b.x - a.x), a.y + fraction * (b.y - a.y),
               wrap_angle(a.yaw + fraction * dyaw))


@dataclass(frozen=True)
class PinholeCamera:
    """An undistorted pinhole camera rigidly mounted on ``base_link``.

    Attributes:
        name: short name, e.g. ``front``.
        width, height: image size in pixels.
        K: 3x3 intrinsic matrix (pixels; principal point in pixel-centre coordinates).
        T_base_cam: 4x4 transform from the optical camera frame to ``base_link``.
        topic, frame_id: where the images come from in ROS.
    """

    name: str
    width: int
    height: int
    K: np.ndarray
    T_base_cam: np.ndarray
    topic: str = ''
    frame_id: str = ''

    def project(self, points_base: np.ndarray, min_depth: float = 0.1
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Project ``base_link`` points into the image.

        Args:
            points_base: ``(..., 3)`` points in ``base_link`` (m); float32 points are projected
                in float32 (the per-frame terrain lookup), anything else in float64.
            min_depth: points closer than this along the optical axis are invalid (m).

        Returns:
            ``uv`` ``(..., 2)`` pixel coordinates, ``depth`` ``(...)`` along the optical axis (m),
            ``valid`` ``(...)`` bool: in front of the camera and inside the image.
        """
        points = np.asarray(points_base)
        dtype = np.float32 if points.dtype == np.float32 else np.float64  # float32 stays
        t_cam_base = se3_inverse(self.T_base_cam).astype(dtype)
        p_cam = transform_points(t_cam_base, points.astype(dtype, copy=False))
        depth = p_cam[..., 2]
        safe = np.where(depth > min_depth, depth, dtype(1.0))
        fx, skew, cx = float(self.K[0, 0]), float(self.K[0, 1]), float(self.K[0, 2])
        fy, cy = float(self.K[1, 1]), float(self.K[1, 2])
        u = (fx * p_cam[..., 0] + skew * p_cam[..., 1]) / safe + cx
        v = fy * p_cam[..., 1] / safe + cy
        uv = np.stack([u, v], axis=-1)
        valid = ((depth > min_depth) & (u >= -0.5) & (u <= self.width - 0.5)
                 & (v >= -0.5) & (v <= self.height - 0.5))
        return uv, depth, valid

    def pixel_rays(self, uv: np.ndarray) -> np.ndarray:
        """Return unit ray directions in ``base_link`` for pixel coordinates ``(..., 2)``."""
        uv = np.asarray(uv, dtype=float)
        k_inv = np.linalg.inv(self.K)
        homog = np.concatenate([uv, np.ones(uv.shape[:-1] + (1,))], axis=-1)
        rays_cam = homog @ k_inv.T
        rays = rays_cam @ self.T_base_cam[:3, :3].T
        return rays / np.linalg.norm(rays, axis=-1, keepdims=True)

    @property
    def centre_base(self) -> np.ndarray:
        """Camera centre in ``base_link`` (m), shape ``(3,)``."""
        return self.T_base_cam[:3, 3].copy()

    def scaled(self, width: int, height: int) -> PinholeCamera:
        """Return the same camera with the image resized to ``width`` x ``height``.

        Uses the pixel-centre-correct scaling ``c' = (c + 0.5) * s - 0.5``.
        """
        sx, sy = width / self.width, height / self.height
        k = self.K.astype(float).copy()
        k[0, 0] *= sx
        k[0, 1] *= sx
        k[1, 1] *= sy
        k[0, 2] = (k[0, 2] + 0.5) * sx - 0.5
        k[1, 2] = (k[1, 2] + 0.5) * sy - 0.5
        return PinholeCamera(self.name, width, height, k, self.T_base_cam, self.topic,
                             self.frame_id)


@dataclass(frozen=True)
class BevGeometry:
    """The one description of the bird's-eye-view space, shared by training, export, node and eval.

    The BEV feature grid has ``cells_l`` rows along x (forward), ``cells_w`` columns along y and
    ``cells_h`` height slices; the rendered BEV image is ``render_size`` square pixels at
    ``map_resolution`` m/px. Both are heading-up and centred on the vehicle (``base_link``)
    shifted forward by ``forward_offset_m``.

    Paper defaults: 28 x 28 x 5 cells of 0.916 x 0.916 x 0.4 m (25.6 m, 2 m high) and a
    224 px render at 0.229 m/px (51.3 m). The paper states both extents; the grid and the render
    need not cover the same square (``render_extent_m`` vs ``grid_extent_m``).
    """

    cells_l: int = 28
    cells_w: int = 28
    cells_h: int = 5
    cell_size_m: float = 0.916
    cell_height_m: float = 0.4
    z_min_m: float = -0.8
    render_size: int = 224
    map_resolution: float = 0.229
    forward_offset_m: float = 0.0

    def __post_init__(self) -> None:
        for name in ('cells_l', 'cells_w', 'cells_h', 'render_size'):
            if int(getattr(self, name)) <= 0:
                raise ValueError(f'BevGeometry.{name} must be positive, got {getattr(self, name)}')
        for name in ('cell_size_m', 'cell_height_m', 'map_resolution'):
            value = float(getattr(self, name))
            if not (value > 0.0 and math.isfinite(value)):
                raise ValueError(f'BevGeometry.{name} must be positive, got {value}')

    # --- extents -------------------------------------------------------------------------------
    @property
    def grid_extent_m(self) -> tuple[float, float]:
        """(forward length, lateral width) of the feature grid in metres."""
        return (self.cells_l * self.cell_size_m, self.cells_w * self.cell_size_m)

    @property
    def height_range_m(self) -> tuple[float, float]:
        """(z_min, z_max) of the grid's height slices in ``base_link`` (m)."""
        return (self.z_min_m, self.z_min_m + self.cells_h * self.cell_height_m)

    @property
    def render_extent_m(self) -> float:
        """Side of the rendered (square) BEV image in metres."""
        return self.render_size * self.map_resolution

    # --- the feature grid ----------------------------------------------------------------------
    def cell_centres(self) -> np.ndarray:
        """Return the 3D cell centres in ``base_link``, shape ``(cells_l, cells_w, cells_h, 3)``.

        Index ``[r, c, k]``: row r (0 = farthest ahead), column c (0 = leftmost), slice k (0 =
        lowest). Same orientation as the BEV image.
        """
        r = np.arange(self.cells_l)
        c = np.arange(self.cells_w)
        k = np.arange(self.cells_h)
        x = self.forward_offset_m + ((self.cells_l - 1) / 2.0 - r) * self.cell_size_m
        y = ((self.cells_w - 1) / 2.0 - c) * self.cell_size_m
        z = self.z_min_m + (k + 0.5) * self.cell_height_m
        xx, yy, zz = np.meshgrid(x, y, z, indexing='ij')
        return np.stack([xx, yy, zz], axis=-1)

    # --- the rendered image --------------------------------------------------------------------
    def bev_pixel_to_vehicle(self, uv: np.ndarray, size: int | None = None,
                             resolution: float | None = None) -> np.ndarray:
        """Map BEV image pixels ``(..., 2)`` = (u col, v row) to ``base_link`` (x, y) in metres.

        ``size`` and ``resolution`` default to the render's; pass others for a different raster
        with the same heading-up, vehicle-centred convention (e.g. a search region).
        """
        n = self.render_size if size is None else size
        res = self.map_resolution if resolution is None else resolution
        uv = np.asarray(uv, dtype=float)
        centre = (n - 1) / 2.0
        x = self.forward_offset_m + (centre - uv[..., 1]) * res
        y = (centre - uv[..., 0]) * res
        return np.stack([x, y], axis=-1)

    def vehicle_to_bev_pixel(self, xy: np.ndarray, size: int | None = None,
                             resolution: float | None = None) -> np.ndarray:
        """Inverse of :meth:`bev_pixel_to_vehicle`: ``base_link`` (x, y) -> (u, v) pixels."""
        n = self.render_size if size is None else size
        res = self.map_resolution if resolution is None else resolution
        xy = np.asarray(xy, dtype=float)
        centre = (n - 1) / 2.0
        u = centre - xy[..., 1] / res
        v = centre - (xy[..., 0] - self.forward_offset_m) / res
        return np.stack([u, v], axis=-1)

    def bev_pixel_to_map(self, uv: np.ndarray, pose: SE2, size: int | None = None,
                         resolution: float | None = None) -> np.ndarray:
        """Map BEV pixels ``(..., 2)`` to ``map`` (x, y) for the vehicle pose ``T_map_base``."""
        return pose.apply(self.bev_pixel_to_vehicle(uv, size, resolution))

    def map_to_bev_pixel(self, xy_map: np.ndarray, pose: SE2, size: int | None = None,
                         resolution: float | None = None) -> np.ndarray:
        """Map ``map`` (x, y) points ``(..., 2)`` to BEV pixels for the pose ``T_map_base``."""
        return self.vehicle_to_bev_pixel(pose.inverse().apply(xy_map), size, resolution)

    # --- (de)serialisation for configs and model metadata --------------------------------------
    def to_dict(self) -> dict[str, float | int]:
        """Return a plain dict (YAML/JSON friendly)."""
        return {name: getattr(self, name) for name in self.__dataclass_fields__}

    @staticmethod
    def from_dict(values: dict[str, Any]) -> BevGeometry:
        """Build from a dict; unknown keys raise ``ValueError`` naming them."""
        known = set(BevGeometry.__dataclass_fields__)
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f'unknown BEV geometry keys {unknown}; expected some of '
                             f'{sorted(known)}')
        kwargs: dict[str, object] = {}
        for name, fld in BevGeometry.__dataclass_fields__.items():
            if name in values:
                kwargs[name] = int(values[name]) if fld.type == 'int' else float(values[name])
        return BevGeometry(**kwargs)  # type: ignore[arg-type]

    def differences(self, other: BevGeometry) -> list[str]:
        """Return human-readable differences, e.g. ``['cells_l: 28 != 32']``."""
        return [f'{name}: {getattr(self, name)} != {getattr(other, name)}'
                for name in self.__dataclass_fields__
                if not math.isclose(float(getattr(self, name)), float(getattr(other, name)),
                                    rel_tol=1e-9, abs_tol=1e-12)]


__all__ = [
    'BevGeometry', 'PinholeCamera', 'SE2', 'camera_mount', 'interpolate_se2',
    'quaternion_from_rotation', 'quaternion_from_yaw', 'rotation_from_rpy', 'se3', 'se3_inverse',
    'transform_points', 'wrap_angle', 'yaw_from_quaternion',
]
