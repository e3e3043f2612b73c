"""The /clock source for faster-than-real-time runs: its schedule, and the process over DDS."""
from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

import pytest  # noqa: E402

from formation_ros.nodes.cdr import header_stamp_ns  # noqa: E402
from formation_ros.nodes.pace import PaceStream, behind, let_go, pace_list  # noqa: E402
from formation_ros.nodes.sim_clock import ClockSchedule  # noqa: E402

NS = 1_000_000_000
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_schedule_speed_step_and_cap():
    s = ClockSchedule(speed=4.0, step=0.001, max_rate=1000.0)
    assert s.step_ns == 4_000_000          # 1 ms asked, but at most 1000 messages a second
    s.set_paused(False, 10 * NS)
    assert s.sim_ns(10 * NS) == 0
    assert s.sim_ns(10 * NS + 500_000_000) == 2 * NS
    assert s.sim_ns(10 * NS + 500_999_999) == 2 * NS      # quantised down to whole steps
    assert s.sim_ns(10 * NS + 501_000_000) == 2 * NS + 4_000_000
    assert s.next_wall_ns(2 * NS) == 10 * NS + 501_000_000
    slow = ClockSchedule(speed=0.5, step=0.001, max_rate=1000.0)
    assert slow.step_ns == 1_000_000


def test_schedule_pause_and_speed_change_are_continuous():
    s = ClockSchedule(speed=2.0, step=0.001, max_rate=1e5, start=5.0)
    assert s.sim_ns(123) == 5 * NS                      # paused until told to run
    s.set_paused(False, 0)
    assert s.sim_ns(1 * NS) == 7 * NS
    s.set_paused(True, 1 * NS)
    assert s.sim_ns(50 * NS) == 7 * NS                  # held while paused
    s.set_paused(False, 50 * NS)
    assert s.tick(50 * NS + 5_000_000) == 7 * NS + 10_000_000
    s.set_paused(True, 50 * NS + 9_000_000)            # frozen at what tick() gave out,
    assert s.sim_ns(60 * NS) == 7 * NS + 10_000_000     # not at 7.018 where it had got to
    s = ClockSchedule(speed=2.0, step=0.001, max_rate=1e5, start=5.0)
    s.set_paused(False, 0)
    s.set_paused(True, 1 * NS)
    s.set_paused(False, 50 * NS)
    assert s.sim_ns(51 * NS) == 9 * NS                  # resumes where it was
    s.set_speed(10.0, 51 * NS)
    assert s.sim_ns(51 * NS) == 9 * NS
    assert s.sim_ns(52 * NS) == 19 * NS


def test_schedule_never_runs_ahead_of_wall_time_times_speed():
    for lock in (False, True):
        s = ClockSchedule(speed=3.0, step=0.0007, max_rate=1e6, lock_to_wall=lock)
        s.set_paused(False, 0)
        last = 0
        for w in range(0, 2 * NS, 233_333):     # ticks less than a step apart: no slips
            t = s.tick(w)
            assert last <= t <= 3 * w
            assert 3 * w - t < s.step_ns + 3
            assert t % s.step_ns == 0
            last = t
        assert s.slips == 0


def test_a_late_tick_slips_one_step_instead_of_jumping():
    s = ClockSchedule(speed=4.0, step=0.001, max_rate=1000.0)   # 4 ms steps, 1 ms wall
    s.set_paused(False, 0)
    assert s.tick(1_000_000) == 4_000_000
    assert s.tick(51_000_000) == 8_000_000       # 50 ms late: one step, not 200 ms
    assert (s.slips, s.slipped_ns) == (1, 196_000_000)
    assert s.next_wall_ns(8_000_000) == 52_000_000   # and on at 4x from there
    assert s.tick(52_000_000) == 12_000_000
    locked = ClockSchedule(speed=4.0, step=0.001, max_rate=1000.0, lock_to_wall=True)
    locked.set_paused(False, 0)
    locked.tick(1_000_000)
    assert locked.tick(51_000_000) == 204_000_000 and locked.slips == 0


def test_after_a_pace_hold_the_next_step_is_due_a_step_after_the_last():
    """Lock step: the run goes at the slower of speed and the convoy's round trip."""
    ms = 1_000_000
    s = ClockSchedule(speed=4.0, step=0.02, max_rate=1e6)       # 5 ms of wall a step
    s.set_paused(False, 0)
    assert s.tick(0) == 0
    s.set_paused(True, 1 * ms)          # held by a pace stream
    s.resume(2 * ms)                    # released within the step's wall time
    assert s.next_wall_ns(0) == 5 * ms  # no extra wait
    assert s.tick(5 * ms) == 20 * ms
    s.set_paused(True, 6 * ms)
    s.resume(30 * ms)                   # a long hold: the next step is due at once
    assert s.next_wall_ns(20 * ms) == 30 * ms
    assert s.tick(30 * ms) == 40 * ms and s.slips == 0
    assert s.tick(35 * ms) == 60 * ms   # and on at 4x from there
    s.set_paused(True, 36 * ms)
    s.set_paused(False, 37 * ms)        # a user's pause still rebases on the release
    assert s.next_wall_ns(60 * ms) == 42 * ms


def test_header_stamp_from_serialized_messages():
    from geometry_msgs.msg import PoseStamped
    from rclpy.serialization import serialize_message
    from trajectory_msgs.msg import MultiDOFJointTrajectory
    for cls in (PoseStamped, MultiDOFJointTrajectory):
        m = cls()
        m.header.stamp.sec, m.header.stamp.nanosec = 12, 345_678_901
        m.header.frame_id = 'world'
        assert header_stamp_ns(serialize_message(m)) == 12 * NS + 345_678_901
    assert header_stamp_ns(b'\x00\x01') is None


def test_behind_waits_only_for_live_streams():
    a, b, c = PaceStream('/a'), PaceStream('/b'), PaceStream('/never')
    a.stamp_ns, a.wall_ns = 1_000_000_000, 100
    b.stamp_ns, b.wall_ns = 930_000_000, 100
    streams = [a, b, c]
    assert behind(streams, 1_000_000_000, 60_000_000, 500, 200) == [b]   # 70 ms behind
    assert behind(streams, 990_000_000, 60_000_000, 500, 200) == []      # 60 ms: fine
    assert behind(streams, 1_000_000_000, 60_000_000, 500, 700) == []    # b went quiet
    # wait_for_first: a stream that never published is waited for, for a while
    assert behind(streams, 990_000_000, 60_000_000, 500, 200, 100, 1000) == [c]
    assert behind(streams, 990_000_000, 60_000_000, 500, 1200, 100, 1000) == []


def test_let_go_names_every_stream_that_behind_stopped_waiting_for():
    """What :func:`behind` drops for being quiet is what lock step let go of; a stream
    that keeps up, or is quiet but not behind, is not."""
    a, b, c = PaceStream('/a'), PaceStream('/b'), PaceStream('/never')
    a.stamp_ns, a.wall_ns = 1_000_000_000, 100
    b.stamp_ns, b.wall_ns = 930_000_000, 100
    streams = [a, b, c]
    assert let_go(streams, 1_000_000_000, 60_000_000, 500, 200) == []      # b waited for
    assert let_go(streams, 1_000_000_000, 60_000_000, 500, 700) == [b]     # b quiet, behind
    assert let_go(streams, 990_000_000, 60_000_000, 500, 700) == []        # quiet, in step
    assert let_go(streams, 990_000_000, 60_000_000, 500, 200, 100, 1000) == []
    assert let_go(streams, 990_000_000, 60_000_000, 500, 1200, 100, 1000) == [c]
    for wall in (200, 700, 1200):      # every stream is either waited for or let go of
        for sim in (990_000_000, 1_000_000_000):
            held = behind(streams, sim, 60_000_000, 500, wall, 100, 1000)
            gone = let_go(streams, sim, 60_000_000, 500, wall, 100, 1000)
            late = [s for s in streams if s.stamp_ns is None or sim - s.stamp_ns > 60_000_000]
            assert sorted(map(id, held + gone)) == sorted(map(id, late)), (wall, sim)


def test_a_following_stream_must_reach_its_followed_streams_newest_stamp_only():
    """A simulator's acknowledgements follow its robot's steps: the clock waits for the
    command of the robot's newest step, and for nothing from a robot that does not step
    (one in fault sends zeros at no fixed instants)."""
    robot = PaceStream('/r/desired_pose')
    taken = PaceStream('/r/cmd_taken', follows=robot)
    streams = [robot, taken]
    robot.stamp_ns, robot.wall_ns = 1_000_000_000, 100
    # never acknowledged but owed: waited for from the first step (wait_for_first), then
    # let go of
    assert behind(streams, 1_000_000_000, 1_000_000, 500, 200, 100, 1000) == [taken]
    assert let_go(streams, 1_000_000_000, 1_000_000, 500, 1200, 100, 1000) == [taken]
    taken.stamp_ns, taken.wall_ns = 980_000_000, 150
    assert behind(streams, 1_000_000_000, 1_000_000, 500, 200) == [taken]    # the step of 1.00
    taken.stamp_ns = 1_000_000_000
    assert behind(streams, 1_000_000_000, 1_000_000, 500, 200) == []
    # the robot stops stepping at 1.00 while the clock runs on (let go of): its simulator
    # owes no acknowledgement of anything later, whenever its zeros come
    assert behind(streams, 5_000_000_000, 1_000_000, 500, 200) == [robot]
    assert behind(streams, 5_000_000_000, 1_000_000, 500, 900) == []
    assert let_go(streams, 5_000_000_000, 1_000_000, 500, 900) == [robot]
    # nothing owed before the robot's first step
    robot.stamp_ns = taken.stamp_ns = None
    assert behind(streams, 1_000_000_000, 1_000_000, 500, 200, 100, 1000) == [robot]


def test_pace_topic_list_is_checked():
    assert pace_list(['', 'geometry_msgs/msg/PoseStamped:/a/desired_pose']) == [
        'geometry_msgs/msg/PoseStamped:/a/desired_pose']
    assert pace_list(['geometry_msgs/msg/PoseStamped:/a', 'std_msgs/msg/Header:/b:/a']) == [
        'geometry_msgs/msg/PoseStamped:/a', 'std_msgs/msg/Header:/b:/a']
    for bad in (['PoseStamped:/a'], ['geometry_msgs/msg/PoseStamped'],
                ['geometry_msgs/msg/PoseStamped:a'], ['std_msgs/msg/Header:/b:/a'],
                ['std_msgs/msg/Header:/b:/b']):
        with pytest.raises(ValueError):
            pace_list(bad)


# ---------------------------------------------------------------- over DDS
def start_clock(*ros_args):
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get('PYTHONPATH', ''))
    return subprocess.Popen([sys.executable, '-m', 'formation_ros.nodes.sim_clock', '--ros-args',
                             *ros_args], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


@pytest.fixture(scope='module')
def rclpy_module():
    import rclpy
    rclpy.init()
    yield rclpy
    rclpy.try_shutdown()


@pytest.fixture
def ros(rclpy_module):
    """rclpy, and every ClockWatch a test made is destroyed after it (a stale /clock
    subscription would count towards the next test's min_subscribers)."""
    yield rclpy_module
    for w in ClockWatch.alive:
        w.node.destroy_node()
    ClockWatch.alive.clear()


class ClockWatch:
    alive: list['ClockWatch'] = []

    def __init__(self, rclpy, name='clock_watch'):
        from rclpy.node import Node
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock
        self.rclpy = rclpy
        self.node = Node(name)
        ClockWatch.alive.append(self)
        self.samples: list[tuple[int, int]] = []
        self.node.create_subscription(
            Clock, '/clock',
            lambda m: self.samples.append((time.monotonic_ns(), m.clock.sec * NS + m.clock.nanosec)),
            QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))

    def spin_until(self, pred, timeout, what):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.rclpy.spin_once(self.node, timeout_sec=0.01)
            if pred():
                return
        raise AssertionError(f'timed out after {timeout} s waiting for {what}')

    def spin_for(self, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.rclpy.spin_once(self.node, timeout_sec=0.01)


def stop(p):
    if p.poll() is None:
        p.send_signal(signal.SIGINT)
    try:
        out, err = p.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        p.kill()
        out, err = p.communicate()
    return p.returncode, err


def test_wall_clock_the_clock_runs_at_speed_on_a_step_grid(ros):
    """Wall clock (free-running speed exists only on wall time). The speed is judged
    from the clock's own account, not from this test's receive times, which a loaded
    machine stalls and bunches: never faster than asked, and the time it did not run is
    the slips it reports."""
    w = ClockWatch(ros)
    p = start_clock('-p', 'speed:=5.0', '-p', 'min_subscribers:=1')
    try:
        w.spin_until(lambda: any(t > 0 for _, t in w.samples), 60, 'the clock to start')
        t_first = time.monotonic()
        w.spin_until(lambda: time.monotonic() - t_first > 2.0, 10, '2 s')
    finally:
        rc, err = stop(p)
    assert rc == 0 and 'Traceback' not in err, err
    run = [(a, b) for a, b in w.samples if b > 0]
    assert all(b % 5_000_000 == 0 for _, b in run), 'steps of speed/max_rate = 5 ms'
    assert all(b2 >= b1 for (_, b1), (_, b2) in zip(run, run[1:])), 'never backwards'
    assert len(run) > 200
    steps = [b2 - b1 for (_, b1), (_, b2) in zip(run, run[1:])]
    assert sum(d == 5_000_000 for d in steps) >= 0.95 * len(steps), 'no jumps'
    assert 'running at 5x real time' in err
    m = re.search(r'stopped at ([\d.]+) s simulated: \d+ messages, ([\d.]+)x real time '
                  r'achieved \(5x asked\), (\d+) slip\(s\) losing ([\d.]+) s simulated', err)
    assert m, err
    sim, achieved, slips, lost = (float(g) for g in m.groups())
    wall = sim / achieved
    # never faster than asked; the time it did not run is its slips (each also drops up to
    # a 5 ms step it had begun). Measured: 4.99x quiet; 4.09x with 154 slips losing 1.55 s
    # beside a busy loop, i.e. 4.83x with the slips and 5.19x with their steps too
    assert (sim + lost) / wall <= 5.0 * 1.01, err
    assert (sim + lost + slips * 0.005) / wall >= 5.0 * 0.99, err


def test_clock_holds_for_subscribers_and_while_paused(ros):
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient
    w = ClockWatch(ros, 'clock_watch2')
    p = start_clock('-p', 'speed:=2.0', '-p', 'min_subscribers:=1', '-p', 'paused:=true',
                    '-p', 'start:=10.0')
    try:
        w.spin_until(lambda: len(w.samples) >= 5, 60, 'held clock messages')
        w.spin_for(0.5)
        assert {t for _, t in w.samples} == {10 * NS}, 'held at start while paused'
        client = AsyncParameterClient(w.node, 'sim_clock')
        assert client.wait_for_services(timeout_sec=30.0)
        fut = client.set_parameters([Parameter('paused', value=False)])
        w.spin_until(fut.done, 30, 'set paused:=false')
        assert fut.result().results[0].successful
        w.spin_until(lambda: w.samples[-1][1] > 11 * NS, 30, 'the clock to advance')
        fut = client.set_parameters([Parameter('paused', value=True)])
        w.spin_until(fut.done, 30, 'set paused:=true')
        w.spin_for(0.2)
        held = w.samples[-1][1]
        w.spin_for(0.5)
        assert w.samples[-1][1] == held
    finally:
        rc, err = stop(p)
    assert rc == 0 and 'Traceback' not in err, err


def test_clock_waits_for_enough_subscribers(ros):
    w = ClockWatch(ros, 'clock_watch3')
    p = start_clock('-p', 'speed:=2.0', '-p', 'min_subscribers:=2')
    try:
        w.spin_until(lambda: len(w.samples) >= 5, 60, 'held clock messages')
        w.spin_for(0.5)
        assert {t for _, t in w.samples} == {0}
        w2 = ClockWatch(ros, 'clock_watch4')   # the second subscriber releases it
        w.spin_until(lambda: w.samples[-1][1] > NS // 2, 60, 'the clock to start')
        assert w2.node  # kept alive until here
    finally:
        rc, err = stop(p)
    assert rc == 0, err


def test_clock_refuses_use_sim_time_and_bad_speed():
    for args, word in ((['-p', 'use_sim_time:=true'], 'use_sim_time'),
                       (['-p', 'speed:=0.0'], 'speed')):
        p = start_clock(*args)
        out, err = p.communicate(timeout=60)
        assert p.returncode == 2 and word in err and 'Traceback' not in err, err


def test_clock_holds_for_a_lagging_pace_stream(ros):
    """The clock may not run more than max_lag ahead of a stream that publishes; it waits
    for it, and stops waiting once the stream has been quiet for silent_after."""
    from geometry_msgs.msg import PoseStamped
    w = ClockWatch(ros, 'clock_watch5')
    pub = w.node.create_publisher(PoseStamped, '/paced/pose', 10)
    # silent_after 4 s of wall: the checks below take about 1.5 s of wall time from the
    # stream's last stamp, and took more in a loaded suite (the quiet stream was let go
    # before the clock was seen held at 0.61 s: 0.64 s)
    p = start_clock('-p', 'speed:=2.0', '-p', 'step:=0.01', '-p', 'min_subscribers:=1',
                    '-p', 'max_lag:=0.1', '-p', 'silent_after:=4.0',
                    '-p', "pace_topics:=['geometry_msgs/msg/PoseStamped:/paced/pose']")
    try:
        w.spin_until(lambda: pub.get_subscription_count() >= 1, 60, "the clock's pace subscription")
        msg = PoseStamped()
        msg.header.stamp.sec = 0
        pub.publish(msg)                       # the stream is at t = 0
        w.spin_until(lambda: w.samples and w.samples[-1][1] >= 100_000_000, 60, 't = 0.1 s')
        w.spin_for(0.3)
        held = w.samples[-1][1]
        w.spin_for(0.5)                        # 1 s of simulated time if it did not wait
        assert w.samples[-1][1] == held, 'held'
        # the first step more than max_lag ahead (0.11 s), or where the clock was when
        # the stream's first stamp reached it
        assert 110_000_000 <= held < 400_000_000
        msg.header.stamp.nanosec = 500_000_000
        pub.publish(msg)                       # the stream catches up to 0.5 s
        w.spin_until(lambda: w.samples[-1][1] >= 610_000_000, 30, 'release to t = 0.61 s')
        w.spin_for(0.3)
        assert w.samples[-1][1] == 610_000_000
        # quiet for longer than silent_after: no longer waited for
        w.spin_until(lambda: w.samples[-1][1] > 1_000_000_000, 30, 'the quiet stream to be let go')
    finally:
        rc, err = stop(p)
    assert rc == 0 and 'Traceback' not in err, err
    assert 'held' in err
    assert '(behind at a hold: /paced/pose ' in err, err     # which stream held it
    # the longest hold: at least the 0.8 s this test spun while the clock was held at first
    longest = re.search(r'\(longest ([0-9.]+) s\)', err)
    assert longest and float(longest.group(1)) >= 0.8, err


def test_a_pace_stream_can_have_its_own_lag():
    from formation_ros.nodes.pace import pace_item
    assert pace_item('std_msgs/msg/Header:/convoy_monitor/progress:0.5') == (
        'std_msgs/msg/Header', '/convoy_monitor/progress', 0.5)
    assert pace_item('geometry_msgs/msg/PoseStamped:/a/desired_pose') == (
        'geometry_msgs/msg/PoseStamped', '/a/desired_pose', None)
    for bad in ('std_msgs/msg/Header:/p:0', 'std_msgs/msg/Header:/p:-1',
                'std_msgs/msg/Header:/p:soon', 'std_msgs/msg/Header:/p:nan'):
        with pytest.raises(ValueError):
            pace_list([bad])
    near, far = PaceStream('/robot'), PaceStream('/monitor', lag_ns=500_000_000)
    near.stamp_ns = far.stamp_ns = 1_000_000_000
    near.wall_ns = far.wall_ns = 100
    # 100 ms ahead of both: too far for the 60 ms of the clock's max_lag, not for 500 ms
    assert behind([near, far], 1_100_000_000, 60_000_000, 500, 200) == [near]
    assert behind([near, far], 1_600_000_000, 60_000_000, 500, 200) == [near, far]


def test_pace_types_start_with_a_header_or_are_one():
    from diagnostic_msgs.msg import DiagnosticStatus
    from geometry_msgs.msg import PoseStamped
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Header

    from formation_ros.nodes.pace import starts_with_header
    assert starts_with_header('geometry_msgs/msg/PoseStamped', PoseStamped)
    assert starts_with_header('std_msgs/msg/Header', Header)
    assert not starts_with_header('diagnostic_msgs/msg/DiagnosticStatus', DiagnosticStatus)
    h = Header(frame_id='x')
    h.stamp.sec, h.stamp.nanosec = 7, 250
    assert header_stamp_ns(serialize_message(h)) == 7 * NS + 250


def test_a_repeated_stamp_does_not_keep_a_pace_stream_alive():
    """Regression: the nodes repeat their newest message while the clock is held. A
    repeat once kept a stuck robot's stream 'publishing', so silent_after never let the
    clock go (an e2e run stopped at 2.3 s simulated for 150 s)."""
    from std_msgs.msg import Header
    from rclpy.serialization import serialize_message

    def raw(ns):
        h = Header()
        h.stamp.sec, h.stamp.nanosec = divmod(ns, NS)
        return serialize_message(h)

    s = PaceStream('/robot')
    s.on_raw(raw(20_000_000))
    first = s.wall_ns
    assert s.stamp_ns == 20_000_000 and first > 0
    time.sleep(0.002)
    s.on_raw(raw(20_000_000))                  # the same step again
    assert s.wall_ns == first
    # quiet for longer than silent_after since its last new stamp: not waited for
    assert behind([s], 60_000_000, 1_000_000, 1_000_000, first + 2_000_000) == []
    s.on_raw(raw(40_000_000))                  # a new step: publishing again
    assert s.wall_ns > first and s.stamp_ns == 40_000_000
