"""Start-up and shutdown as a new user meets them: a missing or broken params file, and Ctrl-C
under ``ros2 launch`` (which delivers SIGINT twice): one clean line and an exit code, never a
traceback."""

from __future__ import annotations

from pathlib import Path
import signal
import subprocess
import time

import pytest

from test.ros_harness import ros_env, start_node, VENV_BIN

pytest.importorskip('rclpy')


def run_localizer(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(VENV_BIN / 'localizer'), *args], env=ros_env(),
                          capture_output=True, text=True, timeout=120)


def test_a_missing_params_file_is_one_line_and_exit_code_2(tmp_path: Path) -> None:
    result = run_localizer('--ros-args', '--params-file', str(tmp_path / 'nope.yaml'))
    out = (result.stdout + result.stderr).strip()
    assert result.returncode == 2, out
    assert out == f'localizer: cannot start: params file {tmp_path / "nope.yaml"} does not exist'


def test_a_params_file_rcl_cannot_parse_is_one_line_and_exit_code_2(tmp_path: Path) -> None:
    broken = tmp_path / 'broken.yaml'
    broken.write_text('localizer:\n  ros__parameters:\n    search_m: [1, 2\n')
    result = run_localizer('--ros-args', '--params-file', str(broken))
    out = (result.stdout + result.stderr).strip()
    assert result.returncode == 2, out
    assert 'Traceback' not in out and out.startswith('localizer: cannot start: '), out
    assert len(out.splitlines()) == 1, out


@pytest.mark.parametrize('gap_s', [0.0, 0.02, 0.2])
def test_sigint_twice_shuts_down_cleanly(tiny_world: Path, tmp_path: Path, gap_s: float) -> None:
    node = start_node(tmp_path, map_path=str(tiny_world / 'map.tif'),
                      cameras_file=str(tiny_world / 'cameras.yaml'))
    log = tmp_path / 'node.log'
    end = time.monotonic() + 60
    while 'localizer ready' not in log.read_text() and time.monotonic() < end:
        assert node.poll() is None, log.read_text()
        time.sleep(0.1)
    time.sleep(0.5)
    node.send_signal(signal.SIGINT)
    time.sleep(gap_s)
    if node.poll() is None:
        node.send_signal(signal.SIGINT)
    try:
        code = node.wait(timeout=30)
    except subprocess.TimeoutExpired:
        node.kill()
        raise
    text = log.read_text()
    assert code == 0, text
    assert 'Traceback' not in text and 'KeyboardInterrupt' not in text, text
