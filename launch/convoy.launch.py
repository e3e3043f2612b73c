"""Start a convoy: the reference trajectory, the leader, one follower per further robot
and, with sim:=true (the default), one simulated Khepera per robot.

    ros2 launch formation_ros convoy.launch.py                      # simulated convoy
    ros2 launch formation_ros convoy.launch.py sim:=false           # real robots + mocap
    ros2 launch formation_ros convoy.launch.py params_file:=my.yaml trajectory:=lemniscate
    ros2 launch formation_ros convoy.launch.py lab:=true            # real-lab streams (below)

The robots come from the `robots` parameter of the params file (robots[0] leads).
Every node gets the params file, then its own overrides (index, use_sim_time).
With ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and more than 32 processes (a simulated
convoy of 16 robots has 33) every node also gets the package's Fast DDS profile
(formation_ros.tools.dds), unless a profile is already chosen: without it only the first
32 processes of a domain on one machine discover each other.
lab:=true (formation_ros.tools.lab, as `convoy --lab`): the simulated robots on the `lab`
stream model with odometry on /<name>/odom, the robots on the robust heading estimator fed
that odometry (with sim:=false: your robots' odometry on that topic).
"""
from __future__ import annotations

import os
from typing import Any

import yaml
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from formation_ros.paths import config_file
from formation_ros.tools import lab as lab_streams
from formation_ros.tools.dds import PROFILE_VARS, localhost_profile_env

PACKAGE = 'formation_ros'


def robots_in(params_file: str) -> list[str]:
    """The `robots` list of a ROS 2 params file (any node section, `/**` first)."""
    with open(params_file, encoding='utf-8') as f:
        sections: dict[str, Any] = yaml.safe_load(f) or {}
    ordered = sorted(sections.items(), key=lambda item: item[0] != '/**')
    for _, section in ordered:
        robots = ((section or {}).get('ros__parameters') or {}).get('robots')
        if robots:
            return [str(name) for name in robots]
    raise ValueError(f'{params_file}: no ros__parameters.robots list')


def _is_true(text: str) -> bool:
    return text.strip().lower() in ('true', '1', 'yes', 'on')


def _nodes(context: Any) -> list[Node]:
    params_file = LaunchConfiguration('params_file').perform(context)
    trajectory = LaunchConfiguration('trajectory').perform(context)
    sim = _is_true(LaunchConfiguration('sim').perform(context))
    common = {'use_sim_time': _is_true(LaunchConfiguration('use_sim_time').perform(context))}
    robots = robots_in(params_file)
    lab = _is_true(LaunchConfiguration('lab').perform(context))
    robot_lab = dict(lab_streams.ROBOT_PARAMS) if lab else {}
    sim_lab = dict(lab_streams.SIM_PARAMS) if lab else {}
    env = dict(os.environ)
    processes = 1 + len(robots) * (2 if sim else 1)
    profile = localhost_profile_env(env, participants=processes)
    extra_env = {PROFILE_VARS[0]: profile} if profile else None

    def node(executable: str, name: str, **overrides: Any) -> Node:
        return Node(package=PACKAGE, executable=executable, name=name, output='screen',
                    parameters=[params_file, {**common, **overrides}],
                    additional_env=extra_env)

    reference = {'trajectory': trajectory} if trajectory else {}
    nodes = [node('trajectory', 'trajectory', **reference),
             node('leader', 'leader', index=0, **robot_lab)]
    nodes += [node('follower', f'follower_{j}', index=j, **robot_lab) for j in range(1, len(robots))]
    if sim:
        nodes += [node('khepera_sim', f'khepera_sim_{j}', index=j, **sim_lab)
                  for j in range(len(robots))]
    return nodes


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription([
        DeclareLaunchArgument('sim', default_value='true', choices=['true', 'false'],
                              description='start a simulated Khepera per robot'),
        DeclareLaunchArgument('params_file', default_value=str(config_file('convoy.yaml')),
                              description='ROS 2 params file given to every node'),
        DeclareLaunchArgument('trajectory', default_value='',
                              description="circle | lemniscate | waypoints; '' = the params file's"),
        DeclareLaunchArgument('use_sim_time', default_value='false', choices=['true', 'false'],
                              description='run every node on /clock'),
        DeclareLaunchArgument('lab', default_value='false', choices=['true', 'false'],
                              description='real-lab streams: khepera_sim stream:=lab, robots on '
                                          'the robust estimator with /<name>/odom'),
        OpaqueFunction(function=_nodes),
    ])
