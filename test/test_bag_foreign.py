"""``report`` on foreign bags shaped like real recordings (issue 13): seeded lab streams from
``core.streams`` written as Pose2D / PoseStamped bags with odometry or IMU on the robot's clock
(``test/_stream_bags.py``). The report must give back the generator's yaw offset, lever arm
and clock offsets, fail in one line on a clock it cannot align or a turn rate that does not
overlap the poses, call a stream without translation unobservable, and count NaNs."""

from __future__ import annotations

import math

import pytest

from _stream_bags import parse_foreign, write_stream_bag
from formation_ros.bag.report import main as report_main, report
from formation_ros.core import streams

LEVER = (0.12, -0.113)    # |d| = 0.165 m, ahead and to the right (issue 13's figure)
YAW_OFFSET = 0.4
POSE_CLOCK = -250.0       # a mocap PC whose clock is 250 s ahead of the recorder's


def _run(seed: int, stamped: bool, script: str = 'lab_run'):
    return streams.generate(script, streams.LAB.replace(lever_arm=LEVER, stamped=stamped), seed=seed)


@pytest.mark.parametrize('pose,seed', [('pose2d', 1), ('pose2d', 2), ('posestamped', 3), ('posestamped', 4)])
def test_report_gives_back_the_generators_offsets_and_lever_arm(tmp_path, pose, seed):
    stamped = pose == 'posestamped'
    w = write_stream_bag(tmp_path / 'lab', _run(seed, stamped), pose=pose, yaw_offset=YAW_OFFSET,
                         pose_stamp_offset=POSE_CLOCK if stamped else 0.0)
    text = report([str(w.path)])
    got = parse_foreign(text)[w.pose_topic]
    assert got['omega_topic'] == w.omega_topic, text
    # within 10 % (issue 13); measured over seeds 1-5: yaw offset within 0.004 rad, lever arm
    # within 1 mm, the odometry's clock within 0.1 ms, the PoseStamped clock within 1 ms
    assert abs(got['yaw_offset'] - YAW_OFFSET) <= 0.1 * YAW_OFFSET, text
    assert math.dist(got['lever_arm'], LEVER) <= 0.1 * math.hypot(*LEVER), text
    assert abs(got['omega_clock'] - w.omega_offset) <= 0.1 * abs(w.omega_offset), text
    assert abs(got['omega_clock'] - w.omega_offset) < 0.005, text
    if stamped:
        # the clocks' offset plus the median delivery delay (bursts: 0-0.1 s, ~0.05 s)
        assert abs(got['clock'] + POSE_CLOCK) <= 0.1 * abs(POSE_CLOCK), text
        assert abs(got['clock'] - w.pose_offset) < 0.001, text
    else:
        assert got['clock'] is None and 'receive times (no header)' in text, text
    # side by side: turns in place with a 0.165 m pivot and reversing break the paper's
    # observer and finite differences (measured 1.5-1.7 rad), not the robust estimator
    # (measured 0.01-0.05 rad); scored from the first reliable chord, by time
    paper, robust, fd = (got['scores'][k] for k in ('paper (28)+(8)', 'robust (core.heading)',
                                                    'finite differences 0.2 s'))
    assert robust[1] <= 0.10 and robust[0] <= 0.15, text
    assert paper[1] > 3 * robust[1] and fd[1] > 3 * robust[1], text


def _error(capsys, *args) -> str:
    rc = report_main([str(a) for a in args])
    err = capsys.readouterr().err.strip()
    assert rc == 1 and len(err.splitlines()) == 1 and err.startswith('report: ') and 'Traceback' not in err, err
    return err


def test_turn_rate_that_does_not_overlap_the_poses_is_an_error(tmp_path, capsys):
    # odometry recorded only over the first 4 s of a 40 s run: once on the receive clock it
    # covers 10 % of the poses, and using it would mean omega = 0 for the rest
    w = write_stream_bag(tmp_path / 'short', _run(1, False), omega_until=4.0)
    err = _error(capsys, w.path)
    assert f'turn rate {w.omega_topic} does not overlap the poses of {w.pose_topic} in time' in err, err
    assert 'header stamps shifted by the measured receive − stamp, -3199' in err and '(10 % overlap, need 50 %)' in err, err


def test_a_clock_that_cannot_be_aligned_is_named_with_its_offsets(tmp_path, capsys):
    # the robot's clock jumps by 30 s half way: no single offset puts it on the recorder's
    w = write_stream_bag(tmp_path / 'jump', _run(1, False), omega_clock_step=30.0)
    err = _error(capsys, w.path)
    assert err.startswith(f'report: {w.omega_topic}: header stamps cannot be aligned to the receive clock'), err
    assert '-320000.000 s over the first tenth, -320030.000 s over the last' in err, err


@pytest.mark.parametrize('script', ['rest', 'turn_in_place'])
def test_no_translation_is_unobservable_not_wrong(tmp_path, script):
    w = write_stream_bag(tmp_path / script, _run(5, True, script), pose='posestamped')
    text = report([str(w.path)])
    got = parse_foreign(text)[w.pose_topic]
    assert 'unobservable' in got and not got['scores'], text
    assert 'no motion, or only turns' in got['unobservable'] or 'never moves' in got['unobservable'], text


def test_nan_and_inf_are_rejected_and_counted(tmp_path):
    run = _run(2, False)
    w = write_stream_bag(tmp_path / 'nan', run, omega='imu', nan_every=40)
    assert w.nan_poses > 50 and w.nan_omegas > 5
    text = report([str(w.path)])
    got = parse_foreign(text)[w.pose_topic]
    assert got['rejected'] == w.nan_poses and got['omega_rejected'] == w.nan_omegas, text
    assert got['samples'] == len(run.samples) - w.nan_poses, text
    assert all(math.isfinite(v) for s in got['scores'].values() for v in s), text
    # an IMU has no nu: the report says what that costs the robust estimator
    assert 'no nu in the bag' in text, text
