"""The 3D objects of a synthetic world (trees, bushes, rocks) and their procedural placement.

Objects are axis-aligned ellipsoids in the ``map`` frame (x east, y north, z up, metres); a tree
is a trunk and a crown. :func:`place_objects` scatters them over a generated
:class:`~bevrender_ros.sim.world.Ground` after its density rasters (the aerial map's pixel grid,
0..1) and keeps them off the driven path. Colours are RGB reflectances 0..1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bevrender_ros.sim.presets import WorldParams
from bevrender_ros.sim.world import Ground

# Object primitive kinds (axis-aligned ellipsoids in the map frame).
TRUNK, CROWN, BUSH, ROCK = 0, 1, 2, 3
KIND_NAMES = ('trunk', 'crown', 'bush', 'rock')


@dataclass
class Objects:
    """3D objects as axis-aligned ellipsoids (``N`` primitives; a tree is a trunk and a crown).

    Attributes:
        kind: ``(N,)`` int8, one of TRUNK, CROWN, BUSH, ROCK.
        centre: ``(N, 3)`` float32 ellipsoid centres in ``map`` (m).
        axes: ``(N, 3)`` float32 semi-axes along map x, y, z (m).
        colour: ``(N, 3)`` float32 base RGB reflectance in 0..1.
        ground_z: ``(N,)`` float32 terrain height under the centre (m).
    """

    kind: np.ndarray
    centre: np.ndarray
    axes: np.ndarray
    colour: np.ndarray
    ground_z: np.ndarray

    @staticmethod
    def empty() -> Objects:
        """No objects."""
        return Objects(np.zeros(0, np.int8), np.zeros((0, 3), np.float32),
                       np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32),
                       np.zeros(0, np.float32))

    def __len__(self) -> int:
        return int(self.kind.shape[0])

    def counts(self) -> dict[str, int]:
        """Number of primitives per kind name (trees = crowns)."""
        return {KIND_NAMES[k]: int(np.count_nonzero(self.kind == k)) for k in range(4)}


def _sample_points(rng: np.random.Generator, ground: Ground, density: np.ndarray,
                   spacing_m: float) -> np.ndarray:
    """Random points with local density ``density / spacing_m**2`` (``density`` 0..1 raster)."""
    if spacing_m <= 0:
        return np.zeros((0, 2))
    x0, y0, x1, y1 = ground.geo_map.bounds_map
    n_cand = rng.poisson((x1 - x0) * (y1 - y0) / spacing_m ** 2)
    xy = np.stack([rng.uniform(x0, x1, n_cand), rng.uniform(y0, y1, n_cand)], axis=1)
    uv = np.round(ground.geo_map.map_to_pixel(xy)).astype(int)
    n = density.shape[0]
    uv = np.clip(uv, 0, n - 1)
    keep = rng.random(n_cand) < density[uv[:, 1], uv[:, 0]]
    return xy[keep]


def far_from_path(xy: np.ndarray, path_xy: np.ndarray | None, clearance: np.ndarray
                  ) -> np.ndarray:
    """Bool ``(N,)`` mask: which ``map`` points ``xy`` ``(N, 2)`` are farther than their
    ``clearance`` (m, ``(N,)`` or a scalar) from every point of the path ``path_xy`` ``(M, 2)``
    (all of them without a path)."""
    if path_xy is None or len(path_xy) == 0 or len(xy) == 0:
        return np.ones(len(xy), bool)
    from scipy.spatial import cKDTree
    dist, _ = cKDTree(path_xy).query(xy)
    return dist > clearance


def place_objects(ground: Ground, params: WorldParams, rng: np.random.Generator,
                  path_xy: np.ndarray | None = None) -> Objects:
    """Trees (trunk + crown, 3-12 m), bushes (0.5-2 m) and rocks (0.3-1.5 m).

    Args:
        path_xy: ``(M, 2)`` densely sampled driven path in ``map``; objects keep
            ``params.path_clearance_m`` from it (trees: their crown radius more).
    """
    kinds, centres, axes, colours = [], [], [], []
    open_g = ground.open_ground
    # --- trees -----------------------------------------------------------------------------
    tree_density = np.clip(ground.forest + 0.0, 0, 1) * open_g
    forest_xy = _sample_points(rng, ground, tree_density, params.forest_tree_spacing_m)
    lone_xy = _sample_points(rng, ground, open_g * (1.0 - ground.forest),
                             params.open_tree_spacing_m)
    tree_xy = np.vstack([forest_xy, lone_xy])
    nt = len(tree_xy)
    height = rng.uniform(3.0, 12.0, nt) ** 1.0
    conifer = rng.random(nt) < 0.35
    crown_r = np.where(conifer, rng.uniform(0.18, 0.26, nt), rng.uniform(0.26, 0.4, nt)) * height
    crown_r = np.clip(crown_r, 1.0, 5.0)
    crown_half_h = np.where(conifer, rng.uniform(0.3, 0.4, nt), rng.uniform(0.22, 0.32, nt)) \
        * height
    keep = far_from_path(tree_xy, path_xy, params.path_clearance_m + crown_r)
    tree_xy, height, conifer = tree_xy[keep], height[keep], conifer[keep]
    crown_r, crown_half_h = crown_r[keep], crown_half_h[keep]
    nt = len(tree_xy)
    gz = ground.terrain.sample(tree_xy[:, 0], tree_xy[:, 1]) if nt else np.zeros(0)
    trunk_r = np.clip(0.025 * height, 0.1, 0.3)
    crown_z = gz + height - crown_half_h
    trunk_top = crown_z
    green = np.where(conifer[:, None], [0.16, 0.25, 0.12], [0.24, 0.34, 0.14])
    green = green * rng.uniform(0.8, 1.2, (nt, 1)) * rng.uniform(0.9, 1.1, (nt, 3))
    for i in range(nt):
        kinds += [TRUNK, CROWN]
        centres += [(tree_xy[i, 0], tree_xy[i, 1], gz[i] + 0.5 * trunk_top[i] - 0.5 * gz[i]),
                    (tree_xy[i, 0], tree_xy[i, 1], crown_z[i])]
        axes += [(trunk_r[i], trunk_r[i], 0.5 * (trunk_top[i] - gz[i]) + 0.3),
                 (crown_r[i], crown_r[i], crown_half_h[i])]
        colours += [(0.30, 0.24, 0.18), tuple(green[i])]
    # --- bushes ----------------------------------------------------------------------------
    bush_xy = np.vstack([
        _sample_points(rng, ground, ground.scrub * open_g, params.bush_spacing_scrub_m),
        _sample_points(rng, ground, (1 - ground.scrub) * open_g, params.bush_spacing_open_m)])
    nb = len(bush_xy)
    bh = rng.uniform(0.5, 2.0, nb)
    br = bh * rng.uniform(0.5, 0.9, nb)
    keep = far_from_path(bush_xy, path_xy, params.path_clearance_m + br)
    bush_xy, bh, br = bush_xy[keep], bh[keep], br[keep]
    nb = len(bush_xy)
    bgz = ground.terrain.sample(bush_xy[:, 0], bush_xy[:, 1]) if nb else np.zeros(0)
    bcol = np.array([0.30, 0.37, 0.18]) * rng.uniform(0.75, 1.2, (nb, 1)) \
        * rng.uniform(0.9, 1.1, (nb, 3))
    for i in range(nb):
        kinds.append(BUSH)
        centres.append((bush_xy[i, 0], bush_xy[i, 1], bgz[i] + 0.5 * bh[i]))
        axes.append((br[i] * rng.uniform(0.85, 1.15), br[i] * rng.uniform(0.85, 1.15),
                     0.5 * bh[i] + 0.05))
        colours.append(tuple(bcol[i]))
    # --- rocks: partly buried, flattened ellipsoids ----------------------------------------
    rock_density = open_g * (0.4 + 0.6 * (1.0 - ground.vegetation))
    rock_xy = _sample_points(rng, ground, rock_density, params.rock_spacing_m)
    nr = len(rock_xy)
    rs = rng.uniform(0.3, 1.5, nr)
    keep = far_from_path(rock_xy, path_xy, params.path_clearance_m + rs)
    rock_xy, rs = rock_xy[keep], rs[keep]
    nr = len(rock_xy)
    rgz = ground.terrain.sample(rock_xy[:, 0], rock_xy[:, 1]) if nr else np.zeros(0)
    grey = rng.uniform(0.38, 0.62, (nr, 1)) * np.array([1.0, 0.97, 0.92]) \
        * rng.uniform(0.95, 1.05, (nr, 3))
    for i in range(nr):
        az = 0.5 * rs[i] * rng.uniform(0.7, 1.1)
        kinds.append(ROCK)
        centres.append((rock_xy[i, 0], rock_xy[i, 1], rgz[i] + 0.3 * az))
        axes.append((0.5 * rs[i] * rng.uniform(0.9, 1.6), 0.5 * rs[i] * rng.uniform(0.9, 1.6),
                     az))
        colours.append(tuple(grey[i]))
    if not kinds:
        return Objects.empty()
    centre = np.asarray(centres, np.float32)
    obj = Objects(np.asarray(kinds, np.int8), centre, np.asarray(axes, np.float32),
                  np.asarray(colours, np.float32), np.zeros(len(kinds), np.float32))
    obj.ground_z = ground.terrain.sample(centre[:, 0], centre[:, 1]).astype(np.float32)
    return obj
