"""One resolver for path parameters and options: absolute, package://, share-relative."""

from __future__ import annotations

import argparse
import os
from pathlib import Path
import subprocess
import sys

import pytest

from bevrender_ros import paths
from bevrender_ros.paths import package_share, resolve_resource, resource_arg, ResourceError

ROOT = Path(__file__).resolve().parents[1]
MODEL = 'models/bevrender_offroad.pt'


def test_without_the_ament_index_the_source_checkout_is_the_share(tmp_path: Path,
                                                                  monkeypatch: pytest.MonkeyPatch
                                                                  ) -> None:
    monkeypatch.chdir(tmp_path)
    assert package_share(use_ament=False) == ROOT
    assert resolve_resource('package://bevrender_ros/' + MODEL, use_ament=False) == ROOT / MODEL
    # Relative: the working directory first, then the package share.
    assert resolve_resource(MODEL, use_ament=False) == ROOT / MODEL
    (tmp_path / 'models').mkdir()
    (tmp_path / MODEL).write_bytes(b'local')
    assert resolve_resource(MODEL, use_ament=False) == Path(MODEL)
    # In neither: the working-directory path, for the loader to name.
    assert resolve_resource('maps/none.tif', use_ament=False) == Path('maps/none.tif')
    assert resolve_resource('x.tif', base=Path('/data'), use_ament=False) == Path('/data/x.tif')
    assert resolve_resource('/abs/map.tif') == Path('/abs/map.tif')
    assert resolve_resource('~/m.tif') == Path.home() / 'm.tif'


def test_the_environment_share_is_the_last_fallback(tmp_path: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    share = tmp_path / 'share' / 'bevrender_ros'
    share.mkdir(parents=True)
    (share / 'package.xml').write_text('<package><name>bevrender_ros</name></package>')
    monkeypatch.setattr(paths, 'fallback_share_dirs', lambda: [tmp_path / 'nothing', share])
    assert resolve_resource('package://bevrender_ros/config/x.yaml', use_ament=False) == \
        share / 'config' / 'x.yaml'


def test_the_ament_index_finds_an_installed_package(tmp_path: Path) -> None:
    pytest.importorskip('ament_index_python')
    prefix = tmp_path / 'install'
    marker = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages'
    marker.mkdir(parents=True)
    (marker / 'bevrender_ros').write_text('')
    (prefix / 'share' / 'bevrender_ros' / 'models').mkdir(parents=True)
    code = ('from bevrender_ros.paths import resolve_resource; '
            f'print(resolve_resource("package://bevrender_ros/{MODEL}")); '
            f'print(resolve_resource("{MODEL}"))')
    out = subprocess.run([sys.executable, '-c', code], cwd=tmp_path, capture_output=True,
                         text=True, timeout=60,
                         env=dict(os.environ, AMENT_PREFIX_PATH=str(prefix),
                                  PYTHONPATH=str(ROOT))).stdout.split()
    installed = str(prefix / 'share' / 'bevrender_ros' / MODEL)
    assert out[0] == installed
    assert out[1] == MODEL  # not in the installed share, not here: the working-directory path


@pytest.mark.parametrize('text, message', [
    ('package://', 'expected package://PACKAGE/PATH'),
    ('package://bevrender_ros', 'expected package://PACKAGE/PATH'),
    ('package://no_such_package_xyz/a.tif', "package 'no_such_package_xyz' not found"),
    ('', 'empty path'),
])
def test_bad_package_paths_are_named(text: str, message: str) -> None:
    with pytest.raises(ResourceError, match=message):
        resolve_resource(text)
    if text:
        with pytest.raises(argparse.ArgumentTypeError, match=message):
            resource_arg(text)
