"""Lock-step test support: the test owns ``/clock`` and every input of the node under test.

:func:`wait_until` waits on an event with a deadline that extends while the run makes
progress; :class:`ClockDriver` publishes a ``/clock`` value until each node clock shows it
(``test_khepera_sim``, :class:`NodeUnderTest` and ``_lockstep_world.LockstepWorld`` all
step time this way).
"""
from __future__ import annotations

import os
import time
from typing import Callable

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

import rclpy  # noqa: E402
from geometry_msgs.msg import Transform, Twist  # noqa: E402
from rclpy.clock import ClockType  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint  # noqa: E402

NS = 1_000_000_000
#: wall seconds a wait may go without progress before it fails (not a bound on the run)
IDLE = 20.0


def wait_until(pred: Callable[[], bool], what: str, spin: Callable[[], None] | None = None,
               progress: Callable[[], object] | None = None, idle: float = IDLE) -> None:
    """Until ``pred()``; fails after ``idle`` wall seconds in which ``progress()`` (if
    given) did not change, so a slow machine only makes it later, never a failure."""
    mark = progress() if progress else None
    end = time.monotonic() + idle
    while not pred():
        if spin is not None:
            spin()
        else:
            time.sleep(0.002)
        if progress is not None:
            now = progress()
            if now != mark:
                mark, end = now, time.monotonic() + idle
        if time.monotonic() > end:
            raise AssertionError(f'no progress for {idle} s waiting for {what}')


def stamp_ns(stamp) -> int:
    return stamp.sec * NS + stamp.nanosec


def set_stamp(header, t_ns: int) -> None:
    header.stamp.sec, header.stamp.nanosec = divmod(t_ns, NS)


def reference_msg(t_ns: int, x: float, y: float, vx: float, vy: float
                  ) -> MultiDOFJointTrajectory:
    """One reference point as the trajectory node publishes it, stamped ``t_ns``."""
    m = MultiDOFJointTrajectory()
    m.header.frame_id = 'world'
    set_stamp(m.header, t_ns)
    p = MultiDOFJointTrajectoryPoint(transforms=[Transform()], velocities=[Twist()],
                                     accelerations=[Twist()])
    p.transforms[0].translation.x = x
    p.transforms[0].translation.y = y
    p.transforms[0].rotation.w = 1.0
    p.velocities[0].linear.x = vx
    p.velocities[0].linear.y = vy
    m.points = [p]
    return m


class ClockDriver:
    """``/clock`` published from ``node``; :meth:`set` returns once every clock shows it."""

    def __init__(self, node):
        self.pub = node.create_publisher(Clock, '/clock', 10)
        self.t_ns: int | None = None

    def set(self, t_ns: int, clocks, spin: Callable[[], None] | None = None) -> None:
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(t_ns, NS)
        self.t_ns = t_ns
        last = [0.0]

        def seen() -> bool:
            if all(c.now().nanoseconds == t_ns for c in clocks):
                return True
            if time.monotonic() - last[0] > 0.005:      # /clock is best effort: again
                self.pub.publish(msg)
                last[0] = time.monotonic()
            return False

        wait_until(seen, f'every clock to show /clock = {t_ns} ns', spin)


class NodeUnderTest:
    """One node of the package in this process on simulated time, beside a test node,
    both spun here; :meth:`tick` sets the clock and runs that instant's timers. For nodes
    whose whole world is the clock (the trajectory)."""

    def __init__(self, factory, name: str = 'lockstep_test'):
        self.ctx = Context()
        rclpy.init(context=self.ctx)
        self.test = rclpy.create_node(f'{name}_{os.getpid()}', context=self.ctx)
        self.node = factory(self.ctx)
        self.clock = ClockDriver(self.test)
        self.sent: dict[str, int] = {}
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.test)
        self.ex.add_node(self.node)
        self.timers = [tm for tm in self.node.timers
                       if tm.clock.clock_type == ClockType.ROS_TIME]

    def spin(self) -> None:
        self.ex.spin_once(timeout_sec=0.002)

    def count(self, pub, key: str) -> None:
        """Count what ``pub`` sends, as ``self.sent[key]``."""
        publish = pub.publish
        self.sent[key] = 0

        def counted(msg):
            self.sent[key] += 1
            publish(msg)
        pub.publish = counted

    def wait(self, pred, what: str) -> None:
        wait_until(pred, what, self.spin, lambda: (self.clock.t_ns, dict(self.sent)))

    def tick(self, t_ns: int) -> None:
        self.clock.set(t_ns, [self.node.get_clock()], self.spin)
        self.wait(lambda: all(tm.time_until_next_call() > 0 for tm in self.timers),
                  f'the timers of t = {t_ns} ns')

    def close(self) -> None:
        self.ex.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.test.destroy_node()
        rclpy.try_shutdown(context=self.ctx)
