"""``bevrender demo``: the world it caches, the node's parameters, and one short run end to end.

The end-to-end case runs what ``make demo`` runs (world generation, the node and the replayer
over DDS, the offline baseline beside them, the table and the figure) on a 45-frame world
(30 s: the demo exits 1 when the node published no fix, and the shipped network's first
fixes on the demo world come after about 20 s).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
import subprocess

import numpy as np
import pytest

from bevrender_ros import demo
from bevrender_ros.calibration import load_cameras
from bevrender_ros.geometry import SE2
from bevrender_ros.recording import read_frames, RecordingTopics
from bevrender_ros.world_folder import WorldFolder
from test.conftest import VENV_BIN


def test_a_cached_world_is_reused_only_when_made_with_the_demo_settings() -> None:
    meta = {'seed': 7, 'frames': 300, 'vio': {'drift_percent': 2.0},
            'timing': {'camera_rate_hz': 1.5}, 'image_format': 'jpeg'}
    assert demo._world_settings(meta) == (7, 300, 2.0, 1.5, 'jpeg')
    # A world of an older demo (raw images at 3 Hz) differs, so it is made anew.
    old = {'seed': 7, 'frames': 600, 'vio': {'drift_percent': 2.0},
           'timing': {'camera_rate_hz': 3.0}}
    assert demo._world_settings(old) == (7, 600, 2.0, 3.0, 'raw')


def test_the_node_reads_a_jpeg_world_over_compressed_transport(tmp_path: Path) -> None:
    (tmp_path / 'world.yaml').write_text('image_format: jpeg\n')
    values = demo._node_values(tmp_path, 'bevrender', 'model.pt', SE2(1.0, 2.0, 0.5), 5 * 10**9)
    assert values['image_transport'] == 'compressed'
    assert values['initial_pose'] == [1.0, 2.0, 0.5] and values['initial_pose_stamp'] == 5.0
    (tmp_path / 'world.yaml').write_text('image_format: raw\n')
    assert demo._node_values(tmp_path, 'ipm', '', SE2(), 0)['image_transport'] == 'raw'


def test_demo_runs_the_network_node_with_ipm_beside_it_and_writes_table_and_figure(
        tmp_path: Path) -> None:
    pytest.importorskip('rclpy')
    world = tmp_path / 'world'
    env = dict(os.environ)
    env.pop('ROS_DOMAIN_ID', None)
    cmd = [str(VENV_BIN / 'bevrender'), 'demo', '--world', str(world), '--frames', '45']
    run = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=540)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    assert 'generating a synthetic world' in run.stdout
    for row in ('node fixes (bevrender)', 'node filtered (bevrender)', 'ipm filtered (offline)',
                'VIO alone'):
        assert row in run.stdout
    results = json.loads((world / 'demo_results' / 'demo_results.json').read_text())
    summary = results['summary']
    # The node localized every frame of the queue; the baseline and VIO cover every frame.
    assert summary['node filtered (bevrender)']['estimates'] == 45
    assert summary['ipm filtered (offline)']['estimates'] == 45
    assert summary['VIO alone']['estimates'] == 45
    assert results['diagnostics']['frames_processed'] == '45'
    assert results['world']['frames'] == 45 and results['world']['image_format'] == 'jpeg'
    assert results['provenance']['git_revision']
    assert (world / 'demo_results' / 'demo_trajectory.png').stat().st_size > 10_000
    # The world: JPEG images at the demo's camera rate (simulate --camera-rate).
    meta = WorldFolder(world).meta()
    assert meta['image_format'] == 'jpeg'
    assert meta['timing']['camera_rate_hz'] == demo.DEMO_CAMERA_RATE_HZ
    frames = list(read_frames(world / 'bag', RecordingTopics.for_rig(
        load_cameras(world / 'cameras.yaml'))))
    spacing_s = np.diff([f.stamp_ns for f in frames]) * 1e-9
    np.testing.assert_allclose(spacing_s, 1.0 / demo.DEMO_CAMERA_RATE_HZ, atol=0.01)
    # A second run finds the world it made and reuses it.
    again = subprocess.run(cmd + ['--no-baseline'], env=env, capture_output=True, text=True,
                           timeout=540)
    assert again.returncode == 0 and 'using the cached world' in again.stdout
