"""A robot's per-step outputs after its command: the delay chain every step, and the
estimated pose, desired pose and tracking error at ``telemetry_rate``, each only to a
topic someone subscribes to (a subscription count costs far less than a publish).

The delay chain goes out serialized (``nodes.cdr``); the other messages are preallocated
and a step only writes their fields.
"""
from __future__ import annotations

import math

from geometry_msgs.msg import PoseStamped, Vector3Stamped
from sensor_msgs.msg import JointState

from ... import contract
from ...convert import set_yaw
from ..cdr import DelayWriter


class StepOutputs:
    """The delay chain and telemetry publishers of robot ``name`` on ``node``."""

    def __init__(self, node, name: str, frame: str, telemetry_rate: float,
                 control_period: float):
        qos = contract.RELIABLE_QOS
        topic = contract.robot_topic
        self._encode_delay = DelayWriter().encode
        self.delay = b''         # the newest delay chain message, serialized
        self.delay_pub = node.create_publisher(JointState, topic(contract.DELAY_TOPIC, name), qos)
        self.est = PoseStamped()
        self.des = PoseStamped()
        self.err = Vector3Stamped()
        for msg in (self.est, self.des, self.err):
            msg.header.frame_id = frame
        self.est_pub = node.create_publisher(
            PoseStamped, topic(contract.ESTIMATED_POSE_TOPIC, name), qos)
        self.des_pub = node.create_publisher(
            PoseStamped, topic(contract.DESIRED_POSE_TOPIC, name), qos)
        self.err_pub = node.create_publisher(
            Vector3Stamped, topic(contract.TRACKING_ERROR_TOPIC, name), qos)
        #: telemetry every k-th step (1 = every step); the first step publishes
        self.every = (max(1, round(1.0 / (telemetry_rate * control_period)))
                      if telemetry_rate > 0 else 1)
        self._k = self.every - 1
        self.steps = 0

    def publish(self, stamp: tuple[int, int], out, px: float, py: float) -> None:
        """Step ``out`` of the core agent (at position ``px, py``), stamped ``stamp``
        ``(sec, nanosec)``."""
        d = out.delay
        sec, nanosec = stamp
        self.delay = dm = self._encode_delay(sec, nanosec, d.tau, d.s, d.tau_dot, d.s_dot)
        self.delay_pub.publish(dm)
        err = self.err
        es = err.header.stamp
        es.sec = sec
        es.nanosec = nanosec
        err.vector.x = out.err_x
        err.vector.y = out.err_y
        err.vector.z = math.hypot(out.err_x, out.err_y)
        self.steps += 1
        self._k += 1
        if self._k < self.every:
            return
        self._k = 0
        est = self.est
        est.header.stamp.sec, est.header.stamp.nanosec = sec, nanosec
        est.pose.position.x = px
        est.pose.position.y = py
        set_yaw(est.pose.orientation, out.theta_hat)
        if self.est_pub.get_subscription_count():
            self.est_pub.publish(est)
        des = self.des
        des.header.stamp.sec, des.header.stamp.nanosec = sec, nanosec
        des.pose.position.x = out.ref_x
        des.pose.position.y = out.ref_y
        set_yaw(des.pose.orientation, out.theta_d)
        if self.des_pub.get_subscription_count():
            self.des_pub.publish(des)
        if self.err_pub.get_subscription_count():
            self.err_pub.publish(err)

    def newest(self):
        """The newest step's outputs, for publishing again while simulated time is held
        (a follower, or a lock-step clock and monitor waiting for this step)."""
        if not self.steps:
            return ()
        return ((self.delay_pub, self.delay), (self.est_pub, self.est),
                (self.des_pub, self.des), (self.err_pub, self.err))
