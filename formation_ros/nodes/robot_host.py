"""``robot_host``: several robot nodes in one process, on one executor.

    ros2 run formation_ros robot_host --ros-args --params-file config/convoy.yaml -p indices:=[0,1,2]

The rclpy counterpart of a ROS 2 component container. Each hosted robot is a
:class:`~formation_ros.nodes.robot.node.RobotNode` named as its own executable names it
(``leader``, ``follower_<j>``), so a params file's per-node sections (``follower_2:``) and
its ``/**`` section apply to it as they would in its own process; ``index`` is set per
node, every ``-p`` of the command line applies to every node. Its topics, status and
parameter services are its own. One more node, ``robot_host``, holds ``indices`` (the
robots hosted here; empty = all of ``robots``) and one control-rate timer that ticks every
robot (:class:`SharedTicks`) instead of one timer per robot. Do not remap ``__node``: in
one process it would rename every hosted node.

A hosted robot whose callback or timer raises stops alone: it sends a zero command, its
latched status turns ERROR naming the exception, and from then on it only keeps commanding
zero every control period (the robot behind stops on that status, as it does when a
separate process dies); the other robots go on. SIGINT/SIGTERM, or the ``shutdown``
parameter of every hosted robot, stop the process with a zero command from every robot
(:func:`~formation_ros.nodes.runtime.run_nodes`).
"""
from __future__ import annotations

import os
import sys
import traceback

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.time_source import TimeSource

from ..contract import robot_node_name
from ..core.errors import ParameterError
from .estop import status_values
from .params import Param, ParameterSet
from .robot.config import FOLLOWER, LEADER, robot_params
from .robot.node import RobotNode
from .runtime import run_nodes

#: test-only: ``<node name>:<steps>`` makes that hosted robot's control step raise once it
#: has made ``<steps>`` steps (a fault the tests inject; never set it on a real convoy)
TEST_FAULT_ENV = 'FORMATION_ROBOT_HOST_TEST_FAULT'


def host_params() -> list[Param]:
    robots = next(p for p in robot_params(LEADER) if p.name == 'robots')
    return [robots, Param('indices', [], 'the robots (indices into robots) this process '
                          'hosts; empty = every robot', read_only=True)]


class HostedRobot(RobotNode):
    """A :class:`RobotNode` whose every subscription and timer callback is guarded: an
    exception stops this robot only. rclpy's own ``/clock`` callback is left as it is: a
    stopped robot's clock must go on, so that it keeps commanding zero on simulated time."""

    #: the exception that stopped this robot ("Type: text"), None while it runs
    host_fault: str | None = None

    def __init__(self, *args, ticks: SharedTicks | None = None, **kwargs):
        self._ticks = ticks      # the host's control-rate timers, or None: one of its own
        super().__init__(*args, **kwargs)

    def create_subscription(self, msg_type, topic, callback, *args, **kwargs):
        return super().create_subscription(msg_type, topic, self._guarded(callback),
                                           *args, **kwargs)

    def create_timer(self, timer_period_sec, callback, *args, **kwargs):
        guarded = self._guarded(callback)
        if (self._ticks is not None and callback == self._tick and not args and not kwargs
                and self._ticks.add(self, timer_period_sec, guarded)):
            return None
        return super().create_timer(timer_period_sec, guarded, *args, **kwargs)

    def _guarded(self, callback):
        if isinstance(getattr(callback, '__self__', None), TimeSource):
            return callback
        tick = callback == self._tick      # the control-rate timer keeps commanding zero

        def guarded(*args):
            if self.host_fault is not None:
                if tick:
                    self._zero_quietly()
                return None
            try:
                return callback(*args)
            except Exception as e:  # noqa: BLE001 - this robot stops, the others go on
                self._stop_on(e)
                return None
        return guarded

    def _tick(self) -> None:
        """Guarded as the timer's callbacks are: on simulated time the clock's advance
        calls it too, outside any guard."""
        if self.host_fault is not None:
            self._zero_quietly()
            return
        try:
            super()._tick()
        except Exception as e:  # noqa: BLE001 - this robot stops, the others go on
            self._stop_on(e)

    def _stop_on(self, e: Exception) -> None:
        self.host_fault = f'{type(e).__name__}: {e}'
        self._zero_quietly()
        try:
            self.status_pub.publish(DiagnosticStatus(
                level=DiagnosticStatus.ERROR, name=self.get_fully_qualified_name(),
                message=f'fault: exception {self.host_fault}; robot stopped',
                hardware_id=self.name_, values=status_values(self.estop.latch)))
        except Exception:  # noqa: BLE001 - the zero command went out, or could not
            pass
        self.get_logger().error(
            f'exception in a callback, robot stopped at zero (the other hosted robots go '
            f"on):\n{''.join(traceback.format_exception(e)).rstrip()}")

    def _zero_quietly(self) -> None:
        try:
            self.publish_zero()
        except Exception:  # noqa: BLE001 - nothing more this robot can do
            pass


class SharedTicks:
    """One timer on the host node per control period, for every hosted robot with that
    period, instead of one timer per robot (each robot's tick stays guarded on its own).
    A robot on another time source than the host (its own ``use_sim_time``) keeps its own."""

    def __init__(self, host: Node):
        self.host = host
        self.groups: dict[float, list] = {}

    def add(self, robot: RobotNode, period: float, tick) -> bool:
        if (robot.get_parameter('use_sim_time').value
                != self.host.get_parameter('use_sim_time').value):
            return False
        group = self.groups.get(period)
        if group is None:
            group = self.groups[period] = []
            self.host.create_timer(period, lambda: self._fire(group))
        group.append((robot, tick))
        return True

    @staticmethod
    def _fire(group: list) -> None:
        for robot, tick in group:
            if not robot.shutdown_requested:      # removed from the process, or about to be
                tick()


def inject_test_fault(node: RobotNode, spec: str) -> None:
    """Test-only (:data:`TEST_FAULT_ENV`): make ``node``'s control step raise."""
    name, _, after = spec.partition(':')
    if name != node.get_name():
        return
    steps = int(after or 0)
    inner = node._step

    def step(*args, **kwargs):
        if node.counts['steps'] >= steps:
            raise RuntimeError(f'injected test fault ({TEST_FAULT_ENV}={spec})')
        return inner(*args, **kwargs)

    node._step = step


class RobotHostNode(Node):
    """The ``robot_host`` node: reads ``robots`` and ``indices``, holds the robots'
    shared control timers (on simulated time when they are); asks the process to end once
    every hosted robot has asked to (its ``shutdown`` parameter)."""

    def __init__(self, **kwargs):
        super().__init__('robot_host', **kwargs)
        self.ticks = SharedTicks(self)
        ps = ParameterSet(self, host_params())
        self.robots_list = ps['robots']
        n = len(self.robots_list)
        indices = list(ps['indices']) or list(range(n))
        bad = [j for j in indices if isinstance(j, bool) or not isinstance(j, int)
               or not 0 <= j < n]
        if bad or len(set(indices)) != len(indices):
            raise ParameterError(f"parameter 'indices': distinct integers in 0..{n - 1} "
                                 f'(robots={self.robots_list}), got {indices}')
        self.indices = indices
        self.hosted: list[RobotNode] = []

    @property
    def shutdown_requested(self) -> bool:
        return bool(self.hosted) and all(r.shutdown_requested for r in self.hosted)


def make_nodes(**kwargs) -> list[Node]:
    """The ``robot_host`` node and one :class:`HostedRobot` per index (``kwargs``, such
    as ``context``, go to every node)."""
    host = RobotHostNode(**kwargs)
    fault = os.environ.get(TEST_FAULT_ENV, '')
    try:
        for j in host.indices:
            node = HostedRobot(LEADER if j == 0 else FOLLOWER, robot_node_name(j),
                               parameter_overrides=[Parameter('index', value=j)],
                               ticks=host.ticks, **kwargs)
            host.hosted.append(node)
            if fault:
                inject_test_fault(node, fault)
    except BaseException:
        for node in [*host.hosted, host]:
            node.destroy_node()
        raise
    host.get_logger().info(f'hosting {len(host.hosted)} robot(s): ' + ', '.join(
        f'{n.get_name()} ({n.name_})' for n in host.hosted) + f' in pid {os.getpid()}')
    return [host, *host.hosted]


def main(args=None) -> int:
    return run_nodes(make_nodes, args, prog='robot_host')


if __name__ == '__main__':
    sys.exit(main())
