"""nodes.clock_watch: a node on simulated time with nothing publishing /clock says so once,
naming the topic; with a clock it does not warn. Real node processes over DDS.

WALL CLOCK: the check runs CLOCK_WAIT (2 s) of wall time after the node starts (a node
without /clock has no simulated time to wait on); the test waits for the node's one line
either way, with a deadline, never a fixed sleep."""
from __future__ import annotations

import os

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

import rclpy  # noqa: E402
from _nodes_support import NodeProcess, node_cmd, wait_for  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402

WARNING = 'nothing publishes /clock'
FOUND = 'simulated time: /clock has'


def test_no_clock_is_reported_once(tmp_path):
    node = NodeProcess(node_cmd('trajectory', 'use_sim_time:=true'), tmp_path, 'trajectory')
    try:
        # measured: the line comes about 2.5 s after the start; 60 s for a loaded machine
        assert wait_for(lambda: WARNING in node.output() or not node.alive(), 60, 0.05), \
            node.output()
        out = node.output()
        assert WARNING in out and node.alive(), out
        assert 'WARN' in out.split(WARNING)[0].splitlines()[-1]
        assert out.count(WARNING) == 1 and FOUND not in out
    finally:
        node.stop()


def test_a_clock_publisher_silences_it(capfd):
    """In this process, where the graph is known at once (one DDS participant per
    context): a node of another process may discover the publisher only after the 2 s
    on a loaded machine, and then rightly warns."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from formation_ros.nodes.clock_watch import watch_clock

    ctx = Context()
    rclpy.init(context=ctx)
    try:
        pub_node = rclpy.create_node('test_clock_source', context=ctx)
        pub_node.create_publisher(Clock, '/clock', 10)
        node = rclpy.create_node('clock_watched', context=ctx, parameter_overrides=[
            Parameter('use_sim_time', value=True)])
        watch_clock(node, after=0.2)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(pub_node)
        ex.add_node(node)
        err = []

        def said() -> bool:
            ex.spin_once(timeout_sec=0.05)
            err.append(capfd.readouterr().err)      # rcutils logs to this process's stderr
            return FOUND in ''.join(err) or WARNING in ''.join(err)

        assert wait_for(said, 60, 0.0), ''.join(err)
        out = ''.join(err)
        assert FOUND in out and '1 publisher(s)' in out and WARNING not in out, out
        ex.shutdown()
        node.destroy_node()
        pub_node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
