"""The static camera projection of the BEV pillars' 3D reference points.

For a rig the projection never changes, so it is computed once (numpy, float64) when the network
is built and kept as buffers; this is what makes the per-frame CPU cost small.

Reference points are the cell centres of :meth:`BevGeometry.cell_centres` in ``base_link``
(``(l, w, h, 3)``, row 0 farthest ahead, column 0 leftmost, slice 0 lowest), flattened to
``(N = l * w, h)`` in row-major cell order, the same order as a flattened BEV map
``(B, C, l, w) -> (B, C, N)``. Each camera is first scaled to the network input size
(:meth:`PinholeCamera.scaled`, pixel-centre correct). A point is valid for a camera when it lies
more than ``min_depth_m`` in front of it and inside the image (:meth:`PinholeCamera.project`).

Coordinates handed to ``grid_sample`` are normalised for ``align_corners=False`` on the
camera-feature map: input pixel ``u`` -> feature ``f = u / 8`` (see
:mod:`bevrender_ros.model.backbone`) -> ``x = (2 f + 1) / W_feat - 1``; likewise ``v`` -> ``y``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from bevrender_ros.geometry import BevGeometry, PinholeCamera
from bevrender_ros.model.backbone import feature_size, pixel_to_feature


@dataclass(frozen=True)
class ReferenceProjection:
    """Projection of every reference point into every view.

    Attributes:
        uv: ``(V, N, h, 2)`` pixel coordinates (u, v) in the resized network input.
        grid: ``(V, N, h, 2)`` the same points normalised for ``grid_sample`` on the feature map.
        valid: ``(V, N, h)`` bool: in front of the camera (depth > min depth) and in the image.
        depth: ``(V, N, h)`` depth along each optical axis (m).
        feature_hw: (height, width) of the camera-feature map.
    """

    uv: np.ndarray
    grid: np.ndarray
    valid: np.ndarray
    depth: np.ndarray
    feature_hw: tuple[int, int]


def project_reference_points(geometry: BevGeometry, cameras: Sequence[PinholeCamera],
                             input_width: int, input_height: int, min_depth_m: float = 0.1
                             ) -> ReferenceProjection:
    """Project the BEV grid's cell centres into each camera resized to the network input.

    Args:
        geometry: the BEV grid (cells, cell size, height slices, forward offset).
        cameras: the rig at native resolution (``T_base_cam`` optical frames).
        input_width, input_height: per-view network input size (pixels).
        min_depth_m: minimum depth along the optical axis for a valid point (m).
    """
    if not cameras:
        raise ValueError('at least one camera is needed')
    hf, wf = feature_size(input_height), feature_size(input_width)
    points = geometry.cell_centres().reshape(geometry.cells_l * geometry.cells_w,
                                             geometry.cells_h, 3)
    uvs, grids, valids, depths = [], [], [], []
    for cam in cameras:
        uv, depth, valid = cam.scaled(input_width, input_height).project(points, min_depth_m)
        feat = pixel_to_feature(uv)
        grid = np.stack([(2.0 * feat[..., 0] + 1.0) / wf - 1.0,
                         (2.0 * feat[..., 1] + 1.0) / hf - 1.0], axis=-1)
        # Invalid points get a harmless in-range coordinate; they are masked out anyway and a
        # huge value (from a point near the camera plane) would only cost float precision.
        grid = np.where(valid[..., None], grid, 0.0)
        uvs.append(uv)
        grids.append(grid)
        valids.append(valid)
        depths.append(depth)
    return ReferenceProjection(np.stack(uvs), np.stack(grids), np.stack(valids), np.stack(depths),
                               (hf, wf))
