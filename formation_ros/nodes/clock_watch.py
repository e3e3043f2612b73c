"""A node on simulated time tells whether anything drives it: :func:`watch_clock`.

With ``use_sim_time:=true`` and nothing publishing ``/clock`` a node's time stands still at
zero, so it never steps and never reports: the convoy waits silently. :func:`watch_clock`
(called by :func:`formation_ros.nodes.runtime.run` for every node) looks once, after
:data:`CLOCK_WAIT` wall seconds, and logs one line: a warning naming the topic if it has
no publisher and the node's time has not moved, else the number of publishers.
"""
from __future__ import annotations

from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from ..contract import CLOCK_TOPIC

#: wall seconds a node on simulated time waits for a /clock publisher before it warns
CLOCK_WAIT = 2.0


def watch_clock(node: Node, after: float = CLOCK_WAIT) -> None:
    """On simulated time: one log line ``after`` wall seconds from now saying whether
    anything publishes /clock. Nothing on wall time."""
    try:
        if not node.get_parameter('use_sim_time').value:
            return
    except Exception:  # noqa: BLE001 - a node without the parameter is on wall time
        return
    clock = node.get_clock()
    timer = []

    def check() -> None:
        node.destroy_timer(timer[0])          # once
        publishers = node.count_publishers(CLOCK_TOPIC)
        if publishers == 0 and clock.now().nanoseconds == 0:
            node.get_logger().warning(
                f'use_sim_time is true but nothing publishes {CLOCK_TOPIC} after {after:g} s '
                "(wall): this node's time stands still, so it does nothing. Start a clock: "
                'sim_clock, `ros2 launch formation_ros convoy.launch.py use_sim_time:=true` '
                'or `ros2 bag play --clock`; or run with use_sim_time:=false')
        else:
            node.get_logger().info(f'simulated time: {CLOCK_TOPIC} has {publishers} '
                                   'publisher(s)')

    timer.append(node.create_timer(after, check, clock=Clock(clock_type=ClockType.STEADY_TIME)))
