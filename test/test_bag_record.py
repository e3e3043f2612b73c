"""``record`` over real DDS: a separate process records what this test publishes."""

from __future__ import annotations

import os

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

import signal  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import rclpy  # noqa: E402
from geometry_msgs.msg import PoseStamped, Twist, Vector3  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from formation_ros.bag.decode import read_topic  # noqa: E402
from formation_ros.bag.open import open_bag  # noqa: E402
from formation_ros.bag.salvage import has_mcap_footer  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def _env():
    return dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get('PYTHONPATH', ''))


def wait_for(pred, timeout, what):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return
        time.sleep(0.02)
    raise AssertionError(f'timed out after {timeout} s waiting for {what} ({pred()})')


@pytest.fixture
def ros():
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('test_bag_record', context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    t = threading.Thread(target=ex.spin, daemon=True)
    t.start()
    yield node
    ex.shutdown()
    node.destroy_node()
    rclpy.try_shutdown(context=ctx)
    t.join(timeout=5)


TOPICS = ('/vrpn_mocap/khepera0/pose', '/khepera0/cmd_vel', '/khepera1/delay')


def _meta_counts(bag_dir: Path) -> dict:
    """Per-topic message counts in metadata.yaml (rewritten by every flush)."""
    from ruamel.yaml import YAML
    try:
        info = YAML(typ='safe').load((bag_dir / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
        return {t['topic_metadata']['name']: t['message_count'] for t in info['topics_with_message_count']}
    except (OSError, TypeError, KeyError):
        return {}


def _all_counts_at_least(bag_dir: Path, n: int) -> bool:
    counts = _meta_counts(bag_dir)
    ok = all(counts.get(t, 0) >= n for t in TOPICS)
    return ok


def _wait_flushed(bag_dir: Path, n: int, timeout: float = 30.0, quiet: float = 1.0) -> None:
    """Until every topic has at least ``n`` messages on disk and the counts have not changed
    for ``quiet`` s (10 flush periods), the publishing being over. At least 61 alone is not
    enough: the recorder may have more than one warm-up message of a topic, and the last
    real one can still be on its way (seen once in a full run: cmd_vel 0.59 missing)."""
    deadline = time.monotonic() + timeout
    last, since = None, time.monotonic()
    while True:
        counts, now = _meta_counts(bag_dir), time.monotonic()
        if counts != last:
            last, since = counts, now
        elif all(counts.get(t, 0) >= n for t in TOPICS) and now - since >= quiet:
            return
        if now > deadline:
            raise AssertionError(f'timed out after {timeout} s waiting for the flush of every '
                                 f'message ({counts})')
        time.sleep(0.02)


def _start_recorder(bag_dir: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, '-m', 'formation_ros.bag.record', '--output', str(bag_dir),
         '--robots', 'khepera0,khepera1', '--flush-period', '0.1', '--ros-args', '-p', 'include_clock:=false'],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env())


def _publish_run(node, bag_dir, n=60):
    # reliable keep-last publishers; depth 100 so that a reader slowed by a loaded machine
    # cannot make the writer overwrite unacknowledged samples (a middleware loss, not ours)
    pose_pub = node.create_publisher(PoseStamped, '/vrpn_mocap/khepera0/pose', 100)
    cmd_pub = node.create_publisher(Twist, '/khepera0/cmd_vel', 100)
    delay_pub = node.create_publisher(JointState, '/khepera1/delay', 100)
    pubs = [pose_pub, cmd_pub, delay_pub]
    wait_for(lambda: all(p.get_subscription_count() >= 1 for p in pubs), 30, 'the recorder to subscribe')
    # DDS may drop the first samples while discovery completes on the reader's side: send
    # marked warm-up messages (x = -1) until one of each is on disk, then the real run
    deadline = time.monotonic() + 30
    while not _all_counts_at_least(bag_dir, 1):
        assert time.monotonic() < deadline, 'the recorder got no warm-up message'
        m = PoseStamped()
        m.pose.position.x = -1.0
        pose_pub.publish(m)
        cmd_pub.publish(Twist(linear=Vector3(x=-1.0)))
        delay_pub.publish(JointState(name=['tau', 's'], position=[-1.0, 0.0], velocity=[0.0, 0.0]))
        time.sleep(0.1)
    for i in range(n):
        m = PoseStamped()
        m.header.stamp.sec, m.header.stamp.nanosec = 100 + i, 5
        m.header.frame_id = 'world'
        m.pose.position.x = float(i)
        m.pose.orientation.w = 1.0
        pose_pub.publish(m)
        c = Twist()
        c.linear.x = 0.01 * i
        c.angular.z = -0.5
        cmd_pub.publish(c)
        d = JointState(name=['tau', 's'], position=[0.1 * i, 0.05], velocity=[0.0, 0.0])
        delay_pub.publish(d)
        time.sleep(0.005)
    return pubs


def _assert_run(got, want, topic):
    got, want = np.round(np.asarray(got), 9), np.round(np.asarray(want), 9)
    missing = sorted(set(want.tolist()) - set(got.tolist()))
    assert not missing, f'{topic}: {len(missing)} messages missing from the bag: {missing[:10]}'
    np.testing.assert_array_equal(got, want)  # and in order, no duplicates


def _check_bag(bag_dir: Path, n: int):
    bag = open_bag(bag_dir)
    assert '/vrpn_mocap/khepera1/pose' in bag.topics and '/formation/reference' in bag.topics
    p = read_topic(bag, '/vrpn_mocap/khepera0/pose')
    assert np.all(np.diff(p.recv_ns) > 0)
    x = p['x']
    run = x >= 0  # the warm-up messages are marked -1
    assert np.all(x[:np.argmax(run)] == -1) and run[np.argmax(run):].all()
    _assert_run(x[run], np.arange(n, dtype=float), 'pose')
    np.testing.assert_array_equal(p.stamp_ns[run], (100 + np.arange(n)) * 10**9 + 5)
    nu = read_topic(bag, '/khepera0/cmd_vel')['nu']
    _assert_run(nu[nu >= 0], 0.01 * np.arange(n), 'cmd_vel')
    tau = read_topic(bag, '/khepera1/delay')['tau']
    _assert_run(tau[tau >= 0], 0.1 * np.arange(n), 'delay')
    return bag


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_record_then_stop_closes_a_complete_bag(ros, tmp_path, sig):
    bag_dir = tmp_path / 'rec'
    proc = _start_recorder(bag_dir)
    try:
        _publish_run(ros, bag_dir)
        _wait_flushed(bag_dir, 61)
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert 'Traceback' not in err and 'wrote ' in err
    assert has_mcap_footer(bag_dir / 'rec.mcap')
    bag = _check_bag(bag_dir, 60)
    assert not bag.truncated


def test_record_killed_keeps_what_it_flushed(ros, tmp_path):
    bag_dir = tmp_path / 'rec'
    proc = _start_recorder(bag_dir)
    try:
        _publish_run(ros, bag_dir)
        _wait_flushed(bag_dir, 61)
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == -signal.SIGKILL
    assert not has_mcap_footer(bag_dir / 'rec.mcap')
    bag = _check_bag(bag_dir, 60)
    assert bag.truncated


def test_record_refuses_an_existing_output(tmp_path):
    (tmp_path / 'exists').mkdir()
    proc = subprocess.run([sys.executable, '-m', 'formation_ros.bag.record', '--output', str(tmp_path / 'exists')],
                          capture_output=True, text=True, env=_env(), timeout=60)
    assert proc.returncode == 1
    assert proc.stderr.strip().splitlines()[-1].startswith('record: ') and 'exists already' in proc.stderr
    assert 'Traceback' not in proc.stderr


@pytest.mark.dds
def test_a_best_effort_mocap_publisher_is_recorded_best_effort(ros, tmp_path):
    """Mocap is subscribed reliable, which never matches a best-effort publisher (a mocap
    driver offering sensor-data QoS): the recorder must see it and resubscribe best effort."""
    from rclpy.qos import qos_profile_sensor_data

    bag_dir = tmp_path / 'be'
    proc = _start_recorder(bag_dir)
    try:
        pub = ros.create_publisher(PoseStamped, '/vrpn_mocap/khepera1/pose', qos_profile_sensor_data)
        deadline = time.monotonic() + 60
        i = 0
        # publish (best effort: samples may be lost, so keep going) until 20 are on disk
        while _meta_counts(bag_dir).get('/vrpn_mocap/khepera1/pose', 0) < 20:
            assert time.monotonic() < deadline, f'nothing recorded from a best-effort publisher: {_meta_counts(bag_dir)}'
            assert proc.poll() is None, proc.stderr.read()
            m = PoseStamped()
            m.header.stamp.sec = 200 + i
            m.pose.position.x = float(i)
            m.pose.orientation.w = 1.0
            pub.publish(m)
            i += 1
            time.sleep(0.02)
    finally:
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert 'best effort' in err and '/vrpn_mocap/khepera1/pose' in err, err
    x = read_topic(open_bag(bag_dir), '/vrpn_mocap/khepera1/pose')['x']
    assert x.size >= 20 and np.all(np.diff(x) > 0)   # in order, no duplicates
