"""Metrics (the paper's RMS tables) and the formation_sim command."""
import math

import numpy as np
import pytest

from formation_ros.analysis.metrics import RobotSeries, converge_time, format_table, rms, score, spacing
from formation_ros.sim import cli


def _series(name, t, x, y, theta, rx, ry, thd, thh):
    z = np.zeros_like(t)
    return RobotSeries(name, t, x, y, theta, rx, ry, thd, thh, z, z, z)


def test_rms_table_from_known_series():
    t = np.linspace(0, 10, 1001)
    one = np.ones_like(t)
    a = _series('leader', t, 0 * t, 0 * t, 0.1 * one, 0.03 * one, 0.04 * one, 0.3 * one, -0.1 * one)
    b = _series('follower 1', t, 0 * t + 1.0, 0 * t, 3.1 * one, 1 + 0 * t, 0 * t, -3.1 * one, 3.1 * one)
    m = score([a, b])
    assert m.robots[0].rms_distance == pytest.approx(0.05)
    assert m.robots[0].rms_orientation == pytest.approx(0.2)
    assert m.robots[0].rms_observation == pytest.approx(0.2)
    # angles are wrapped: −3.1 − 3.1 is 0.083 rad, not 6.2
    assert m.robots[1].rms_orientation == pytest.approx(2 * math.pi - 6.2)
    assert m.min_spacing == pytest.approx(1.0)
    assert 'leader' in format_table(m, 'circle') and '0.0330' in format_table(m, 'circle')


def test_converge_time_ignores_steps_without_a_measurement():
    """A run's last steps past its last mocap sample have no |x~| (NaN): they neither
    keep nor break the convergence (a multi-host run scored 'never' for that)."""
    t = np.arange(10.0)
    e = np.array([3, 3, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, np.nan, np.nan])
    assert converge_time(t, e, 1.0) == 2.0
    e[4] = np.nan
    assert converge_time(t, e, 1.0) == 2.0
    e[6] = 2.0
    assert converge_time(t, e, 1.0) == 7.0
    assert converge_time(t, np.full(10, np.nan), 1.0) != converge_time(t, np.full(10, 0.5), 1.0)


def test_converge_time_and_spacing():
    t = np.arange(10.0)
    e = np.array([5, 4, 3, 0.5, 2, 0.5, 0.4, 0.3, 0.2, 0.1])
    assert converge_time(t, e, 1.0) == 5.0
    assert converge_time(t, e + 10, 1.0) == math.inf
    assert rms(np.array([np.nan, 3.0, 4.0])) == pytest.approx(math.sqrt(12.5))
    z = np.zeros(3)
    a = _series('a', np.array([0.0, 1, 2]), np.array([0.0, 0, 0]), z, z, z, z, z, z)
    b = _series('b', np.array([0.0, 2]), np.array([1.0, 3.0]), np.zeros(2), *(np.zeros(2),) * 5)
    tt, d = spacing([a, b])
    assert list(d) == pytest.approx([1.0, 2.0, 3.0])


def test_cli_single_run_and_csv(tmp_path, capsys):
    """The printed table is the figures of the written time series, recomputed here from
    the CSV alone: RMS ‖x_d(t − τ) − x‖ per robot and the smallest inter-robot distance."""
    import csv
    import re

    out = tmp_path / 'run.csv'
    assert cli.main(['--followers', '2', '--duration', '20', '--noise', '0.0005', '--csv', str(out)]) == 0
    text = capsys.readouterr().out
    assert 'follower 2' in text and 'paper dist' in text and 'real time' in text
    rows = list(csv.DictReader(out.open()))
    by = {}
    for r in rows:
        by.setdefault(r['robot'], []).append(r)
    assert list(by) == ['leader', 'follower 1', 'follower 2']
    assert all(len(v) == 1001 for v in by.values())      # 20 s at the 20 ms period, t = 0 too
    for name, rs in by.items():
        e2 = [(float(r['x']) - float(r['ref_x'])) ** 2 + (float(r['y']) - float(r['ref_y'])) ** 2
              for r in rs]
        printed = float(re.search(rf'^{name} +([0-9.]+)', text, re.M).group(1))
        # the CSV carries 6 decimals, the table 4
        assert printed == pytest.approx(math.sqrt(sum(e2) / len(e2)), abs=6e-5), name
    d_min = min(min(math.dist((float(a['x']), float(a['y'])), (float(b['x']), float(b['y'])))
                    for a, b in pairs) for pairs in
                [zip(by['leader'], by['follower 1']), zip(by['follower 1'], by['follower 2']),
                 zip(by['leader'], by['follower 2'])])
    printed = float(re.search(r'min inter-robot distance: ([0-9.]+) m', text).group(1))
    assert printed == pytest.approx(d_min, abs=6e-5)
    # the followers lag: their RMS errors are not the leader's
    assert float(re.search(r'^follower 2 +([0-9.]+)', text, re.M).group(1)) > 0.05


def test_cli_paper_reproduction_prints_both_tables(capsys):
    assert cli.main(['--paper', '--duration', '30']) == 0
    text = capsys.readouterr().out
    assert 'circle, a = 3' in text and 'lemniscate, a = 5' in text
    assert '0.2115' in text and '0.2060' in text        # the paper's own figures beside ours
    assert 'Why the figures differ' in text


def test_cli_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    assert cli.main(['--trajectory', 'square']) == 2
    assert 'unknown trajectory' in capsys.readouterr().err
    empty = tmp_path / 'w.yaml'
    empty.write_text('')
    assert cli.main(['--trajectory', 'waypoints', '--waypoints-file', str(empty), '--speed', '0.1']) == 2
    assert 'no waypoints' in capsys.readouterr().err
    assert cli.main(['--duration', '-1']) == 2
