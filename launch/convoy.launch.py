"""Start a convoy: the reference trajectory, the leader, one follower per further robot
and, with sim:=true (the default), one simulated Khepera per robot.

    ros2 launch formation_ros convoy.launch.py                      # simulated convoy
    ros2 launch formation_ros convoy.launch.py sim:=false           # real robots + mocap
    ros2 launch formation_ros convoy.launch.py params_file:=my.yaml trajectory:=lemniscate
    ros2 launch formation_ros convoy.launch.py trajectory:=waypoints waypoints_file:=path.yaml
    ros2 launch formation_ros convoy.launch.py use_sim_time:=true clock_speed:=4.0
    ros2 launch formation_ros convoy.launch.py lab:=true            # real-lab streams
    ros2 launch formation_ros convoy.launch.py host:=true           # robots in one process

The nodes and their parameters come from formation_ros.convoy.plan.convoy_plan, the same
plan the `convoy` runner runs: the robots from the params file's `robots` (robots[0]
leads), every node the params file and then its own overrides (index, use_sim_time, the
trajectory's defaults such as the lemniscate's delay_a). use_sim_time:=true also starts
`sim_clock`, which publishes /clock at clock_speed x real time in lock step with the
robots. host:=true runs every robot node in one `robot_host` process (same node names and
parameters; it is not renamed, as a rename would apply to every node it hosts). With
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and more than 32 processes every node
also gets the package's Fast DDS profile (formation_ros.convoy.dds).
"""
from __future__ import annotations

import os
from typing import Any

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from formation_ros.paths import config_file
from formation_ros.convoy.plan import PACKAGE, ClockOptions, convoy_plan


def _is_true(text: str) -> bool:
    return text.strip().lower() in ('true', '1', 'yes', 'on')


def _nodes(context: Any) -> list[Node]:
    def arg(name: str) -> str:
        return LaunchConfiguration(name).perform(context)

    sim_time = _is_true(arg('use_sim_time'))
    plan = convoy_plan(params_file=arg('params_file'), trajectory=arg('trajectory') or None,
                       sim=_is_true(arg('sim')), use_sim_time=sim_time,
                       clock=ClockOptions(speed=float(arg('clock_speed'))) if sim_time else None,
                       waypoints_file=arg('waypoints_file') or None,
                       lab=_is_true(arg('lab')), host=_is_true(arg('host')))
    env = plan.extra_env(os.environ) or None
    return [Node(package=PACKAGE, executable=n.exe, output='screen',
                 **({} if n.exe == 'robot_host' else {'name': n.name}),
                 parameters=([] if n.exe == 'sim_clock' else [plan.params_file])
                 + [plan.parameters(n)],
                 additional_env=env)
            for n in plan.nodes]


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription([
        DeclareLaunchArgument('sim', default_value='true', choices=['true', 'false'],
                              description='start a simulated Khepera per robot'),
        DeclareLaunchArgument('params_file', default_value=str(config_file('convoy.yaml')),
                              description='ROS 2 params file given to every node'),
        DeclareLaunchArgument('trajectory', default_value='',
                              description="circle | lemniscate | waypoints; '' = the params file's"),
        DeclareLaunchArgument('waypoints_file', default_value='',
                              description="waypoint file for trajectory:=waypoints; '' = the "
                              "params file's, else the package's example"),
        DeclareLaunchArgument('use_sim_time', default_value='false', choices=['true', 'false'],
                              description='run every node on /clock, published by sim_clock'),
        DeclareLaunchArgument('clock_speed', default_value='1.0',
                              description='simulated seconds per wall second (use_sim_time)'),
        DeclareLaunchArgument('lab', default_value='false', choices=['true', 'false'],
                              description='real-lab streams: khepera_sim stream:=lab, robots on '
                                          'the robust estimator, speed_law:=aligned'),
        DeclareLaunchArgument('host', default_value='false', choices=['true', 'false'],
                              description='every robot node in one robot_host process'),
        OpaqueFunction(function=_nodes),
    ])
