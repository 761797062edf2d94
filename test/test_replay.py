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


def test_interrupted_replay_reports_what_it_played_and_leaks_no_legacy_remaps(
        tiny_world: Path) -> None:
    import select
    import signal
    replay = subprocess.Popen([str(VENV_BIN / 'bevrender'), 'replay', str(tiny_world / 'bag'),
                               '--rate', '0.5', '--delay', '0', '--topics', CAMERA,
                               '/vio/odom', '--remap', f'{CAMERA}:=/elsewhere/image'],
                              env=ros_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              text=True)
    try:
        # Start-up (slow on a loaded machine), then 3 s of the 12 s recording at half speed.
        lines = []
        deadline = time.monotonic() + 120.0
        while not any('playing' in line for line in lines) and time.monotonic() < deadline:
            ready, _, _ = select.select([replay.stdout], [], [], 1.0)
            if ready:
                line = replay.stdout.readline()
                if not line:
                    break
                lines.append(line)
        assert any('playing' in line for line in lines), ''.join(lines)
        time.sleep(3.0)
        assert replay.poll() is None, ''.join(lines) + replay.communicate()[0]
        replay.send_signal(signal.SIGINT)
        out = ''.join(lines) + replay.communicate(timeout=30)[0]
    finally:
        if replay.poll() is None:
            replay.kill()
    total = len(bag_messages(tiny_world / 'bag', [CAMERA, '/vio/odom']))
    played = [line for line in out.splitlines() if 'played ' in line and 'messages' in line]
    assert played, out
    count = int(played[-1].split('played ')[1].split()[0])
    assert 0 < count < total, out
    assert 'deprecated' not in out.lower() and 'Traceback' not in out, out
