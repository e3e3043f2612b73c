"""``replay BAG``: publish a recorded bag's mocap poses (and, if asked, commands) in time.

    replay runs/circle1 --rate 2 --clock
    replay optitrack.bag --remap /Robot_1/ground_pose:=/vrpn_mocap/khepera0/pose --loop

Reads rosbag2 (MCAP, sqlite3) and ROS 1 bags; PoseStamped, Pose2D (stamped with the receive
time, frame ``--frame``) and Odometry all go out as ``geometry_msgs/PoseStamped``.

Message conversion: the bag's messages are deserialized by rosbags, reduced to plain values
(``playback.Item``) and rclpy messages are built field by field at publication time. The
other route, rosbags' ``serialize_cdr`` bytes into ``rclpy.serialization.deserialize_message``,
only works when the recorded type is exactly the published one in ROS 2's layout: it breaks
for ROS 1 bags (their Header has ``seq``, and the bytes are ROS 1 serialized, not CDR), and
Pose2D/Odometry must become a PoseStamped anyway. Field by field has no such trap, and
building a message costs microseconds, far below the bursts' sub-millisecond spacing.

Timing: events are scheduled on ``time.perf_counter`` from one origin (no drift, no
accumulation of sleep errors) and waited for with a deadline sleep; a late event is published
at once, in order, never dropped.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from typing import Any, Callable, Sequence

from formation_ros import contract
from formation_ros.convert import NS

from .cli import split_ros_args
from .errors import BagError
from .open import open_bag
from .playback import Event, Plan, make_plan, parse_remaps, timeline


def _parse(argv: Sequence[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog='replay', description='Publish a bag\'s mocap poses (and commands) with their original timing.')
    p.add_argument('bag', help='rosbag2 folder (MCAP or sqlite3), .mcap file or ROS 1 .bag')
    p.add_argument('--rate', '-r', type=float, default=1.0, help='time factor: 2 plays twice as fast (default 1)')
    p.add_argument('--start', '-s', type=float, default=0.0, help='skip this many seconds of the bag (default 0)')
    p.add_argument('--remap', action='append', default=[], metavar='FROM:=TO',
                   help='publish recorded topic FROM as TO (repeatable); a remapped topic is replayed')
    p.add_argument('--topics', nargs='+', default=[], metavar='TOPIC',
                   help='pose topics to replay (default: every /vrpn_mocap/*/pose and every --remap source)')
    p.add_argument('--commands', action='store_true', help='also publish the recorded */cmd_vel commands')
    p.add_argument('--loop', '-l', action='store_true', help='replay again and again; times keep increasing')
    p.add_argument('--clock', nargs='?', const=100.0, default=0.0, type=float, metavar='HZ',
                   help='publish /clock with the bag time at HZ of bag time (default 100 when given)')
    p.add_argument('--frame', default='world', help='frame_id for Pose2D messages, which have none (default world)')
    p.add_argument('--restamp', action='store_true',
                   help='stamp headers with the publication time (bag time with --clock, else wall time)')
    p.add_argument('--wait-subscribers', type=float, default=0.0, metavar='SEC',
                   help='before starting, wait up to SEC s for every topic to have a subscriber')
    p.add_argument('--depth', type=int, default=100, help='publisher queue depth (reliable), default 100')
    p.add_argument('--max-loops', type=int, default=None, help=argparse.SUPPRESS)
    return p.parse_args(list(argv))


def sleep_until(deadline: float, ok: Callable[[], bool], quantum: float = 0.05) -> bool:
    """Sleep until ``perf_counter() >= deadline``; False if ``ok()`` turns false meanwhile."""
    while True:
        remaining = deadline - time.perf_counter()
        if remaining <= 0:
            return True
        if not ok():
            return False
        time.sleep(min(remaining, quantum))


class Replayer:
    """Publishes a :class:`Plan` on a node (the rclpy part of ``replay``)."""

    def __init__(self, node: Any, plan: Plan, *, depth: int = 100, clock: bool = False) -> None:
        from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
        from rosgraph_msgs.msg import Clock

        self.node = node
        self.plan = plan
        qos = contract.qos('reliable', depth)
        classes = {'pose': PoseStamped, 'twist': Twist, 'twist_stamped': TwistStamped}
        self.pubs = {topic: node.create_publisher(classes[kind], topic, qos) for topic, kind in plan.outputs.items()}
        self.clock_pub = node.create_publisher(Clock, contract.CLOCK_TOPIC, contract.CLOCK_QOS) if clock else None
        self._classes = classes
        self._clock_cls = Clock
        self.published = 0

    def all_subscribed(self) -> bool:
        """Every topic replayed, /clock included, has a subscriber."""
        pubs = [*self.pubs.values(), *([self.clock_pub] if self.clock_pub is not None else [])]
        return all(p.get_subscription_count() > 0 for p in pubs)

    @staticmethod
    def _stamp(msg_stamp: Any, t_ns: int) -> None:
        msg_stamp.sec, msg_stamp.nanosec = divmod(int(t_ns), NS)

    def publish(self, ev: Event, restamp_ns: int | None) -> None:
        it = ev.item
        if it is None:
            c = self._clock_cls()
            self._stamp(c.clock, ev.vt_ns)
            self.clock_pub.publish(c)
            return
        msg = self._classes[it.kind]()
        if it.kind == 'pose':
            stamp, frame, x, y, z, qx, qy, qz, qw = it.payload
            self._stamp(msg.header.stamp, restamp_ns if restamp_ns is not None else stamp + ev.shift_ns)
            msg.header.frame_id = frame
            p, q = msg.pose.position, msg.pose.orientation
            p.x, p.y, p.z = float(x), float(y), float(z)
            q.x, q.y, q.z, q.w = float(qx), float(qy), float(qz), float(qw)
        else:
            if it.kind == 'twist_stamped':
                stamp, frame, *vals = it.payload
                self._stamp(msg.header.stamp, restamp_ns if restamp_ns is not None else stamp + ev.shift_ns)
                msg.header.frame_id = frame
                tw = msg.twist
            else:
                vals, tw = it.payload, msg
            tw.linear.x, tw.linear.y, tw.linear.z, tw.angular.x, tw.angular.y, tw.angular.z = map(float, vals)
        self.pubs[it.topic].publish(msg)
        self.published += 1

    def run(self, events: Any, *, restamp: bool, ok: Callable[[], bool]) -> bool:
        """Publish the events on their deadlines; False if interrupted.

        SIGINT can shut the context down between ``ok()`` and a publication, which then
        raises ``RCLError``: with the node's context down that is an interruption too.
        """
        from rclpy._rclpy_pybind11 import RCLError

        origin = time.perf_counter()
        use_bag_time = self.clock_pub is not None
        for ev in events:
            if not sleep_until(origin + ev.due_s, ok):
                return False
            try:
                if not restamp:
                    self.publish(ev, None)
                elif use_bag_time:
                    self.publish(ev, ev.vt_ns)
                else:
                    self.publish(ev, self.node.get_clock().now().nanoseconds)
            except RCLError:
                if self.node.context.ok():
                    raise
                return False
        return True


def main(args: Sequence[str] | None = None) -> int:
    """Console entry; one-line errors and a non-zero exit for bad input, never a traceback."""
    try:
        return _main(list(sys.argv[1:] if args is None else args))
    except BagError as err:
        print(f'replay: {err}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    except Exception as err:  # noqa: BLE001 - the contract is one line, never a traceback
        if os.environ.get('FORMATION_ROS_DEBUG'):
            raise
        print(f'replay: unexpected {type(err).__name__}: {" ".join(str(err).split())} '
              f'(FORMATION_ROS_DEBUG=1 shows the traceback)', file=sys.stderr)
        return 1


def _main(argv: list[str]) -> int:
    ours, ros_args = split_ros_args(argv)
    opts = _parse(ours)
    if not opts.rate > 0:
        raise BagError(f'--rate must be > 0, got {opts.rate}')
    if opts.clock < 0:
        raise BagError(f'--clock rate must be >= 0 Hz, got {opts.clock}')
    # read and check everything before touching ROS: bad input fails fast
    with open_bag(opts.bag) as bag:
        plan = make_plan(bag, topics=opts.topics, remaps=parse_remaps(opts.remap), commands=opts.commands,
                         start=opts.start, frame=opts.frame)
    for note in plan.notes:
        print(f'replay: warning: {note}', file=sys.stderr)

    import rclpy
    from rclpy._rclpy_pybind11 import RCLError
    from rclpy.executors import ExternalShutdownException

    rclpy.init(args=['replay', *ros_args])
    node = None
    try:
        node = rclpy.create_node('replay')
        rep = Replayer(node, plan, depth=opts.depth, clock=opts.clock > 0)
        summary = ', '.join(f'{src} -> {dst}' if src != dst else src for src, dst in plan.sources.items())
        print(f'replay: {len(plan.items)} messages over {plan.span_ns * 1e-9:.3f} s at rate {opts.rate:g}: {summary}',
              file=sys.stderr)
        if opts.wait_subscribers > 0:
            deadline = time.monotonic() + opts.wait_subscribers
            while not rep.all_subscribed() and time.monotonic() < deadline and rclpy.ok():
                time.sleep(0.02)
            if not rep.all_subscribed():
                print(f'replay: warning: not every topic has a subscriber after {opts.wait_subscribers:g} s', file=sys.stderr)
        events = timeline(plan.items, rate=opts.rate, loop=opts.loop, clock_hz=opts.clock, max_loops=opts.max_loops)
        done = rep.run(events, restamp=opts.restamp, ok=rclpy.ok)
        print(f'replay: published {rep.published} messages{"" if done else " (interrupted)"}', file=sys.stderr)
        # let reliable publishers deliver the tail before the participant goes away
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline and rclpy.ok():
            if all(_acked(p) for p in rep.pubs.values()):
                break
            time.sleep(0.02)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RCLError:
        # SIGINT/SIGTERM shut the context down under a graph query: a normal stop
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


def _acked(pub: Any) -> bool:
    """True once every subscriber acknowledged the publisher's samples (or it cannot tell)."""
    from rclpy.duration import Duration

    try:
        return bool(pub.wait_for_all_acked(timeout=Duration(seconds=0.1)))
    except Exception:  # noqa: BLE001 - not supported by the middleware: nothing to wait for
        return True


if __name__ == '__main__':
    sys.exit(main())
