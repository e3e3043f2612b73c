"""Scoring a foreign recording: observers offline from positions, yaw offset recovered."""
import math
import random

import numpy as np
import pytest

from formation_ros.analysis.scoring import observe_heading, score_heading, yaw_offset
from formation_ros.core.errors import FormationError
from formation_ros.core.robot import unicycle_step


def _drive(stamps, offset, rng):
    x = y = 0.0
    th = 0.7
    prev = stamps[0]
    rows, cmds = [], []
    for t in stamps:
        nu, om = 0.06, 0.25 * math.sin(0.15 * t)
        x, y, th = unicycle_step(x, y, th, nu, om, t - prev)
        prev = t
        rows.append((t, x + rng.gauss(0, 3e-4), y + rng.gauss(0, 3e-4), th + offset))
        cmds.append((t, om))
    return np.array(rows), np.array(cmds)


def _bursty(rng, duration):
    t, out = 0.0, []
    while t < duration:
        out.append(t)
        u = rng.random()
        t += rng.uniform(1e-5, 9e-4) if u < 0.65 else (rng.uniform(0.005, 0.08) if u < 0.97 else rng.uniform(0.2, 1.0))
    return out


def test_offset_recovered_and_heading_scored_on_bursty_timing():
    rng = random.Random(2)
    rows, cmds = _drive(_bursty(rng, 120.0), offset=0.6, rng=rng)
    est = observe_heading(rows[:, 0], rows[:, 1], rows[:, 2], cmds[:, 0], cmds[:, 1], init_heading=-1.0)
    rms, off = score_heading(est, rows[:, 3], t_from=30.0)
    assert off == pytest.approx(0.6, abs=0.05)
    assert rms < 0.1


def test_without_a_rate_the_observer_still_converges():
    rng = random.Random(5)
    rows, _ = _drive([k * 0.01 for k in range(9000)], offset=-2.0, rng=rng)
    est = observe_heading(rows[:, 0], rows[:, 1], rows[:, 2])
    rms, off = score_heading(est, rows[:, 3], t_from=30.0)
    assert off == pytest.approx(-2.0, abs=0.05) and rms < 0.1


def test_errors():
    with pytest.raises(FormationError, match='never moves'):
        yaw_offset(np.zeros(5), np.zeros(5), np.zeros(5))
    with pytest.raises(FormationError, match='non-empty'):
        observe_heading([], [], [])
