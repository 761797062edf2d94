"""A world on a user orthophoto (``bevrender simulate --map-image``): its ground and its trees.

The orthophoto's pixels are the ground's albedo (its own pixel grid, row 0 north; RGB 0..1), the
relief is gentle, and the trees and bushes :mod:`bevrender_ros.canopy` finds in the image
stand there in 3D (:func:`objects_from_vegetation`), with the ground under their crowns filled
from the open ground around them. The ``map`` frame (x east, y north, z up, metres) is anchored
at the raster's south-west corner, as for a generated world.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from bevrender_ros.canopy import CanopyMasks, Vegetation
from bevrender_ros.maps import GeoMap
from bevrender_ros.shadow_lifting import relight_shadows, SIM_RELIGHTING
from bevrender_ros.sim.objects import BUSH, CROWN, far_from_path, Objects, TRUNK
from bevrender_ros.sim.presets import WorldParams
from bevrender_ros.sim.world import Ground, make_terrain


def ground_from_image(geo_map: GeoMap, params: WorldParams, rng: np.random.Generator,
                      vegetation: CanopyMasks | None = None) -> Ground:
    """Ground layers from a user orthophoto: its pixels are the albedo, relief is gentle.

    The map frame is re-anchored at the raster's south-west corner (the simulator's convention).

    Args:
        vegetation: the orthophoto's canopy and shadow masks when its trees and bushes are
            drawn in 3D (:func:`objects_from_vegetation`): the ground under the crowns is then
            filled from the open ground around them (the crowns stand there in 3D) and the
            shadows of the map's capture are lifted to the surrounding ground level (the
            ground-time sun casts its own).
    """
    image = np.asarray(geo_map.image)  # the whole orthophoto (a windowed map is read here)
    albedo = image.astype(np.float32) / 255.0
    if vegetation is not None and vegetation.canopy.any():
        albedo = _ground_under_vegetation(image, vegetation, geo_map.resolution)
    r, g, b = albedo[..., 0], albedo[..., 1], albedo[..., 2]
    # Greenness as a proxy for live vegetation (where a season shift acts).
    vegetation_share = np.clip((g - np.maximum(r, b)) * 8.0 + 0.3, 0.0, 1.0).astype(np.float32)
    n_h, n_w = image.shape[:2]
    geo = GeoMap.create(image, geo_map.resolution, geo_map.corner_utm, geo_map.crs,
                        source=geo_map.source)
    x0, _, x1, y1 = geo.bounds_map
    hres = params.height_resolution
    gentle = WorldParams(relief_m=min(params.relief_m, 2.0), water_fraction=0.0,
                         height_resolution=hres)
    hh = int(math.ceil(n_h * geo.resolution / hres))
    hw = int(math.ceil(n_w * geo.resolution / hres))
    terrain = make_terrain(gentle, rng, x0, y1, (hh, hw))
    zeros = np.zeros((n_h, n_w), np.float32)
    return Ground(geo, albedo, vegetation_share, np.ones_like(zeros), zeros, zeros, terrain)


def _ground_under_vegetation(image: np.ndarray, masks: CanopyMasks, resolution: float
                             ) -> np.ndarray:
    """The orthophoto's ground without its crowns and with its shadows lifted, ``(H, W, 3)``
    float32 RGB 0..1: crowns inpainted from the ground around them (a little darker: the
    forest floor under a crown), shadow pixels brightened to the local level of lit ground."""
    canopy = cv2.dilate(masks.canopy.astype(np.uint8),
                        cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3)))
    shadow = masks.shadow & ~canopy.astype(bool)
    img = relight_shadows(image.astype(np.float32) / 255.0, canopy.astype(bool), shadow,
                          resolution, SIM_RELIGHTING)
    # Inpainting at a quarter of the resolution is plenty for a smooth fill, and fast.
    small = cv2.resize(img, None, fx=0.25, fy=0.25, interpolation=cv2.INTER_AREA)
    small_mask = (cv2.resize(canopy.astype(np.float32), (small.shape[1], small.shape[0]),
                             interpolation=cv2.INTER_AREA) > 0).astype(np.uint8)
    filled = cv2.inpaint((small * 255).astype(np.uint8), small_mask, 3, cv2.INPAINT_TELEA)
    filled = cv2.resize(filled, (img.shape[1], img.shape[0]),
                        interpolation=cv2.INTER_LINEAR).astype(np.float32) / 255.0
    under = canopy.astype(bool)
    img[under] = 0.8 * filled[under]
    return img


def objects_from_vegetation(veg: Vegetation, ground: Ground, rng: np.random.Generator,
                            path_xy: np.ndarray | None = None, clearance_m: float = 2.5
                            ) -> tuple[Objects, int]:
    """3D trees (trunk + crown) and bushes at the detected crowns, in the image's colours.

    Crowns keep ``clearance_m`` plus their radius from the driven path (the vehicle drives
    through a gap there); returns the objects and how many detections were dropped for it.
    """
    if len(veg) == 0:
        return Objects.empty(), 0
    xy = ground.geo_map.pixel_to_map(veg.uv)
    keep = far_from_path(xy, path_xy, clearance_m + veg.radius_m)
    dropped = int(np.count_nonzero(~keep))
    xy, r, h = xy[keep], veg.radius_m[keep], veg.height_m[keep]
    tree, colour = veg.is_tree[keep], veg.colour[keep]
    if len(xy) == 0:
        return Objects.empty(), dropped
    gz = ground.terrain.sample(xy[:, 0], xy[:, 1]).astype(np.float64)
    kinds, centres, axes, colours = [], [], [], []
    squash = rng.uniform(0.9, 1.1, (len(xy), 2))
    for i in range(len(xy)):
        if tree[i]:
            crown_half_h = float(np.clip(0.35 * h[i], 0.6 * r[i], 1.6 * r[i]))
            crown_half_h = min(crown_half_h, 0.5 * h[i])
            crown_z = gz[i] + h[i] - crown_half_h
            trunk_r = float(np.clip(0.025 * h[i], 0.1, 0.3))
            kinds += [TRUNK, CROWN]
            centres += [(xy[i, 0], xy[i, 1], 0.5 * (gz[i] + crown_z)),
                        (xy[i, 0], xy[i, 1], crown_z)]
            axes += [(trunk_r, trunk_r, 0.5 * (crown_z - gz[i]) + 0.3),
                     (r[i] * squash[i, 0], r[i] * squash[i, 1], crown_half_h)]
            colours += [(0.30, 0.24, 0.18), tuple(colour[i])]
        else:
            kinds.append(BUSH)
            centres.append((xy[i, 0], xy[i, 1], gz[i] + 0.5 * h[i]))
            axes.append((r[i] * squash[i, 0], r[i] * squash[i, 1], 0.5 * h[i] + 0.05))
            colours.append(tuple(colour[i]))
    centre = np.asarray(centres, np.float32)
    obj = Objects(np.asarray(kinds, np.int8), centre, np.asarray(axes, np.float32),
                  np.asarray(colours, np.float32), np.zeros(len(kinds), np.float32))
    obj.ground_z = ground.terrain.sample(centre[:, 0], centre[:, 1]).astype(np.float32)
    return obj, dropped
