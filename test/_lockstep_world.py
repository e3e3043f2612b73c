"""A lock-step world for one robot node (the test owns ``/clock``; see :mod:`_lockstep`).

:class:`LockstepWorld` runs one leader or follower :class:`RobotNode` in the test process
on simulated time and plays everything around it over DDS: the mocap (it integrates the
node's own commands with the core's unicycle model), the paper's circle as the reference,
and, for a follower, the robot ahead (its pose on the circle, its delay and an OK status).
Each 10 ms instant it sets the clock, lets the node's timers of that instant run, publishes
that instant's inputs stamped with it and waits until the node has taken each of them and
each command, delay and status it sent has arrived back. A stall of the test process
therefore stops simulated time too: every figure below is a function of the script alone.
"""
from __future__ import annotations

import math
import os
import random
import time
from typing import Callable

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.clock import ClockType
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from trajectory_msgs.msg import MultiDOFJointTrajectory

from _lockstep import NS, ClockDriver, reference_msg, set_stamp, stamp_ns, wait_until  # noqa: I100
from formation_ros.core.reference import Circle
from formation_ros.core.robot import KHEPERA_III, SimRobot
from formation_ros.contract import ESTOP_STATE_TOPIC, LATCHED_QOS, REFERENCE_QOS, RELIABLE_QOS
from formation_ros.nodes.estop import EstopRelay

ROBOTS = ('khepera0', 'khepera1', 'khepera2')


class _Logged:
    """The node's logger, recording each line it logs (level, text). One method per level:
    rcutils keys a call site by its line and refuses two severities from one."""

    def __init__(self, logger, lines: list):
        self._logger = logger
        self.lines = lines

    def __getattr__(self, name):
        return getattr(self._logger, name)

    def debug(self, msg, **kw):
        self.lines.append(('debug', str(msg)))
        return self._logger.debug(msg, **kw)

    def info(self, msg, **kw):
        self.lines.append(('info', str(msg)))
        return self._logger.info(msg, **kw)

    def warning(self, msg, **kw):
        self.lines.append(('warning', str(msg)))
        return self._logger.warning(msg, **kw)

    warn = warning

    def error(self, msg, **kw):
        self.lines.append(('error', str(msg)))
        return self._logger.error(msg, **kw)


class LockstepWorld:
    """Mocap, reference and the robot ahead of one in-process robot node, in lock step."""

    PERIOD = 0.01                  # mocap
    T0 = 10.0                      # simulated time of the first instant [s]

    def __init__(self, role: str = 'follower', index: int = 1, *params: Parameter,
                 lag: float = 3.5, estop_publisher: bool = False, estop: bool | None = None,
                 scramble: bool = False):
        from formation_ros.nodes.robot.node import RobotNode

        self.index = index
        self.name = ROBOTS[index]
        self.circle = Circle()
        self.ctx = Context()
        rclpy.init(context=self.ctx)
        self.test = n = rclpy.create_node(f'lockstep_world_{os.getpid()}', context=self.ctx)
        self.clock = ClockDriver(n)
        self.k = -1
        self.t_ns = 0
        x, y, vx, vy = self.circle.sample(-lag * index)
        self.robot = SimRobot(KHEPERA_III, x, y, math.atan2(vy, vx))
        # switches and offsets the tests set
        self.own_on = self.pred_on = self.ref_on = self.delay_on = True
        self.pred_offset = (0.0, 0.0)
        # scramble: every mocap pose carries a random unit quaternion (seeded), not identity
        self.scramble = random.Random(12) if scramble else None
        self.pred_level = DiagnosticStatus.OK
        # what came back: (stamp [s], nu, omega), (stamp of receipt [s], level, message)
        self.cmds: list[tuple[float, float, float]] = []
        self.statuses: list[tuple[float, bytes, str]] = []
        self.delays: list[tuple[float, float, float]] = []
        self.diag: dict[str, str] = {}
        self.diag_count = 0
        self.logs: list[tuple[str, str]] = []
        self.resent = 0
        # every input sent, in order: (kind, stamp [s] as the node converts it, values)
        self.log: list[tuple] = []
        self.own_pub = n.create_publisher(PoseStamped, f'/vrpn_mocap/{self.name}/pose',
                                          RELIABLE_QOS)
        self.ref_pub = n.create_publisher(MultiDOFJointTrajectory, '/formation/reference',
                                          REFERENCE_QOS)
        self.estop_pub = None
        if estop_publisher or estop is not None:
            self.estop_pub = n.create_publisher(Bool, '/formation/estop', LATCHED_QOS)
            if estop is not None:
                self.estop_pub.publish(Bool(data=estop))
                # the nodes take the command volatile: a node started later learns the
                # state from the latched state topic, held here as the convoy's nodes would
                self.estop_state = EstopRelay(n, None, ESTOP_STATE_TOPIC)
                self.estop_state.command(estop, force=True)
        if index > 0:
            pred = ROBOTS[index - 1]
            self.pred_pub = n.create_publisher(PoseStamped, f'/vrpn_mocap/{pred}/pose',
                                               RELIABLE_QOS)
            self.pred_delay_pub = n.create_publisher(JointState, f'/{pred}/delay',
                                                     RELIABLE_QOS)
            self.pred_status_pub = n.create_publisher(DiagnosticStatus, f'/{pred}/status',
                                                      RELIABLE_QOS)
        n.create_subscription(TwistStamped, f'/{self.name}/cmd_vel', self._on_cmd, RELIABLE_QOS)
        n.create_subscription(DiagnosticStatus, f'/{self.name}/status', self._on_status,
                              RELIABLE_QOS)
        n.create_subscription(JointState, f'/{self.name}/delay', self._on_delay, RELIABLE_QOS)
        n.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, RELIABLE_QOS)

        overrides = [Parameter('use_sim_time', value=True),
                     Parameter('cmd_vel_stamped', value=True),
                     Parameter('index', value=index), *params]
        name = 'leader' if role == 'leader' else f'follower_{index}'
        self.node = node = RobotNode(role, name, context=self.ctx, parameter_overrides=overrides)
        node._logger = _Logged(node._logger, self.logs)
        # the node's publications counted, to wait for each to arrive here
        self.sent = {'cmd': 0, 'status': 0, 'delay': 0}
        for key, pub in (('cmd', node.cmd_pub), ('status', node.status_pub),
                         ('delay', node.delay_pub)):
            pub.publish = self._counting(key, pub.publish)
        self.got = {'cmd': 0, 'status': 0, 'delay': 0}
        # the node's subscriptions counted, to wait until it has taken each input
        self.taken: dict[str, int] = {}
        for sub in node.subscriptions:
            if sub.topic_name != '/clock':
                sub.callback = self._taking(sub.topic_name, sub.callback)
        self.ros_timers = [tm for tm in node.timers
                           if tm.clock.clock_type == ClockType.ROS_TIME]
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(n)
        self.ex.add_node(node)
        self._wait_matched()

    # ------------------------------------------------------------ plumbing

    def spin(self) -> None:
        self.ex.spin_once(timeout_sec=0.002)

    def _counting(self, key, publish):
        def counted(msg):
            self.sent[key] += 1
            publish(msg)
        return counted

    def _taking(self, topic, callback):
        def taken(*msg):
            self.taken[topic] = self.taken.get(topic, 0) + 1
            callback(*msg)
        return taken

    def _progress(self):
        return (sum(self.taken.values()), sum(self.got.values()), self.k)

    def wait(self, pred, what: str) -> None:
        wait_until(pred, what, self.spin, self._progress)

    def _wait_matched(self) -> None:
        pubs = [self.own_pub, self.ref_pub]
        if self.index > 0:
            pubs += [self.pred_pub, self.pred_delay_pub, self.pred_status_pub]
        nd = self.node
        outs = [nd.cmd_pub, nd.status_pub, nd.delay_pub]
        self.wait(lambda: all(p.get_subscription_count() >= 1 for p in pubs + outs),
                  'discovery between the test and the node')
        self.got = dict(self.sent)   # what went out before discovery is not waited for

    def close(self) -> None:
        self.ex.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.test.destroy_node()
        rclpy.try_shutdown(context=self.ctx)

    @property
    def t(self) -> float:
        """This instant [s], converted from its stamp as the nodes convert stamps."""
        sec, nsec = divmod(self.t_ns, NS)
        return sec + nsec * 1e-9

    def now_rel(self) -> float:
        return self.t - self.T0

    # ------------------------------------------------------------ one instant

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self._step()

    def run(self, seconds: float) -> None:
        self.step(int(round(seconds / self.PERIOD)))

    def _step(self) -> None:
        if self.k >= 0:
            self.robot.advance(self.PERIOD)
        self.k += 1
        self.t_ns = int(round(self.T0 * NS)) + self.k * int(round(self.PERIOD * NS))
        node = self.node
        self.clock.set(self.t_ns, [node.get_clock()], self.spin)
        # the node's timers of this instant (watchdogs, zero while stopped) run first
        self.wait(lambda: all(tm.time_until_next_call() > 0 for tm in self.ros_timers),
                  "the node's timers of this instant")
        expect = {}
        tr = self.t - self.T0
        if self.index > 0:
            if self.k % 50 == 0:
                self.publish_pred_status(self.pred_level)
                expect[self.pred_status_pub.topic_name] = 1
            if self.pred_on:
                px, py, _, _ = self.circle.sample(tr - 2.5 * (self.index - 1))
                px, py = px + self.pred_offset[0], py + self.pred_offset[1]
                self.pred_pub.publish(self.pose_msg(px, py))
                self.log.append(('pred', self.t, px, py))
                expect[self.pred_pub.topic_name] = 1
            if self.delay_on and self.k % 2 == 0:
                # a delay that varies, so that the (1 - tau_dot) factor of (24a) and the
                # chain's sums are in every follower's commands
                t = self.t_ns * 1e-9
                tau = 2.5 * (self.index - 1) + 0.2 * (1.0 - math.cos(0.5 * t))
                tau_dot = 0.1 * math.sin(0.5 * t)
                m = JointState(name=['tau', 's'], position=[tau, tau],
                               velocity=[tau_dot, tau_dot])
                set_stamp(m.header, self.t_ns)
                self.pred_delay_pub.publish(m)
                self.log.append(('delay', t, tau, tau_dot, tau, tau_dot))
                expect[self.pred_delay_pub.topic_name] = 1
        if self.ref_on and self.k % 2 == 0:
            self.ref_pub.publish(self.reference_msg(tr))
            self.log.append(('ref', self.t_ns * 1e-9, *self.circle.sample(tr)))
            expect[self.ref_pub.topic_name] = 1
        # the instant's other inputs first, then the own pose that triggers the step: the
        # node steps on the same inputs whatever order DDS delivers topics in
        self.deliver(expect)
        if self.own_on:
            self.own_pub.publish(self.pose_msg(self.robot.x, self.robot.y))
            self.log.append(('own', self.t, self.robot.x, self.robot.y))
            self.deliver({self.own_pub.topic_name: 1})

    def deliver(self, expect: dict[str, int]) -> None:
        """Wait until the node has taken ``expect[topic]`` more messages of each topic
        (mocap is best effort: a sample not taken within 0.5 s is sent again, and the
        node counts it as a harmless duplicate), then for its outputs to arrive here."""
        goal = {tp: self.taken.get(tp, 0) + c for tp, c in expect.items()}
        t_pub = time.monotonic()

        def done() -> bool:
            nonlocal t_pub
            if all(self.taken.get(tp, 0) >= g for tp, g in goal.items()):
                return True
            if time.monotonic() - t_pub > 0.5:
                for tp in goal:
                    if self.taken.get(tp, 0) < goal[tp] and tp.startswith('/vrpn_mocap'):
                        self._last_pose[tp]()
                        self.resent += 1
                t_pub = time.monotonic()
            return False

        self._last_pose = {self.own_pub.topic_name: self._resend_own}
        if self.index > 0:
            self._last_pose[self.pred_pub.topic_name] = self._resend_pred
        self.wait(done, f'the node to take {expect} at t = {self.t:.2f}')
        self.wait(lambda: all(self.got[k] >= self.sent[k] for k in self.sent),
                  f"the node's outputs of t = {self.t:.2f} to arrive")
        if self.cmds:
            _, nu, om = self.cmds[-1]
            self.robot.command(nu, om)

    def _resend_own(self) -> None:
        self.own_pub.publish(self.pose_msg(self.robot.x, self.robot.y))

    def _resend_pred(self) -> None:
        px, py, _, _ = self.circle.sample(self.now_rel() - 2.5 * (self.index - 1))
        self.pred_pub.publish(self.pose_msg(px + self.pred_offset[0], py + self.pred_offset[1]))

    # ------------------------------------------------------------ messages

    def pose_msg(self, x: float, y: float, t_ns: int | None = None,
                 frame: str = 'world') -> PoseStamped:
        m = PoseStamped()
        m.header.frame_id = frame
        set_stamp(m.header, self.t_ns if t_ns is None else t_ns)
        m.pose.position.x = x
        m.pose.position.y = y
        if self.scramble is None:
            m.pose.orientation.w = 1.0
        else:
            q = [self.scramble.gauss(0.0, 1.0) for _ in range(4)]
            n = math.sqrt(sum(c * c for c in q))
            o = m.pose.orientation
            o.x, o.y, o.z, o.w = (c / n for c in q)
        return m

    def reference_msg(self, tr: float) -> MultiDOFJointTrajectory:
        return reference_msg(self.t_ns, *self.circle.sample(tr))

    def publish_pred_status(self, level: bytes, message: str = '') -> None:
        self.pred_level = level
        self.pred_status_pub.publish(DiagnosticStatus(
            level=level, name='fake_pred', hardware_id=ROBOTS[self.index - 1],
            message=message or ('running' if level == DiagnosticStatus.OK else 'fault: test')))

    def send(self, pub, msg) -> None:
        """Publish ``msg`` now (at this instant) and wait until the node has taken it."""
        pub.publish(msg)
        self.deliver({pub.topic_name: 1})

    def estop(self, on: bool) -> None:
        if self.estop_pub is None:
            self.estop_pub = self.test.create_publisher(Bool, '/formation/estop', LATCHED_QOS)
        self.send(self.estop_pub, Bool(data=on))

    # ------------------------------------------------------------ records

    def _on_cmd(self, msg: TwistStamped) -> None:
        self.got['cmd'] += 1
        self.cmds.append((stamp_ns(msg.header.stamp) / NS, msg.twist.linear.x,
                          msg.twist.angular.z))

    def _on_status(self, msg: DiagnosticStatus) -> None:
        self.got['status'] += 1
        self.statuses.append((self.t, msg.level, msg.message))

    def _on_delay(self, msg: JointState) -> None:
        self.got['delay'] += 1
        self.delays.append((stamp_ns(msg.header.stamp) / NS, msg.position[0], msg.velocity[0]))

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            if st.hardware_id == self.name:
                self.diag = {kv.key: kv.value for kv in st.values}
                self.diag_count += 1

    def cmds_since(self, t: float) -> list[tuple[float, float, float]]:
        return [c for c in self.cmds if c[0] >= t - 1e-9]

    def moving_since(self, t: float) -> bool:
        return any(nu != 0.0 or om != 0.0 for _, nu, om in self.cmds_since(t))

    def after_first_zero(self, t: float) -> list[tuple[float, float, float]]:
        """The commands from the first zero stamped ``t`` or later on."""
        cmds = self.cmds_since(t)
        k = next((i for i, (_, nu, om) in enumerate(cmds) if nu == 0.0 and om == 0.0),
                 len(cmds))
        return cmds[k:]

    def first_zero_after(self, t: float) -> float | None:
        return next((s for s, nu, om in self.cmds_since(t) if nu == 0.0 and om == 0.0), None)

    def status_now(self) -> tuple[bytes, str]:
        return self.statuses[-1][1:] if self.statuses else (None, '')

    def fresh_diag(self) -> dict[str, str]:
        """The robot's /diagnostics of the next whole simulated second."""
        n = self.diag_count
        while self.diag_count == n:
            self.step()
            if self.k % 100 == 0:          # the 1 Hz timer has run: wait for its message
                self.wait(lambda: self.diag_count > n, '/diagnostics')
        return dict(self.diag)

    def log_count(self, text: str) -> int:
        return sum(text in line for _, line in self.logs)

    def run_until(self, pred: Callable[[], bool], seconds: float, what: str) -> float:
        """Step until ``pred()``, at most ``seconds`` of simulated time; the time it held."""
        for _ in range(int(round(seconds / self.PERIOD))):
            if pred():
                return self.t
            self.step()
        assert pred(), f'{what}: not within {seconds} s of simulated time'
        return self.t
