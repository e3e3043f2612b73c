"""Bag reading and writing on real files: rosbags and mcap readers, sqlite3, ROS 1, bad input."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest

import _synth as synth
from formation_ros.bag.errors import BagError
from formation_ros.bag.decode import read_topic
from formation_ros.bag.open import open_bag
from formation_ros.bag.salvage import salvage_mcap
from formation_ros.contract import (
    JOINT_STATE, MULTI_DOF_TRAJECTORY, ODOMETRY, POSE_2D, POSE_STAMPED, POSE_TYPES, TWIST, VECTOR3_STAMPED,
)
from formation_ros.bag.writer import BagWriter, recover

TS = synth.ros2_store()
T0 = 1_700_000_000_000_000_000
MOCAP = '/vrpn_mocap/khepera0/pose'


def _joint_state(t_ns, tau, s, tau_dot, s_dot):
    return TS.types[JOINT_STATE](
        header=synth._header(TS, t_ns, ''), name=['tau', 's'],
        position=np.array([tau, s]), velocity=np.array([tau_dot, s_dot]), effort=np.array([], dtype=float))


def _vector3_stamped(t_ns, x, y, z):
    return TS.types[VECTOR3_STAMPED](header=synth._header(TS, t_ns, 'world'), vector=synth._vec3(TS, x, y, z))


def _reference(t_ns, x, y, vx, vy, t_from_start):
    T = TS.types
    tf = T['geometry_msgs/msg/Transform'](translation=synth._vec3(TS, x, y), rotation=T['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=0.0, w=1.0))
    pt = T['trajectory_msgs/msg/MultiDOFJointTrajectoryPoint'](
        transforms=[tf], velocities=[T['geometry_msgs/msg/Twist'](linear=synth._vec3(TS, vx, vy), angular=synth._vec3(TS))],
        accelerations=[T['geometry_msgs/msg/Twist'](linear=synth._vec3(TS, -x, -y), angular=synth._vec3(TS))],
        time_from_start=T['builtin_interfaces/msg/Duration'](sec=int(t_from_start), nanosec=int(round((t_from_start % 1) * 1e9))))
    return T[MULTI_DOF_TRAJECTORY](header=synth._header(TS, t_ns, 'world'), joint_names=['leader'], points=[pt])


def _write_convoy_bag(path: Path, n: int = 200) -> dict:
    """A bag with one of each convoy type; returns what was written."""
    truth = {'pose': [], 'cmd': [], 'delay': [], 'err': [], 'ref': []}
    with BagWriter(path, flush_period=0.05, chunk_bytes=16 * 1024) as w:
        w.add_topic(MOCAP, POSE_STAMPED)
        w.add_topic('/khepera0/cmd_vel', TWIST)
        w.add_topic('/khepera1/delay', JOINT_STATE)
        w.add_topic('/khepera0/tracking_error', VECTOR3_STAMPED)
        w.add_topic('/formation/reference', MULTI_DOF_TRAJECTORY)
        for i in range(n):
            t = T0 + i * 20_000_000
            x, y, yaw = 0.3 * math.cos(0.1 * i), 0.3 * math.sin(0.1 * i), math.remainder(0.1 * i + 1.0, 2 * math.pi)
            msg = synth.pose_stamped(TS, t - 3_000_000, x, y, yaw)
            # alternate rosbags objects and raw CDR bytes: both must be accepted
            w.write(MOCAP, t, msg if i % 2 else bytes(TS.serialize_cdr(msg, POSE_STAMPED)))
            truth['pose'].append((t - 3_000_000, t, x, y, yaw))
            w.write('/khepera0/cmd_vel', t + 1000, synth.twist(TS, 0.05 + 0.001 * i, -0.2))
            truth['cmd'].append((t + 1000, 0.05 + 0.001 * i, -0.2))
            w.write('/khepera1/delay', t + 2000, _joint_state(t, 0.1 * i, 0.01 * i, 0.5, 0.25))
            truth['delay'].append((0.1 * i, 0.01 * i, 0.5, 0.25))
            w.write('/khepera0/tracking_error', t + 3000, _vector3_stamped(t, 0.01, -0.02, math.hypot(0.01, 0.02)))
            w.write('/formation/reference', t + 4000, _reference(t, x, y, -y, x, 0.02 * i))
            truth['ref'].append((x, y, -y, x))
    return truth


def test_writer_round_trip_rosbags_mcap_and_our_reader(tmp_path):
    bag_dir = tmp_path / 'run1'
    truth = _write_convoy_bag(bag_dir)
    files = sorted(p.name for p in bag_dir.iterdir())
    assert files == ['metadata.yaml', 'run1.mcap']

    # rosbags' AnyReader on the folder (reads metadata.yaml and the indexed MCAP)
    from rosbags.highlevel import AnyReader

    with AnyReader([bag_dir]) as r:
        assert r.message_count == 5 * 200
        conns = [c for c in r.connections if c.topic == MOCAP]
        got = [(t, r.deserialize(raw, c.msgtype)) for c, t, raw in r.messages(connections=conns)]
    assert [t for t, _ in got] == [p[1] for p in truth['pose']]
    assert [m.pose.position.x for _, m in got] == pytest.approx([p[2] for p in truth['pose']], abs=0)

    # the mcap library's seeking reader: summary, statistics, and ROS 2 decoding of the schemas
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with (bag_dir / 'run1.mcap').open('rb') as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == 1000
        assert len(summary.chunk_indexes) > 1  # chunk_bytes: chunks closed during the run
        topics = {ch.topic for ch in summary.channels.values()}
        assert MOCAP in topics and '/formation/reference' in topics
        decoded = [(m.log_time, d) for _, _, m, d in reader.iter_decoded_messages(topics=['/khepera1/delay'])]
    np.testing.assert_allclose([tuple(d.position) + tuple(d.velocity) for _, d in decoded], truth['delay'])

    # our reader
    bag = open_bag(bag_dir)
    assert bag.kind == 'rosbag2-mcap' and not bag.warnings
    assert bag.topics[MOCAP] == POSE_STAMPED
    poses = read_topic(bag, MOCAP, POSE_TYPES)
    tr = np.array(truth['pose'])
    np.testing.assert_array_equal(poses.stamp_ns, [p[0] for p in truth['pose']])
    np.testing.assert_array_equal(poses.recv_ns, [p[1] for p in truth['pose']])
    np.testing.assert_allclose(poses['x'], tr[:, 2], atol=1e-15)
    np.testing.assert_allclose(poses['yaw'], tr[:, 4], atol=1e-12)
    cmd = read_topic(bag, '/khepera0/cmd_vel')
    assert cmd.stamp_ns is None  # Twist has no header
    np.testing.assert_allclose(cmd['nu'], [c[1] for c in truth['cmd']])
    np.testing.assert_allclose(cmd['omega'], -0.2)
    delay = read_topic(bag, '/khepera1/delay')
    np.testing.assert_allclose(np.c_[delay['tau'], delay['s'], delay['tau_dot'], delay['s_dot']], truth['delay'])
    err = read_topic(bag, '/khepera0/tracking_error')
    np.testing.assert_allclose(err['z'], math.hypot(0.01, 0.02))
    ref = read_topic(bag, '/formation/reference')
    np.testing.assert_allclose(np.c_[ref['x'], ref['y'], ref['vx'], ref['vy']], truth['ref'])
    np.testing.assert_allclose(ref['time_from_start_ns'], 0.02e9 * np.arange(200), atol=1)
    bag.close()


def test_metadata_is_written_at_open_and_follows_flushes(tmp_path):
    from ruamel.yaml import YAML

    path = tmp_path / 'live'
    w = BagWriter(path, flush_period=3600)
    info = lambda: YAML(typ='safe').load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']  # noqa: E731
    assert info()['message_count'] == 0 and info()['relative_file_paths'] == ['live.mcap']
    w.add_topic(MOCAP, POSE_STAMPED)
    for i in range(10):
        w.write(MOCAP, T0 + i, synth.pose_stamped(TS, T0 + i, i, 0, 0))
    assert info()['message_count'] == 0  # not flushed yet (period is an hour)
    w.flush()
    meta = info()
    assert meta['message_count'] == 10 and w.flushed_count == 10
    assert meta['topics_with_message_count'][0]['topic_metadata']['type'] == POSE_STAMPED
    assert meta['topics_with_message_count'][0]['message_count'] == 10
    assert meta['duration']['nanoseconds'] == 9
    w.close()
    assert info()['message_count'] == 10
    with pytest.raises(BagError, match='exists already'):
        BagWriter(path)


def _open_copy(src: Path, dst: Path) -> None:
    """Copy a bag folder as it is on disk while its writer is still open (what a kill leaves)."""
    shutil.copytree(src, dst)


def test_truncation_anywhere_gives_a_prefix_of_whole_messages(tmp_path):
    live = tmp_path / 'live'
    w = BagWriter(live, flush_period=3600)
    w.add_topic(MOCAP, POSE_STAMPED)
    marks = []  # (file size after flush, messages flushed)
    for i in range(120):
        w.write(MOCAP, T0 + i * 1000, synth.pose_stamped(TS, T0 + i * 1000, float(i), -float(i), 0.1))
        if i % 10 == 9:
            w.flush()
            marks.append((w.mcap_path.stat().st_size, w.flushed_count))
    _open_copy(live, tmp_path / 'killed')
    w.close()
    data = (tmp_path / 'killed' / 'live.mcap').read_bytes()
    assert len(data) == marks[-1][0]
    cut_file = tmp_path / 'cut.mcap'
    rng = np.random.default_rng(1)
    cuts = sorted(set(rng.integers(0, len(data) + 1, 150).tolist()) | {m[0] for m in marks} | {m[0] - 1 for m in marks})
    checked = 0
    for cut in cuts:
        cut_file.write_bytes(data[:cut])
        lo = max([n for size, n in marks if size <= cut], default=0)
        hi = min([n for size, n in marks if size > cut], default=120)
        if lo == 0 and cut < marks[0][0] - 200:
            with pytest.raises(BagError):
                open_bag(cut_file)
            continue
        try:
            bag = open_bag(cut_file)
        except BagError:
            assert lo == 0  # only before the first chunk is complete
            continue
        assert bag.truncated and 'no MCAP summary/footer' in bag.warnings[0]
        xs = read_topic(bag, MOCAP)['x']
        assert lo <= len(xs) <= hi
        np.testing.assert_array_equal(xs, np.arange(len(xs), dtype=float))
        checked += 1
    assert checked > 100


def test_recover_makes_a_killed_bag_complete_for_every_reader(tmp_path):
    live = tmp_path / 'live'
    w = BagWriter(live, flush_period=3600)
    w.add_topic(MOCAP, POSE_STAMPED)
    w.add_topic('/khepera0/cmd_vel', TWIST)
    for i in range(50):
        w.write(MOCAP, T0 + i * 1000, synth.pose_stamped(TS, T0 + i * 1000, float(i), 0, 0))
        w.write('/khepera0/cmd_vel', T0 + i * 1000 + 1, synth.twist(TS, 0.1, float(i)))
        if i % 7 == 6:
            w.flush()
    flushed = w.flushed_count
    for i in range(50, 60):  # written after the last flush: allowed to be lost
        w.write(MOCAP, T0 + i * 1000, synth.pose_stamped(TS, T0 + i * 1000, float(i), 0, 0))
    shutil.copytree(live, tmp_path / 'killed')
    w.close()
    killed = tmp_path / 'killed'
    data = (killed / 'live.mcap').read_bytes()
    (killed / 'live.mcap').write_bytes(data + data[100:137])  # plus a partial record after the last flush

    from rosbags.highlevel import AnyReader
    with pytest.raises(Exception):
        AnyReader([killed]).open()  # rosbags alone cannot read it: no footer

    res = recover(killed)
    assert res.action == 'rewritten' and res.message_count == flushed == 98
    assert res.kept is not None and res.kept.name == 'live.mcap.truncated' and res.kept.read_bytes()[:len(data)] == data
    with AnyReader([killed]) as r:
        assert r.message_count == flushed
        assert {c.topic: c.msgtype for c in r.connections} == {MOCAP: POSE_STAMPED, '/khepera0/cmd_vel': TWIST}
    from mcap.reader import make_reader
    with (killed / 'live.mcap').open('rb') as fh:
        assert make_reader(fh).get_summary().statistics.message_count == flushed
    bag = open_bag(killed)
    assert not bag.truncated and bag.counts == {MOCAP: 49, '/khepera0/cmd_vel': 49}
    np.testing.assert_array_equal(read_topic(bag, MOCAP)['x'], np.arange(49.0))
    assert recover(killed).action == 'complete'


def test_sqlite3_rosbag2_poses_odometry_and_commands(tmp_path):
    n = 100
    t = T0 + np.arange(n) * 10_000_000
    x, y, yaw = synth.circle_path((t - T0) * 1e-9)
    msgs = []
    for i in range(n):
        msgs.append(('/Robot_1/pose', int(t[i]), synth.pose_stamped(TS, int(t[i]) - 500, x[i], y[i], yaw[i], 'map')))
        msgs.append(('/odom', int(t[i]) + 1, synth.odometry(TS, int(t[i]), x[i], y[i], yaw[i], 0.06, 0.2)))
        msgs.append(('/cmd_vel', int(t[i]) + 2, synth.twist(TS, 0.06, 0.2)))
    path = synth.write_rosbag2(tmp_path / 'lab_sqlite', {'/Robot_1/pose': POSE_STAMPED, '/odom': ODOMETRY, '/cmd_vel': TWIST}, msgs)
    assert (path / 'lab_sqlite.db3').exists()
    bag = open_bag(path)
    assert bag.kind == 'rosbag2-sqlite3'
    p = read_topic(bag, '/Robot_1/pose')
    np.testing.assert_allclose(p['x'], x)
    np.testing.assert_allclose(p['yaw'], yaw, atol=1e-12)
    np.testing.assert_array_equal(p.stamp_ns, t - 500)
    o = read_topic(bag, '/odom')
    np.testing.assert_allclose(o['y'], y)
    np.testing.assert_allclose(o['omega'], 0.2)
    np.testing.assert_allclose(read_topic(bag, '/cmd_vel')['nu'], 0.06)


def test_ros1_bag_pose2d_with_bursty_timing(tmp_path):
    rng = np.random.default_rng(7)
    times = synth.bursty_times(2000, rng, t0=1_600_000_000.0)
    dt = np.diff(times)
    assert 0.6 < np.mean(dt < 1e-3) < 0.7 and dt.max() == pytest.approx(1.0)
    x, y, theta = synth.circle_path(times - times[0], yaw_offset=0.4)
    ts1 = synth.ros1_store()
    t_ns = np.round(times * 1e9).astype(np.int64)
    msgs = [('/Robot_1/ground_pose', int(t_ns[i]), synth.pose_2d(ts1, x[i], y[i], theta[i])) for i in range(len(times))]
    path = synth.write_ros1_bag(tmp_path / 'optitrack.bag', {'/Robot_1/ground_pose': POSE_2D}, msgs)
    bag = open_bag(path)
    assert bag.kind == 'ros1' and bag.topics == {'/Robot_1/ground_pose': POSE_2D}
    p = read_topic(bag, '/Robot_1/ground_pose')
    assert len(p) == 2000
    np.testing.assert_array_equal(p.recv_ns, t_ns)
    assert p.stamp_ns is None and p.stamps is p.recv_ns  # no header: the receive time stands in
    np.testing.assert_allclose(p['x'], x)
    np.testing.assert_allclose(p['yaw'], theta, atol=1e-12)
    assert np.all(np.diff(p.recv_ns) >= 0)


def test_bare_mcap_file_opens(tmp_path):
    _write_convoy_bag(tmp_path / 'b', n=20)
    bare = tmp_path / 'copy.mcap'
    shutil.copy(tmp_path / 'b' / 'b.mcap', bare)
    bag = open_bag(bare)
    assert bag.kind == 'mcap' and bag.counts[MOCAP] == 20


# ----------------------------------------------------------------------------- bad input


def test_not_a_bag_folder(tmp_path):
    (tmp_path / 'notes.txt').write_text('hello')
    with pytest.raises(BagError, match=r'is not a bag: a folder with no metadata.yaml'):
        open_bag(tmp_path)


def test_missing_path():
    with pytest.raises(BagError, match='does not exist'):
        open_bag('/nonexistent/bag')


@pytest.mark.parametrize('content, pattern', [
    (b'', 'is empty'),
    (b'\x89MCA', 'is truncated: 4 bytes'),
    (b'\x89MCAP0\r\n\x01\x05', 'no complete message'),
    (b'garbage that is not an mcap file at all', 'not a bag'),
])
def test_bad_files(tmp_path, content, pattern):
    f = tmp_path / 'x.bin'
    f.write_bytes(content)
    with pytest.raises(BagError, match=pattern):
        open_bag(f)


def test_corrupt_mcap(tmp_path):
    _write_convoy_bag(tmp_path / 'b', n=20)
    data = bytearray((tmp_path / 'b' / 'b.mcap').read_bytes())
    bad_magic = tmp_path / 'magic.mcap'
    bad_magic.write_bytes(b'\x00' * 8 + data[8:])
    with pytest.raises(BagError, match='bad magic'):
        open_bag(bad_magic)
    # a corrupt opcode right after the header, footer cut off
    s = salvage_mcap(tmp_path / 'b' / 'b.mcap')
    assert s.complete and len(s.messages) == 100
    header_end = 8 + 9 + int.from_bytes(data[9:17], 'little')
    data[header_end] = 0x42
    corrupt = tmp_path / 'corrupt.mcap'
    corrupt.write_bytes(bytes(data[:-100]))
    with pytest.raises(BagError, match='corrupt: invalid MCAP record opcode 0x42'):
        open_bag(corrupt)


def test_truncated_in_the_first_chunk(tmp_path):
    _write_convoy_bag(tmp_path / 'b', n=20)
    data = (tmp_path / 'b' / 'b.mcap').read_bytes()
    f = tmp_path / 't.mcap'
    f.write_bytes(data[:200])
    with pytest.raises(BagError, match=r'truncated or corrupt: no complete message before byte'):
        open_bag(f)


def test_missing_topic_lists_available_topics_and_types(tmp_path):
    _write_convoy_bag(tmp_path / 'b', n=5)
    bag = open_bag(tmp_path / 'b')
    with pytest.raises(BagError) as exc:
        read_topic(bag, '/vrpn_mocap/khepera9/pose', POSE_TYPES)
    msg = str(exc.value)
    assert '\n' not in msg and 'is not in' in msg
    assert f'{MOCAP} ({POSE_STAMPED}, 5 msgs)' in msg and f'/khepera0/cmd_vel ({TWIST}, 5 msgs)' in msg


def test_unsupported_type(tmp_path):
    _write_convoy_bag(tmp_path / 'b', n=5)
    bag = open_bag(tmp_path / 'b')
    with pytest.raises(BagError, match=r'/khepera0/cmd_vel has unsupported type geometry_msgs/msg/Twist'):
        read_topic(bag, '/khepera0/cmd_vel', POSE_TYPES)
