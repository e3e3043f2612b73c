"""The convoy e-stop on DDS: the relay every node runs, and the ``/formation/estop`` service.

The decisions (which state is newest, who has acknowledged) are
:mod:`formation_ros.core.estop`'s; this module turns them into messages.

- Command topic ``/formation/estop`` (``std_msgs/Bool``): subscribed reliable + volatile,
  which matches the plain ``ros2 topic pub`` (volatile) and transient-local publishers.
- State topic ``/formation/estop_state`` (``diagnostic_msgs/DiagnosticStatus``,
  reliable, transient local, depth 1): a node that hears a command, or adopts a newer
  state from another node, publishes it there. So one node hearing a ``--once`` command is
  enough, and a node started later gets the newest state from any node still running.
  A node creates its state publisher only once it knows a state, so "a state publisher
  is in the graph" means "some node holds a state" (see :meth:`EstopRelay.others_hold_state`).
- Each robot reports the state it holds in its ``/<robot>/status`` (values ``estop``,
  ``estop_generation``): that is the acknowledgement :class:`EstopCommander` waits for.

The generation is the time a node heard the command, not the command's DDS source
timestamp: Jazzy's EventsExecutor (the nodes' executor) cannot hand a callback the
message info (a two-argument callback fails with ``SystemError``).
"""
from __future__ import annotations

import threading
import time
from typing import Callable, Iterable

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from rclpy.node import Node
from std_msgs.msg import Bool

from .. import contract
from ..core.estop import Acks, EstopCommand, EstopLatch

ENGAGED = 'engaged'
RELEASED = 'released'


def state_msg(cmd: EstopCommand, sender: str) -> DiagnosticStatus:
    return DiagnosticStatus(
        level=DiagnosticStatus.ERROR if cmd.engaged else DiagnosticStatus.OK,
        name=sender, message=ENGAGED if cmd.engaged else RELEASED, hardware_id='formation',
        values=[KeyValue(key='generation', value=str(cmd.generation)),
                KeyValue(key='origin', value=cmd.origin)])


def parse_state(msg: DiagnosticStatus) -> EstopCommand | None:
    """The state in a ``/formation/estop_state`` message, or None if it is malformed."""
    if msg.message not in (ENGAGED, RELEASED):
        return None
    values = {kv.key: kv.value for kv in msg.values}
    try:
        gen = int(values.get('generation', ''))
    except ValueError:
        return None
    return EstopCommand(msg.message == ENGAGED, gen, values.get('origin', ''))


def status_values(latch: EstopLatch) -> list[KeyValue]:
    """A robot's acknowledgement, in its status."""
    return [KeyValue(key='estop', value='true' if latch.engaged else 'false'),
            KeyValue(key='estop_generation', value=str(latch.generation))]


def parse_status(msg: DiagnosticStatus) -> tuple[bool, int] | None:
    """(engaged, generation) from a robot's status, or None if it does not say."""
    values = {kv.key: kv.value for kv in msg.values}
    if 'estop' not in values:
        return None
    try:
        gen = int(values.get('estop_generation', '0'))
    except ValueError:
        gen = 0
    return values['estop'] == 'true', gen


class EstopRelay:
    """A node's part of the convoy e-stop: hears commands, adopts and passes on states.

    ``on_change(engaged)`` is called for every state adopted, a newer generation of the
    same state included (a robot then reports the new generation: its acknowledgement).
    ``command_topic`` None: no command subscription (a
    commander that only publishes states).
    """

    def __init__(self, node: Node, command_topic: str | None, state_topic: str,
                 on_change: Callable[[bool], None] | None = None):
        self.node = node
        self.latch = EstopLatch()
        self.state_topic = state_topic
        self.command_topic = command_topic
        self.on_change = on_change
        self.heard = 0            # commands heard directly
        self._pub = None
        self._name = node.get_fully_qualified_name()
        node.create_subscription(DiagnosticStatus, state_topic, self._on_state,
                                 contract.LATCHED_SUB_QOS)
        if command_topic:
            node.create_subscription(Bool, command_topic, self._on_command,
                                     contract.RELIABLE_QOS)

    def command(self, engaged: bool, force: bool = False) -> EstopCommand | None:
        """A command heard directly: adopted and passed on (None if it changed nothing)."""
        before = self.latch.state
        cmd = self.latch.hear(engaged, time.time_ns(), self._name, force=force)
        if cmd is not None:
            self._adopted(cmd, before)
        return cmd

    def _on_command(self, msg: Bool) -> None:
        self.heard += 1
        self.command(msg.data)

    def _on_state(self, msg: DiagnosticStatus) -> None:
        cmd = parse_state(msg)
        if cmd is None or msg.name == self._name:
            return
        before = self.latch.state
        if self.latch.offer(cmd):
            self._adopted(cmd, before)

    def _adopted(self, cmd: EstopCommand, before: EstopCommand | None = None) -> None:
        # the own robot first (it stops in this callback), then every other node
        if self.on_change is not None:
            self.on_change(cmd.engaged)
        if self._pub is None:
            self._pub = self.node.create_publisher(DiagnosticStatus, self.state_topic,
                                                   contract.LATCHED_QOS)
        self._pub.publish(state_msg(cmd, self._name))

    def others_hold_state(self) -> bool:
        """Some other node has a state publisher, i.e. holds a state it may not have
        delivered here yet."""
        own = 1 if self._pub is not None else 0
        return self.node.count_publishers(self.state_topic) > own

    def command_publishers(self) -> int:
        return self.node.count_publishers(self.command_topic) if self.command_topic else 0


class EstopCommander:
    """Sends e-stop commands and follows the robots' acknowledgements (their statuses):
    the part the ``/formation/estop`` service and the ``estop`` tool share."""

    def __init__(self, node: Node, robots: Iterable[str], state_topic: str,
                 status_topic: str = contract.STATUS_TOPIC):
        self.relay = EstopRelay(node, None, state_topic)
        self.acks = Acks(robots)
        self.robots = self.acks.robots
        for r in self.robots:
            node.create_subscription(DiagnosticStatus, contract.robot_topic(status_topic, r),
                                     lambda m, r=r: self._on_status(r, m),
                                     contract.LATCHED_SUB_QOS)

    def _on_status(self, robot: str, msg: DiagnosticStatus) -> None:
        got = parse_status(msg)
        if got is not None:
            self.acks.report(robot, *got)

    def send(self, engaged: bool) -> EstopCommand:
        """A new command (always a new generation), passed on over the state topic."""
        return self.relay.command(engaged, force=True)

    def missing(self, cmd: EstopCommand) -> list[str]:
        return self.acks.missing(cmd.engaged, cmd.generation)


def wait_text(engaged: bool, missing: list[str], timeout: float) -> str:
    what = 'engaged' if engaged else 'released'
    if not missing:
        return f'e-stop {what}: every robot acknowledged'
    return (f'e-stop {what}, but not acknowledged within {timeout:g} s by: '
            + ', '.join(missing))


class EstopService:
    """``/formation/estop`` (``std_srvs/SetBool``: true engages, false releases), answered
    once every robot acknowledged, or after ``timeout`` s (wall) with success false naming
    the robots that did not.

    It waits in an ``async`` callback, which rclpy runs as a task only on its Python
    executors (Jazzy's EventsExecutor, the nodes' executor, calls a service callback
    synchronously), so it lives on a small node of its own, spun by a
    SingleThreadedExecutor in a daemon thread: the host node's executor never waits.
    """

    POLL = 0.02     # wall seconds between looks at the acknowledgements

    def __init__(self, host: Node, robots: Iterable[str], state_topic: str,
                 timeout: float, service: str = contract.ESTOP_SERVICE):
        import rclpy
        from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
        from rclpy.executors import SingleThreadedExecutor
        from std_srvs.srv import SetBool

        self.timeout = timeout
        ctx = host.context
        # no global arguments: the host's params file (use_sim_time, ...) is not for it
        self.node = rclpy.create_node(f'{host.get_name()}_estop', namespace=host.get_namespace(),
                                      context=ctx, use_global_arguments=False,
                                      start_parameter_services=False)
        self.commander = EstopCommander(self.node, robots, state_topic)
        self._pending: list = []
        group = MutuallyExclusiveCallbackGroup()        # not the poll timer's group
        self.node.create_service(SetBool, service, self._on_call, callback_group=group)
        # runs only while a call waits (the trajectory process is not woken for nothing)
        self._timer = self.node.create_timer(self.POLL, self._poll)
        self._timer.cancel()
        self._ex = SingleThreadedExecutor(context=ctx)
        self._ex.add_node(self.node)
        self._stop = False
        self._thread = threading.Thread(target=self._spin, name='estop_service', daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop and self.node.context.ok():
            try:
                self._ex.spin_once(timeout_sec=0.1)
            except Exception:   # noqa: BLE001 - report it; the service must keep answering
                if self._stop or not self.node.context.ok():
                    return
                import traceback
                traceback.print_exc()

    async def _on_call(self, request, response):
        from rclpy.task import Future

        cmd = self.commander.send(bool(request.data))
        done = Future()
        self._pending.append((cmd, time.monotonic() + self.timeout, done))
        self._timer.reset()
        missing = await done
        response.success = not missing
        response.message = wait_text(cmd.engaged, missing, self.timeout)
        if response.success:         # (rclpy wants one severity per call site)
            self.node.get_logger().info(response.message)
        else:
            self.node.get_logger().warning(response.message)
        return response

    def _poll(self) -> None:
        now = time.monotonic()
        keep = []
        for cmd, deadline, fut in self._pending:
            missing = self.commander.missing(cmd)
            if not missing or now > deadline:
                fut.set_result(missing)
            else:
                keep.append((cmd, deadline, fut))
        self._pending = keep
        if not keep:
            self._timer.cancel()

    def close(self) -> None:
        self._stop = True
        self._thread.join(timeout=2.0)
        try:
            self._ex.shutdown(timeout_sec=0.5)
            self.node.destroy_node()
        except Exception:       # noqa: BLE001 - the context may be gone already
            pass
