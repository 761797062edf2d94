"""Shared fixtures: a small textured map and the demo camera rig."""

from __future__ import annotations

import math
import os
from pathlib import Path
import shutil
import subprocess
import sys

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
def tiny_world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small offroad world (400 m map, 36 frames = 12 s), made once per test session."""
    from bevrender_ros.sim.simulate import simulate
    out = Path(tmp_path_factory.mktemp('tiny_world'))
    simulate(out, preset='offroad', seed=5, frames=36, map_size_m=400.0, progress=False)
    return out


ROOT = Path(__file__).resolve().parents[1]
VENV_BIN = Path(sys.executable).parent


@pytest.fixture(scope='session')
def colcon_install(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Build the package with colcon into a temporary workspace; return the install base."""
    colcon = VENV_BIN / 'colcon'
    if not colcon.exists():
        pytest.fail(f'colcon is not installed in {VENV_BIN}; run `make venv`')
    ws = tmp_path_factory.mktemp('ws')
    src = ws / 'src' / 'bevrender_ros'
    src.parent.mkdir()
    # Copy the package as a user would check it out (no venv, no caches).
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(
        '.venv', '.git', '.cache', 'build', 'install', 'log', '__pycache__', '*.egg-info'))
    env = dict(os.environ, AMENT_PREFIX_PATH=str(VENV_BIN.parent))
    result = subprocess.run(
        [str(colcon), '--log-base', str(ws / 'log'), 'build', '--base-paths', 'src',
         '--build-base', str(ws / 'build'), '--install-base', str(ws / 'install')],
        cwd=ws, env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    return ws / 'install'


def installed_env(install: Path) -> dict[str, str]:
    """Environment that makes a colcon install space win over the source tree (like sourcing
    ``install/setup.bash``)."""
    site = next((install / 'bevrender_ros' / 'lib').glob('python3*/site-packages'))
    return {'PYTHONPATH': str(site),
            'AMENT_PREFIX_PATH': f'{install / "bevrender_ros"}:{VENV_BIN.parent}'}
