"""The ament_python layout is real: colcon builds it and the installed executables answer."""

from __future__ import annotations

import os
from pathlib import Path
import shutil
import subprocess
import sys

import pytest

ROOT = Path(__file__).resolve().parents[1]
VENV_BIN = Path(sys.executable).parent


@pytest.fixture(scope='module')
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


def _run_installed(install: Path, exe: str, *args: str) -> subprocess.CompletedProcess[str]:
    site = next((install / 'bevrender_ros' / 'lib').glob('python3*/site-packages'))
    env = dict(os.environ, PYTHONPATH=str(site), AMENT_PREFIX_PATH=f'{install / "bevrender_ros"}'
               f':{VENV_BIN.parent}')
    return subprocess.run([str(install / 'bevrender_ros' / 'lib' / 'bevrender_ros' / exe), *args],
                          env=env, capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize('exe', ['localizer', 'bevrender'])
def test_installed_executables_answer_help(colcon_install: Path, exe: str) -> None:
    result = _run_installed(colcon_install, exe, '--help')
    assert result.returncode == 0, result.stderr
    assert 'usage' in result.stdout.lower()


def test_installed_bevrender_comes_from_the_install_space(colcon_install: Path) -> None:
    site = next((colcon_install / 'bevrender_ros' / 'lib').glob('python3*/site-packages'))
    result = subprocess.run(
        [sys.executable, '-c', 'import bevrender_ros; print(bevrender_ros.__file__)'],
        env=dict(os.environ, PYTHONPATH=str(site)), capture_output=True, text=True, timeout=60)
    assert result.stdout.strip().startswith(str(site)), result.stdout + result.stderr


def test_share_holds_package_xml_config_launch_and_models(colcon_install: Path) -> None:
    share = colcon_install / 'bevrender_ros' / 'share' / 'bevrender_ros'
    assert (share / 'package.xml').is_file()
    for folder in ('config', 'launch', 'models'):
        expected = sorted(p.name for p in (ROOT / folder).iterdir() if p.is_file())
        assert expected, f'{folder}/ in the repository is empty'
        assert sorted(p.name for p in (share / folder).iterdir()) == expected
    marker = colcon_install / 'bevrender_ros' / 'share' / 'ament_index' / 'resource_index'
    assert (marker / 'packages' / 'bevrender_ros').is_file()
