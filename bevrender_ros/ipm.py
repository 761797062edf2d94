"""Inverse perspective mapping: the classical, learning-free bird's-eye view.

:class:`IpmRenderer` projects each heading-up BEV pixel (a point on the ground plane ``z = 0`` of
``base_link``, or on the terrain of a DEM: :mod:`bevrender_ros.terrain`) into the cameras and
samples them; :class:`AccumulatingIpm` fuses the last frames'
ground projections with the VIO motion, in the spirit of Litman et al.'s occupancy mapping (the
paper's classical baseline). Both produce the same heading-up grid as the network's render:
``geometry.render_size`` pixels at ``geometry.map_resolution`` m/px.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
import math

import cv2
import numpy as np

from bevrender_ros.geometry import BevGeometry, PinholeCamera, SE2


@dataclass(frozen=True)
class GroundLookup:
    """Where each heading-up BEV pixel's ground point (``z = 0`` of ``base_link``) is seen.

    Attributes:
        uv: ``(V, N, N, 2)`` float32 pixel coordinates (u, v) of the ground point in each camera.
        owner: ``(N, N)`` int index of the camera that sees the point nearest (smallest depth),
            which keeps the sharpest sample where the fields of view overlap; -1 where none does.
        valid: ``(N, N)`` bool, ``owner >= 0``.
    """

    uv: np.ndarray
    owner: np.ndarray
    valid: np.ndarray


def ground_lookup(geometry: BevGeometry, cameras: list[PinholeCamera],
                  max_range_m: float = 30.0, ground: np.ndarray | None = None) -> GroundLookup:
    """The inverse perspective mapping of a rig: the one IPM geometry of the package.

    Args:
        geometry: the BEV render grid (``render_size`` px at ``map_resolution`` m/px, forward
            offset).
        cameras: the rig, each at the image size the lookup is for (native, or scaled to a
            network input with :meth:`PinholeCamera.scaled`).
        max_range_m: ground points farther than this from a camera are not used (far ground is
            smeared over few pixels and dominated by occluders).
        ground: ``(N, N, 3)`` ``base_link`` points of the BEV pixels' ground
            (:meth:`bevrender_ros.terrain.TerrainGround.points`); None = the plane ``z = 0``.
    """
    n = geometry.render_size
    if ground is None:
        grid = np.stack(np.meshgrid(np.arange(n), np.arange(n), indexing='xy'), axis=-1)
        xy = geometry.bev_pixel_to_vehicle(grid)
        ground = np.concatenate([xy, np.zeros((n, n, 1))], axis=-1)
    elif ground.shape != (n, n, 3):
        raise ValueError(f'ground points must be ({n}, {n}, 3), got {ground.shape}')
    else:
        ground = ground.astype(np.float32)  # per frame: float32 is twice as fast, as exact
    depths = np.full((len(cameras), n, n), np.inf, ground.dtype)
    uvs = []
    for i, cam in enumerate(cameras):
        uv, depth, valid = cam.project(ground)
        offset = ground - cam.centre_base.astype(ground.dtype)
        valid &= np.einsum('...k,...k->...', offset, offset) <= max_range_m ** 2
        depths[i][valid] = depth[valid]
        uvs.append(uv.astype(np.float32, copy=False))
    owner = np.argmin(depths, axis=0)
    valid = np.isfinite(depths.min(axis=0))
    owner[~valid] = -1
    return GroundLookup(np.stack(uvs), owner, valid)


class IpmRenderer:
    """Render a heading-up ground-plane BEV from synchronised camera images.

    Each BEV pixel takes its colour from the camera that sees its ground point nearest
    (:func:`ground_lookup`): on the plane of ``base_link`` (a lookup fixed for the rig), or on
    the terrain points :meth:`render` is given (a lookup per frame).

    Args:
        geometry: the BEV geometry (render size, resolution, forward offset).
        cameras: the rig; images passed to :meth:`render` come in this order.
        max_range_m: ground points farther than this from a camera are not used.
    """

    def __init__(self, geometry: BevGeometry, cameras: list[PinholeCamera],
                 max_range_m: float = 30.0) -> None:
        if not cameras:
            raise ValueError('IpmRenderer needs at least one camera')
        self.geometry = geometry
        self.cameras = list(cameras)
        lookup = ground_lookup(geometry, self.cameras, max_range_m)
        self._maps = [(np.ascontiguousarray(uv[..., 0]), np.ascontiguousarray(uv[..., 1]))
                      for uv in lookup.uv]
        self._owner = lookup.owner
        self.valid = lookup.valid
        self.max_range_m = max_range_m

    name = 'ipm'
    #: Projects onto the terrain points it is given (see :class:`BevRenderer`).
    uses_ground = True

    def reset(self) -> None:
        """Nothing to forget: a single-frame renderer."""

    def render(self, images: list[np.ndarray], odom_pose: SE2 | None = None,
               stamp_ns: int | None = None, ground: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
        """Project the images onto the ground.

        Args:
            images: one ``(H, W, 3)`` uint8 RGB image per camera, in rig order, each of the
                camera's calibrated size.
            odom_pose, stamp_ns: unused (no history); part of the renderer interface.
            ground: ``(N, N, 3)`` ``base_link`` points of the BEV pixels' ground on the terrain;
                None = the plane ``z = 0`` of ``base_link``.

        Returns:
            ``bev`` ``(N, N, 3)`` uint8 heading-up, and ``valid`` ``(N, N)`` bool (a ground point
            some camera sees within range; fixed for a rig on the plane).
        """
        if len(images) != len(self.cameras):
            raise ValueError(f'expected {len(self.cameras)} images, got {len(images)}')
        if ground is None:
            maps, owner, valid = self._maps, self._owner, self.valid
        else:
            lookup = ground_lookup(self.geometry, self.cameras, self.max_range_m, ground)
            maps = [(np.ascontiguousarray(uv[..., 0]), np.ascontiguousarray(uv[..., 1]))
                    for uv in lookup.uv]
            owner, valid = lookup.owner, lookup.valid
        n = self.geometry.render_size
        bev = np.zeros((n, n, 3), np.uint8)
        for i, (cam, image, (map_u, map_v)) in enumerate(zip(self.cameras, images, maps)):
            if image.shape[:2] != (cam.height, cam.width):
                raise ValueError(f'camera {cam.name}: image is {image.shape[1]}x{image.shape[0]}'
                                 f', calibration says {cam.width}x{cam.height}')
            sampled = cv2.remap(image, map_u, map_v, cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_REPLICATE)
            mine = owner == i
            bev[mine] = sampled[mine]
        return bev, valid.copy()


def warp_bev(image: np.ndarray, valid: np.ndarray, motion: SE2, resolution: float,
             forward_offset_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Move a heading-up BEV raster from a previous vehicle frame into the current one.

    Args:
        image: ``(N, N, C)`` raster in the previous frame's heading-up convention.
        valid: ``(N, N)`` bool validity of ``image``.
        motion: ``T_prev_cur``, the current pose expressed in the previous ``base_link``.
        resolution: metres per pixel of the raster.
        forward_offset_m: the raster centre's forward offset from the vehicle (BevGeometry).

    Returns:
        The warped raster and its validity (False where the content came from outside).
    """
    n = image.shape[0]
    c = (n - 1) / 2.0
    cos, sin = math.cos(motion.yaw), math.sin(motion.yaw)
    # Current pixel (u, v) -> current vehicle (x, y) -> previous vehicle -> previous pixel.
    # x = f0 + (c - v) r, y = (c - u) r ; p_prev = R p + t ; u' = c - y'/r, v' = c - (x'-f0)/r
    r, f0 = resolution, forward_offset_m
    # Affine in (u, v): x = (f0 + c r) - r v, y = c r - r u
    ax = np.array([0.0, -r, f0 + c * r])
    ay = np.array([-r, 0.0, c * r])
    xp = cos * ax - sin * ay + np.array([0.0, 0.0, motion.x])
    yp = sin * ax + cos * ay + np.array([0.0, 0.0, motion.y])
    up = -yp / r + np.array([0.0, 0.0, c])
    vp = -(xp - np.array([0.0, 0.0, f0])) / r + np.array([0.0, 0.0, c])
    a = np.stack([up, vp])
    warped = cv2.warpAffine(image, a, (n, n), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                            borderMode=cv2.BORDER_CONSTANT)
    mask = cv2.warpAffine(valid.astype(np.uint8), a, (n, n),
                          flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_CONSTANT)
    return warped, mask.astype(bool)


class AccumulatingIpm:
    """Fuse the ground projections of the last ``frames`` camera frames using the VIO motion.

    Older frames fill what the current cameras do not see (behind and beside the vehicle); where
    several frames overlap, the newest one wins, because VIO drift makes old content less
    trustworthy. ``frames`` has no default here: :func:`bevrender_ros.renderers.make_renderer`
    passes the one default (``WINDOW_FRAMES``, the node's ``window_frames``).
    """

    name = 'ipm-accum'
    uses_ground = True

    def __init__(self, renderer: IpmRenderer, frames: int) -> None:
        if frames < 1:
            raise ValueError(f'frames must be >= 1, got {frames}')
        self.renderer = renderer
        self.frames = frames
        self._history: deque[tuple[SE2, np.ndarray, np.ndarray]] = deque(maxlen=frames - 1)

    @property
    def geometry(self) -> BevGeometry:
        """The output raster's geometry (that of the single-frame renderer)."""
        return self.renderer.geometry

    def reset(self) -> None:
        """Forget the history (e.g. after a time jump)."""
        self._history.clear()

    def render(self, images: list[np.ndarray], odom_pose: SE2 | None = None,
               stamp_ns: int | None = None, ground: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
        """Render the fused BEV for the current frame at ``odom_pose`` (``T_odom_base``).

        The history is the last ``frames`` frames; ``stamp_ns`` is not needed for that.
        ``ground``: the current frame's terrain points (:meth:`IpmRenderer.render`).
        """
        if odom_pose is None:
            raise ValueError('AccumulatingIpm needs the odom pose of every frame')
        bev, valid = self.renderer.render(images, ground=ground)
        fused, fused_valid = bev.copy(), valid.copy()
        geometry = self.renderer.geometry
        for past_pose, past_bev, past_valid in reversed(self._history):
            warped, warped_valid = warp_bev(past_bev, past_valid, past_pose.between(odom_pose),
                                            geometry.map_resolution, geometry.forward_offset_m)
            fill = warped_valid & ~fused_valid
            fused[fill] = warped[fill]
            fused_valid |= fill
        self._history.append((odom_pose, bev, valid))
        return fused, fused_valid
