"""``bevrender calibrate``: the rig file from a recording's camera_info and /tf_static."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bevrender_ros.calibrate import rig_from_recording
from bevrender_ros.calibration import load_cameras
from bevrender_ros.cli import main
from bevrender_ros.geometry import camera_mount, PinholeCamera
from bevrender_ros.sim import bagwriter as bw


def test_calibrate_round_trips_the_simulators_cameras_yaml(tiny_world: Path,
                                                           tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]
                                                           ) -> None:
    out = tmp_path / 'cameras.yaml'
    assert main(['calibrate', '--bag', str(tiny_world / 'bag'), '--out', str(out)]) == 0
    assert 'wrote' in capsys.readouterr().out
    expected, got = load_cameras(tiny_world / 'cameras.yaml'), load_cameras(out)
    assert [(c.name, c.topic, c.frame_id, c.width, c.height) for c in got] == \
        [(c.name, c.topic, c.frame_id, c.width, c.height) for c in expected]
    for a, b in zip(got, expected):
        np.testing.assert_allclose(a.K, b.K, atol=1e-9)
        np.testing.assert_allclose(a.T_base_cam, b.T_base_cam, atol=1e-8)
    # The file itself is the simulator's, byte for byte (both written by save_cameras).
    assert out.read_text() == (tiny_world / 'cameras.yaml').read_text()
    # It does not overwrite unless told to.
    assert main(['calibrate', '--bag', str(tiny_world / 'bag'), '--out', str(out)]) == 2
    assert main(['calibrate', '--bag', str(tiny_world / 'bag'), '--out', str(out), '--force',
                 '--order', 'right,front,left']) == 0
    assert [c.name for c in load_cameras(out)] == ['right', 'front', 'left']


def _bag(path: Path, cameras: list[PinholeCamera], tf_static: list[tuple[str, str, np.ndarray]],
         distortion: float = 0.0) -> Path:
    """A recording with the camera_info of ``cameras`` and the given /tf_static edges."""
    with bw.BagWriter(path, cameras) as writer:
        for cam in cameras:
            info = bw.camera_info_msg(1000, cam)
            info.d[0] = distortion
            writer.write(bw.info_topic(cam), 1000, bw.serialize(info, bw.CAMERA_INFO))
        edges = [PinholeCamera(child, 1, 1, np.eye(3), t, '', child)
                 for _parent, child, t in tf_static]
        msg = bw.tf_static_msg(0, edges)
        for edge, (parent, _, _) in zip(msg.transforms, tf_static):
            edge.header.frame_id = parent
        writer.write(bw.TOPIC_TF_STATIC, 0, bw.serialize(msg, bw.TF_MESSAGE))
    return path


def test_mounts_are_composed_along_the_tf_tree_and_gaps_are_named(tmp_path: Path) -> None:
    k = np.array([[200.0, 0, 160], [0, 200.0, 100], [0, 0, 1]])
    optical = camera_mount([0.1, 0.0, 0.0], 0.0, 0.2)  # mount -> optical frame
    mount = camera_mount([1.0, 0.5, 1.5], 0.3, 0.0)
    mount[:3, :3] = np.eye(3)  # a plain translated mount frame
    cam = PinholeCamera('front', 320, 200, k, mount @ optical, 'cam_front/image_raw',
                        'cam_front_optical')
    bag = _bag(tmp_path / 'two_hops', [cam], [('base_link', 'cam_mount', mount),
                                              ('cam_mount', 'cam_front_optical', optical)])
    (got,) = rig_from_recording(bag)
    np.testing.assert_allclose(got.T_base_cam, mount @ optical, atol=1e-9)
    assert (got.name, got.topic) == ('front', 'cam_front/image_raw')
    broken = _bag(tmp_path / 'gap', [cam], [('cam_mount', 'cam_front_optical', optical)])
    assert main(['calibrate', '--bag', str(broken), '--out', str(tmp_path / 'c.yaml')]) == 2
    with pytest.raises(ValueError, match='no /tf_static path from base_link to cam_front_optical'):
        rig_from_recording(broken)
    distorted = _bag(tmp_path / 'distorted', [cam], [('base_link', 'cam_front_optical',
                                                      mount @ optical)], distortion=-0.2)
    with pytest.raises(ValueError, match='distortion .* --use-p'):
        rig_from_recording(distorted)
    (rectified,) = rig_from_recording(distorted, use_p=True)
    np.testing.assert_allclose(rectified.K, k)
