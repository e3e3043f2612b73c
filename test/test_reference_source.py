"""A robot whose trajectory node is gone stops and says why (nodes.source_watch), over DDS
on simulated time: the test owns /clock and the leader's mocap and steps them in lock step.

- a running leader whose trajectory node exits: zero command, status ERROR naming the
  cause, one log line; simulated time is held meanwhile (as a lock-step clock holds for
  the missing reference), so the reference watchdog on the node clock cannot be what
  noticed;
- a leader whose trajectory node never came (refused: trajectory:=waypoints without a
  valid waypoints_file, which exits 2 naming the parameter): a zero command, a WARN status
  and one warning naming the cause, instead of waiting silently; it runs once a good
  trajectory node comes.
"""
from __future__ import annotations

import os
import signal
import threading
import time

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

import pytest  # noqa: E402
import rclpy  # noqa: E402
from _nodes_support import NodeProcess, node_cmd, wait_for  # noqa: E402
from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import PoseStamped, Twist  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402

from formation_ros.core.reference import Circle  # noqa: E402
from formation_ros.contract import RELIABLE_QOS  # noqa: E402
from formation_ros.nodes.robot.source_watch import ABSENT, GONE, SourcePresence  # noqa: E402

NS = 1_000_000_000
ROBOT = 'khepera0'
STEP_NS = 10_000_000            # 10 ms of simulated time per /clock tick, one mocap sample each


def test_presence_decision():
    p = SourcePresence(t0=100.0, grace=5.0)
    assert p.update(0, 104.9) is None           # early: discovery takes a while
    assert p.update(0, 105.0) == ABSENT
    assert p.update(1, 106.0) is None
    assert p.update(0, 106.5) == GONE           # it was there: gone at once, no grace
    assert p.update(2, 107.0) is None           # a new trajectory node
    q = SourcePresence(t0=0.0, grace=5.0)
    assert q.update(0, 1.0, heard=True) == GONE  # its data came, it left before a look


class Harness:
    """The test's node: /clock, the leader's own mocap, and what the leader sends back."""

    def __init__(self) -> None:
        self.ctx = Context()
        rclpy.init(context=self.ctx)
        self.node = n = rclpy.create_node('test_source_harness', context=self.ctx)
        self.clock_pub = n.create_publisher(Clock, '/clock', 10)
        self.pose_pub = n.create_publisher(PoseStamped, f'/vrpn_mocap/{ROBOT}/pose',
                                           RELIABLE_QOS)
        self.lock = threading.Lock()
        self.cmds: list[tuple[float, float]] = []
        self.statuses: list[tuple[int, str]] = []
        n.create_subscription(Twist, f'/{ROBOT}/cmd_vel', self._on_cmd, RELIABLE_QOS)
        n.create_subscription(DiagnosticStatus, f'/{ROBOT}/status', self._on_status,
                              RELIABLE_QOS)
        self.t_ns = 0
        self.x, self.y, _, _ = Circle().sample(0.0)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(n)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        while not self.stop.is_set():
            try:
                self.executor.spin_once(timeout_sec=0.02)
            except Exception:  # noqa: BLE001 - context shut down under us at close()
                return

    def _on_cmd(self, m: Twist) -> None:
        with self.lock:
            self.cmds.append((m.linear.x, m.angular.z))

    def _on_status(self, m: DiagnosticStatus) -> None:
        level = m.level if isinstance(m.level, int) else ord(m.level)
        with self.lock:
            self.statuses.append((level, m.message))

    def tick(self) -> None:
        """One step of simulated time: /clock, then the mocap sample stamped with it."""
        self.t_ns += STEP_NS
        c = Clock()
        c.clock.sec, c.clock.nanosec = divmod(self.t_ns, NS)
        self.clock_pub.publish(c)
        p = PoseStamped()
        p.header.frame_id = 'world'
        p.header.stamp = c.clock
        p.pose.position.x, p.pose.position.y = self.x, self.y
        p.pose.orientation.w = 1.0
        self.pose_pub.publish(p)

    def step_until(self, pred, timeout: float) -> bool:
        """Step simulated time (10 ms a tick) until ``pred``, in lock step with the leader:
        once it has commanded at all, a tick only after a command since the tick before
        the last (it commands every control period, 2 ticks), so a loaded leader slows
        the clock instead of seeing its pose go stale (a tick every 5 ms of wall time
        regardless let a loaded leader find its pose 2.41 s old); before that, one tick
        per 5 ms; and one per 0.1 s at least (a timer that waits on the clock cannot
        hold it for ever: 2 s of wall for its 0.2 s pose timeout). ``timeout``: the
        outer bound."""
        marks = [0, 0]              # commands received at the last two ticks
        last = [time.monotonic()]

        def go() -> bool:
            if pred():
                return True
            with self.lock:
                n = len(self.cmds)
            if n == 0 or n > marks[0] or time.monotonic() - last[0] > 0.1:
                self.tick()
                marks[:] = [marks[1], n]
                last[0] = time.monotonic()
            return False
        return wait_for(go, timeout, 0.005)

    def moving(self) -> bool:
        with self.lock:
            return bool(self.cmds) and any(abs(v) > 1e-6 for v, _ in self.cmds[-3:])

    def last_cmd_zero(self) -> bool:
        with self.lock:
            return bool(self.cmds) and self.cmds[-1] == (0.0, 0.0)

    def status_has(self, level: int, text: str) -> bool:
        with self.lock:
            return any(lv == level and text in msg for lv, msg in self.statuses)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=2.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def leader(tmp_path):
    return NodeProcess(node_cmd('leader', 'use_sim_time:=true', index=0), tmp_path, 'leader')


def test_a_trajectory_node_that_exits_stops_the_running_leader(tmp_path):
    h = Harness()
    traj = NodeProcess(node_cmd('trajectory', 'use_sim_time:=true'), tmp_path, 'trajectory')
    robot = leader(tmp_path)
    try:
        # measured: running after ~3 s of wall time (discovery); 90 s on a loaded machine
        assert h.step_until(h.moving, 90), robot.output() + traj.output()
        t_held = h.t_ns
        traj.signal(signal.SIGINT)
        assert traj.wait(30) == 0, traj.output()
        # simulated time now stands still (no more ticks): the wall-clock graph watch acts.
        # measured: within 0.5-1 s of wall time (its period 0.5 s plus discovery's notice)
        assert wait_for(lambda: h.status_has(DiagnosticStatus.ERROR[0], 'trajectory gone'),
                        30, 0.02), robot.output()
        assert wait_for(h.last_cmd_zero, 10, 0.02), h.cmds[-5:]
        assert h.t_ns == t_held
        out = robot.output()
        lines = [ln for ln in out.splitlines() if 'trajectory gone' in ln]
        assert len(lines) == 1 and 'WARN' in lines[0] and '/formation/reference' in lines[0], out
        assert robot.alive()
    finally:
        robot.stop()
        traj.stop()
        h.close()


@pytest.mark.slow
def test_a_refused_trajectory_node_is_reported_by_the_leader(tmp_path):
    h = Harness()
    robot = leader(tmp_path)
    try:
        for bad in ([], ['waypoints_file:=' + str(tmp_path / 'missing.yaml')]):
            traj = NodeProcess(node_cmd('trajectory', 'use_sim_time:=true',
                                        'trajectory:=waypoints', *bad), tmp_path, 'trajectory')
            assert traj.wait(60) == 2, traj.output()
            out = traj.output()
            traj.stop()
            assert "refused: parameter 'waypoints_file'" in out, out
            assert ('needs a waypoints_file' if not bad else 'does not exist') in out, out
        # the leader has its pose and a clock, but no reference: it says so (measured:
        # 5.0-5.5 s of wall time after its start, SOURCE_GRACE; 60 s on a loaded machine)
        assert h.step_until(lambda: h.status_has(DiagnosticStatus.WARN[0], 'no trajectory'),
                            60), robot.output()
        assert wait_for(h.last_cmd_zero, 10, 0.02)
        assert not h.moving()
        out = robot.output()
        lines = [ln for ln in out.splitlines() if 'no trajectory' in ln]
        assert len(lines) == 1 and 'WARN' in lines[0] and '/formation/reference' in lines[0], out
        # a good trajectory node now: the leader says so and runs
        traj = NodeProcess(node_cmd('trajectory', 'use_sim_time:=true'), tmp_path, 'trajectory')
        try:
            assert h.step_until(h.moving, 90), robot.output() + traj.output()
            # the wall-time look comes within its 0.5 s period of the match
            assert wait_for(lambda: 'the reference has a publisher now' in robot.output(),
                            30, 0.05), robot.output()
        finally:
            traj.stop()
    finally:
        robot.stop()
        h.close()
