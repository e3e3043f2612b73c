"""The fault tests' spacing check (``_spacing.closest``): by stamp, interpolated."""
from __future__ import annotations

import math

import _spacing


def _line(t0, t1, dt, x0, v):
    n = int(round((t1 - t0) / dt))
    return [(t0 + k * dt, x0 + v * k * dt, 0.0) for k in range(n + 1)]


def test_a_gap_in_one_track_is_not_an_approach():
    # two robots 0.2 m apart driving at 0.1 m/s; the one ahead is silent for 0.5 s
    behind = _line(0.0, 2.0, 0.01, 0.0, 0.1)
    ahead = [s for s in _line(0.0, 2.0, 0.01, 0.2, 0.1) if not 1.0 < s[0] < 1.5]
    d, st, r, q, gap = _spacing.closest({'a': ahead, 'b': behind})
    assert abs(d - 0.2) < 1e-9, (d, st, r, q, gap)
    # (the newest-sample pairing it replaces gave 0.15 m here)


def test_a_real_approach_is_found_between_samples():
    # the robot behind closes in and passes at 2 cm, at a stamp the other has no sample of
    behind = [(t, -0.5 + 0.5 * t, 0.02) for t in (k * 0.01 for k in range(201))]
    ahead = [(t, 0.0, 0.0) for t in (k * 0.1 + 0.005 for k in range(20))]
    d, st, r, q, _ = _spacing.closest({'a': ahead, 'b': behind})
    assert abs(d - 0.02) < 1e-9 and abs(st - 1.0) < 1e-9, (d, st, r, q)


def test_stamps_outside_the_other_track_and_the_window_are_not_compared():
    a = [(0.0, 0.0, 0.0), (1.0, 1.0, 0.0)]
    b = [(2.0, 1.0, 0.0)]                      # later than every sample of a
    assert _spacing.closest({'a': a, 'b': b})[0] == math.inf
    c = [(0.5, 0.5, 0.3)]
    assert abs(_spacing.closest({'a': a, 'c': c})[0] - 0.3) < 1e-12
    assert _spacing.closest({'a': a, 'c': c}, t0=0.6)[0] == math.inf
