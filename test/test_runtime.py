"""Process settings made at start-up by the node and the ``bevrender`` command."""

from __future__ import annotations

import os
import subprocess
import sys

from bevrender_ros.runtime import configure_process, keep_freed_memory


def test_glibc_keeps_freed_memory() -> None:
    assert keep_freed_memory() is True          # this package's targets are glibc Linux


def test_openmp_policy_default_and_user_choice(monkeypatch) -> None:
    monkeypatch.delenv('OMP_WAIT_POLICY', raising=False)
    configure_process()
    assert os.environ['OMP_WAIT_POLICY'] == 'PASSIVE'
    monkeypatch.setenv('OMP_WAIT_POLICY', 'ACTIVE')
    configure_process()
    assert os.environ['OMP_WAIT_POLICY'] == 'ACTIVE'


def test_entry_points_configure_before_torch_is_imported() -> None:
    """libgomp reads OMP_WAIT_POLICY once, when torch loads: the entry modules must not."""
    code = ('import sys, bevrender_ros.node, bevrender_ros.cli; '
            'print("torch" in sys.modules)')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == 'False'
