"""Launch the bevrender_ros localizer with a parameter file.

    ros2 launch bevrender_ros localizer.launch.py params_file:=/path/localizer.yaml \
        use_sim_time:=true namespace:=vehicle

Topics are relative, so a namespace or remappings (e.g. ``cam_front/image_raw:=/front/image``)
connect the node to any camera driver.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description() -> LaunchDescription:
    """Declare the standard arguments and start one localizer node."""
    default_params = os.path.join(get_package_share_directory('bevrender_ros'), 'config',
                                  'localizer.yaml')
    return LaunchDescription([
        DeclareLaunchArgument('params_file', default_value=default_params,
                              description='YAML file with the localizer parameters'),
        DeclareLaunchArgument('use_sim_time', default_value='false',
                              description='Use /clock (bag replay) instead of the wall clock'),
        DeclareLaunchArgument('namespace', default_value='',
                              description='Namespace for the node and its relative topics'),
        DeclareLaunchArgument('log_level', default_value='info', description='Logging level'),
        Node(
            package='bevrender_ros',
            executable='localizer',
            name='localizer',
            namespace=LaunchConfiguration('namespace'),
            output='screen',
            parameters=[LaunchConfiguration('params_file'),
                        {'use_sim_time': LaunchConfiguration('use_sim_time')}],
            arguments=['--ros-args', '--log-level', LaunchConfiguration('log_level')],
        ),
    ])
