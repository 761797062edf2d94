"""The ``localizer`` ROS 2 node (rclpy). Thin layer over :mod:`bevrender_ros.localizer`."""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``localizer`` executable."""
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(
        prog='localizer',
        description='BEVRender localizer node: subscribes to three camera topics and vio/odom, '
                    'publishes ~/pose_fix, ~/pose_fix_cov, ~/match_score, ~/bev_image and '
                    '/diagnostics. Run it as: ros2 run bevrender_ros localizer --ros-args '
                    '--params-file config/localizer.yaml')
    parser.parse_known_args([a for a in argv if a in ('-h', '--help')])
    print('localizer: the ROS 2 node is not built yet (tracked in the node issue); use '
          '`bevrender evaluate` for offline localization of a recording.', file=sys.stderr)
    return 1


if __name__ == '__main__':
    sys.exit(main())
