"""Test support for the nodes as processes: the command line, the process, and a
wall-clock world.

:class:`World` is the stand-in for everything around one robot node running in a
subprocess on wall time: the mocap (it integrates the node's own commands with the core's
unicycle model and publishes the pose at 100 Hz), the trajectory (the paper's circle at
50 Hz), and, for a follower, the robot ahead (its pose on the circle, an all-zero delay and
an OK status). Only for wall-clock behaviour; the rest is in lock step (:mod:`_lockstep`).
"""
from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import threading
import time
import traceback
from collections import deque
from pathlib import Path

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

import rclpy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import PoseStamped, Twist  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from trajectory_msgs.msg import MultiDOFJointTrajectory  # noqa: E402

from formation_ros.core.reference import Circle  # noqa: E402
from formation_ros.core.robot import KHEPERA_III, SimRobot  # noqa: E402
from formation_ros.contract import REFERENCE_QOS, RELIABLE_QOS  # noqa: E402

from _lockstep import reference_msg  # noqa: E402,I100
from _wait import wait_for  # noqa: E402,F401 (re-exported for the node tests)

REPO = Path(__file__).resolve().parent.parent
ROBOTS = ('khepera0', 'khepera1', 'khepera2')


def spin_in_thread(ctx, executor) -> threading.Thread:
    """Spin ``executor`` in a daemon thread until ``ctx`` shuts down. An exception while
    the context is up is kept in the thread's ``errors`` (tracebacks) and the spin goes on,
    so a test that goes deaf can say why; one from shutting down under it ends the thread."""
    errors: list[str] = []

    def spin() -> None:
        while ctx.ok() and len(errors) < 20:
            try:
                executor.spin_once(timeout_sec=0.05)
            except Exception:   # noqa: BLE001 - kept for the test's failure message
                if not ctx.ok():
                    return
                errors.append(traceback.format_exc())

    th = threading.Thread(target=spin, daemon=True)
    th.errors = errors
    th.start()
    return th


def node_cmd(role: str, *params: str, index: int | None = None) -> list[str]:
    """The command line of a node run as a module (what the console scripts run)."""
    if role == 'trajectory':
        cmd = [sys.executable, '-m', 'formation_ros.nodes.trajectory']
    elif role == 'khepera_sim':
        cmd = [sys.executable, '-m', 'formation_ros.nodes.khepera_sim']
    else:
        cmd = [sys.executable, '-m', 'formation_ros.nodes.robot.node', role]
    cmd += ['--ros-args']
    if index is not None:
        cmd += ['-p', f'index:={index}']
    for p in params:
        cmd += ['-p', p]
    return cmd


def env() -> dict:
    e = dict(os.environ)
    e['PYTHONPATH'] = str(REPO) + os.pathsep + e.get('PYTHONPATH', '')
    e['PYTHONUNBUFFERED'] = '1'
    e.setdefault('RCUTILS_COLORIZED_OUTPUT', '0')
    return e


class NodeProcess:
    """A node in a subprocess, stdout/stderr to files (read them with :meth:`output`)."""

    def __init__(self, cmd: list[str], workdir: Path, name: str = 'node'):
        self.cmd = cmd
        self.out_path = workdir / f'{name}.out'
        self.err_path = workdir / f'{name}.err'
        self._out = self.out_path.open('w')
        self._err = self.err_path.open('w')
        self.proc = subprocess.Popen(cmd, stdout=self._out, stderr=self._err, env=env(),
                                     cwd=workdir,
                                     preexec_fn=lambda: signal.signal(signal.SIGINT,
                                                                      signal.SIG_DFL))

    def output(self) -> str:
        self._out.flush()
        self._err.flush()
        return self.out_path.read_text() + self.err_path.read_text()

    def stderr(self) -> str:
        self._err.flush()
        return self.err_path.read_text()

    def alive(self) -> bool:
        return self.proc.poll() is None

    def signal(self, sig: int) -> None:
        self.proc.send_signal(sig)

    def wait(self, timeout: float) -> int:
        return self.proc.wait(timeout=timeout)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._out.close()
        self._err.close()


class World:
    """WALL CLOCK: mocap, trajectory and the robot ahead for one robot node in a process,
    for the tests of what only exists on wall time (signals, the real-time watchdog).
    Everything else runs in lock step (:mod:`_lockstep`)."""

    MOCAP_PERIOD = 0.01
    REF_EVERY = 2                  # reference and the robot ahead's delay at 50 Hz

    def __init__(self, index: int = 0, lag: float = 2.5):
        self.index = index
        self.name = ROBOTS[index]
        self.circle = Circle()
        self.ctx = Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node(f'test_world_{os.getpid()}', context=self.ctx)
        n = self.node
        self.clock = n.get_clock()
        self.lock = threading.Lock()
        # the robot under test starts on the circle, `lag` seconds behind the leader's point
        # for a follower (about where its delay will put it), heading along the path
        x, y, vx, vy = self.circle.sample(-lag * index)
        self.robot = SimRobot(KHEPERA_III, x, y, math.atan2(vy, vx))
        self.t0 = self.now()
        self.last_tick = None
        self.ticks = 0
        self.own_on = True                          # the switch the tests flip
        self.cmds: deque = deque(maxlen=100000)     # (monotonic, nu, omega)
        self.own_pub = n.create_publisher(PoseStamped, f'/vrpn_mocap/{self.name}/pose',
                                          RELIABLE_QOS)
        self.ref_pub = n.create_publisher(MultiDOFJointTrajectory, '/formation/reference',
                                          REFERENCE_QOS)
        if index > 0:
            pred = ROBOTS[index - 1]
            self.pred_pub = n.create_publisher(PoseStamped, f'/vrpn_mocap/{pred}/pose',
                                               RELIABLE_QOS)
            self.pred_delay_pub = n.create_publisher(JointState, f'/{pred}/delay', RELIABLE_QOS)
            self.pred_status_pub = n.create_publisher(DiagnosticStatus, f'/{pred}/status',
                                                      RELIABLE_QOS)
        n.create_subscription(Twist, f'/{self.name}/cmd_vel', self._on_cmd, RELIABLE_QOS)
        n.create_timer(self.MOCAP_PERIOD, self._tick)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(n)
        self._thread = spin_in_thread(self.ctx, self.executor)

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)
        self._thread.join(timeout=2.0)

    def now(self) -> float:
        return self.clock.now().nanoseconds * 1e-9

    def pose_msg(self, t: float, x: float, y: float) -> PoseStamped:
        m = PoseStamped()
        m.header.frame_id = 'world'
        ns = int(round(t * 1e9))
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(ns, 1_000_000_000)
        m.pose.position.x = x
        m.pose.position.y = y
        m.pose.orientation.w = 1.0
        return m

    def _tick(self) -> None:
        t = self.now()
        with self.lock:
            if self.last_tick is not None:
                self.robot.advance(t - self.last_tick)
            self.last_tick = t
            x, y = self.robot.x, self.robot.y
        self.ticks += 1
        if self.own_on:
            self.own_pub.publish(self.pose_msg(t, x, y))
        tr = t - self.t0
        if self.index > 0:
            px, py, _, _ = self.circle.sample(tr - 2.5 * (self.index - 1))
            self.pred_pub.publish(self.pose_msg(t, px, py))
        if self.ticks % self.REF_EVERY:
            return
        self.ref_pub.publish(reference_msg(int(round(t * 1e9)), *self.circle.sample(tr)))
        if self.index > 0:
            tau = 2.5 * (self.index - 1)
            self.pred_delay_pub.publish(JointState(name=['tau', 's'], position=[tau, tau],
                                                   velocity=[0.0, 0.0]))
            if self.ticks % 50 == 0:
                self.pred_status_pub.publish(DiagnosticStatus(
                    level=DiagnosticStatus.OK, name='fake_pred', message='running',
                    hardware_id=ROBOTS[self.index - 1]))

    def _on_cmd(self, msg) -> None:
        with self.lock:
            self.robot.command(msg.linear.x, msg.angular.z)
        self.cmds.append((time.monotonic(), msg.linear.x, msg.angular.z))

    def cmds_since(self, mono: float) -> list[tuple[float, float, float]]:
        return [c for c in list(self.cmds) if c[0] >= mono]

    def moving_since(self, mono: float) -> bool:
        return any(abs(nu) > 1e-6 or abs(om) > 1e-6 for _, nu, om in self.cmds_since(mono))

    def first_zero_after(self, mono: float) -> float | None:
        for c in self.cmds_since(mono):
            if c[1] == 0.0 and c[2] == 0.0:
                return c[0]
        return None

    def wait_running(self, timeout: float = 20.0) -> bool:
        """Until the node publishes non-zero commands (it has every input and steps)."""
        return wait_for(lambda: self.moving_since(time.monotonic() - 0.1), timeout, 0.02)
