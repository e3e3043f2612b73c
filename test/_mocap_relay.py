"""A mocap relay in a process of its own, for the wall-clock fault test.

``python _mocap_relay.py SRC DST SWITCH``: forwards every PoseStamped from SRC to DST,
serialized (it never decodes one), except while the latest Bool on the latched topic
SWITCH is true: that is a blackout of DST. It runs apart from the test's observer so a
starved test process cannot black a robot out by itself (in the observer it could: a
suspect for a loaded run where only the relayed khepera1 lost its formation). rclpy's own
SIGINT/SIGTERM handlers end it.
"""
from __future__ import annotations

import sys

import rclpy
from geometry_msgs.msg import PoseStamped
from rclpy.experimental import EventsExecutor
from std_msgs.msg import Bool

from formation_ros.contract import LATCHED_SUB_QOS, RELIABLE_QOS


def main(argv: list[str]) -> int:
    src, dst, switch = argv
    rclpy.init()
    node = rclpy.create_node('fault_test_relay')
    pub = node.create_publisher(PoseStamped, dst, RELIABLE_QOS)
    state = {'blackout': False}

    def on_pose(raw: bytes) -> None:
        if not state['blackout']:
            pub.publish(raw)

    def on_switch(m: Bool) -> None:
        state['blackout'] = m.data
        node.get_logger().info(f"blackout {'on' if m.data else 'off'}")

    node.create_subscription(PoseStamped, src, on_pose, RELIABLE_QOS, raw=True)
    node.create_subscription(Bool, switch, on_switch, LATCHED_SUB_QOS)
    ex = EventsExecutor()
    ex.add_node(node)
    try:
        while rclpy.ok():
            ex.spin_once(timeout_sec=0.1)
    except KeyboardInterrupt:   # the test's SIGINT, as rclpy's handler raises it
        pass
    except Exception:   # noqa: BLE001 - shutting down under the spin
        if rclpy.ok():
            raise
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
