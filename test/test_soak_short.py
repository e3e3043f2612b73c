"""A short soak (issue 5): 25 simulated seconds of the 3-robot convoy over DDS at 8x real
time, with the same probes as bench/bench_soak.py (which runs >= 10 simulated minutes).

history_duration is 10 s here, so within the run the reference history must fill and
then be trimmed: it is bounded by the parameter, not merely short.
"""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / 'bench'))
import bench_soak  # noqa: E402

pytestmark = [pytest.mark.slow, pytest.mark.dds]

HISTORY_S = 10.0
DURATION = 25.0                  # simulated s: 2.5 x the history (40 s cost 6.4 CPU-s more)
RATE = 50.0                      # the trajectory's publish_rate [Hz, simulated]


@pytest.mark.timeout(400)
def test_short_soak_memory_buffers_attitude(tmp_path: Path) -> None:
    r = bench_soak.soak(DURATION, 8.0, history_duration=HISTORY_S, workdir=tmp_path)
    assert r['convoy_exit'] == 0 and r['formed'], r
    names = {'leader', 'follower_1', 'follower_2', 'khepera_sim_0', 'khepera_sim_1',
             'khepera_sim_2', 'trajectory', 'sim_clock'}
    assert names <= set(r['processes']), sorted(r['processes'])
    for name, p in r['processes'].items():
        # (one a wall second: 5 in an unloaded 3 s run)
        assert p['samples'] >= 3, (name, p)
        # a leak of 1.6 KiB per control step would be 2 MiB over this run; not tighter: the
        # RSS moved by -4.1 MiB to +92 KiB between first and last sample in three runs (the
        # allocator gives memory back), bench_soak fits a slope over minutes instead
        assert p['last_kib'] - p['first_kib'] < 2 * 1024, (name, p)
    for robot in ('khepera0', 'khepera1', 'khepera2'):
        h = r['history'][robot]
        rate = h['rate_hz']          # reference messages received per simulated second
        assert 0.5 * RATE <= rate <= 1.05 * RATE, (robot, h)
        # filled up to history_duration and trimmed (it fell at least once), never much
        # above 1.1 x history_duration of samples (the paced clock makes the rate vary a
        # little); the run received ~2.5x as many
        assert 0.9 * HISTORY_S * rate <= h['max'] <= 1.25 * 1.1 * HISTORY_S * rate, (robot, h)
        series = [n for _, n in h['series_sim_s_samples']]
        assert any(b < a for a, b in zip(series, series[1:])), (robot, series)
        q = r['quaternions'][robot]
        assert q['n'] >= 5, (robot, q)
        assert q['max_norm_dev'] < 1e-9, (robot, q)
        assert q['max_abs_xy'] == 0.0, (robot, q)
        assert q['attitude_error_last_rad'] < 0.1, (robot, q)
