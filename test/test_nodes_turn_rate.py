"""A robot node's measured turn rate over DDS (issue 13): odometry stamped by the robot's own
clock, 3.2e5 s from the node's, is put on the mocap clock by measured offsets, not assumed
ones; its type is detected from the graph; NaN is rejected and counted.

The test owns ``/clock``, the mocap stream and the odometry, and steps them in lock step:
every message lands at a known simulated instant, so the offsets are checked exactly.
"""
from __future__ import annotations

import math
import os
import threading
import time

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

import pytest  # noqa: E402
import rclpy  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import Imu  # noqa: E402

from formation_ros.contract import IMU, ODOMETRY  # noqa: E402
from formation_ros.nodes.robot.node import LEADER, RobotNode  # noqa: E402

pytestmark = pytest.mark.dds
NS = 1_000_000_000
ROBOT_CLOCK = 3.2e5          # the robot's clock runs this far ahead of the node's
DEADLINE = 20.0              # extended while progress is made


def wait_for(pred, what: str, progress=lambda: None):
    end, last = time.monotonic() + DEADLINE, progress()
    while not pred():
        now = progress()
        if now != last:
            end, last = time.monotonic() + DEADLINE, now
        if time.monotonic() > end:
            raise AssertionError(f'timed out waiting for {what}')
        time.sleep(0.002)


def _stamp(msg, t: float) -> None:
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(round(t * NS)), NS)


class Harness:
    def __init__(self, kind: str, **params):
        overrides = [Parameter('use_sim_time', value=True),
                     Parameter('omega_topic', value='/{name}/odom' if kind == 'odometry' else '/{name}/imu')]
        overrides += [Parameter(k, value=v) for k, v in params.items()]
        self.node = RobotNode(LEADER, parameter_overrides=overrides)
        self.kind = kind
        self.test = Node('turn_rate_driver')
        self.clock_pub = self.test.create_publisher(Clock, '/clock', 10)
        self.pose_pub = self.test.create_publisher(PoseStamped, '/vrpn_mocap/khepera0/pose', 10)
        cls, topic = (Odometry, '/khepera0/odom') if kind == 'odometry' else (Imu, '/khepera0/imu')
        self.rate_pub = self.test.create_publisher(cls, topic, 10)
        self.ex = SingleThreadedExecutor()
        self.ex.add_node(self.node)
        self.ex.add_node(self.test)
        self.stop = False
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()
        wait_for(lambda: self.clock_pub.get_subscription_count() >= 1
                 and self.pose_pub.get_subscription_count() >= 1, 'discovery')

    def _spin(self):
        try:
            while rclpy.ok() and not self.stop:
                self.ex.spin_once(timeout_sec=0.05)
        except Exception:  # context shut down under us at teardown
            pass

    def set_clock(self, t: float) -> None:
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(int(round(t * NS)), NS)
        want = int(round(t * NS))
        wait_for(lambda: (self.node.get_clock().now().nanoseconds == want) or self.clock_pub.publish(msg),
                 f'the node to see /clock = {t}')

    def pose(self, t: float, x: float) -> None:
        n = self.node.own.gate.accepted
        m = PoseStamped()
        m.header.frame_id = 'world'
        _stamp(m, t)
        m.pose.position.x, m.pose.orientation.w = x, 1.0
        self.pose_pub.publish(m)
        wait_for(lambda: self.node.own.gate.accepted > n, f'the pose at {t}')

    def rate(self, t_robot: float, omega: float) -> None:
        tr = self.node.turn_rate
        c = tr.counts
        n = c['delivered'] + c['rejected_nonfinite'] + c['before_pose']   # counted last in the callback
        if self.kind == 'odometry':
            m = Odometry()
            m.twist.twist.angular.z = omega
        else:
            m = Imu()
            m.angular_velocity.z = omega
        _stamp(m, t_robot)
        self.rate_pub.publish(m)
        wait_for(lambda: c['delivered'] + c['rejected_nonfinite'] + c['before_pose'] > n,
                 f'the turn rate stamped {t_robot}')

    def close(self):
        self.stop = True
        self.thread.join(timeout=5.0)
        self.ex.shutdown()
        self.node.destroy_node()
        self.test.destroy_node()


@pytest.fixture(scope='module')
def ros():
    rclpy.init()
    yield
    rclpy.try_shutdown()


@pytest.mark.parametrize('kind, params', [
    ('odometry', dict(omega_type='auto')),
    ('imu', dict(omega_type='imu', attitude_observer='robust', position_offset=[0.12, -0.113])),
])
def test_turn_rate_on_the_robots_clock_reaches_the_agent_on_the_mocap_clock(ros, kind, params):
    h = Harness(kind, **params)
    try:
        tr = h.node.turn_rate
        agent = h.node.agent
        robust = agent.heading_est
        assert (robust is not None) == (params.get('attitude_observer') == 'robust')
        if robust is not None:   # a known lever arm goes to the agent and its estimator as given
            assert agent.offset == robust.config.lever_arm == (0.12, -0.113)
        else:
            assert agent.offset is None
        t, k, sent = 1.0, 0, 0
        # poses at 100 Hz, rates at 10 Hz stamped by the robot's clock; a NaN every 7th rate
        while tr.msgtype == '' or tr.counts['delivered'] < 30:
            h.set_clock(t)
            h.pose(t, 0.001 * k)
            if k % 10 == 0 and tr.msgtype:
                w = math.nan if sent % 7 == 6 else 0.1 + 0.001 * k
                h.rate(t + ROBOT_CLOCK, w)
                sent += 1
                if math.isfinite(w):
                    # on the mocap clock, exactly at the instant the robot measured it
                    got_t, got_w = ((robust.omega_t, robust.omega_meas) if robust is not None
                                    else (agent.omega_t, agent.omega_measured))
                    assert got_t == pytest.approx(t, abs=1e-6) and got_w == w
            t, k = round(t + 0.01, 6), k + 1
            assert t < 30.0, 'the turn rate never came through'
        assert tr.msgtype == (ODOMETRY if kind == 'odometry' else IMU)
        # measured, not assumed: each message arrives at the instant it is stamped for
        assert tr.omega_clock.offset == pytest.approx(-ROBOT_CLOCK, abs=1e-6)
        assert tr.pose_clock.offset == pytest.approx(0.0, abs=1e-9)
        assert tr.counts['received'] == sent
        assert tr.counts['rejected_nonfinite'] == sum(1 for j in range(sent) if j % 7 == 6)
        assert tr.counts['rejected_nonfinite'] >= 4 and tr.counts['before_pose'] == 0
        diag = h.node.diagnostic_values()
        assert float(diag['omega.clock_offset']) == pytest.approx(-ROBOT_CLOCK, abs=1e-6)
        assert diag['omega.delivered'] == str(tr.counts['delivered'])
    finally:
        h.close()
