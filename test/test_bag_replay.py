"""``replay``: the plan and timing rules without DDS, then real DDS to a subscriber here."""

from __future__ import annotations

import os

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

import math  # noqa: E402
import signal  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import _synth as synth  # noqa: E402
from _wait import wait_for  # noqa: E402
from formation_ros.bag.errors import BagError  # noqa: E402
from formation_ros.bag.open import open_bag  # noqa: E402
from formation_ros.bag.playback import Item, loop_period_ns, make_plan, parse_remaps, timeline  # noqa: E402
from formation_ros.bag.replay import main as replay_main  # noqa: E402
from formation_ros.contract import JOINT_STATE, ODOMETRY, POSE_2D, POSE_STAMPED, TWIST  # noqa: E402
from formation_ros.bag.writer import BagWriter  # noqa: E402
from formation_ros.convert import quaternion_yaw  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
TS = synth.ros2_store()
T0 = 1_700_000_000_000_000_000
M0, M1 = '/vrpn_mocap/khepera0/pose', '/vrpn_mocap/khepera1/pose'


def _convoy_bag(path: Path, n: int = 100, dt_ns: int = 20_000_000) -> Path:
    """Two robots' mocap plus estimates and commands, recorded by our writer."""
    with BagWriter(path) as w:
        for name in (M0, M1, '/khepera0/estimated_pose'):
            w.add_topic(name, POSE_STAMPED)
        w.add_topic('/khepera0/cmd_vel', TWIST)
        w.add_topic('/khepera0/delay', JOINT_STATE)
        for i in range(n):
            t = T0 + i * dt_ns
            w.write(M0, t, synth.pose_stamped(TS, t - 1000, float(i), 0.5, 0.01 * i))
            w.write(M1, t + 5000, synth.pose_stamped(TS, t - 900, float(i), -0.5, -0.01 * i))
            w.write('/khepera0/estimated_pose', t + 6000, synth.pose_stamped(TS, t, -1.0, -1.0, 0.0))
            w.write('/khepera0/cmd_vel', t + 7000, synth.twist(TS, 0.001 * i, 0.3))
    return path


def _ros1_pose2d_bag(path: Path, n: int = 400, seed: int = 3):
    rng = np.random.default_rng(seed)
    times = synth.bursty_times(n, rng, t0=1_600_000_000.0)
    t_ns = np.round(times * 1e9).astype(np.int64)
    x, y, th = synth.circle_path(times - times[0], yaw_offset=0.3)
    ts1 = synth.ros1_store()
    synth.write_ros1_bag(path, {'/Robot_1/ground_pose': POSE_2D},
                         [('/Robot_1/ground_pose', int(t_ns[i]), synth.pose_2d(ts1, x[i], y[i], th[i])) for i in range(n)])
    return t_ns, x, y, th


# ----------------------------------------------------------------------------- pure rules


def test_default_selection_is_the_mocap_topics_and_remaps_rename(tmp_path):
    bag = open_bag(_convoy_bag(tmp_path / 'b', n=10))
    plan = make_plan(bag)
    assert plan.outputs == {M0: 'pose', M1: 'pose'}  # not the estimates, not the commands
    assert len(plan.items) == 20 and [it.topic for it in plan.items[:2]] == [M0, M1]
    plan = make_plan(bag, remaps=parse_remaps([f'{M0}:=/vrpn_mocap/khepera2/pose']), commands=True)
    assert plan.outputs == {'/vrpn_mocap/khepera2/pose': 'pose', M1: 'pose', '/khepera0/cmd_vel': 'twist'}
    first = plan.items[0]
    assert first.payload[0] == T0 - 1000 and first.payload[1] == 'world' and first.payload[2] == 0.0


def test_start_offset_skips_the_beginning(tmp_path):
    bag = open_bag(_convoy_bag(tmp_path / 'b', n=50))
    plan = make_plan(bag, start=0.5)
    assert plan.items[0].t_ns == T0 + 25 * 20_000_000 and len(plan.items) == 50
    with pytest.raises(BagError, match='past the end'):
        make_plan(bag, start=5.0)


def test_timeline_rate_clock_and_loops():
    items = [Item(T0 + k, '/a', 'pose', ()) for k in (0, 400_000, 10_000_000, 1_010_000_000)]
    ev = list(timeline(items, rate=2.0))
    assert [e.due_s for e in ev] == [0.0, 0.0002, 0.005, 0.505]
    ev = list(timeline(items, rate=1.0, clock_hz=10.0))
    ticks = [e.vt_ns - T0 for e in ev if e.item is None]
    assert ticks == [k * 100_000_000 for k in range(11)]
    order = [(e.vt_ns, e.item is not None) for e in ev]
    assert order == sorted(order)  # a tick at a message's time comes first
    ev = list(timeline(items, rate=1.0, loop=True, max_loops=3))
    assert len(ev) == 12 and all(b.vt_ns > a.vt_ns for a, b in zip(ev, ev[1:]))
    period = loop_period_ns(items)
    assert period == 1_010_000_000 + 10_000_000 - 400_000  # span + median step
    assert ev[4].vt_ns - ev[0].vt_ns == period and ev[8].shift_ns == 2 * period
    with pytest.raises(BagError, match='rate must be > 0'):
        list(timeline(items, rate=0.0))


# ----------------------------------------------------------------------------- DDS


class Listener:
    """Subscribes in this process (its own context) and keeps what arrives, with wall times.

    It subscribes only once the replay's publishers are known here: a reader made after a
    writer was discovered matches it at once, so the replay (which waits for subscribers on
    its side) cannot publish before this side matched; reliable volatile samples sent to a
    reader that has not matched yet are not redelivered.
    """

    def __init__(self, topics, clock=False):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node('replay_listener', context=self.ctx)
        self.topics = dict(topics)
        self.want_clock = clock
        self.subscribed = False
        self.got = {t: [] for t in topics}
        self.clock = []
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.thread = threading.Thread(target=self.ex.spin, daemon=True)
        self.thread.start()

    def _subscribe(self, timeout, proc):
        from geometry_msgs.msg import PoseStamped, Twist
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock

        names = [*self.topics, *(['/clock'] if self.want_clock else [])]

        def published() -> bool:
            if proc is not None and proc.poll() is not None:
                raise AssertionError(f'replay exited with {proc.returncode}: {proc.stderr.read()}')
            return all(self.node.count_publishers(t) for t in names)

        assert wait_for(published, timeout, 0.02), f'no replay publisher on {names} after {timeout} s'
        qos = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
        for topic, typ in self.topics.items():
            cls = {'pose': PoseStamped, 'twist': Twist}[typ]
            self.node.create_subscription(cls, topic, lambda m, t=topic: self.got[t].append((time.perf_counter(), m)), qos)
        if self.want_clock:
            self.node.create_subscription(Clock, '/clock', lambda m: self.clock.append(m.clock.sec * 10**9 + m.clock.nanosec), qos)
        self.subscribed = True

    def wait(self, counts, timeout, proc=None):
        """Subscribe (see the class), then wait for ``counts`` messages per topic; the
        deadline extends while messages arrive."""
        if not self.subscribed:
            self._subscribe(timeout, proc)
        deadline, seen = time.monotonic() + timeout, -1
        while not all(len(self.got[t]) >= n for t, n in counts.items()):
            total = sum(map(len, self.got.values()))
            if total != seen:
                deadline, seen = time.monotonic() + timeout, total
            if time.monotonic() > deadline:
                raise AssertionError(f'timed out: got { {t: len(v) for t, v in self.got.items()} }, want {counts}')
            if proc is not None and proc.poll() not in (None, 0):
                raise AssertionError(f'replay exited with {proc.returncode}: {proc.stderr.read()}')
            time.sleep(0.02)

    def close(self):
        import rclpy
        self.ex.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)
        self.thread.join(timeout=5)


@pytest.fixture
def listener_factory():
    made = []

    def make(topics, clock=False):
        made.append(Listener(topics, clock))
        return made[-1]
    yield make
    for lst in made:
        lst.close()


def _replay_proc(*args):
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get('PYTHONPATH', ''))
    return subprocess.Popen([sys.executable, '-m', 'formation_ros.bag.replay', *map(str, args)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


def _finish(proc, timeout=60):
    try:
        out, err = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert 'Traceback' not in err
    return err


def _stamp(m):
    return m.header.stamp.sec * 10**9 + m.header.stamp.nanosec


def _yaw(m):
    q = m.pose.orientation
    return quaternion_yaw(q.x, q.y, q.z, q.w)


def test_replay_publishes_the_same_poses_in_order_with_a_bag_time_clock(tmp_path, listener_factory):
    """Judged on what the replay publishes in bag time: every pose, in order, with its own
    stamp, and /clock at 50 Hz of bag time from the first message to the last; the schedule
    (rate, tick before message, loops) is test_timeline_rate_clock_and_loops."""
    n, dt = 100, 20_000_000  # 2 s of bag
    bag_dir = _convoy_bag(tmp_path / 'conv', n=n, dt_ns=dt)
    lst = listener_factory({M0: 'pose', M1: 'pose'}, clock=True)
    proc = _replay_proc(bag_dir, '--rate', '4', '--clock', '50', '--wait-subscribers', '30')
    lst.wait({M0: n, M1: n}, 60, proc)
    _finish(proc)
    for topic, y, sign, lag in ((M0, 0.5, 1, 1000), (M1, -0.5, -1, 900)):
        msgs = [m for _, m in lst.got[topic]]
        assert len(msgs) == n
        assert [m.pose.position.x for m in msgs] == [float(i) for i in range(n)]  # same poses, in order
        assert all(m.pose.position.y == y and m.header.frame_id == 'world' for m in msgs)
        assert [_stamp(m) for m in msgs] == [T0 + i * dt - lag for i in range(n)]  # original stamps
        np.testing.assert_allclose([_yaw(m) for m in msgs], sign * 0.01 * np.arange(n), atol=1e-12)
    # --wait-subscribers waits for the /clock subscriber too (and the listener subscribes
    # after discovery), so no tick is lost: the last message (M1 at T0 + 99 dt + 5 us)
    # comes after the tick at T0 + 99 dt
    assert lst.clock == [T0 + k * dt for k in range(n)]


def test_replay_paces_a_2s_bag_in_real_time(tmp_path, listener_factory):
    """WALL CLOCK: the one check of --rate's real-time pacing. A loaded machine delivers
    late, never early, and a late event goes out at once, so the first to last pose of a
    1.95 s bag at rate 1 must span [0.8x, 3x] of it (measured 1.950-1.963 s beside a busy loop)."""
    n, dt = 40, 50_000_000
    bag_dir = _convoy_bag(tmp_path / 'conv', n=n, dt_ns=dt)
    lst = listener_factory({M0: 'pose'})
    proc = _replay_proc(bag_dir, '--topics', M0, '--wait-subscribers', '30')
    lst.wait({M0: n}, 60, proc)
    _finish(proc)
    wall = [w for w, _ in lst.got[M0]]
    span = (n - 1) * dt * 1e-9
    assert 0.8 * span <= wall[-1] - wall[0] <= 3.0 * span, f'{n} poses over {wall[-1] - wall[0]:.3f} s, bag {span:.3f} s'


def test_replay_ros1_pose2d_bursty_with_remap_start_and_frame(tmp_path, listener_factory):
    path = tmp_path / 'optitrack.bag'
    t_ns, x, y, th = _ros1_pose2d_bag(path)
    start = 1.0
    keep = t_ns >= t_ns[0] + int(start * 1e9)
    lst = listener_factory({M0: 'pose'})
    proc = _replay_proc(path, '--remap', f'/Robot_1/ground_pose:={M0}', '--frame', 'mocap', '--rate', '20',
                        '--start', start, '--wait-subscribers', '30')
    lst.wait({M0: int(keep.sum())}, 60, proc)
    _finish(proc)
    msgs = [m for _, m in lst.got[M0]]
    assert len(msgs) == keep.sum()
    assert [_stamp(m) for m in msgs] == t_ns[keep].tolist()  # Pose2D: stamped with the receive time
    assert all(m.header.frame_id == 'mocap' for m in msgs)
    np.testing.assert_allclose([m.pose.position.x for m in msgs], x[keep])
    np.testing.assert_allclose([_yaw(m) for m in msgs], th[keep], atol=1e-12)


def test_replay_sqlite3_odometry_commands_and_loop(tmp_path, listener_factory):
    n = 30
    msgs = []
    for i in range(n):
        t = T0 + i * 10_000_000
        msgs.append(('/robot/odom', t, synth.odometry(TS, t - 7, 0.01 * i, 0.0, 0.0, 0.1, 0.2)))
        msgs.append(('/khepera0/cmd_vel', t + 1, synth.twist(TS, 0.1 + i, -0.2)))
    bag_dir = synth.write_rosbag2(tmp_path / 'sq', {'/robot/odom': ODOMETRY, '/khepera0/cmd_vel': TWIST}, msgs)
    lst = listener_factory({M0: 'pose', '/khepera0/cmd_vel': 'twist'})
    proc = _replay_proc(bag_dir, '--remap', f'/robot/odom:={M0}', '--commands', '--loop', '--max-loops', '2',
                        '--rate', '5', '--wait-subscribers', '30')
    lst.wait({M0: 2 * n, '/khepera0/cmd_vel': 2 * n}, 60, proc)
    _finish(proc)
    poses = [m for _, m in lst.got[M0]]
    assert len(poses) == 2 * n
    np.testing.assert_allclose([m.pose.position.x for m in poses], np.tile(0.01 * np.arange(n), 2))
    stamps = np.array([_stamp(m) for m in poses])
    assert np.all(np.diff(stamps) > 0)  # the second pass is shifted forward, not back in time
    period = stamps[n] - stamps[0]
    assert period == (n - 1) * 10_000_000 + 1 + 10_000_000  # span (to the last command) + one period
    assert [m.header.frame_id for m in poses[:1]] == ['odom']
    cmds = [m for _, m in lst.got['/khepera0/cmd_vel']]
    np.testing.assert_allclose([m.linear.x for m in cmds], np.tile(0.1 + np.arange(n), 2))


def test_a_publication_after_sigint_shut_the_context_down_is_an_interruption(tmp_path):
    """SIGINT can shut the context down between ok() and a publication, which then raises
    RCLError: the replay stops as interrupted, not with an error."""
    import rclpy
    from formation_ros.bag.replay import Replayer

    plan = make_plan(open_bag(_convoy_bag(tmp_path / 'b', n=5)))
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('replay_race', context=ctx)
    try:
        rep = Replayer(node, plan, clock=True)
        rclpy.shutdown(context=ctx)
        assert rep.run(timeline(plan.items, clock_hz=50.0), restamp=False, ok=lambda: True) is False
        assert rep.published == 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def test_sigint_stops_a_looping_replay_cleanly(tmp_path, listener_factory):
    """SIGINT mid-publication: exit 0, no error line (the race above, end to end)."""
    bag_dir = _convoy_bag(tmp_path / 'b', n=50)
    lst = listener_factory({M0: 'pose'}, clock=True)
    proc = _replay_proc(bag_dir, '--topics', M0, '--loop', '--rate', '4', '--clock', '--wait-subscribers', '30')
    try:
        lst.wait({M0: 60}, 60, proc)  # into the second pass
    finally:
        proc.send_signal(signal.SIGINT)
    err = _finish(proc, timeout=30)  # exit 0, no traceback
    assert 'unexpected' not in err, err


# ----------------------------------------------------------------------------- bad input


def _main_error(capsys, *args):
    rc = replay_main([str(a) for a in args])
    err = capsys.readouterr().err.strip()
    assert rc != 0
    assert len(err.splitlines()) == 1 and err.startswith('replay: '), err
    assert 'Traceback' not in err
    return err


def test_bad_input_not_a_bag_folder(tmp_path, capsys):
    (tmp_path / 'readme.txt').write_text('x')
    assert 'is not a bag: a folder with no metadata.yaml' in _main_error(capsys, tmp_path)


def test_bad_input_truncated_and_corrupt_mcap(tmp_path, capsys):
    data = (_convoy_bag(tmp_path / 'b', n=20) / 'b.mcap').read_bytes()
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(data[:300])
    assert 'truncated or corrupt: no complete message before byte' in _main_error(capsys, cut)
    corrupt = tmp_path / 'corrupt.mcap'
    header_end = 8 + 9 + int.from_bytes(data[9:17], 'little')
    corrupt.write_bytes(data[:header_end] + b'\x55' + data[header_end + 1:-50])
    assert 'corrupt: invalid MCAP record opcode 0x55' in _main_error(capsys, corrupt)
    bad = tmp_path / 'magic.mcap'
    bad.write_bytes(b'NOTMCAP!' + data[8:])
    assert 'not an MCAP file (bad magic' in _main_error(capsys, bad)


def test_bad_input_missing_topic_lists_available_topics_and_types(tmp_path, capsys):
    bag_dir = _convoy_bag(tmp_path / 'b', n=5)
    err = _main_error(capsys, bag_dir, '--topics', '/Robot_9/pose')
    assert 'topic /Robot_9/pose is not in' in err
    assert f'{M0} ({POSE_STAMPED}, 5 msgs)' in err and f'/khepera0/delay ({JOINT_STATE}, 0 msgs)' in err


def test_bad_input_unsupported_type(tmp_path, capsys):
    bag_dir = _convoy_bag(tmp_path / 'b', n=5)
    err = _main_error(capsys, bag_dir, '--remap', f'/khepera0/cmd_vel:={M0}')
    assert f'topic /khepera0/cmd_vel has unsupported type {TWIST}' in err


def test_bad_input_no_mocap_topic_and_bad_flags(tmp_path, capsys):
    bag_dir = synth.write_rosbag2(tmp_path / 'lab', {'/Robot_1/pose': POSE_STAMPED},
                                  [('/Robot_1/pose', T0, synth.pose_stamped(TS, T0, 0, 0, 0))], storage='mcap')
    assert 'name one with --topics or --remap FROM:=TO; its pose topics: /Robot_1/pose' in _main_error(capsys, bag_dir)
    assert 'bad remap' in _main_error(capsys, bag_dir, '--remap', '/Robot_1/pose=/x')
    assert '--rate must be > 0' in _main_error(capsys, bag_dir, '--topics', '/Robot_1/pose', '--rate', '0')


def test_bad_input_via_the_module_exits_non_zero_with_one_line(tmp_path):
    proc = _replay_proc(tmp_path / 'nope')
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 1
    assert err.strip().splitlines() == [f'replay: {tmp_path / "nope"} does not exist']


def test_killed_bag_replays_with_a_warning(tmp_path):
    w = BagWriter(tmp_path / 'live', flush_period=3600)
    w.add_topic(M0, POSE_STAMPED)
    for i in range(30):
        w.write(M0, T0 + i * 1000, synth.pose_stamped(TS, T0 + i * 1000, float(i), 0, 0))
    w.flush()
    import shutil
    shutil.copytree(tmp_path / 'live', tmp_path / 'killed')
    w.close()
    plan = make_plan(open_bag(tmp_path / 'killed'))
    assert len(plan.items) == 30 and 'no MCAP summary/footer' in plan.notes[0]
    assert math.isclose(plan.items[-1].payload[2], 29.0)
