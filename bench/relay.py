"""The latency baseline: a bare rclpy relay that republishes each mocap pose as a Twist,
with no computation, through the same QoS the robot nodes use."""
from __future__ import annotations

import sys

import rclpy
from geometry_msgs.msg import PoseStamped, Twist
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data


class Relay(Node):
    def __init__(self, pose_topic: str, cmd_topic: str):
        super().__init__("bare_relay")
        self.pub = self.create_publisher(Twist, cmd_topic, QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        self.msg = Twist()
        self.create_subscription(PoseStamped, pose_topic, self.on_pose, qos_profile_sensor_data)

    def on_pose(self, msg: PoseStamped) -> None:
        self.msg.linear.x = msg.pose.position.x
        self.pub.publish(self.msg)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    rclpy.init()
    node = Relay(argv[0] if argv else "/vrpn_mocap/khepera0/pose", argv[1] if len(argv) > 1 else "/khepera0/cmd_vel")
    try:
        from formation_ros.nodes.runtime import make_executor

        ex = make_executor()
        ex.add_node(node)
        while rclpy.ok():
            ex.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
