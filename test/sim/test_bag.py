"""The simulator's rosbag2: topics, types, counts, stamps, QoS, tf_static and camera_info."""

from __future__ import annotations

import math

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.interfaces import QosDurability, QosReliability
from simtest_utils import stamp_ns
import yaml

from bevrender_ros.calibration import load_cameras
from bevrender_ros.geometry import quaternion_from_rotation
from bevrender_ros.sim.bagwriter import TYPESTORE

CAMS = ('left', 'front', 'right')
EXPECTED_TYPES = {
    **{f'/cam_{c}/image_raw': 'sensor_msgs/msg/Image' for c in CAMS},
    **{f'/cam_{c}/camera_info': 'sensor_msgs/msg/CameraInfo' for c in CAMS},
    '/vio/odom': 'nav_msgs/msg/Odometry',
    '/ground_truth/pose': 'geometry_msgs/msg/PoseStamped',
    '/ground_truth/fix': 'sensor_msgs/msg/NavSatFix',
    '/tf_static': 'tf2_msgs/msg/TFMessage',
}


def test_topics_types_and_counts(offroad_world, offroad_bag):
    with AnyReader([offroad_world.bag_path], default_typestore=TYPESTORE) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
    assert types == EXPECTED_TYPES
    frames = offroad_world.frames
    for c in CAMS:
        assert len(offroad_bag[f'/cam_{c}/image_raw']) == frames
        assert len(offroad_bag[f'/cam_{c}/camera_info']) == frames
    n_odom = len(offroad_bag['/vio/odom'])
    assert n_odom >= 10 * offroad_world.duration_s
    assert len(offroad_bag['/ground_truth/pose']) == n_odom
    assert len(offroad_bag['/ground_truth/fix']) == n_odom
    assert len(offroad_bag['/tf_static']) == 1
    assert offroad_world.message_counts['/vio/odom'] == n_odom


def test_stamps_rates_and_sync(offroad_bag):
    stamps = {c: np.array([stamp_ns(m) for _, m in offroad_bag[f'/cam_{c}/image_raw']])
              for c in CAMS}
    for c in CAMS:
        period = np.diff(stamps[c]) * 1e-9
        assert np.all(np.abs(period - 1 / 3) < 0.01), period
    spread = np.ptp(np.stack([stamps[c] for c in CAMS]), axis=0) * 1e-6
    assert spread.max() < 6.0  # ms: the three cameras within a few ms
    assert spread.max() > 0.0  # ... but not identical (realistic jitter)
    odom = np.array([stamp_ns(m) for _, m in offroad_bag['/vio/odom']])
    assert np.all(np.diff(odom) > 0)
    assert 1e9 / np.median(np.diff(odom)) >= 10.0
    for topic, msgs in offroad_bag.items():
        log = np.array([t for t, _ in msgs])
        assert np.all(np.diff(log) >= 0), topic
        if topic != '/tf_static':
            hdr = np.array([stamp_ns(m) for _, m in msgs])
            assert np.all(np.diff(hdr) > 0), topic
            assert np.all(log >= hdr), topic  # recorded after stamping


def test_message_fields(offroad_world, offroad_bag):
    for c in CAMS:
        _, img = offroad_bag[f'/cam_{c}/image_raw'][0]
        assert img.encoding == 'rgb8' and img.step == 3 * img.width
        assert img.header.frame_id == f'cam_{c}_optical'
        assert len(img.data) == img.height * img.step
    _, odom = offroad_bag['/vio/odom'][-1]
    assert odom.header.frame_id == 'odom' and odom.child_frame_id == 'base_link'
    cov = np.asarray(odom.pose.covariance).reshape(6, 6)
    assert np.all(np.diag(cov) > 0) and np.allclose(cov, cov.T)
    assert odom.twist.twist.linear.x > 0.5  # driving forwards
    _, gt = offroad_bag['/ground_truth/pose'][0]
    assert gt.header.frame_id == 'map'
    q = gt.pose.orientation
    assert math.isclose(q.x ** 2 + q.y ** 2 + q.z ** 2 + q.w ** 2, 1.0, rel_tol=1e-9)
    _, fix = offroad_bag['/ground_truth/fix'][0]
    assert 40.0 < fix.latitude < 41.0 and -80.5 < fix.longitude < -79.5  # Pittsburgh
    assert fix.position_covariance_type == 2


def test_tf_static_and_camera_info_match_cameras_yaml(offroad_world, offroad_bag):
    cameras = load_cameras(offroad_world.cameras_path)
    _, tf = offroad_bag['/tf_static'][0]
    by_child = {t.child_frame_id: t for t in tf.transforms}
    assert set(by_child) == {f'cam_{c}_optical' for c in CAMS}
    for cam in cameras:
        t = by_child[cam.frame_id]
        assert t.header.frame_id == 'base_link'
        tr = t.transform.translation
        np.testing.assert_allclose([tr.x, tr.y, tr.z], cam.T_base_cam[:3, 3], atol=1e-9)
        r = t.transform.rotation
        q = np.array(quaternion_from_rotation(cam.T_base_cam[:3, :3]))
        assert abs(abs(np.dot(q, [r.x, r.y, r.z, r.w])) - 1.0) < 1e-6
        _, info = offroad_bag[f'/cam_{cam.name}/camera_info'][0]
        assert info.header.frame_id == cam.frame_id
        assert (info.width, info.height) == (cam.width, cam.height)
        np.testing.assert_allclose(np.asarray(info.k).reshape(3, 3), cam.K, atol=1e-9)
        p = np.asarray(info.p).reshape(3, 4)
        np.testing.assert_allclose(p[:, :3], cam.K, atol=1e-9)
        assert info.distortion_model == 'plumb_bob' and not np.any(info.d)
        # The stamp of each camera_info equals its image's.
        _, img = offroad_bag[f'/cam_{cam.name}/image_raw'][0]
        assert stamp_ns(info) == stamp_ns(img)


def test_offered_qos_profiles(offroad_world):
    meta = yaml.safe_load((offroad_world.bag_path / 'metadata.yaml').read_text())
    info = meta['rosbag2_bagfile_information']
    assert info['version'] == 9 and info['storage_identifier'] == 'mcap'
    with AnyReader([offroad_world.bag_path], default_typestore=TYPESTORE) as reader:
        qos = {c.topic: c.ext.offered_qos_profiles[0] for c in reader.connections}
    assert qos['/cam_front/image_raw'].reliability == QosReliability.BEST_EFFORT
    assert qos['/vio/odom'].reliability == QosReliability.RELIABLE
    assert qos['/tf_static'].durability == QosDurability.TRANSIENT_LOCAL
    assert qos['/tf_static'].reliability == QosReliability.RELIABLE


def test_world_yaml_describes_the_run(offroad_world):
    data = yaml.safe_load(offroad_world.world_path.read_text())
    assert data['generator'] == 'bevrender_ros.sim' and data['status'] == 'complete'
    assert data['preset'] == 'offroad' and data['seed'] == 3 and data['frames'] == 20
    assert data['topics'] == offroad_world.message_counts
    for key in ('map', 'trajectory', 'vio', 'timing', 'appearance', 'params', 'render'):
        assert key in data
    assert 0.01 <= abs(data['vio']['scale_error']) <= 0.03
    assert data['timing']['max_camera_spread_ms'] < 6.0
    # Defaults: raw images on the camera topics, the preset's drift model.
    assert data['image_format'] == 'raw' and data['vio']['drift_percent'] is None
    assert data['rig'][0]['topic'] == '/cam_left/image_raw'
    assert data['bag_bytes'] == offroad_world.bag_bytes > 0
