"""The camera renderer: ray-cast every pixel onto the terrain and the 3D objects.

Per camera, the pixel rays are precomputed in ``base_link``; per frame they are rotated into
``map`` by the vehicle's true 3D pose. Each ray is intersected with the heightfield by a few
Newton steps from the flat-ground solution, and coloured from a mip-mapped ground texture (the
level follows the pixel's ground footprint, so distant ground is filtered, not aliased).
Objects are axis-aligned ellipsoids: those near enough and inside the frustum are tested
against the rays of their screen bounding box, all at once, and z-buffered against each other
and the ground. Sky above the horizon, haze with distance. Everything is float32 numpy / cv2.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from bevrender_ros.geometry import PinholeCamera
from bevrender_ros.maps import GeoMap
from bevrender_ros.sim.appearance import season_shift, SequenceAppearance, vignetting_mask
from bevrender_ros.point_sampling import remap_points
from bevrender_ros.sim.noise import tileable_noise
from bevrender_ros.sim.objects import BUSH, CROWN, Objects, TRUNK
from bevrender_ros.sim.world import Terrain

MAX_RANGE_M = 2000.0
#: Objects farther than this (per kind: trunk, crown, bush, rock) are not drawn (m).
OBJECT_RANGE_M = np.array([120.0, 160.0, 60.0, 45.0], np.float32)
_SKY_ZENITH = np.array([0.33, 0.48, 0.76], np.float32)
_SKY_HORIZON = np.array([0.74, 0.80, 0.88], np.float32)
_AMBIENT = 0.4
_DETAIL_RES = 0.03   # m per texel of the close-range ground detail texture
_LEAF_RES = 0.05     # m per texel of the object surface texture


class _Camera:
    """Per-camera constants: rays (structure of arrays), frustum, response."""

    def __init__(self, cam: PinholeCamera, app: SequenceAppearance, index: int) -> None:
        self.cam = cam
        uu, vv = np.meshgrid(np.arange(cam.width, dtype=float), np.arange(cam.height, dtype=float))
        rays = cam.pixel_rays(np.stack([uu, vv], axis=-1)).reshape(-1, 3).astype(np.float32)
        self.rays = [np.ascontiguousarray(rays[:, i]) for i in range(3)]
        # A coarse grid of rays (about every 4th pixel, corners included) for the terrain hits.
        hc, wc = (cam.height + 6) // 4, (cam.width + 6) // 4
        cu, cv = np.meshgrid(np.linspace(0, cam.width - 1, wc), np.linspace(0, cam.height - 1, hc))
        coarse = cam.pixel_rays(np.stack([cu, cv], axis=-1)).reshape(-1, 3).astype(np.float32)
        self.coarse_rays = [np.ascontiguousarray(coarse[:, i]) for i in range(3)]
        self.coarse_shape = (hc, wc)
        self.coarse_map_u = (uu * (wc - 1) / (cam.width - 1)).astype(np.float32)
        self.coarse_map_v = (vv * (hc - 1) / (cam.height - 1)).astype(np.float32)
        self.centre = cam.centre_base
        self.rot = cam.T_base_cam[:3, :3]
        self.fx, self.fy = float(cam.K[0, 0]), float(cam.K[1, 1])
        self.cx, self.cy = float(cam.K[0, 2]), float(cam.K[1, 2])
        # Inward normals of the four side planes of the frustum, in the optical frame.
        k_inv = np.linalg.inv(cam.K)
        corners = [k_inv @ np.array([u, v, 1.0]) for u, v in
                   ((-0.5, -0.5), (cam.width - 0.5, -0.5), (cam.width - 0.5, cam.height - 0.5),
                    (-0.5, cam.height - 0.5))]
        normals = []
        for a, b in zip(corners, corners[1:] + corners[:1]):
            n = np.cross(a, b)
            normals.append(n / np.linalg.norm(n))
        self.planes = np.array(normals)
        if np.dot(self.planes[0], [0.0, 0.0, 1.0]) < 0:
            self.planes = -self.planes
        # Fixed part of the response: white balance, vignetting and the 8-bit scale in one factor.
        gain = np.asarray(app.white_balance[index], np.float32) * np.float32(255.0)
        vignette = vignetting_mask(cam.width, cam.height, app.vignetting) if app.vignetting > 0 \
            else np.ones((cam.height, cam.width), np.float32)
        self.response = np.ascontiguousarray(vignette[..., None] * gain)


def _mip_atlas(texture: np.ndarray, max_levels: int = 9
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pack a texture's Gaussian pyramid into one image: level 0 left, the others stacked right.

    Returns:
        ``atlas`` uint8, and per level ``(L, 2)`` float32 offsets (u, v) and ``(L, 2)`` sizes.
    """
    levels = [texture]
    while len(levels) < max_levels and min(levels[-1].shape[:2]) > 32:
        levels.append(cv2.pyrDown(levels[-1]))
    h0, w0 = texture.shape[:2]
    width = w0 + (levels[1].shape[1] if len(levels) > 1 else 0)
    atlas = np.zeros((h0, width) + texture.shape[2:], texture.dtype)
    atlas[:, :w0] = texture
    offsets, sizes = [(0, 0)], [(w0, h0)]
    v = 0
    for lev in levels[1:]:
        h, w = lev.shape[:2]
        atlas[v:v + h, w0:w0 + w] = lev
        offsets.append((w0, v))
        sizes.append((w, h))
        v += h
    return atlas, np.asarray(offsets, np.float32), np.asarray(sizes, np.float32)


class Renderer:
    """Renders the rig's images for a world, a ground texture and a sequence appearance.

    Args:
        cameras: the rig (``T_base_cam``, intrinsics).
        texture: ``(H, W, 3)`` uint8 ground colour on the map's pixel grid
            (:func:`~bevrender_ros.sim.appearance.ground_texture`).
        geo_map: the map (for its pixel grid).
        terrain: the heightfield.
        objects: 3D objects to draw (empty for none).
        app: the sequence appearance.
        seed: for the (fixed) surface detail textures and the sensor-noise bank.
    """

    def __init__(self, cameras: list[PinholeCamera], texture: np.ndarray, geo_map: GeoMap,
                 terrain: Terrain, objects: Objects, app: SequenceAppearance, seed: int) -> None:
        self.cams = [_Camera(c, app, i) for i, c in enumerate(cameras)]
        self.app = app
        self.res = geo_map.resolution
        x0, _, _, y1 = geo_map.bounds_map
        self.x0, self.y1 = x0, y1
        self.atlas, self.lev_off, self.lev_size = _mip_atlas(texture)
        self._uoff, self._voff = (np.ascontiguousarray(self.lev_off[:, i]) for i in range(2))
        self._umax, self._vmax = (np.ascontiguousarray(self.lev_size[:, i] - 1.0)
                                  for i in range(2))
        self.terrain = terrain
        self.flat = float(np.ptp(terrain.height)) == 0.0
        self.flat_z = float(terrain.height.flat[0])
        self.objects = objects
        rng = np.random.default_rng([seed, 4242])
        self.detail = tileable_noise(rng, 512, (64, 128, 256), gain=0.7) \
            if app.detail_strength > 0 else None
        self.leaf = tileable_noise(rng, 256, (16, 32, 64, 128), gain=0.9)
        # Sensor noise is drawn from a bank at a random offset per image: drawing 768k normals
        # per image would cost more than the rest of the camera model.
        npx = max(c.cam.width * c.cam.height * 3 for c in self.cams)
        self.noise_bank = rng.standard_normal(npx + 1_000_003, dtype=np.float32) \
            if app.noise_sigma > 0 else None
        self.sun = app.sun.astype(np.float32)
        sun_level = 0.6 + 0.4 * math.sin(math.radians(app.sun_elevation_deg)) / math.sin(
            math.radians(55.0))
        self.light = np.float32(sun_level)
        self.sky_zenith = _SKY_ZENITH * np.float32(app.brightness)
        self.sky_horizon = _SKY_HORIZON * np.float32(app.brightness)
        self._cols = 1024
        self._tree = None
        if len(objects):
            from scipy.spatial import cKDTree
            self._tree = cKDTree(objects.centre[:, :2].astype(np.float64))
            veg = np.isin(objects.kind, (CROWN, BUSH)).astype(np.float32)
            self.obj_colour = season_shift(objects.colour, veg, app) if not app.ground_is_map \
                else objects.colour.copy()
            self.obj_tex = np.array([0.25, 0.5, 0.45, 0.25], np.float32)[objects.kind]

    # --- ground --------------------------------------------------------------------------------
    def _ground_t(self, o: np.ndarray, dx: np.ndarray, dy: np.ndarray, dz: np.ndarray,
                  hit_z: np.ndarray | None = None) -> np.ndarray:
        """Ray parameter of the first terrain hit, ``(N,)`` float32; ``inf`` for sky.

        Args:
            hit_z: ``(N,)`` terrain height at the hit points if already known (from the coarse
                ray grid): the hit is then where the ray reaches that height, no lookups.
        """
        down = dz < -1e-4
        h0 = self.flat_z if self.flat else self.terrain.height_at(float(o[0]), float(o[1]))
        lift = np.float32(o[2]) - (np.float32(h0) if hit_z is None else hit_z)
        t = lift / np.maximum(-dz, np.float32(1e-6))
        t = np.where(down, t, np.float32(MAX_RANGE_M))
        np.clip(t, 0.0, MAX_RANGE_M, out=t)
        if not self.flat and hit_z is None:
            terrain = self.terrain
            ox, oy, oz = (np.float32(v) for v in o)
            for _ in range(3):
                u, v = terrain.to_pixel(ox + t * dx, oy + t * dy)
                hg = remap_points(terrain.hgrad, u, v)
                f = oz + t * dz - hg[:, 0]
                fp = dz - hg[:, 1] * dx - hg[:, 2] * dy
                # Newton where the ray descends relative to the slope; else a flat-ground step.
                fp = np.where(fp < -1e-3, fp, np.minimum(dz, np.float32(-1e-3)))
                t = np.clip(t - f / fp, 0.0, MAX_RANGE_M)
        t[~down | (t >= MAX_RANGE_M * 0.999)] = np.inf
        return t

    def _hit_height(self, cam: _Camera, o: np.ndarray, r32: np.ndarray) -> np.ndarray:
        """Terrain height ``(N,)`` at every pixel's ground hit, from a coarse grid of rays.

        The height of the hit point varies slowly across the image (smooth terrain), unlike the
        distance along the ray, so Newton steps on a grid of every ~4th ray, bilinearly
        upsampled, give the full-resolution hits at a fraction of the lookups.
        """
        rx, ry, rz = cam.coarse_rays
        dx = r32[0, 0] * rx + r32[0, 1] * ry + r32[0, 2] * rz
        dy = r32[1, 0] * rx + r32[1, 1] * ry + r32[1, 2] * rz
        dz = r32[2, 0] * rx + r32[2, 1] * ry + r32[2, 2] * rz
        t = self._ground_t(o, dx, dy, dz)
        h0 = self.terrain.height_at(float(o[0]), float(o[1]))
        hit = np.isfinite(t)
        z = np.full(t.shape, np.float32(h0), np.float32)
        z[hit] = np.float32(o[2]) + t[hit] * dz[hit]
        grid = z.reshape(cam.coarse_shape)
        return cv2.remap(grid, cam.coarse_map_u, cam.coarse_map_v, cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REPLICATE).reshape(-1)

    def _ground_colour(self, px: np.ndarray, py: np.ndarray, footprint: np.ndarray
                       ) -> np.ndarray:
        """Trilinear mip-mapped ground colour ``(N, 3)`` float32 0..255 at ``map`` points."""
        res = np.float32(self.res)
        u0 = (px - np.float32(self.x0)) / res   # pixel-edge coordinates at level 0
        v0 = (np.float32(self.y1) - py) / res
        nlev = len(self.lev_off)
        level = np.log2(np.maximum(footprint / res, np.float32(1e-6))) \
            + np.float32(self.app.lod_bias)
        np.clip(level, 0.0, nlev - 1.001, out=level)
        l0 = level.astype(np.int32)
        frac = (level - l0).astype(np.float32)
        samples = []
        for lev in (l0, np.minimum(l0 + 1, nlev - 1)):
            scale = np.exp2(-lev.astype(np.float32))
            # Clamp inside the level's rectangle (the atlas has other levels beside it).
            mu = np.clip(u0 * scale - 0.5, 0.0, self._umax.take(lev)) + self._uoff.take(lev)
            mv = np.clip(v0 * scale - 0.5, 0.0, self._vmax.take(lev)) + self._voff.take(lev)
            samples.append(remap_points(self.atlas, mu, mv, cols=self._cols)[:, None, :])
        frac = frac.reshape(-1, 1)
        blend = cv2.blendLinear(samples[0], samples[1], np.float32(1.0) - frac, frac)
        return blend.reshape(-1, 3).astype(np.float32)

    # --- objects -------------------------------------------------------------------------------
    def _objects(self, cam: _Camera, o: np.ndarray, r_map_cam: np.ndarray,
                 d: tuple[np.ndarray, np.ndarray, np.ndarray]
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nearest object hit per pixel: ``(pix, t, prim)`` for the pixels that hit one."""
        empty = (np.zeros(0, np.int64), np.zeros(0, np.float32), np.zeros(0, np.int64))
        if self._tree is None:
            return empty
        obj = self.objects
        cand = np.asarray(self._tree.query_ball_point(o[:2], float(OBJECT_RANGE_M.max())),
                          dtype=np.int64)
        if cand.size == 0:
            return empty
        dist = np.hypot(obj.centre[cand, 0] - o[0], obj.centre[cand, 1] - o[1])
        cand = cand[dist < OBJECT_RANGE_M[obj.kind[cand]]]
        centre, axes = obj.centre[cand].astype(np.float64), obj.axes[cand].astype(np.float64)
        pc = (centre - o) @ r_map_cam
        rad = axes.max(axis=1)
        keep = (pc @ cam.planes.T > -rad[:, None]).all(axis=1) & (pc[:, 2] > -rad)
        cand, centre, axes = cand[keep], centre[keep], axes[keep]
        if cand.size == 0:
            return empty
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        corners = (centre[:, None, :] + axes[:, None, :] * signs[None] - o) @ r_map_cam
        z = corners[..., 2]
        near = (z < 0.2).any(axis=1)
        zs = np.where(z > 0.2, z, 1.0)
        us = cam.fx * corners[..., 0] / zs + cam.cx
        vs = cam.fy * corners[..., 1] / zs + cam.cy
        w, h = cam.cam.width, cam.cam.height
        u0 = np.where(near, 0, np.floor(us.min(axis=1))).clip(0, w - 1).astype(np.int64)
        u1 = np.where(near, w - 1, np.ceil(us.max(axis=1))).clip(-1, w - 1).astype(np.int64)
        v0 = np.where(near, 0, np.floor(vs.min(axis=1))).clip(0, h - 1).astype(np.int64)
        v1 = np.where(near, h - 1, np.ceil(vs.max(axis=1))).clip(-1, h - 1).astype(np.int64)
        ok = (u1 >= u0) & (v1 >= v0) & ~((us.max(axis=1) < 0) & ~near) \
            & ~((vs.max(axis=1) < 0) & ~near)
        cand, centre, axes = cand[ok], centre[ok], axes[ok]
        u0, u1, v0, v1 = u0[ok], u1[ok], v0[ok], v1[ok]
        if cand.size == 0:
            return empty
        bw, bh = u1 - u0 + 1, v1 - v0 + 1
        counts = bw * bh
        total = int(counts.sum())
        which = np.repeat(np.arange(cand.size), counts)
        start = np.cumsum(counts) - counts
        k = np.arange(total, dtype=np.int64) - start[which]
        bw_w = bw[which]
        pix = (v0[which] + k // bw_w) * w + u0[which] + k % bw_w
        # Ellipsoids: |(o + t d - c) / axes| = 1. Trunks are vertical elliptic cylinders:
        # the same in x, y only, with the hit's z inside the trunk's extent.
        inv_ax = (1.0 / axes).astype(np.float32)
        oc = ((o[None, :] - centre) * inv_ax).astype(np.float32)
        solid = (self.objects.kind[cand] != TRUNK).astype(np.float32)
        dx, dy, dz = d
        iax = inv_ax[which]
        ddx = dx[pix] * iax[:, 0]
        ddy = dy[pix] * iax[:, 1]
        dzw = dz[pix]
        ddz = dzw * iax[:, 2] * solid[which]
        ocw = oc[which]
        a = ddx * ddx + ddy * ddy + ddz * ddz
        b = ocw[:, 0] * ddx + ocw[:, 1] * ddy + ocw[:, 2] * ddz
        c = ocw[:, 0] ** 2 + ocw[:, 1] ** 2 + (ocw[:, 2] ** 2) * solid[which] - 1.0
        disc = b * b - a * c
        hit = (disc > 0) & (a > 1e-12)
        t = (-b[hit] - np.sqrt(disc[hit])) / a[hit]
        which, pix = which[hit], pix[hit]
        zt = np.float32(o[2]) + t * dzw[hit]
        zc, hz = centre[which, 2], axes[which, 2]
        front = (t > 0.05) & ((solid[which] > 0) | (np.abs(zt - zc) <= hz))
        pix, t = pix[front], t[front]
        prim = cand[which[front]]
        return pix, t.astype(np.float32), prim

    def _surface(self, points: np.ndarray, prim: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
        """Unit normals ``(M, 3)`` and detail texture ``(M,)`` at object surface points.

        Leaves and stone use a tri-planar lookup (three planar projections blended by the
        normal), so that no direction shows stretched stripes; bark is streaked along the trunk.
        """
        obj = self.objects
        centre, axes = obj.centre[prim], obj.axes[prim]
        trunk = obj.kind[prim] == TRUNK
        n = (points - centre) / (axes * axes)
        n[trunk, 2] = 0.0  # cylinder sides
        n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-9
        q = points / np.float32(_LEAF_RES)
        w = n * n
        tex = (w[:, 0] * remap_points(self.leaf, q[:, 1], q[:, 2], border=cv2.BORDER_WRAP)
               + w[:, 1] * remap_points(self.leaf, q[:, 0] + 97.0, q[:, 2],
                                        border=cv2.BORDER_WRAP)
               + w[:, 2] * remap_points(self.leaf, q[:, 0], q[:, 1] + 31.0,
                                        border=cv2.BORDER_WRAP))
        # The blend of three unit-std lookups has a smaller spread; restore it.
        tex /= np.sqrt(np.maximum((w * w).sum(axis=1), 1e-6))
        if trunk.any():
            bark = remap_points(self.leaf, (q[trunk, 0] + q[trunk, 1]) * 4.0,
                                q[trunk, 2] * 0.25, border=cv2.BORDER_WRAP)
            tex[trunk] = bark
        return n, np.clip(tex, -2.0, 2.0)

    def _shade_objects(self, points: np.ndarray, prim: np.ndarray) -> np.ndarray:
        """Lambert-shaded, textured colour ``(M, 3)`` float32 of object surface points."""
        kind = self.objects.kind[prim]
        n, tex = self._surface(points, prim)
        leafy = (kind == CROWN) | (kind == BUSH)
        lam = np.maximum(0.0, n @ self.sun)
        shade = (_AMBIENT + (1 - _AMBIENT) * lam) * self.light
        shade = shade * (1.0 + self.obj_tex[prim] * tex)
        # Gaps between leaf clumps are darker (self-shadowed canopy).
        shade = np.where(leafy, shade * (1.0 - 0.3 * np.clip(-tex, 0.0, 1.5)), shade)
        return self.obj_colour[prim] * shade[:, None].astype(np.float32)

    # --- one image -----------------------------------------------------------------------------
    def render(self, cam_index: int, t_map_base: np.ndarray, log_gain: float,
               rng: np.random.Generator) -> np.ndarray:
        """Render camera ``cam_index`` for the vehicle pose ``T_map_base`` (4x4, 3D).

        Args:
            log_gain: exposure of this image (log of the gain) on top of auto exposure.
            rng: this image's random source (sensor noise).

        Returns:
            ``(H, W, 3)`` uint8 RGB.
        """
        cam = self.cams[cam_index]
        r_mb = t_map_base[:3, :3]
        o = r_mb @ cam.centre + t_map_base[:3, 3]
        r_map_cam = r_mb @ cam.rot
        rx, ry, rz = cam.rays
        r32 = r_mb.astype(np.float32)
        dx = r32[0, 0] * rx + r32[0, 1] * ry + r32[0, 2] * rz
        dy = r32[1, 0] * rx + r32[1, 1] * ry + r32[1, 2] * rz
        dz = r32[2, 0] * rx + r32[2, 1] * ry + r32[2, 2] * rz
        w = cam.cam.width
        self._cols = w
        n = dx.shape[0]
        # Work on contiguous row ranges (free views of the row-major arrays): the ground below
        # the highest ground pixel, the sky above the lowest sky pixel.
        down_rows = np.flatnonzero((dz < -1e-4).reshape(-1, w).any(axis=1))
        g0 = int(down_rows[0]) * w if down_rows.size else n
        t = np.full(n, np.inf, np.float32)
        colour = np.empty((n, 3), np.float32)
        if g0 < n:
            gdx, gdy, gdz = dx[g0:], dy[g0:], dz[g0:]
            hit_z = None if self.flat else self._hit_height(cam, o, r32)[g0:]
            tg = self._ground_t(o, gdx, gdy, gdz, hit_z)
            t[g0:] = tg
            tg = np.where(np.isfinite(tg), tg, np.float32(MAX_RANGE_M))
            px = np.float32(o[0]) + tg * gdx
            py = np.float32(o[1]) + tg * gdy
            # Ground footprint of a pixel: geometric mean of its across- and along-ray extents.
            footprint = tg / np.float32(cam.fx) / np.sqrt(np.maximum(-gdz, np.float32(0.02)))
            colour[g0:] = self._ground_colour(px, py, footprint)
            if self.detail is not None:
                # Close-range texture finer than the map (grass, gravel), faded with footprint.
                weight = np.float32(self.app.detail_strength) * np.clip(
                    1.3 - footprint / np.float32(self.res * 0.6), 0.0, 1.0)
                rows = np.flatnonzero((weight > 0.005).reshape(-1, w).any(axis=1))
                if rows.size:
                    d0 = int(rows[0]) * w
                    det = remap_points(self.detail, px[d0:] / np.float32(_DETAIL_RES),
                                       py[d0:] / np.float32(_DETAIL_RES), border=cv2.BORDER_WRAP,
                                       cols=w)
                    colour[g0 + d0:] *= (1.0 + weight[d0:] * np.clip(det, -2.0, 2.0))[:, None]
        sky = ~np.isfinite(t)
        sky_rows = np.flatnonzero(sky.reshape(-1, w).any(axis=1))
        if sky_rows.size:
            s1 = (int(sky_rows[-1]) + 1) * w
            sdx, sdy, sdz = dx[:s1], dy[:s1], dz[:s1]
            elev = np.sqrt(np.clip(sdz, 0.0, 1.0))[:, None]
            sky_col = self.sky_horizon + (self.sky_zenith - self.sky_horizon) * elev
            glow = np.maximum(sdx * self.sun[0] + sdy * self.sun[1] + sdz * self.sun[2],
                              0.0) ** 48
            sky_col += 0.35 * glow[:, None]
            sky_col *= np.float32(255.0)
            np.copyto(colour[:s1], sky_col, where=sky[:s1, None])
        pix, to, prim = self._objects(cam, o, r_map_cam, (dx, dy, dz))
        if pix.size:
            zbuf = t.copy()
            np.minimum.at(zbuf, pix, to)
            win = to <= zbuf[pix]
            pix, to, prim = pix[win], to[win], prim[win]
            # Ties (equal t) are rare; keep one sample per pixel.
            pix, first = np.unique(pix, return_index=True)
            to, prim = to[first], prim[first]
            view = np.stack([dx[pix], dy[pix], dz[pix]], axis=1)
            points = o[None, :].astype(np.float32) + to[:, None] * view
            colour[pix] = self._shade_objects(points, prim) * np.float32(255.0)
            t[pix] = to
        if self.app.haze_distance_m > 0:
            # Haze on the rows that reach beyond 2 % of it (nearer rows would change < 2 %);
            # the sky is left as it is.
            dist = np.where(np.isfinite(t), t, np.float32(0.0))
            far_rows = np.flatnonzero(dist.reshape(-1, w).max(axis=1)
                                      > 0.02 * self.app.haze_distance_m)
            if far_rows.size:
                h1 = (int(far_rows[-1]) + 1) * w
                keep = np.exp(-dist[:h1] / np.float32(self.app.haze_distance_m))[:, None]
                haze = self.sky_horizon * np.float32(255.0)
                part = colour[:h1]
                part -= haze
                part *= keep
                part += haze
        img = colour.reshape(cam.cam.height, cam.cam.width, 3)
        return self._finish(img, cam, cam_index, log_gain, rng)

    def _finish(self, img: np.ndarray, cam: _Camera, cam_index: int, log_gain: float,
                rng: np.random.Generator) -> np.ndarray:
        """Camera response on ``(H, W, 3)`` float32 0..255 scene colour -> uint8 image."""
        app = self.app
        gain = math.exp(log_gain)
        if app.exposure_drift > 0:
            # Auto exposure: bring the mean brightness towards mid grey, within limits.
            mean = float(img[::8, ::8].mean())
            gain *= min(1.4, max(0.7, 100.0 / max(mean, 1.0)))
        img *= cam.response * np.float32(gain / 255.0) if gain != 1.0 else cam.response \
            * np.float32(1.0 / 255.0)
        if app.blur_sigma_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), app.blur_sigma_px)
        if self.noise_bank is not None:
            # Read noise plus shot noise growing with the signal (linear approximation).
            start = int(rng.integers(0, self.noise_bank.size - img.size))
            noise = self.noise_bank[start:start + img.size].reshape(img.shape)
            img += noise * (np.float32(0.6 * app.noise_sigma)
                            + np.float32(0.4 * app.noise_sigma / 128.0) * img)
        np.clip(img, 0.0, 255.0, out=img)
        img += np.float32(0.5)
        return img.astype(np.uint8)
