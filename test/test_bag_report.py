"""``report``: a simulated convoy run through a bag gives the run's own RMS table; a foreign
ROS 1 Pose2D bag with bursty timing is scored from positions alone; bad input fails in one line."""

from __future__ import annotations

import math
import shutil
import struct

import numpy as np
import pytest

import _synth as synth
from _stream_bags import parse_foreign
from formation_ros.bag.open import open_bag
from formation_ros.bag.report import main as report_main, report
from formation_ros.bag.report.convoy import convoy_series
from formation_ros.contract import POSE_2D, TWIST
from formation_ros.bag.writer import BagWriter
from formation_ros.analysis.metrics import format_table, score
from formation_ros.sim.single import SimConfig, simulate

NAMES = ['khepera0', 'khepera1', 'khepera2']


@pytest.fixture(scope='module')
def sim_run():
    return simulate(SimConfig(trajectory='circle', followers=2, duration=20.0, seed=3))


def _table_lines(text: str) -> list[str]:
    lines = text.splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith('robot '))
    return lines[start:start + 2 + 3 + 1]  # header, rule, 3 robots, min distance


def test_simulated_run_through_a_bag_gives_the_same_table(sim_run, tmp_path):
    live = format_table(score(sim_run.robots, 0.01), 'circle')
    bag_dir = synth.write_convoy_bag(tmp_path / 'circle_sim', sim_run.robots, NAMES)
    out = tmp_path / 'report'
    text = report([str(bag_dir), '--paper', 'circle', '--out', str(out)])
    assert _table_lines(text) == live.splitlines()
    assert 'leader = khepera0, follower 1 = khepera1, follower 2 = khepera2' in text
    # the series read back are the run's own, value for value
    with open_bag(bag_dir) as bag:
        series, names, _ = convoy_series(bag)
    for got, want in zip(series, sim_run.robots):
        np.testing.assert_allclose(got.t, want.t, atol=1e-9)
        for f in ('x', 'y', 'ref_x', 'ref_y', 'nu', 'omega', 'tau'):
            np.testing.assert_allclose(getattr(got, f), getattr(want, f), atol=1e-12, err_msg=f)
        for f in ('theta', 'theta_d', 'theta_hat'):  # a quaternion holds the angle modulo 2 pi
            d = getattr(got, f) - getattr(want, f)
            np.testing.assert_allclose(np.arctan2(np.sin(d), np.cos(d)), 0.0, atol=1e-12, err_msg=f)
    for name in ('paths', 'distance_error', 'orientation_error', 'observation_error', 'delays', 'velocities'):
        png = out / f'{name}.png'
        assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
        w, h = struct.unpack('>II', png.read_bytes()[16:24])
        assert w >= 600 and h >= 300, (name, w, h)
    rows = (out / 'timeseries.csv').read_text().splitlines()
    assert rows[0].startswith('robot,name,t,x,y,theta') and len(rows) == 1 + sum(len(r.t) for r in sim_run.robots)


def test_killed_convoy_bag_still_reports(sim_run, tmp_path):
    full = synth.write_convoy_bag(tmp_path / 'full', sim_run.robots, NAMES)
    data = (full / 'full.mcap').read_bytes()
    killed = tmp_path / 'killed'
    killed.mkdir()
    # cut in the middle: no summary, no footer, a partial record at the end
    (killed / 'killed.mcap').write_bytes(data[:len(data) // 2 + 17])
    text = report([str(killed)])
    assert 'warning:' in text and 'no MCAP summary/footer' in text
    assert 'leader ' in text and 'min inter-robot distance' in text


def test_foreign_ros1_pose2d_bursty_bag_offset_and_heading_rms(tmp_path):
    rng = np.random.default_rng(11)
    times = synth.bursty_times(4000, rng, t0=1_600_000_000.0)
    dt = np.diff(times)
    assert 0.6 < np.mean(dt < 1e-3) < 0.7 and dt.max() == pytest.approx(1.0)
    offset = 0.4
    x, y, yaw = synth.circle_path(times - times[0], yaw_offset=offset)  # rigid body turned by 0.4 rad
    ts1 = synth.ros1_store()
    t_ns = np.round(times * 1e9).astype(np.int64)
    msgs = [('/Robot_1/ground_pose', int(t_ns[i]), synth.pose_2d(ts1, x[i], y[i], yaw[i])) for i in range(len(t_ns))]
    omega = 2 * math.pi / 30.0
    msgs += [('/Robot_1/cmd_vel', int(t), synth.twist(ts1, 0.3 * omega, omega))
             for t in range(int(t_ns[0]), int(t_ns[-1]), 20_000_000)]
    msgs.sort(key=lambda m: m[1])
    path = synth.write_ros1_bag(tmp_path / 'optitrack.bag', {'/Robot_1/ground_pose': POSE_2D, '/Robot_1/cmd_vel': TWIST}, msgs)
    out = tmp_path / 'rep'
    text = report([str(path), '--out', str(out)])  # topics and the omega source found in the bag
    got = parse_foreign(text)['/Robot_1/ground_pose']
    assert got['samples'] == 4000 and got['omega_topic'] == '/Robot_1/cmd_vel' and got['clock'] is None, text
    assert abs(got['yaw_offset'] - offset) < 0.05, text
    # a circle only: no straight segment and no turn in place, so the offset comes from the
    # arcs with the pivot assumed on the axle (true here), and the lever arm is not seen
    assert got['lever_arm'] is None and 'arcs, pivot assumed on the axle' in text, text
    # theta_hat starts at the first reliable chord, from its direction; noise-free positions on
    # the circle, omega commanded: measured paper 0.041, robust 0.002, finite differences 0.054
    paper, robust = got['scores']['paper (28)+(8)'], got['scores']['robust (core.heading)']
    assert paper[0] < 0.12 and paper[1] < 0.12 and robust[0] < 0.02, text
    for f in ('paths.png', 'heading.png', 'heading.csv'):
        assert (out / f).stat().st_size > 1000
    # naming the topics by flag gives the same numbers
    text2 = report([str(path), '--pose', '/Robot_1/ground_pose', '--omega-topic', '/Robot_1/cmd_vel'])
    assert text2.split('\n', 1)[1] == text.split('\n', 1)[1].rsplit('\nwrote ', 1)[0]


def _error(capsys, *args):
    rc = report_main([str(a) for a in args])
    err = capsys.readouterr().err.strip()
    assert rc == 1 and len(err.splitlines()) == 1 and err.startswith('report: ') and 'Traceback' not in err, err
    return err


def test_report_bad_input(tmp_path, capsys, sim_run):
    (tmp_path / 'empty').mkdir()
    assert 'is not a bag' in _error(capsys, tmp_path / 'empty')
    cut = tmp_path / 'cut.mcap'
    bag_dir = synth.write_convoy_bag(tmp_path / 'b', sim_run.robots, NAMES)
    cut.write_bytes((bag_dir / 'b.mcap').read_bytes()[:150])
    assert 'truncated or corrupt' in _error(capsys, cut)
    err = _error(capsys, bag_dir, '--pose', '/Robot_7/pose')
    assert 'topic /Robot_7/pose is not in' in err and '/vrpn_mocap/khepera0/pose (geometry_msgs/msg/PoseStamped' in err
    assert 'has unsupported type geometry_msgs/msg/Twist' in _error(capsys, bag_dir, '--pose', '/khepera0/cmd_vel')
    with BagWriter(tmp_path / 'noposes') as w:
        w.add_topic('/khepera0/cmd_vel', TWIST)
        w.write('/khepera0/cmd_vel', 1, synth.twist(synth.ros2_store(), 0.1, 0.2))
    assert 'has no pose topic to score' in _error(capsys, tmp_path / 'noposes')
    shutil.rmtree(bag_dir)
