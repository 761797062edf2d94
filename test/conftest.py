"""Shared fixtures: a small textured map and the demo camera rig."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from bevrender_ros.geometry import camera_mount, PinholeCamera
from bevrender_ros.maps import GeoMap


def textured_image(size: int, seed: int = 0) -> np.ndarray:
    """Multi-scale random texture, ``(size, size, 3)`` uint8: matchable at every scale."""
    rng = np.random.default_rng(seed)
    acc = np.zeros((size, size, 3), np.float32)
    for cells in (4, 16, 64, 256):
        low = rng.random((cells, cells, 3)).astype(np.float32)
        acc += cv2.resize(low, (size, size), interpolation=cv2.INTER_CUBIC)
    acc -= acc.min()
    return (255 * acc / acc.max()).astype(np.uint8)


@pytest.fixture(scope='session')
def small_map() -> GeoMap:
    """A 1000 x 800 px textured map at 0.5 m/px in UTM 17N."""
    img = textured_image(1000)[:, :800].copy()
    return GeoMap.create(img, 0.5, (589000.0, 4477000.0), 'EPSG:32617')


@pytest.fixture(scope='session')
def rig() -> list[PinholeCamera]:
    """Three 320 x 200 cameras at 1.8 m, yaws +60/0/-60 deg, 12 deg down."""
    k = np.array([[160.0, 0.0, 159.5], [0.0, 160.0, 99.5], [0.0, 0.0, 1.0]])
    return [PinholeCamera(name, 320, 200, k, camera_mount([0.0, 0.0, 1.8], yaw, math.radians(12)))
            for name, yaw in (('left', math.radians(60)), ('front', 0.0),
                              ('right', math.radians(-60)))]


@pytest.fixture(scope='session')
def tiny_world(tmp_path_factory: pytest.TempPathFactory) -> 'Path':
    """A small offroad world (400 m map, 36 frames = 12 s), made once per test session."""
    from pathlib import Path
    from bevrender_ros.sim.simulate import simulate
    out = Path(tmp_path_factory.mktemp('tiny_world'))
    simulate(out, preset='offroad', seed=5, frames=36, map_size_m=400.0, progress=False)
    return out
