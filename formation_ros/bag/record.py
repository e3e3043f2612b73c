"""``record``: write every convoy topic of the contract to a kill-safe rosbag2 MCAP bag.

    record --output runs/circle1 --robots khepera0,khepera1,khepera2
    record --ros-args -p output:=runs/circle1 -p robots:="[khepera0, khepera1]"

Messages are taken raw (``raw=True``: the CDR bytes the middleware delivered) and written
with their receive time on the node's clock (sim time under ``use_sim_time``), so the bag
holds exactly what was on the wire. :class:`Recorder` is what the ``convoy`` runner embeds
in its own process; ``main`` is the stand-alone executable.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import sys
from typing import Any, Sequence

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy._rclpy_pybind11 import RCLError
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from formation_ros import contract
from formation_ros.contract import DEFAULT_ROBOTS, TopicSpec, convoy_topics, step_topics
from formation_ros.convert import NS
from formation_ros.nodes.cdr import header_stamp_ns

from .cli import split_ros_args
from .errors import BagError
from .writer import DEFAULT_FLUSH_PERIOD_S, BagWriter


def _msg_class(msgtype: str) -> Any:
    """``geometry_msgs/msg/PoseStamped`` -> the rclpy message class."""
    import importlib

    pkg, _, name = msgtype.split('/')
    return getattr(importlib.import_module(f'{pkg}.msg'), name)


RECORD_DEPTH = 1000


def subscription_qos(spec: TopicSpec, best_effort: bool = False) -> QoSProfile:
    """What the recorder subscribes with.

    Every topic reliable (latched ones transient local), the mocap included: the contract's
    mocap publishers (``khepera_sim``, ``replay``) are reliable, and a best-effort
    subscription can lose samples under load that the live runner, subscribed reliable,
    scores, so the report's table would differ from the run's. ``best_effort`` (sensor data,
    volatile) is for a mocap driver that offers only best effort: :class:`Recorder` switches
    to it when it sees such a publisher. The depth is ``RECORD_DEPTH`` for every topic: a
    recorder must not drop samples because its executor fell behind.
    """
    if spec.qos == 'sensor' and best_effort:
        return contract.qos('sensor', RECORD_DEPTH)
    return contract.qos('latched' if spec.qos == 'latched' else 'reliable', RECORD_DEPTH)


def offered_qos(spec: TopicSpec) -> list[Any]:
    """The publishers' QoS of the contract, stored in the bag so ``ros2 bag play`` re-offers it."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    zero = QosTime(0, 0)
    return [Qos(QosHistory.KEEP_LAST, spec.depth, QosReliability.RELIABLE,
                QosDurability.TRANSIENT_LOCAL if spec.qos == 'latched' else QosDurability.VOLATILE,
                zero, zero, QosLiveliness.AUTOMATIC, zero, False)]


class Recorder:
    """Subscribes to the convoy's topics on ``node`` and writes them to ``writer``.

    The caller owns ``node`` and ``writer``: spin the node, and ``writer.close()`` at the
    end (``close()`` here destroys the subscriptions and closes the writer too).
    ``progress_topic``: publish there (``std_msgs/Header``) the newest instant every topic
    of :func:`~formation_ros.contract.step_topics` has reached the bag, so that a lock-step sim clock
    can wait for the recorder too: its receive times (simulated) are then the stamps.
    """

    def __init__(self, node: Node, writer: BagWriter, robots: Sequence[str] = DEFAULT_ROBOTS, *,
                 cmd_vel_stamped: bool = False, include_clock: bool = True,
                 extra_topics: Sequence[TopicSpec] = (), progress_topic: str = '') -> None:
        self.node = node
        self.writer = writer
        self.robots = list(robots)
        self.specs = convoy_topics(self.robots, cmd_vel_stamped=cmd_vel_stamped,
                                   include_clock=include_clock) + list(extra_topics)
        self.received: dict[str, int] = {}
        self._subs = []
        self._sensor: dict[int, TopicSpec] = {}   # index in _subs -> spec, still reliable
        self.best_effort_topics: list[str] = []
        self._paced: dict[str, int] = {}    # step topic -> newest header stamp [ns]
        self._progress_pub = None
        if progress_topic:
            self._start_progress(progress_topic)
        for spec in self.specs:
            writer.add_topic(spec.name, spec.msgtype, qos=offered_qos(spec))
            self.received[spec.name] = 0
            if spec.qos == 'sensor':
                self._sensor[len(self._subs)] = spec
            self._subs.append(self._subscribe(spec))
        # the flush period also applies when no message arrives to trigger it
        self._timer = node.create_timer(max(writer.flush_period / 2.0, 0.01), self._tick)

    def _subscribe(self, spec: TopicSpec, best_effort: bool = False) -> Any:
        return self.node.create_subscription(
            _msg_class(spec.msgtype), spec.name, self._callback(spec.name),
            subscription_qos(spec, best_effort), raw=True)

    def _tick(self) -> None:
        self.writer.flush_if_due()
        if self._sensor and self.node.context.ok():
            try:
                self.adapt_qos()
            except RCLError:   # the context went down under us (SIGINT): nothing to adapt
                if self.node.context.ok():
                    raise

    def adapt_qos(self) -> None:
        """A reliable subscription never matches a best-effort publisher (a mocap driver may
        offer only that): resubscribe such a sensor topic best effort, once, and say so."""
        for i, spec in list(self._sensor.items()):
            infos = self.node.get_publishers_info_by_topic(spec.name)
            if any(inf.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for inf in infos):
                self.node.destroy_subscription(self._subs[i])
                self._subs[i] = self._subscribe(spec, best_effort=True)
                del self._sensor[i]
                self.best_effort_topics.append(spec.name)
                self.node.get_logger().warning(
                    f'{spec.name}: a publisher offers best effort only; recording it best effort '
                    '(samples may be lost under load)')

    def _callback(self, topic: str) -> Any:
        writer, clock, received = self.writer, self.node.get_clock(), self.received
        paced = self._progress_pub is not None and topic in self._paced

        def on_message(raw: bytes) -> None:
            writer.write(topic, clock.now().nanoseconds, raw)
            received[topic] += 1
            if paced:
                self._advance(topic, raw)
        return on_message

    def _start_progress(self, topic: str) -> None:
        from std_msgs.msg import Header

        from formation_ros.nodes.runtime import repeat_while_held
        self._paced = {t: -1 for t in step_topics(self.robots)}
        self._progress = Header()
        self._progress_ns = -1
        self._progress_pub = self.node.create_publisher(Header, topic, contract.RELIABLE_QOS)
        # the clock's subscription may match after a progress message went out, and the
        # clock then waits for it: while time is held, the newest again
        repeat_while_held(self.node, self._repeat_progress)

    def _advance(self, topic: str, raw: bytes) -> None:
        """A step topic's message written: its header stamp may move the progress on."""
        st = header_stamp_ns(raw)
        if st is None or st <= self._paced[topic]:
            return
        self._paced[topic] = st
        low = min(self._paced.values())
        if low > self._progress_ns:
            self._progress_ns = low
            self._progress.stamp.sec, self._progress.stamp.nanosec = divmod(low, NS)
            self._progress_pub.publish(self._progress)

    def _repeat_progress(self) -> None:
        if self._progress_ns >= 0:
            self._progress_pub.publish(self._progress)

    def close(self) -> None:
        """Stop recording and close the bag (summary, footer, final metadata.yaml)."""
        for sub in self._subs:
            self.node.destroy_subscription(sub)
        self._subs = []
        if self._timer is not None:
            self.node.destroy_timer(self._timer)
            self._timer = None
        self.writer.close()


def _parse(argv: Sequence[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog='record', description='Record the convoy topics to a rosbag2 MCAP bag.')
    parser.add_argument('--output', '-o', default='', help='bag folder to create (default run_<date>_<time>)')
    parser.add_argument('--robots', default=','.join(DEFAULT_ROBOTS),
                        help='comma-separated rigid-body names, leader first (default %(default)s)')
    parser.add_argument('--cmd-vel-stamped', action='store_true', help='commands are TwistStamped')
    parser.add_argument('--no-clock', action='store_true', help='do not record /clock')
    parser.add_argument('--flush-period', type=float, default=DEFAULT_FLUSH_PERIOD_S,
                        help='seconds between flushes to disk (what a kill can lose), default %(default)s')
    return parser.parse_args(list(argv))


def main(args: Sequence[str] | None = None) -> int:
    """Console entry: flags before ``--ros-args``, or ROS parameters after it."""
    argv = list(sys.argv[1:] if args is None else args)
    ours, ros_args = split_ros_args(argv)
    opts = _parse(ours)
    rclpy.init(args=['record', *ros_args])
    node = None
    recorder = None
    try:
        node = Node('record')
        output = node.declare_parameter('output', opts.output).value
        robots = list(node.declare_parameter('robots', [r for r in opts.robots.split(',') if r]).value)
        stamped = bool(node.declare_parameter('cmd_vel_stamped', opts.cmd_vel_stamped).value)
        clock = bool(node.declare_parameter('include_clock', not opts.no_clock).value)
        period = float(node.declare_parameter('flush_period', opts.flush_period).value)
        if not output:
            output = _dt.datetime.now().strftime('run_%Y%m%d_%H%M%S')
        writer = BagWriter(output, flush_period=period,
                           custom_data={'formation_ros.robots': ','.join(robots)})
        recorder = Recorder(node, writer, robots, cmd_vel_stamped=stamped, include_clock=clock)
        node.get_logger().info(f'recording {len(recorder.specs)} topics to {writer.path}')
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except BagError as err:
        print(f'record: {err}', file=sys.stderr)
        return 1
    except RCLError as err:
        # SIGINT/SIGTERM can shut the context down between two waits, and rclpy then
        # raises this instead of ExternalShutdownException: a normal stop
        if rclpy.ok():
            print(f'record: unexpected RCLError: {" ".join(str(err).split())}', file=sys.stderr)
            return 1
    except Exception as err:  # one line, never a traceback; the bag is still closed below
        print(f'record: unexpected {type(err).__name__}: {" ".join(str(err).split())}', file=sys.stderr)
        return 1
    finally:
        if recorder is not None:
            recorder.close()
            total = sum(recorder.received.values())
            print(f'record: wrote {total} messages to {recorder.writer.path}', file=sys.stderr)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
