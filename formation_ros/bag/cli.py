"""Command-line helpers shared by the bag executables (no rclpy)."""

from __future__ import annotations

from typing import Sequence


def split_ros_args(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """Split ``argv`` into (our flags, ROS arguments).

    ROS arguments run from ``--ros-args`` to a standalone ``--`` (or the end). Our flags are
    everything else. rclpy's ``remove_ros_args`` is not used for this because it also takes
    any ``FROM:=TO`` token as a (deprecated) global remap rule, which would swallow
    ``replay --remap /Robot_1/pose:=/vrpn_mocap/khepera0/pose``.
    """
    ours: list[str] = []
    ros: list[str] = []
    inside = False
    for arg in argv:
        if arg == '--ros-args':
            inside = True
            ros.append(arg)
        elif inside and arg == '--':
            inside = False
        elif inside:
            ros.append(arg)
        else:
            ours.append(arg)
    return ours, ros
