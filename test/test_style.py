"""Code style: flake8 with ament's line length, over the package, tests, benches and scripts."""

from __future__ import annotations

from pathlib import Path
import subprocess
import sys

ROOT = Path(__file__).resolve().parents[1]


def test_flake8_is_clean() -> None:
    result = subprocess.run(
        [sys.executable, '-m', 'flake8', 'bevrender_ros', 'test', 'bench', 'scripts', 'launch',
         'setup.py'], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
