"""Where a result came from: command line, git revision, machine, date (for bench and eval)."""

from __future__ import annotations

import datetime
import os
from pathlib import Path
import platform
import subprocess
import sys


#: Result files, not source: a benchmark rewrites its own results file world by world, and
#: that made every world after the first ``+dirty``.
RESULTS_PATHSPEC = ':(top,exclude)bench/results'


def git_revision(cwd: Path | None = None) -> str:
    """Short git revision of the source tree (``+dirty`` if a tracked file is modified,
    the results under ``bench/results/`` aside), or ``unknown``."""
    where = cwd or Path(__file__).resolve().parent
    try:
        rev = subprocess.run(['git', 'rev-parse', '--short', 'HEAD'], cwd=where,
                             capture_output=True, text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(['git', 'status', '--porcelain', '--untracked-files=no', '--',
                                ':(top)', RESULTS_PATHSPEC],
                               cwd=where, capture_output=True, text=True, timeout=10).stdout
    except (OSError, subprocess.SubprocessError):
        return 'unknown'
    return (rev + ('+dirty' if dirty.strip() else '')) if rev else 'unknown'


def cpu_model() -> str:
    """CPU model name from /proc/cpuinfo (Linux), else the platform's processor string."""
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                return line.split(':', 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def provenance() -> dict[str, object]:
    """A dict to embed in every result file."""
    return {'command': ' '.join([Path(sys.argv[0]).name, *sys.argv[1:]]),
            'git_revision': git_revision(), 'cpu': cpu_model(), 'cores': os.cpu_count(),
            'python': platform.python_version(),
            'date': datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds')}
