"""package.xml is valid format 3 for colcon/rosdep and agrees with setup.py."""
from __future__ import annotations

import importlib.metadata as metadata
from pathlib import Path

from catkin_pkg.package import parse_package

REPO = Path(__file__).resolve().parent.parent
RUNTIME = {'rclpy', 'builtin_interfaces', 'geometry_msgs', 'sensor_msgs', 'nav_msgs',
           'trajectory_msgs', 'std_msgs', 'diagnostic_msgs', 'rosgraph_msgs',
           'ament_index_python', 'launch', 'launch_ros', 'python3-numpy', 'python3-yaml',
           'python3-matplotlib', 'python3-rosbags-pip', 'python3-mcap-pip'}


def test_package_xml() -> None:
    warnings: list[str] = []
    package = parse_package(str(REPO / 'package.xml'), warnings=warnings)
    package.validate(warnings=warnings)
    assert warnings == []
    assert (package.name, package.package_format) == ('formation_ros', 3)
    assert package.get_build_type() == 'ament_python'
    assert package.licenses == ['Apache-2.0']
    assert {d.name for d in package.exec_depends} == RUNTIME
    assert {d.name for d in package.test_depends} >= {'python3-pytest', 'python3-hypothesis'}
    assert package.version == metadata.version('formation_ros')
    assert (REPO / 'resource' / 'formation_ros').is_file()
