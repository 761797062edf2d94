"""Small simulated worlds shared by the simulator tests (built once per session)."""

from __future__ import annotations

from typing import Any

import pytest
from simtest_utils import read_bag, SMALL_MAP_M

from bevrender_ros.sim import simulate, SimSummary


@pytest.fixture(scope='session')
def offroad_world(tmp_path_factory: pytest.TempPathFactory) -> SimSummary:
    """20 frames of the default preset on a 400 m map."""
    out = tmp_path_factory.mktemp('offroad') / 'world'
    return simulate(out, preset='offroad', seed=3, frames=20, map_size_m=SMALL_MAP_M,
                    progress=False)


@pytest.fixture(scope='session')
def easy_world(tmp_path_factory: pytest.TempPathFactory) -> SimSummary:
    """12 frames of the geometry-check preset."""
    out = tmp_path_factory.mktemp('easy') / 'world'
    return simulate(out, preset='easy', seed=2, frames=12, map_size_m=SMALL_MAP_M,
                    progress=False)


@pytest.fixture(scope='session')
def offroad_bag(offroad_world: SimSummary) -> dict[str, list[tuple[int, Any]]]:
    """The messages of the offroad world's bag."""
    return read_bag(offroad_world.bag_path)
