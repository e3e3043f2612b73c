"""package.xml is valid format 3 for colcon/rosdep, agrees with setup.py, declares exactly
the ROS packages the code imports, and names only rosdep keys that exist."""
from __future__ import annotations

import ast
import importlib.metadata as metadata
import sys
from pathlib import Path

from catkin_pkg.package import parse_package

REPO = Path(__file__).resolve().parent.parent
SOURCES = [REPO / 'formation_ros', REPO / 'launch']

#: top-level modules that are not ROS packages -> the rosdep key that provides them
PIP_MODULES = {
    'numpy': 'python3-numpy',
    'yaml': 'python3-yaml',
    'matplotlib': 'python3-matplotlib',
    'rosbags': 'python3-rosbags-pip',
    'ruamel': 'python3-rosbags-pip',      # ruamel.yaml comes with rosbags (its dependency)
    'mcap': 'mcap-ros2-support',          # mcap-ros2-support depends on mcap
}

#: rosdep keys known to exist in ros/rosdistro's rosdep/python.yaml:
#: - python3-numpy, python3-yaml, python3-matplotlib, python3-pytest, python3-hypothesis,
#:   python3-pytest-timeout: read in rosdep/python.yaml at commit
#:   000730dc5f916eb05b15d3f183bd1c17bf1b4722;
#: - python3-rosbags-pip: added by ros/rosdistro pull request #37795 ("Add
#:   python3-rosbags-pip", merged, 2023-06-26; newer than that snapshot);
#: - mcap-ros2-support: the pip key (PyPI mcap-ros2-support, which pulls in mcap) added by
#:   ros/rosdistro pull request #36081 ("Python: Add MCAP ROS 2 support python package",
#:   merged, 2023-02-09), named so in ros-tooling/nodl pull request #83's package.xml
#:   (2026-07) and found by rosdep on a lab PC (issue 11). rosdistro has no
#:   python3-mcap-pip (issue 11: "Cannot locate rosdep definition for [python3-mcap-pip]").
KNOWN_ROSDEP_KEYS = {
    'python3-numpy', 'python3-yaml', 'python3-matplotlib', 'python3-pytest',
    'python3-hypothesis', 'python3-pytest-timeout', 'python3-rosbags-pip', 'mcap-ros2-support',
}


def package():
    warnings: list[str] = []
    pkg = parse_package(str(REPO / 'package.xml'), warnings=warnings)
    pkg.validate(warnings=warnings)
    assert warnings == []
    return pkg


def imported_top_level() -> dict[str, set[str]]:
    """Every absolute import's top-level name in the package and the launch file -> the
    files that import it (function-level imports included)."""
    names: dict[str, set[str]] = {}
    files = [p for src in SOURCES for p in sorted(src.rglob('*.py'))]
    assert len(files) > 20, files
    for path in files:
        for node in ast.walk(ast.parse(path.read_text(encoding='utf-8'), str(path))):
            if isinstance(node, ast.Import):
                found = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                found = [node.module]
            else:
                continue
            for name in found:
                names.setdefault(name.split('.')[0], set()).add(str(path.relative_to(REPO)))
    return names


def ros_imports() -> dict[str, set[str]]:
    """The imported names that are ROS packages: not the stdlib, not this package, not a
    pip dependency of :data:`PIP_MODULES`."""
    return {name: files for name, files in imported_top_level().items()
            if name not in sys.stdlib_module_names and name != 'formation_ros'
            and name not in PIP_MODULES}


def test_package_xml() -> None:
    pkg = package()
    assert (pkg.name, pkg.package_format) == ('formation_ros', 3)
    assert pkg.get_build_type() == 'ament_python'
    assert pkg.licenses == ['Apache-2.0']
    assert {d.name for d in pkg.test_depends} >= {'python3-pytest', 'python3-hypothesis'}
    assert pkg.version == metadata.version('formation_ros')
    assert (REPO / 'resource' / 'formation_ros').is_file()


def test_exec_depends_are_what_the_code_imports() -> None:
    declared = {d.name for d in package().exec_depends}
    imports = ros_imports()
    used_pip = {PIP_MODULES[n] for n in imported_top_level() if n in PIP_MODULES}
    missing = {n: sorted(f) for n, f in imports.items() if n not in declared}
    assert not missing, f'imported but not an exec_depend of package.xml: {missing}'
    missing_pip = used_pip - declared
    assert not missing_pip, f'pip dependencies missing from package.xml: {missing_pip}'
    unused = declared - set(imports) - used_pip
    assert not unused, f'exec_depends nothing imports: {sorted(unused)}'
    # the ones issue 11 found missing, and the ones the nodes cannot run without
    assert {'std_srvs', 'rcl_interfaces', 'rclpy', 'launch', 'launch_ros'} <= declared


def test_rosdep_keys_exist() -> None:
    pkg = package()
    ros_packages = set(ros_imports())
    keys = {d.name for d in pkg.exec_depends + pkg.test_depends + pkg.build_depends
            + pkg.buildtool_depends}
    unknown = sorted(k for k in keys if k not in ros_packages and k not in KNOWN_ROSDEP_KEYS)
    assert not unknown, (f'{unknown}: neither a ROS package the code imports nor a rosdep '
                         'key known to exist (add it to KNOWN_ROSDEP_KEYS with its source)')
