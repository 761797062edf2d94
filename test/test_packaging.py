"""The ament_python layout is real: colcon builds it and the installed executables answer."""

from __future__ import annotations

import os
from pathlib import Path
import subprocess
import sys

import pytest

from test.conftest import installed_env

ROOT = Path(__file__).resolve().parents[1]


def _run_installed(install: Path, exe: str, *args: str) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, **installed_env(install))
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
        env=dict(os.environ, PYTHONPATH=str(site)), cwd=colcon_install, capture_output=True,
        text=True, timeout=60)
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


def test_package_xml_names_its_run_dependencies_and_an_existing_readme_section() -> None:
    import re
    manifest = (ROOT / 'package.xml').read_text()
    depends = set(re.findall(r'<exec_depend>([^<]+)</exec_depend>', manifest))
    assert {'launch', 'launch_ros', 'ament_index_python', 'rclpy', 'rcl_interfaces'} <= depends
    readme = (ROOT / 'README.md').read_text()
    for section in re.findall(r'README "([^"]+)"', manifest):
        assert re.search(r'^#+ ' + re.escape(section) + '$', readme, re.M), section
