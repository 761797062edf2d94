"""Fixtures of the model tests: the realistic trinocular rig and small networks.

The paper-size network is built only by the parameter-count test.
"""

from __future__ import annotations

from modeltest_utils import small_config, SMALL_GEOMETRY
import pytest
import torch

from bevrender_ros.geometry import BevGeometry, PinholeCamera
from bevrender_ros.model import BevRenderNet
from bevrender_ros.model.rig import trinocular_rig

torch.set_num_threads(2)


@pytest.fixture(scope='session')
def rig() -> list[PinholeCamera]:
    """Left / front / right, 640 x 400, fx 320, at 1.8 m, yaws +60/0/-60 deg, pitch 12 deg down."""
    return trinocular_rig()


@pytest.fixture(scope='session')
def geometry() -> BevGeometry:
    return SMALL_GEOMETRY


@pytest.fixture(params=['global', 'local'])
def attention(request: pytest.FixtureRequest) -> str:
    return str(request.param)


@pytest.fixture
def small_net(rig: list[PinholeCamera], attention: str) -> BevRenderNet:
    torch.manual_seed(0)
    return BevRenderNet(SMALL_GEOMETRY, rig, small_config(attention))
