"""The convoy e-stop over real DDS, on simulated time (issue 11, item 1).

One convoy for the whole module: the trajectory, the leader, two followers and three
``khepera_sim``, each its own process, all on ``use_sim_time``. The test owns ``/clock``:
it holds time while it sends an e-stop, waits (wall-clock deadline) until every robot's
latched status acknowledges it, then steps time in control periods. So "stopped within one
control period" is checked on command stamps: every command stamped after the e-stop
instant is zero.

The followers listen for the e-stop command on a topic nobody publishes
(:data:`UNHEARD`): only the leader and the trajectory node hear the command itself, so
every follower that stops was stopped by the state passed on to it.
"""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from _nodes_support import ROBOTS, NodeProcess, env, node_cmd, spin_in_thread, wait_for  # noqa: I100

import rclpy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import TwistStamped, Vector3Stamped  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from std_msgs.msg import Bool  # noqa: E402
from std_srvs.srv import SetBool  # noqa: E402

from formation_ros.core.reference import Circle  # noqa: E402
from formation_ros.sim.single import default_layout  # noqa: E402
from formation_ros.contract import LATCHED_SUB_QOS, RELIABLE_QOS  # noqa: E402
from formation_ros.nodes.estop import parse_status  # noqa: E402

pytestmark = [pytest.mark.dds, pytest.mark.slow]

NS = 1_000_000_000
PERIOD_NS = 20_000_000            # the control period (default 0.02 s)
TICK_NS = 10_000_000              # one mocap period (khepera_sim's default 100 Hz)
ACK_S = 20.0                      # wall deadline for every status to acknowledge
STEP_S = 20.0                     # wall deadline for one clock step's commands to arrive
UNHEARD = '/estop_test/unheard'   # the followers' e-stop command topic: nobody publishes it


class Bench:
    """The test's side: owns /clock, records every robot's stamped commands and status."""

    def __init__(self):
        self.ctx = Context()
        rclpy.init(context=self.ctx)
        n = self.node = rclpy.create_node('estop_bench', context=self.ctx)
        self.cli_node = rclpy.create_node('estop_bench_cli', context=self.ctx)   # never spun
        self.clock_pub = n.create_publisher(Clock, '/clock', RELIABLE_QOS)
        self.t_ns = 0
        self.cmds = {r: [] for r in ROBOTS}          # (stamp ns, nu, omega)
        self.status = {r: None for r in ROBOTS}       # newest DiagnosticStatus
        self.errs = {r: [] for r in ROBOTS}           # (stamp ns, ‖x̃‖)
        for r in ROBOTS:
            n.create_subscription(Vector3Stamped, f'/{r}/tracking_error', lambda m, r=r:
                                  self.errs[r].append((m.header.stamp.sec * NS
                                                       + m.header.stamp.nanosec, m.vector.z)),
                                  RELIABLE_QOS)
            n.create_subscription(TwistStamped, f'/{r}/cmd_vel',
                                  lambda m, r=r: self._on_cmd(r, m), RELIABLE_QOS)
            n.create_subscription(DiagnosticStatus, f'/{r}/status',
                                  lambda m, r=r: self.status.__setitem__(r, m),
                                  LATCHED_SUB_QOS)
        self.srv = n.create_client(SetBool, '/formation/estop')
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(n)
        self.th = spin_in_thread(self.ctx, self.ex)

    def _on_cmd(self, r, m):
        st = m.header.stamp
        self.cmds[r].append((st.sec * NS + st.nanosec, m.twist.linear.x, m.twist.angular.z))

    def close(self):
        self.ex.shutdown(timeout_sec=1.0)
        self.cli_node.destroy_node()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)
        self.th.join(timeout=2)

    # ---------------------------------------------------------------- time
    def publish_clock(self):
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(self.t_ns, NS)
        self.clock_pub.publish(msg)

    def newest(self, r) -> int:
        c = self.cmds[r]
        return c[-1][0] if c else -1

    def stepped(self, r) -> bool:
        return self.newest(r) > self.t_ns - PERIOD_NS

    def step_to(self, t_ns: int, robots=ROBOTS):
        """Step /clock one mocap period at a time to ``t_ns``; after each step wait until
        every robot of ``robots`` has sent a command within the last control period (a
        moving robot commands at its mocap sample's stamp, a stopped one sends zero at
        the clock's time). While it waits the step is published again, for a /clock
        subscription that matched after it went out."""
        while self.t_ns < t_ns:
            self.t_ns += TICK_NS
            end = time.monotonic() + STEP_S
            while not all(self.stepped(r) for r in robots):
                assert time.monotonic() < end, (
                    f'no command in the period up to {self.t_ns / NS:.2f} s from '
                    f'{[r for r in robots if not self.stepped(r)]}')
                self.publish_clock()
                wait_for(lambda: all(self.stepped(r) for r in robots), 0.05, 0.002)

    # ---------------------------------------------------------------- queries
    def acked(self, engaged: bool, robots=ROBOTS) -> bool:
        for r in robots:
            st = self.status[r]
            got = parse_status(st) if st is not None else None
            if got is None or got[0] != engaged:
                return False
        return True

    def moving_after(self, r, t_ns) -> bool:
        return any(nu != 0.0 or om != 0.0 for t, nu, om in self.cmds[r] if t > t_ns)

    def commands_after(self, r, t_ns) -> list:
        return [c for c in self.cmds[r] if c[0] > t_ns]

    def publish_once(self, data: bool) -> float:
        """``ros2 topic pub --once /formation/estop std_msgs/msg/Bool``: a reliable, volatile
        publisher that publishes as soon as the first subscriber matches and is destroyed
        0.1 s later (the CLI's own wall-clock behaviour, copied). Returns the wall time
        of the publication."""
        # on a node the spin thread does not spin: destroying a publisher destroys its QoS
        # event handlers, which that thread's wait set would otherwise hold (the race
        # killed the thread under load, and every later status went unseen)
        # both nodes that listen (the trajectory and the leader) matched, not just one: a
        # volatile sample reaches only readers that have matched this writer too (in one
        # full suite no node heard a sample sent once the first reader had matched)
        pub = self.cli_node.create_publisher(Bool, '/formation/estop', RELIABLE_QOS)
        assert wait_for(lambda: pub.get_subscription_count() >= 2, ACK_S)
        pub.publish(Bool(data=data))
        t = time.monotonic()
        time.sleep(0.1)
        self.cli_node.destroy_publisher(pub)
        return t

    def call(self, data: bool, timeout: float = 60.0):
        assert self.srv.wait_for_service(timeout_sec=ACK_S)
        fut = self.srv.call_async(SetBool.Request(data=data))
        assert wait_for(fut.done, timeout), 'no answer from the e-stop service'
        return fut.result()


def robot_cmd(j: int) -> list[str]:
    if j == 0:
        return node_cmd('leader', 'use_sim_time:=true', 'cmd_vel_stamped:=true')
    return node_cmd('follower', 'use_sim_time:=true', 'cmd_vel_stamped:=true',
                    f'estop_topic:={UNHEARD}', index=j)


@pytest.fixture(scope='module')
def convoy(tmp_path_factory):
    work = tmp_path_factory.mktemp('estop')
    bench = Bench()
    procs = {'trajectory': NodeProcess(node_cmd('trajectory', 'use_sim_time:=true',
                                                'estop_timeout:=3.0'), work, 'trajectory')}
    layout = default_layout(Circle(), len(ROBOTS), 0.3, None)
    for j, (x, y, th) in enumerate(layout):
        procs[f'sim{j}'] = NodeProcess(node_cmd(
            'khepera_sim', 'use_sim_time:=true', 'cmd_vel_stamped:=true', f'x:={x}',
            f'y:={y}', f'theta:={th}', index=j), work, f'sim{j}')
        procs[ROBOTS[j]] = NodeProcess(robot_cmd(j), work, ROBOTS[j])
    c = type('Convoy', (), {})()
    c.bench, c.procs, c.work = bench, procs, work

    def dump():
        return '\n'.join(f'--- {k}\n{(p.out_path.read_text() + p.err_path.read_text())[-3000:]}'
                         for k, p in c.procs.items()) + ''.join(
            f'\n--- the bench spin thread raised:\n{e}' for e in bench.th.errors)
    c.dump = dump
    try:
        # each robot's first status, then time runs: the convoy starts moving
        assert wait_for(lambda: all(bench.status[r] is not None for r in ROBOTS), 60), dump()
        # until every robot moves: a follower waits (sending zero) until DDS discovery
        # has brought it its predecessor's delay chain, which can take several steps
        t0 = time.monotonic()
        while not all(bench.moving_after(r, 0) for r in ROBOTS):
            assert bench.t_ns < 20 * NS, dump()
            bench.step_to(bench.t_ns + NS // 10)
        bench.step_to(bench.t_ns + NS // 2)
        print(f'convoy moving at {bench.t_ns / NS:.2f} s simulated, '
              f'{time.monotonic() - t0:.1f} s wall')
        yield c
    finally:
        for p in procs.values():
            p.stop()
        bench.close()


def _engaged_for_all(c, t_e: int):
    """From the step after ``t_e`` on, every robot sends zero and nothing else."""
    b = c.bench
    b.step_to(t_e + 10 * PERIOD_NS)
    for r in ROBOTS:
        after = b.commands_after(r, t_e)
        assert after and after[0][0] <= t_e + PERIOD_NS, (r, after[:3])
        assert all(nu == 0.0 and om == 0.0 for _, nu, om in after), (r, after[:5])
        assert 'e-stop' in b.status[r].message, (r, b.status[r].message)


def test_a_once_published_volatile_estop_stops_every_robot_and_the_release_frees_them(convoy):
    b = convoy.bench
    t_e = b.t_ns
    t0 = b.publish_once(True)
    # time is held: every robot acknowledges, those the CLI publisher never reached too
    assert wait_for(lambda: b.acked(True), ACK_S), convoy.dump()
    print(f'e-stop acknowledged by all {time.monotonic() - t0:.3f} s (wall) after the publish')
    _engaged_for_all(convoy, t_e)

    t_r = b.t_ns
    b.publish_once(False)
    assert wait_for(lambda: b.acked(False), ACK_S), convoy.dump()
    b.step_to(t_r + NS // 2)
    for r in ROBOTS:
        assert b.moving_after(r, t_r), (r, convoy.dump())


def test_the_service_answers_after_every_robot_acknowledged(convoy):
    b = convoy.bench
    t_e = b.t_ns
    res = b.call(True)
    assert res.success, res.message
    assert 'every robot acknowledged' in res.message
    # the answer came after the acknowledgements: this monitor's copies are at most in flight
    assert wait_for(lambda: b.acked(True), ACK_S)
    _engaged_for_all(convoy, t_e)
    t_r = b.t_ns
    res = b.call(False)
    assert res.success, res.message
    assert wait_for(lambda: b.acked(False), ACK_S)
    b.step_to(t_r + NS // 2)
    for r in ROBOTS:
        assert b.moving_after(r, t_r), r


def _estop_exe(*args: str) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).parent / 'estop'     # the venv's console script
    assert exe.exists(), f'{exe}: not installed (pip install -e .)'
    return subprocess.run([str(exe)] + list(args), capture_output=True, text=True,
                          timeout=120, env=env())


def test_missing_robot_is_named_and_a_robot_started_after_the_estop_comes_up_stopped(convoy):
    b, procs = convoy.bench, convoy.procs
    last = ROBOTS[-1]
    # the CLI-like e-stop; then the last follower goes away
    t_e = b.t_ns
    b.publish_once(True)
    assert wait_for(lambda: b.acked(True), ACK_S), convoy.dump()
    procs[last].stop()
    b.status[last] = None
    # the service: success false, naming the robot that is not running
    try:
        res = b.call(True)
    except AssertionError:
        raise AssertionError(convoy.dump()) from None
    assert not res.success, res.message
    assert last in res.message and ROBOTS[0] not in res.message.split(':')[-1], res.message
    # the estop tool likewise: non-zero, naming it
    p = _estop_exe('--timeout', '5')
    assert p.returncode == 1, (p.returncode, p.stdout, p.stderr)
    assert last in p.stderr and ROBOTS[1] not in p.stderr.split(':')[-1], p.stderr
    # the robot starts again, long after the CLI publisher is gone: it comes up stopped
    procs[last] = NodeProcess(robot_cmd(len(ROBOTS) - 1), convoy.work, last + '_again')
    assert wait_for(lambda: b.acked(True), 60), convoy.dump()
    b.step_to(b.t_ns + NS)
    assert b.commands_after(last, t_e), convoy.dump()
    for r in ROBOTS:
        assert not b.moving_after(r, t_e), r
    # the tool with every robot there: exit 0 for the e-stop and for the release
    p = _estop_exe('--robots', ','.join(ROBOTS), '--timeout', '20')
    assert p.returncode == 0, (p.returncode, p.stdout, p.stderr)
    t_r = b.t_ns
    p = _estop_exe('--release', '--ros-args', '-p', f"robots:=[{','.join(ROBOTS)}]")
    assert p.returncode == 0, (p.returncode, p.stdout, p.stderr)
    assert 'every robot acknowledged' in p.stdout
    assert b.acked(False) or wait_for(lambda: b.acked(False), ACK_S)
    b.step_to(t_r + NS // 2)
    for r in ROBOTS[:-1]:
        assert b.moving_after(r, t_r), r
