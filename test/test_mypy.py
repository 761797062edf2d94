"""The type check: mypy on the package, with the ``[mypy]`` settings in setup.cfg, must be clean.

Like ros2/launch's ``test_mypy.py``. The incremental cache lives in ``.cache/mypy`` (git-ignored):
the first run in a fresh checkout takes a few minutes on 2 cores (torch's and numpy's stubs),
later runs seconds.
"""

from __future__ import annotations

import os
from pathlib import Path
import subprocess
import sys

ROOT = Path(__file__).resolve().parents[1]


def test_mypy_is_clean() -> None:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    result = subprocess.run([sys.executable, '-m', 'mypy', '--config-file', 'setup.cfg'],
                            cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stdout + result.stderr
    assert 'Success: no issues found' in result.stdout
