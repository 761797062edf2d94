"""The clock of a simulated sequence: when each camera image and odometry message is stamped.

Sequence times are seconds since the start of the sequence (``t = 0`` at ``Stamps.start_ns``,
an absolute time in nanoseconds); stamps are ROS ``header.stamp`` values (ns since the Unix
epoch). Each message is logged in the bag :data:`LATENCY_NS` after its stamp.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from bevrender_ros.sim.presets import Preset

#: Recording start of every sequence (2024-06-15 16:00:00 UTC), plus the seed in hours.
BASE_TIME_NS = 1_718_467_200 * 1_000_000_000
#: Log time of each message kind after its stamp (ns): image, odometry, ground truth.
LATENCY_NS = {'image': 15_000_000, 'odom': 3_000_000, 'gt': 1_000_000}


@dataclass
class Stamps:
    """Sequence times in seconds since the start (``t = 0`` is ``start_ns``)."""

    start_ns: int
    camera: np.ndarray       # (frames, n_cams)
    odom: np.ndarray         # (K,)
    camera_offsets_ms: np.ndarray  # (n_cams,) fixed per-camera offsets
    duration: float

    def ns(self, t: np.ndarray | float) -> np.ndarray:
        """Absolute nanoseconds of sequence times."""
        return self.start_ns + np.round(np.asarray(t, float) * 1e9).astype(np.int64)


def make_stamps(preset: Preset, frames: int, seed: int, rng: np.random.Generator) -> Stamps:
    """Camera stamps at the rig rate with per-camera offset + jitter; odometry at the VIO rate."""
    rig, lead = preset.rig, preset.trajectory.lead_in_s
    n_cams = len(rig.mounts)
    offsets = rng.uniform(-rig.stamp_offset_ms, rig.stamp_offset_ms, n_cams)
    jitter = np.clip(rng.normal(0.0, rig.stamp_jitter_ms, (frames, n_cams)), -2.5, 2.5)
    nominal = lead + np.arange(frames) / rig.rate_hz
    camera = nominal[:, None] + 1e-3 * (offsets[None, :] + jitter)
    duration = lead + (frames - 1) / rig.rate_hz + 1.0
    k = int(math.floor(duration * preset.vio.rate_hz)) + 1
    odom = np.arange(k) / preset.vio.rate_hz + np.clip(rng.normal(0.0, 2e-4, k), -5e-4, 5e-4)
    odom[0] = 0.0
    start_ns = BASE_TIME_NS + int(seed) % 100_000 * 3_600_000_000_000
    return Stamps(start_ns, camera, odom, offsets, duration)
