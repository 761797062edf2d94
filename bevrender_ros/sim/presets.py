"""Named parameter sets of the simulator: ``easy``, ``offroad`` (default), ``hard`` and
``offroad-varied`` (``offroad`` with a random map style per seed).

``easy`` is a near-exact check of geometry: the cameras see the aerial map itself on flat ground,
with no 3D objects, no colour gap, no noise or blur and no roll/pitch. ``offroad`` adds a
realistic appearance gap between the aerial map and the ground views; ``hard`` more of it.

Angles in degrees, lengths in metres, times in seconds, unless a name says otherwise. Sun and
camera yaws are ROS yaws (counter-clockwise from east / from the vehicle's x axis).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Any


@dataclass(frozen=True)
class WorldParams:
    """The synthetic map and its 3D content."""

    size_m: float = 700.0                 # side of the square map
    resolution: float = 0.229             # m/px of the aerial map (the paper's Nearmap tiles)
    crs: str = 'EPSG:32617'               # UTM 17N (Pittsburgh)
    corner_utm: tuple[float, float] = (584000.0, 4477600.0)  # north-west corner (E, N)
    height_resolution: float = 1.0        # m/px of the terrain heightfield
    relief_m: float = 6.0                 # peak-to-peak terrain relief (0: flat)
    water_fraction: float = 0.03          # share of the map below the water level
    n_tracks: int = 6                     # dirt tracks crossing the map
    track_width_m: tuple[float, float] = (2.8, 4.0)
    forest_fraction: float = 0.2          # share of the map in forest patches
    forest_tree_spacing_m: float = 4.5    # mean spacing of trees inside forest
    open_tree_spacing_m: float = 45.0     # mean spacing of isolated trees
    scrub_fraction: float = 0.15
    bush_spacing_scrub_m: float = 4.0
    bush_spacing_open_m: float = 20.0
    rock_spacing_m: float = 35.0
    path_clearance_m: float = 2.5         # no object nearer than this to the driven path
    objects_3d: bool = True               # draw trees/bushes/rocks with height in the cameras
    map_sun_yaw_deg: float = 150.0        # sun direction when the aerial map was captured
    map_sun_elevation_deg: float = 55.0


@dataclass(frozen=True)
class AppearanceParams:
    """The gap between the aerial map and what the cameras see (0 everywhere: none)."""

    ground_is_map: bool = False           # cameras see the map image itself (easy)
    season_strength: float = 1.0          # scales the random colour / season shift
    hue_shift_deg: float = 8.0            # max |hue rotation| of the ground colours
    saturation_range: tuple[float, float] = (0.8, 1.15)
    brightness_range: tuple[float, float] = (0.85, 1.15)
    dry_grass_max: float = 0.35           # max share of grass turned dry/yellow (or back)
    sun_yaw_jitter_deg: float = 120.0     # ground-time sun yaw = map sun yaw + U(-j, j)
    sun_elevation_range_deg: tuple[float, float] = (30.0, 65.0)
    shadow_strength: float = 0.45         # darkening of the ground in full shadow
    exposure_sigma: float = 0.08          # per-camera log-gain std (also drifts slowly)
    white_balance_sigma: float = 0.02     # per-camera per-channel log-gain std
    noise_sigma: float = 2.0              # sensor noise std (8-bit digital numbers)
    blur_sigma_px: float = 0.6            # optical blur
    lod_bias: float = 0.7                 # extra texture level of detail: blur with distance
    haze_distance_m: float = 900.0        # distance at which 63 % of the colour is haze (0: off)
    detail_strength: float = 0.18         # fine ground texture finer than the map (close up)
    vignetting: float = 0.15              # relative darkening in the image corners


@dataclass(frozen=True)
class TrajectoryParams:
    """The driven path."""

    speed_range: tuple[float, float] = (1.0, 5.0)   # m/s
    margin_m: float = 170.0               # every pose this far from the map edge
    curvature_sigma: float = 0.03         # 1/m, random steering
    curvature_max: float = 0.15           # 1/m
    roughness_deg: float = 1.5            # std of roll/pitch from ground roughness
    lead_in_s: float = 1.0                # odometry before the first image


@dataclass(frozen=True)
class VioParams:
    """The visual-inertial odometry drift model."""

    rate_hz: float = 20.0
    scale_error_range: tuple[float, float] = (0.01, 0.03)  # |scale error|, random sign
    position_rw: float = 0.05             # m / sqrt(m travelled), per axis
    yaw_rw_deg_per_sqrt_min: float = 0.1  # heading random walk
    attitude_noise_deg: float = 0.1       # roll/pitch noise of the VIO orientation


@dataclass(frozen=True)
class CameraMount:
    """One camera of the rig, mounted on ``base_link``."""

    name: str
    xyz: tuple[float, float, float]
    yaw_deg: float
    pitch_deg: float = 12.0               # positive looks down


@dataclass(frozen=True)
class RigParams:
    """The trinocular rig: same intrinsics for all cameras (undistorted pinhole)."""

    width: int = 640
    height: int = 400
    hfov_deg: float = 90.0
    rate_hz: float = 3.0
    stamp_jitter_ms: float = 1.0          # per-frame std of each camera's stamp offset
    stamp_offset_ms: float = 1.5          # max |fixed per-camera stamp offset|
    mounts: tuple[CameraMount, ...] = (
        CameraMount('left', (0.35, 0.25, 1.8), 60.0),
        CameraMount('front', (0.45, 0.0, 1.8), 0.0),
        CameraMount('right', (0.35, -0.25, 1.8), -60.0),
    )


@dataclass(frozen=True)
class Preset:
    """Everything that defines a generated world, besides the seed and the frame count."""

    name: str
    world: WorldParams = field(default_factory=WorldParams)
    appearance: AppearanceParams = field(default_factory=AppearanceParams)
    trajectory: TrajectoryParams = field(default_factory=TrajectoryParams)
    vio: VioParams = field(default_factory=VioParams)
    rig: RigParams = field(default_factory=RigParams)

    def to_dict(self) -> dict[str, Any]:
        """Plain data for world.yaml (tuples become lists)."""
        return _plain(asdict(self))


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


_NO_GAP = AppearanceParams(
    ground_is_map=True, season_strength=0.0, hue_shift_deg=0.0, saturation_range=(1.0, 1.0),
    brightness_range=(1.0, 1.0), dry_grass_max=0.0, sun_yaw_jitter_deg=0.0,
    shadow_strength=0.0, exposure_sigma=0.0, white_balance_sigma=0.0, noise_sigma=0.0,
    blur_sigma_px=0.0, lod_bias=0.0, haze_distance_m=0.0, detail_strength=0.0, vignetting=0.0)

PRESETS: dict[str, Preset] = {
    'easy': Preset(
        'easy',
        world=WorldParams(relief_m=0.0, objects_3d=False),
        appearance=_NO_GAP,
        trajectory=TrajectoryParams(roughness_deg=0.0),
    ),
    'offroad': Preset('offroad'),
    'hard': Preset(
        'hard',
        world=WorldParams(relief_m=10.0, forest_fraction=0.28, scrub_fraction=0.2,
                          bush_spacing_scrub_m=3.0),
        appearance=AppearanceParams(
            season_strength=1.0, hue_shift_deg=15.0, saturation_range=(0.6, 1.3),
            brightness_range=(0.7, 1.25), dry_grass_max=0.7, sun_yaw_jitter_deg=180.0,
            sun_elevation_range_deg=(18.0, 60.0), shadow_strength=0.6, exposure_sigma=0.15,
            white_balance_sigma=0.06, noise_sigma=4.0, blur_sigma_px=1.0, lod_bias=1.2,
            haze_distance_m=500.0, detail_strength=0.25, vignetting=0.3),
        trajectory=TrajectoryParams(roughness_deg=3.0, curvature_sigma=0.045),
        vio=VioParams(scale_error_range=(0.02, 0.04), position_rw=0.1),
    ),
}


PRESETS['offroad-varied'] = Preset('offroad-varied')

#: Presets whose worlds draw a random map style per seed (:mod:`bevrender_ros.sim.styles`):
#: palette, season, texture, vegetation, trails, soil, water and relief change with the seed;
#: the appearance gap, rig, trajectory and VIO are those of ``offroad``.
STYLED_PRESETS = frozenset({'offroad-varied'})


def get_preset(name: str, **world_overrides: Any) -> Preset:
    """Return the named preset, optionally with :class:`WorldParams` fields replaced.

    Raises:
        KeyError: for an unknown name, listing the known ones.
    """
    if name not in PRESETS:
        raise KeyError(f'unknown preset {name!r}; choose one of {sorted(PRESETS)}')
    preset = PRESETS[name]
    if world_overrides:
        preset = replace(preset, world=replace(preset.world, **world_overrides))
    return preset
