"""Launch the bevrender_ros localizer with a parameter file.

    ros2 launch bevrender_ros localizer.launch.py params_file:=/path/localizer.yaml \
        namespace:=ugv use_sim_time:=true \
        remappings:="cam_front/image_raw:=/front/image vio/odom:=/vio/odometry" \
        map_path:=/data/site/map.tif cameras_file:=/data/site/cameras.yaml

The shipped parameter files are keyed ``/**:``, so they apply under any ``namespace``.
Topics are relative: under ``namespace:=ugv`` the node reads ``/ugv/cam_front/image_raw`` and
``/ugv/vio/odom`` unless ``remappings`` points them elsewhere. Paths may be absolute,
``package://PKG/PATH`` or relative (working directory, else the package share). Arguments and
their handling: :mod:`bevrender_ros.launch_args`. Replaying a recording into it:
``bevrender replay BAG --clock --wait-for /ugv/cam_front/image_raw ...`` (README "The node").
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

from bevrender_ros.launch_args import ARGUMENTS, node_options


def _start_localizer(context, *args, **kwargs):
    """Start the node once the launch arguments are known (remappings are parsed here)."""
    values = {name: LaunchConfiguration(name).perform(context) for name, _, _ in ARGUMENTS}
    options = node_options(values)
    params_file, overrides = options['parameters']
    # Strings stay strings (launch_ros would read a path like "2024" as a number).
    options['parameters'] = [params_file, {
        name: ParameterValue(value, value_type=str) if isinstance(value, str) else value
        for name, value in overrides.items()}]
    return [Node(**options)]


def generate_launch_description() -> LaunchDescription:
    """Declare the arguments of :data:`bevrender_ros.launch_args.ARGUMENTS`, start one node."""
    return LaunchDescription([
        *(DeclareLaunchArgument(name, default_value=default, description=description)
          for name, default, description in ARGUMENTS),
        OpaqueFunction(function=_start_localizer),
    ])
