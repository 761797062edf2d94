"""Temporal fusion of NCC surfaces: the last frames' evidence about where the vehicle is.

One BEV covers about 51 m; inside a 200 m search, terrain elsewhere can score as high as the
true place in a single frame, but rarely in the same relative place frame after frame. Every
cell of a frame's NCC surface is a hypothesis "the vehicle is at ``p`` in ``map``" (at the
prior's heading). VIO measures the motion between frames far better than the map matcher
measures position (drift about 1 % of distance), so a hypothesis of frame ``k-1`` is carried to
frame ``k`` by the VIO motion, and the fused surface is the exponentially weighted mean of the
transported surfaces of the recent frames: a grid (point-mass) filter in NCC units.

The weighted mean keeps the NCC scale (-1..1), so the matcher's gates, temperature and score
threshold keep their meaning. ``frames`` is the effective window, ``1 / (1 - decay)``. A cell
that only the latest frames saw holds less evidence (the heading-up search window turns with the
vehicle and follows the filter's corrections, so cells enter it at its edges): its mean is
shrunk towards 0, the NCC of unrelated images, by pseudo-frames of score 0
(:data:`SHRINK_FRAMES`). Without that, a new cell at the edge with one lucky score beats the
truth's mean over twenty frames: on the validation world (offroad seed 107, network renders) the
NCC peak was within 10 m of the truth on 86.0 % of the frames without shrinking, 96.7 % with it
(fusion over 20 frames).

Frames: surfaces are indexed ``(row, col)``; ``cell_to_map`` is the ``(2, 3)`` affine map from
``(col, row, 1)`` to the hypothesis' position ``(x, y)`` in ``map`` (m). Odometry poses are
``T_odom_base``.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from bevrender_ros.geometry import SE2


#: Pseudo-frames of score 0, as a share of ``frames``, in every cell's mean (see the module
#: docstring); 0.5 and 1 gave the same match rate on the validation world, 0 and 0.1 less.
SHRINK_FRAMES = 0.5


class SurfaceFusion:
    """Exponentially weighted mean of NCC surfaces, transported by VIO motion.

    Args:
        frames: effective number of frames averaged (>= 1); 1 returns each surface unchanged.
    """

    def __init__(self, frames: float) -> None:
        if not frames >= 1.0:
            raise ValueError(f'SurfaceFusion.frames: expected a number >= 1, got {frames!r}')
        self.frames = float(frames)
        self.decay = 1.0 - 1.0 / self.frames
        #: Factor from odometry to map distances applied to the transport (the correction
        #: filter's VIO scale estimate; 1 = the odometry's distances as they are). A VIO whose
        #: distances are ``1 + s`` too long otherwise carries old evidence too far, and the
        #: fused peak sits ahead of the truth by ``s`` times the evidence's mean age (m).
        self.scale = 1.0
        self.reset()

    def reset(self) -> None:
        """Forget all evidence (new initial pose, time jump)."""
        self._num: np.ndarray | None = None   # weighted sum of NCC, (H, W) float32
        self._den: np.ndarray | None = None   # sum of weights, (H, W) float32
        self._cell_to_map: np.ndarray | None = None
        self._odom: SE2 | None = None

    @property
    def empty(self) -> bool:
        """Whether no surface has been fused since the last reset."""
        return self._num is None

    def fuse(self, surface: np.ndarray, cell_to_map: np.ndarray, heading: float,
             odom_pose: SE2) -> np.ndarray:
        """Add one frame's surface and return the fused surface on its grid.

        Args:
            surface: ``(H, W)`` NCC of this frame; ``-inf`` (or NaN) where no placement exists.
            cell_to_map: ``(2, 3)`` affine, surface ``(col, row, 1)`` -> ``map`` ``(x, y)`` (m).
            heading: yaw of every hypothesis on this surface in ``map`` (rad): the prior's.
            odom_pose: ``T_odom_base`` at this frame.

        Returns:
            ``(H, W)`` float32: the weighted mean of this and the earlier surfaces at each cell,
            ``-inf`` where this frame has no placement. Cells with less evidence than the
            best-covered ones are shrunk towards 0 (module docstring); the best-covered keep
            their mean.
        """
        surface = np.asarray(surface, np.float32)
        cell_to_map = np.asarray(cell_to_map, np.float64)
        if cell_to_map.shape != (2, 3):
            raise ValueError(f'cell_to_map: expected a (2, 3) affine, got {cell_to_map.shape}')
        valid = np.isfinite(surface)
        all_valid = bool(valid.all())
        # cv2 arithmetic below: several times faster than numpy's temporaries at ~650 x 650.
        num = surface.copy() if all_valid else np.where(valid, surface, np.float32(0.0))
        den = np.ones_like(num) if all_valid else valid.astype(np.float32)
        if self._num is not None and self._den is not None and self.decay > 0.0:
            grid = self._previous_cells(cell_to_map, heading, odom_pose)
            h, w = surface.shape
            warp: dict[str, Any] = {
                'dsize': (w, h), 'flags': cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                'borderMode': cv2.BORDER_CONSTANT, 'borderValue': 0.0}
            cv2.scaleAdd(cv2.warpAffine(self._num, grid, **warp), self.decay, num, dst=num)
            cv2.scaleAdd(cv2.warpAffine(self._den, grid, **warp), self.decay, den, dst=den)
            if not all_valid:  # evidence where this frame has no placement is dropped
                num[~valid] = 0.0
                den[~valid] = 0.0
        self._num, self._den = num, den
        self._cell_to_map, self._odom = cell_to_map, odom_pose
        # Shrink towards 0 (the NCC of unrelated images) as if SHRINK_FRAMES * frames frames of
        # score 0 were added, rescaled so that the best-covered cells keep their mean.
        pseudo = SHRINK_FRAMES * self.frames
        most = float(den.max())
        if most <= 0:
            return np.full(surface.shape, -np.inf, np.float32)
        fused = cv2.divide(num, cv2.add(den, pseudo), scale=(most + pseudo) / most)
        if not all_valid:
            fused[~valid] = -np.inf
        return fused

    def _previous_cells(self, cell_to_map: np.ndarray, heading: float, odom_pose: SE2
                        ) -> np.ndarray:
        """``(2, 3)`` affine from this surface's cells to the previous surface's cells.

        A hypothesis at ``p`` now (heading ``heading``) was at ``p + R(heading) t`` at the
        previous frame, with ``t`` the translation of the inverse VIO motion in the vehicle
        frame: every cell moves by the same vector, so the map is affine.
        """
        assert self._odom is not None and self._cell_to_map is not None
        back = (self._odom.inverse() @ odom_pose).inverse()
        c, s = np.cos(heading), np.sin(heading)
        shift = self.scale * np.array([c * back.x - s * back.y, s * back.x + c * back.y])
        now = np.vstack([cell_to_map, [0.0, 0.0, 1.0]])
        before = np.vstack([self._cell_to_map, [0.0, 0.0, 1.0]])
        move = np.eye(3)
        move[:2, 2] = shift
        return (np.linalg.inv(before) @ move @ now)[:2]
