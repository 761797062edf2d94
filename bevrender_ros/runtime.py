"""The process around the node and the ``bevrender`` command: settings made once at start-up,
the checks before rcl starts, and a shutdown that survives a second Ctrl-C.

:func:`configure_process` must run before ``torch`` is imported.

* **OpenMP waiting.** torch's CPU wheels use GNU OpenMP, whose idle threads spin 300,000 times
  before they sleep. Beside the node's executor, DDS and the matcher on 2 cores that starved
  the other threads and made the network path ~6x slower (bench: 948 -> 57 ms per frame with
  ``OMP_WAIT_POLICY=PASSIVE``). A short spin (``GOMP_SPINCOUNT=10000``) is as fast as the
  default when the network runs alone, but with the map search beside it the network step took
  104 ms (``bench/bench_pipeline.py``, 2026-12-14): threads wait passively. A user's own
  ``OMP_WAIT_POLICY`` wins.
* **Freed memory stays in the process.** glibc serves blocks above its mmap threshold with
  fresh ``mmap`` pages and returns them on free, so every large tensor of every frame (the
  backbone's 4.8 MB maps, the render head's, the matcher's FFT buffers) page-faults its memory
  in again. Keeping them on the heap (``mallopt``: mmap threshold 32 MiB, trim threshold
  256 MiB) made the network's step + render 41.3 -> 34.2 ms on one thread and the backbone
  17.6 -> 8.6 ms (2026-12-14); results are bit-identical, resident memory grows by the few
  tens of MB the frames reuse.
"""

from __future__ import annotations

import ctypes
import os
from pathlib import Path
import signal
import sys
from typing import Any

import yaml

#: ``mallopt`` parameters (glibc ``malloc.h``).
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
#: The largest mmap threshold glibc accepts on 64-bit systems.
MMAP_THRESHOLD_BYTES = 32 * 1024 * 1024
TRIM_THRESHOLD_BYTES = 256 * 1024 * 1024


def configure_process() -> None:
    """Apply both settings (see the module docstring); a no-op where they do not apply."""
    os.environ.setdefault('OMP_WAIT_POLICY', 'PASSIVE')
    keep_freed_memory()


def keep_freed_memory() -> bool:
    """Raise glibc's mmap and trim thresholds; False where there is no glibc (musl, macOS)."""
    try:
        libc = ctypes.CDLL('libc.so.6')
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)
                and mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES))


def params_file_problem(argv: list[str]) -> str | None:
    """What is wrong with a ``--params-file`` of ``argv`` (missing, unreadable, not YAML), or
    None: said in one line before rcl parses it (rcl would log its own error first)."""
    for i, arg in enumerate(argv[:-1]):
        if arg != '--params-file':
            continue
        path = Path(argv[i + 1])
        if not path.is_file():
            return f'params file {path} does not exist'
        try:
            yaml.safe_load(path.read_text())
        except OSError as exc:
            return f'params file {path} cannot be read ({exc.strerror})'
        except yaml.YAMLError as exc:
            mark = getattr(exc, 'problem_mark', None)
            where = f' at line {mark.line + 1}' if mark is not None else ''
            return f'params file {path} is not valid YAML{where}: {getattr(exc, "problem", exc)}'
    return None


def one_line(exc: BaseException) -> str:
    """An exception as one line: its type and the first line of its message."""
    text = str(exc).strip().splitlines()
    return f'{type(exc).__name__}: {text[0] if text else ""}'.rstrip(': ')


def shut_down_quietly(steps: list[Any]) -> None:
    """Run the shutdown steps to the end, whatever signals come in.

    ``ros2 launch`` forwards Ctrl-C to the node, and the terminal sends it too: the second
    SIGINT lands here. It is ignored from now on (each step is short: the worker joins within
    5 s), so no KeyboardInterrupt traceback is printed from the cleanup.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    for step in steps:
        try:
            step()
        except KeyboardInterrupt:
            pass
        except Exception as exc:  # noqa: BLE001 - shutting down anyway: one line, go on
            print(f'localizer: during shutdown: {one_line(exc)}', file=sys.stderr)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # rclpy may have restored its handler
