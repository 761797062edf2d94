"""ament_python build of bevrender_ros (colcon build) and the virtual environment's install."""

from glob import glob
import os

from setuptools import find_packages, setup

package_name = 'bevrender_ros'


def share(folder: str, pattern: str) -> tuple[str, list[str]]:
    """One data_files entry: files matching ``folder/pattern`` -> ``share/<pkg>/folder``."""
    files = [f for f in sorted(glob(os.path.join(folder, pattern))) if os.path.isfile(f)]
    return (os.path.join('share', package_name, folder), files)


setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        share('config', '*'),
        share('launch', '*.launch.py'),
        share('models', '*'),
        share('data/orthophotos', '*'),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='bevrender_ros developers',
    maintainer_email='bevrender-ros@example.org',
    description='BEVRender cross-view localization against an aerial map, as a ROS 2 node.',
    license='MIT',
    tests_require=['pytest'],
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'localizer = bevrender_ros.node:main',
            'bevrender = bevrender_ros.cli:main',
        ],
    },
)
