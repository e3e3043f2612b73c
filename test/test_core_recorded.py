"""core.clocks and analysis.recorded: the pieces ``report`` scores foreign bags with."""
from __future__ import annotations

import math

import numpy as np
import pytest

from formation_ros.analysis.recorded import (Unobservable, fit_body, glitches, integrated_rate,
                                             weighted_rms)
from formation_ros.core.clocks import ClockError, fit_offset

NS = 1_000_000_000


def test_clock_offset_is_the_median_and_a_jump_is_refused():
    rng = np.random.default_rng(1)
    stamp = (np.arange(600) * 0.1 * NS).astype(np.int64) + 123 * NS
    recv = stamp - int(3.2e5 * NS) + (rng.normal(0.0, 1e-3, 600) * NS).astype(np.int64)
    fit = fit_offset('/odom', recv, stamp)
    assert fit.offset == pytest.approx(-3.2e5, abs=2e-4) and fit.jitter < 3e-3 and fit.samples == 600
    recv[300:] -= 30 * NS            # the robot's clock jumps by 30 s half way
    with pytest.raises(ClockError, match=r'^/odom: header stamps cannot be aligned.*-320000\.000 s over '
                                         r'the first tenth, -320030\.000 s over the last'):
        fit_offset('/odom', recv, stamp)


def test_rms_is_weighted_by_time_not_by_sample():
    # a burst of 13 samples within 1 ms, all wrong by 1 rad, then 0.1 s of right ones every
    # 10 ms: each sample counts until the next, so the error lasts 11 ms of the 101
    t = np.concatenate([np.arange(13) * 1e-3 / 13, 1e-3 + np.arange(1, 11) * 0.01])
    err = np.concatenate([np.ones(13), np.zeros(10)])
    got = weighted_rms(t, err, np.ones(t.size, dtype=bool))
    assert got == pytest.approx(math.sqrt(0.011 / 0.101), rel=1e-9)
    assert got < 0.34 < 0.75 < math.sqrt(13 / 23)     # by sample: 0.75


def test_rate_integrated_over_its_own_stamps_and_held_only_while_valid():
    om_t = np.array([0.0, 0.1, 0.2, 0.3])
    om = np.array([1.0, 2.0, 3.0, 4.0])
    t = np.array([0.05, 0.15, 0.25, 1.0])
    rates, uncovered = integrated_rate(om_t, om, t, max_hold=0.2)
    # [0.05, 0.15]: half at 1, half at 2; [0.15, 0.25]: 2.5; [0.25, 1.0]: 3 for 0.05 s, 4 for 0.2 s
    assert rates[1:] == pytest.approx([1.5, 2.5, (3 * 0.05 + 4 * 0.2) / 0.75])
    assert uncovered == pytest.approx(0.75 - 0.25)


def test_glitches_and_unobservable():
    x = np.linspace(0.0, 0.1, 50)
    y = np.zeros(50)
    yaw = np.zeros(50)
    x[20] += 0.05
    yaw[30] += 0.8
    g = glitches(x, y, yaw)
    assert g[20] and g[30] and g.sum() == 2
    t = np.arange(2000) / 100.0
    with pytest.raises(Unobservable, match='never moves'):       # standing still
        fit_body(t, np.zeros(2000), np.zeros(2000), np.zeros(2000))
    psi = 0.35 * t                                                # a turn in place, pivot 0.15 m ahead
    with pytest.raises(Unobservable, match='only turns'):
        fit_body(t, 0.15 * np.cos(psi), 0.15 * np.sin(psi), psi)
