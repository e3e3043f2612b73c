"""khepera_sim over real DDS: driven from a test publisher, with the test owning /clock.

The in-process tests publish ``/clock`` themselves and wait for the simulator to have seen
each value, so every command lands at a known simulated instant and the published poses
can be checked against the core model to rounding error.
"""
from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import threading
import time

# isolation before rclpy is imported (test/conftest.py does the same when present)
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

import pytest  # noqa: E402
import rclpy  # noqa: E402
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from std_msgs.msg import Header  # noqa: E402

from _lockstep import ClockDriver  # noqa: E402,I100

from formation_ros.core.robot import SimRobot, preset  # noqa: E402
from formation_ros.nodes.khepera_sim import KheperaSim  # noqa: E402

pytestmark = pytest.mark.dds
NS = 1_000_000_000
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEADLINE = 20.0


def wait_for(pred, timeout=DEADLINE, what='condition'):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return
        time.sleep(0.002)
    raise AssertionError(f'timed out after {timeout} s waiting for {what}')


@pytest.fixture(scope='module')
def ros():
    rclpy.init()
    yield
    rclpy.try_shutdown()


class Harness:
    """A KheperaSim node on sim time plus a test node that owns /clock and cmd_vel."""

    def __init__(self, stamped=False, **params):
        overrides = [Parameter('use_sim_time', value=True), Parameter('cmd_vel_stamped', value=stamped)]
        overrides += [Parameter(k, value=v) for k, v in params.items()]
        self.sim = KheperaSim(parameter_overrides=overrides)
        self.test = Node('sim_test_driver')
        self.clock = ClockDriver(self.test)
        self.clock_pub = self.clock.pub
        self.cmd_pub = self.test.create_publisher(TwistStamped if stamped else Twist,
                                                  f'/{self.sim.robot_name}/cmd_vel', 10)
        self.stamped = stamped
        self.poses: list[tuple[int, PoseStamped, int]] = []
        self.clock_ns = 0
        self.test.create_subscription(PoseStamped, f'/vrpn_mocap/{self.sim.robot_name}/pose',
                                      self._on_pose,
                                      QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
        self.ex = SingleThreadedExecutor()
        self.ex.add_node(self.sim)
        self.ex.add_node(self.test)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()
        wait_for(lambda: self.clock_pub.get_subscription_count() >= 1
                 and self.cmd_pub.get_subscription_count() >= 1
                 and self.sim.pub.get_subscription_count() >= 1, what='discovery')

    def _spin(self):
        try:
            while rclpy.ok() and not getattr(self, 'stop', False):
                self.ex.spin_once(timeout_sec=0.05)
        except Exception:  # context shut down under us at teardown
            pass

    def _on_pose(self, msg):
        st = msg.header.stamp
        self.poses.append((st.sec * NS + st.nanosec, msg, self.clock_ns))

    def set_clock(self, t_ns: int):
        """Publish /clock = t_ns and wait until the simulator's clock shows it."""
        self.clock_ns = max(self.clock_ns, t_ns)
        self.clock.set(t_ns, [self.sim.get_clock()])
        # the timer callback of this clock value has run once it has caught up
        wait_for(lambda: self.sim.t_state is not None and self.sim.t_state >= t_ns,
                 what='the simulator to integrate to the clock')

    def run_clock(self, t0: float, t1: float, step: float = 0.01):
        k0, k1 = int(round(t0 / step)), int(round(t1 / step))
        for k in range(k0, k1 + 1):
            self.set_clock(int(round(k * step * NS)))

    def command(self, nu, omega):
        n = self.sim.counters['commands'] + self.sim.counters['ignored_commands']
        if self.stamped:
            msg = TwistStamped()
            tw = msg.twist
        else:
            msg = tw = Twist()
        tw.linear.x, tw.angular.z = float(nu), float(omega)
        self.cmd_pub.publish(msg)
        wait_for(lambda: self.sim.counters['commands'] + self.sim.counters['ignored_commands'] > n,
                 what='the command to arrive')

    def wait_samples(self, n):
        wait_for(lambda: len(self.poses) >= n, what=f'{n} pose samples (have {len(self.poses)})')

    def close(self):
        self.stop = True
        self.thread.join(timeout=5.0)
        self.ex.shutdown()
        self.sim.destroy_node()
        self.test.destroy_node()


@pytest.fixture
def harness(ros):
    made = []

    def make(**kw):
        h = Harness(**kw)
        made.append(h)
        return h

    yield make
    for h in made:
        h.close()


def yaw(q) -> float:
    return 2.0 * math.atan2(q.z, q.w)


def expected_track(x0, y0, th0, schedule, t_end, period):
    """Reference poses at every mocap instant from the core model and a command schedule
    [(t, nu, omega)], the robot stopping at ``t_last + 0.5`` (cmd_timeout)."""
    rb = SimRobot(preset('khepera3'), x0, y0, th0)
    events = [(t, nu, om) for t, nu, om in schedule]
    events.append((schedule[-1][0] + 0.5, 0.0, 0.0))
    out = {}
    t = schedule[0][0]
    k = int(round(t / period))
    ei = 0
    tk = k * period
    while tk <= t_end + 1e-12:
        while ei < len(events) and events[ei][0] <= tk + 1e-12:
            rb.advance(events[ei][0] - t)
            t = events[ei][0]
            rb.command(events[ei][1], events[ei][2])
            ei += 1
        rb.advance(tk - t)
        t = tk
        out[int(round(tk * NS))] = (rb.x, rb.y, rb.theta)
        k += 1
        tk = k * period
    return out


def test_poses_follow_the_core_model_exactly_and_stop_on_stale_commands(harness):
    h = harness(x=0.1, y=-0.2, theta=0.3)
    h.set_clock(1 * NS)
    h.command(0.1, 0.5)
    h.run_clock(1.0, 1.2)
    h.command(0.05, -1.0)
    h.run_clock(1.2, 2.5)
    expected = expected_track(0.1, -0.2, 0.3, [(1.0, 0.1, 0.5), (1.2, 0.05, -1.0)], 2.5, 0.01)
    h.wait_samples(len(expected))
    stamps = [s for s, _, _ in h.poses]
    assert stamps == sorted(expected), 'one sample per 10 ms instant, stamped exactly'
    for s, msg, _ in h.poses:
        x, y, th = expected[s]
        assert msg.header.frame_id == 'world'
        assert msg.pose.position.x == pytest.approx(x, abs=1e-12)
        assert msg.pose.position.y == pytest.approx(y, abs=1e-12)
        assert math.remainder(yaw(msg.pose.orientation) - th, 2 * math.pi) == pytest.approx(0, abs=1e-9)
    # it moved, then stopped at 1.2 + 0.5 s (the stale-command timeout)
    at = {s: m.pose.position for s, m, _ in h.poses}
    assert (at[NS].x, at[NS].y) == (0.1, -0.2)
    p17, p25 = at[1_700_000_000], at[2_500_000_000]
    assert (p17.x, p17.y) == (p25.x, p25.y)
    assert math.dist((p17.x, p17.y), (0.1, -0.2)) > 0.04   # 0.1 m/s x 0.2 s + 0.05 m/s x 0.5 s
    assert h.sim.counters['stale_stops'] == 1
    assert h.sim.robot.nu == 0.0 and h.sim.robot.omega == 0.0


def test_one_clock_jump_emits_every_sample_it_spans(harness):
    """A coarse /clock (faster than real time) must not thin the mocap stream."""
    h = harness(mocap_rate=100.0)
    h.set_clock(2 * NS)
    h.command(0.1, 0.0)
    h.set_clock(2 * NS + 90_000_000)   # one jump of 90 ms: samples at 2.00 .. 2.09
    h.wait_samples(10)
    assert [s for s, _, _ in h.poses] == [2 * NS + k * 10_000_000 for k in range(10)]
    xs = [m.pose.position.x for _, m, _ in h.poses]
    assert xs == pytest.approx([0.1 * 0.01 * k for k in range(10)], abs=1e-12)


def test_lock_step_a_command_that_comes_after_the_next_tick_acts_at_its_step(harness):
    """``lock_step_period``: the robot waits one period after a command for the next; a
    command that arrives after the clock has moved on acts from that instant, as offline;
    a clock two periods past (no command coming) releases it."""
    h = harness(lock_step_period=0.02)
    taken = []      # the acknowledgements the convoy's clock paces on: each command's instant
    h.test.create_subscription(Header, f'/{h.sim.robot_name}/cmd_taken',
                               lambda m: taken.append(m.stamp.sec * NS + m.stamp.nanosec), 10)
    wait_for(lambda: h.sim.taken_pub.get_subscription_count() >= 1, what='cmd_taken discovery')
    h.set_clock(1 * NS)
    h.command(0.1, 0.0)                              # step at 1.00
    h.set_clock(1 * NS + 20_000_000)                 # the next step's sample, 1.02
    h.clock.set(1 * NS + 40_000_000, [h.sim.get_clock()])   # the tick after, before it
    h.command(0.2, 0.0)                              # the command of 1.02, late
    wait_for(lambda: h.sim.t_state == 1 * NS + 40_000_000, what='the catch-up to 1.04')
    h.wait_samples(5)
    xs = {s: m.pose.position.x for s, m, _ in h.poses}
    # 0.1 m/s from 1.00 to 1.02, then 0.2 m/s (on arrival at 1.04 it would be 0.1 m/s)
    assert xs[1 * NS + 40_000_000] == pytest.approx(0.1 * 0.02 + 0.2 * 0.02, abs=1e-12)
    assert xs[1 * NS + 30_000_000] == pytest.approx(0.1 * 0.02 + 0.2 * 0.01, abs=1e-12)
    assert h.sim.counters['late_commands'] == 1
    # each acknowledged with the instant it acts from, the late one too
    wait_for(lambda: len(taken) == 2, what='two acknowledgements')
    assert taken == [1 * NS, 1 * NS + 20_000_000]
    # no command for 1.04: past 1.04 + 2 periods the robot runs on with the last one
    h.set_clock(1 * NS + 90_000_000)
    assert h.sim.counters['hold_releases'] == 1
    h.wait_samples(10)
    assert {s: m.pose.position.x for s, m, _ in h.poses}[1 * NS + 90_000_000] == \
        pytest.approx(0.1 * 0.02 + 0.2 * 0.07, abs=1e-12)


def test_twist_stamped_commands(harness):
    h = harness(stamped=True)
    h.set_clock(1 * NS)
    h.command(0.2, 0.0)
    h.run_clock(1.0, 1.3)
    h.wait_samples(31)
    assert h.poses[-1][1].pose.position.x == pytest.approx(0.2 * 0.3, abs=1e-12)


def test_commands_are_saturated_by_the_robot_model(harness):
    h = harness()
    h.set_clock(1 * NS)
    h.command(1.0, 0.0)     # above the Khepera III's 0.3 m/s wheel speed
    h.run_clock(1.0, 1.1)
    h.wait_samples(11)
    assert h.poses[-1][1].pose.position.x == pytest.approx(0.3 * 0.1, abs=1e-12)


def test_non_finite_commands_are_ignored(harness):
    h = harness()
    h.set_clock(1 * NS)
    h.command(0.1, 0.0)
    h.command(float('nan'), 0.0)
    h.run_clock(1.0, 1.1)
    h.wait_samples(11)
    assert h.sim.counters['ignored_commands'] == 1
    assert h.poses[-1][1].pose.position.x == pytest.approx(0.1 * 0.1, abs=1e-12)


def test_random_orientation_keeps_positions_true(harness):
    h = harness(random_orientation=True, theta=0.7, seed=3)
    h.set_clock(1 * NS)
    h.command(0.1, 0.4)
    h.run_clock(1.0, 1.4)
    expected = expected_track(0.0, 0.0, 0.7, [(1.0, 0.1, 0.4)], 1.4, 0.01)
    h.wait_samples(len(expected))
    diffs = []
    tilted = 0
    for s, msg, _ in h.poses:
        x, y, th = expected[s]
        assert (msg.pose.position.x, msg.pose.position.y) == pytest.approx((x, y), abs=1e-12)
        q = msg.pose.orientation
        assert math.sqrt(q.x ** 2 + q.y ** 2 + q.z ** 2 + q.w ** 2) == pytest.approx(1.0)
        diffs.append(abs(math.remainder(yaw(q) - th, 2 * math.pi)))
        tilted += math.hypot(q.x, q.y) > 0.05
    assert sum(diffs) / len(diffs) > 0.5, 'the orientation must not be the true heading'
    assert tilted > len(diffs) // 2, 'nor even a rotation about z'


def test_dropout_loses_that_share_of_samples(harness):
    h = harness(dropout=0.3, seed=11)
    h.set_clock(1 * NS)
    h.set_clock(5 * NS)   # one jump over 4 s at 100 Hz: 401 instants
    c = h.sim.counters
    assert c['samples'] == 401
    assert 0.2 < c['dropped'] / c['samples'] < 0.4
    assert c['published'] == c['samples'] - c['dropped']


def test_noise_std_matches(harness):
    h = harness(mocap_noise=0.01, x=1.0, y=2.0, seed=5)
    h.run_clock(1.0, 4.0, step=0.01)
    h.wait_samples(301)
    dx = [m.pose.position.x - 1.0 for _, m, _ in h.poses]
    dy = [m.pose.position.y - 2.0 for _, m, _ in h.poses]
    for d in (dx, dy):
        mean = sum(d) / len(d)
        std = math.sqrt(sum((v - mean) ** 2 for v in d) / (len(d) - 1))
        assert abs(mean) < 0.003
        assert 0.008 < std < 0.012


def test_latency_delays_publication_not_the_stamp(harness):
    h = harness(latency=0.05)
    h.set_clock(1 * NS)
    h.command(0.1, 0.0)
    h.run_clock(1.0, 1.5)
    h.wait_samples(46)    # stamps 1.00 .. 1.45 are out by 1.50
    for stamp, msg, clock_at_receipt in h.poses:
        assert clock_at_receipt >= stamp + 50_000_000
    stamps = [s for s, _, _ in h.poses]
    assert stamps[0] == 1 * NS and stamps[-1] == 1 * NS + 450_000_000
    assert h.poses[10][1].pose.position.x == pytest.approx(0.1 * 0.1, abs=1e-12)


def test_nothing_moves_before_the_clock_starts(harness):
    h = harness()
    h.command(0.1, 0.0)          # sim time 0: no clock yet
    assert h.sim.t_state is None and h.sim.counters['ignored_commands'] == 1
    h.set_clock(3 * NS)
    h.wait_samples(1)
    assert h.poses[0][1].pose.position.x == 0.0


# ---------------------------------------------------------------- the executable
def run_sim(*ros_args, **kw):
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get('PYTHONPATH', ''))
    return subprocess.Popen([sys.executable, '-m', 'formation_ros.nodes.khepera_sim',
                             '--ros-args', *ros_args], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


# bad parameters: test_nodes_params (through khepera_sim's main, and once as a process)


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_clean_exit_on_signal(ros, sig):
    node = Node('exit_watcher')
    got = threading.Event()
    node.create_subscription(PoseStamped, '/vrpn_mocap/khepera1/pose', lambda m: got.set(),
                             QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT))
    p = run_sim('-p', 'index:=1')
    try:
        end = time.monotonic() + 60
        while not got.is_set() and time.monotonic() < end and p.poll() is None:
            rclpy.spin_once(node, timeout_sec=0.05)
        assert got.is_set(), 'no pose from the wall-clock simulator'
        p.send_signal(sig)
        out, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
        node.destroy_node()
    assert p.returncode == 0, err
    assert 'Traceback' not in err, err


def test_lab_stream_publishes_what_the_core_stream_model_delivers(harness):
    """``stream:=lab``: the frames (pivot, glitches, noise, bursts) and odometry (robot clock)
    of ``core.streams`` for this seed and robot, bit for bit, as ``formation_sim`` sees them."""
    from nav_msgs.msg import Odometry

    from formation_ros.core.streams import stream_preset
    from formation_ros.nodes.sim_stream import SimStream

    lab = stream_preset('lab')
    h = harness(stream='lab', seed=3, index=1, x=0.1, y=-0.2, theta=0.5, cmd_timeout=100.0)
    odom = []
    h.test.create_subscription(Odometry, '/khepera1/odom', lambda m: odom.append((m, h.clock_ns)),
                               QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    wait_for(lambda: h.sim.odom_pub.get_subscription_count() >= 1, what='odometry discovery')
    # the oracle: the same stream model, stepped at the node's instants (its capture instants
    # every round(1e9 / 120) ns, and each clock value it integrates to)
    ref = SimStream(lab, preset('khepera3'), 3, 1, 0.1, -0.2, 0.5)
    period = int(round(NS / lab.capture_rate))
    want_frames, want_odom, state = [], [], {}

    def oracle(now):
        if 't' not in state:
            state['t'], state['next'] = now, -(-now // period) * period
        while state['next'] <= now:
            ref.robot.advance((state['next'] - state['t']) / NS)
            state['t'] = state['next']
            frames, w = ref.capture(state['t'] / NS)
            want_frames.extend(frames)
            if w is not None:
                want_odom.append(w)
            state['next'] += period
        ref.robot.advance((now - state['t']) / NS)
        state['t'] = now

    script = [(0.01, 1.0, None), (1.0, 3.0, (0.1, 0.4)), (3.0, 5.0, (0.0, 0.35))]
    for t0, t1, cmd in script:
        if cmd is not None:
            h.command(*cmd)
            ref.robot.command(*cmd)
        for k in range(int(round(t0 / 0.01)) + (t0 > 0.01), int(round(t1 / 0.01)) + 1):
            now = k * NS // 100
            h.set_clock(now)
            oracle(now)
    h.wait_samples(len(want_frames))
    wait_for(lambda: len(odom) >= len(want_odom), what='the odometry')
    assert len(h.poses) == len(want_frames) and len(odom) == len(want_odom)
    for (st, msg, _), f in zip(h.poses, want_frames):
        assert st == int(round(f.stamp * NS))
        assert (msg.pose.position.x, msg.pose.position.y) == (f.x, f.y)
        assert math.remainder(yaw(msg.pose.orientation) - f.yaw, 2 * math.pi) == pytest.approx(0, abs=1e-9)
    # the lab's shapes: unstamped frames (receive times) in bursts within 1 ms, 0.1 s apart
    stamps = [st / NS for st, _, _ in h.poses]
    steps = [b - a for a, b in zip(stamps, stamps[1:])]
    assert sum(d < 1e-3 for d in steps) / len(steps) > 0.8
    assert max(steps) >= 0.09
    # odometry at 10 Hz stamped by the robot's own clock, its ω under-read by the model's scale
    for (m, clock_ns), w in zip(odom, want_odom):
        st = m.header.stamp.sec * NS + m.header.stamp.nanosec
        assert st == int(round(w.stamp * NS)) and m.twist.twist.angular.z == w.omega
        assert abs(st / NS - clock_ns / NS - lab.clock_offset) < 0.02   # jitter 1 ms std
    turning = [m.twist.twist.angular.z for m, c in odom if c > 3.5 * NS]
    assert turning and all(abs(w - 0.35 / lab.omega_scale) < 0.02 for w in turning)
