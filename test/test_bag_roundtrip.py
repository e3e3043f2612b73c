"""Round trip of a real recorded run: ``convoy --record`` over DDS -> the bag opens with
rosbags and with the mcap reader -> ``replay`` sends the same mocap poses in order over DDS
-> ``report`` prints the table the live run printed, and writes its figures and CSV."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytestmark = [pytest.mark.slow, pytest.mark.dds]

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
# simulated seconds: every robot has formed by ~6 s (follower 2), so the table has each
# one's convergence time; 12 s give ~1200 mocap samples per robot (20 s took 19 s of set-up)
DURATION = 12.0
ROBOTS = ['khepera0', 'khepera1', 'khepera2']
M0 = '/vrpn_mocap/khepera0/pose'


def _exe(name: str) -> list[str]:
    path = BIN / name
    assert path.exists(), f'{path}: install the package (pip install -e .)'
    return [str(path)]


def _run(argv: list[str], timeout: float) -> subprocess.CompletedProcess:
    return subprocess.run(argv, capture_output=True, text=True, timeout=timeout, cwd=REPO)


@pytest.fixture(scope='module')
def recorded(tmp_path_factory):
    tmp = tmp_path_factory.mktemp('roundtrip')
    t = time.monotonic()
    proc = _run(_exe('convoy') + ['--duration', str(DURATION), '--speed', '4', '--record', str(tmp / 'bag'),
                                  '--json', str(tmp / 'run.json'), '--quiet'], timeout=240)
    wall = time.monotonic() - t
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return {'dir': tmp, 'bag': tmp / 'bag', 'stdout': proc.stdout, 'json': json.loads((tmp / 'run.json').read_text()),
            'wall': wall}


def _table(text: str) -> list[str]:
    """The RMS table's lines: header, rule, one row per robot, the min-distance line."""
    lines = text.splitlines()
    i = next(k for k, ln in enumerate(lines) if ln.startswith('robot '))
    return lines[i:i + 2 + len(ROBOTS) + 1]


def _rows(table: list[str]) -> dict[str, tuple[float, ...]]:
    out = {}
    for ln in table[2:2 + len(ROBOTS)]:
        name, rest = re.match(r'^(leader|follower \d+)\s+(.*)$', ln).groups()
        out[name] = tuple(math.inf if v == 'never' else float(v) for v in rest.split('|')[0].split())
    return out


def _bag_poses(bag: Path, topic: str) -> list[tuple[int, float, float, float]]:
    from rosbags.highlevel import AnyReader
    out = []
    with AnyReader([bag]) as r:
        conns = [c for c in r.connections if c.topic == topic]
        for c, _, raw in r.messages(connections=conns):
            m = r.deserialize(raw, c.msgtype)
            out.append((m.header.stamp.sec * 10**9 + m.header.stamp.nanosec,
                        m.pose.position.x, m.pose.position.y, m.pose.orientation.z))
    return out


def test_bag_opens_with_rosbags_and_with_the_mcap_reader(recorded):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader

    bag = recorded['bag']
    assert (bag / 'metadata.yaml').is_file()
    files = sorted(bag.glob('*.mcap'))
    assert files, list(bag.iterdir())
    with AnyReader([bag]) as r:
        rb_topics = {c.topic: c.msgtype for c in r.connections}
        rb_counts = {}
        for c in r.connections:
            rb_counts[c.topic] = rb_counts.get(c.topic, 0) + c.msgcount
    for name in ROBOTS:
        for topic in (f'/vrpn_mocap/{name}/pose', f'/{name}/desired_pose', f'/{name}/estimated_pose',
                      f'/{name}/cmd_vel', f'/{name}/delay'):
            assert rb_counts.get(topic, 0) > 100, (topic, rb_counts.get(topic))
    assert rb_topics[M0] == 'geometry_msgs/msg/PoseStamped'
    mc_counts: dict[str, int] = {}
    mc_m0 = []
    for f in files:
        with open(f, 'rb') as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            summary = reader.get_summary()
            assert summary is not None and summary.statistics is not None  # a closed, complete MCAP
            for schema, channel, message, decoded in reader.iter_decoded_messages():
                mc_counts[channel.topic] = mc_counts.get(channel.topic, 0) + 1
                assert schema.encoding == 'ros2msg' and channel.message_encoding == 'cdr'
                if channel.topic == M0:
                    s = decoded.header.stamp
                    mc_m0.append((s.sec * 10**9 + s.nanosec, decoded.pose.position.x, decoded.pose.position.y,
                                  decoded.pose.orientation.z))
    assert mc_counts == {t: n for t, n in rb_counts.items() if n}
    # the two readers decode the same values, message for message
    assert mc_m0 == _bag_poses(bag, M0)


class _Listener:
    """A subscriber in this process (its own context); sets ``done`` at ``want`` messages."""

    def __init__(self, topic: str, want: int):
        import rclpy
        from geometry_msgs.msg import PoseStamped
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node('roundtrip_listener', context=self.ctx)
        self.got: list = []
        self.want = want
        self.done = threading.Event()
        qos = QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE)

        def on_pose(m):
            self.got.append(m)
            if len(self.got) >= self.want:
                self.done.set()
        self.node.create_subscription(PoseStamped, topic, on_pose, qos)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.thread = threading.Thread(target=self.ex.spin, daemon=True)
        self.thread.start()

    def close(self):
        import rclpy
        self.ex.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)
        self.thread.join(timeout=5)


def test_replay_sends_the_recorded_poses_in_order(recorded):
    want = _bag_poses(recorded['bag'], M0)
    assert len(want) > 1000
    out_topic = '/roundtrip/khepera0/pose'
    lst = _Listener(out_topic, len(want))
    try:
        t = time.monotonic()
        proc = subprocess.Popen(_exe('replay') + [str(recorded['bag']), '--rate', '4', '--topics', M0,
                                                  '--remap', f'{M0}:={out_topic}', '--wait-subscribers', '30'],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
        span = (want[-1][0] - want[0][0]) / 1e9
        got_all = lst.done.wait(timeout=30 + 3 * span / 4 + 60)
        try:
            out, err = proc.communicate(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
        wall = time.monotonic() - t
        assert got_all, f'got {len(lst.got)} of {len(want)} poses; replay rc={proc.returncode}: {err[-2000:]}'
        assert proc.returncode == 0 and 'Traceback' not in err, err
    finally:
        lst.close()
    got = [(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, m.pose.position.x, m.pose.position.y,
            m.pose.orientation.z) for m in lst.got]
    assert got == want            # same stamps, positions and orientation, same order, none extra
    # rate 4: the bag's span in about a quarter of the time (loose: a shared, noisy machine)
    assert wall > 0.8 * span / 4, (wall, span)


def test_report_prints_the_live_runs_table_and_writes_figures_and_csv(recorded):
    out = recorded['dir'] / 'out'
    proc = _run(_exe('report') + [str(recorded['bag']), '--duration', str(DURATION), '--paper', 'circle',
                                  '--out', str(out)], timeout=120)
    assert proc.returncode == 0, proc.stderr
    live_table = _table(recorded['stdout'])
    report_table = _table(proc.stdout)
    # the numbers: the live run's JSON (full precision) against the report's printed table
    rows = _rows(report_table)
    for r in recorded['json']['rows']:
        got = rows[r['name']]
        for k, key in enumerate(('rms_distance', 'rms_orientation', 'rms_observation', 'converge_time')):
            want = r[key] if r[key] is not None else math.inf
            assert got[k] == pytest.approx(want, abs=0.5e-4 if k < 3 else 0.5e-2), (r['name'], key, got, r)
    # and the printed lines, character for character (same format_table, same --paper columns)
    assert report_table == live_table, '\n'.join(['live:', *live_table, 'report:', *report_table])
    m = re.search(r'min inter-robot distance: ([0-9.]+) m', report_table[-1])
    assert float(m.group(1)) == pytest.approx(recorded['json']['min_spacing'], abs=0.5e-4)
    for name in ('paths', 'distance_error', 'orientation_error', 'observation_error', 'delays', 'velocities'):
        png = out / f'{name}.png'
        assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n', name
    csv_rows = (out / 'timeseries.csv').read_text().splitlines()
    n_samples = sum(r['samples'] for r in recorded['json']['rows'])
    assert csv_rows[0].startswith('robot,name,t,') and len(csv_rows) == 1 + n_samples
