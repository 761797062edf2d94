"""``bevrender replay`` over real DDS: it waits for the subscribers it is told to wait for."""

from __future__ import annotations

from pathlib import Path
import subprocess
import time

from test.ros_harness import bag_messages, Peer, ros_env, VENV_BIN

CAMERA = '/cam_front/image_raw'


def _replay(world: Path, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen([str(VENV_BIN / 'bevrender'), 'replay', str(world / 'bag'),
                             '--rate', '6', '--topics', CAMERA, '/vio/odom', *extra],
                            env=ros_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)


def test_replay_waits_for_a_late_subscriber_and_delivers_every_frame(tiny_world: Path) -> None:
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image
    expected = len(bag_messages(tiny_world / 'bag', [CAMERA]))
    # The replayer starts first and must hold its messages until the subscriber exists.
    replay = _replay(tiny_world, '--wait-for', CAMERA, '--wait-timeout', '60', '--delay', '0.5')
    time.sleep(3.0)
    peer = Peer()
    try:
        peer.listen(CAMERA, Image, qos_profile_sensor_data)
        peer.spin_until(lambda: replay.poll() is not None, 120.0)
        peer.spin(1.0)
        out = replay.communicate(timeout=10)[0]
        assert replay.returncode == 0, out
        assert len(peer.received[CAMERA]) == expected, out
    finally:
        if replay.poll() is None:
            replay.kill()
        peer.close()


def test_replay_without_subscribers_warns_and_plays_anyway(tiny_world: Path) -> None:
    replay = _replay(tiny_world, '--wait-for', CAMERA, '/not/played', '--wait-timeout', '1',
                     '--delay', '0')
    out = replay.communicate(timeout=120)[0]
    assert replay.returncode == 0, out
    assert "not played, not waited for: ['/not/played']" in out
    assert f"no subscriber after 1 s on ['{CAMERA}']; playing anyway" in out
    assert 'played ' in out
