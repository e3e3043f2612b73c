"""A follower restarted in the middle of a run, offline: the core agents, the robot model.

The convoy forms for 13 s on the circle; follower 2 then stops for 1 s (its node killed) and
a new agent starts with ``θ̂(0) = 0`` against a true heading near π. Its new node holds
reference samples only from its own start. At this geometry the reference clamped to that
first sample, the leader's point ahead of follower 1, drove it 8 m away (as seen in the
wall-clock fault test and in a lock-step reproduction over DDS); 4 of 300 restart instants
between 4 and 34 s did so, and 0 of 300 with the trajectory's history filled in.

It joins with ``s_2`` at the equilibrium for the spacing it sees, not at ``s_0`` 0.
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest

from formation_ros.core.agent import Gains, RobotAgent
from formation_ros.core.delay import DelayInfo
from formation_ros.core.reference import Circle, ReferenceHistory

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / 'bench'))
from bench_restart import restart  # noqa: E402


def _restart(fill_in: bool, since_start: bool, speed_law: str = 'paper'):
    """Restart at 13 s, 1 s away, ``θ̂(0) = 0`` (not from its first motion)."""
    return restart(13.0, 1.0, speed_law, fill_in, None, since_start=since_start)


def test_a_restarted_follower_on_a_reference_clamped_to_its_first_sample_drives_away():
    """The defect, shown by the model (so the two tests below are not vacuous)."""
    last, _, waited = _restart(fill_in=False, since_start=False)
    assert last > 1.0, last          # measured 8.05 m
    assert not waited


def test_with_the_trajectorys_history_filled_in_it_re_forms():
    last, most, waited = _restart(fill_in=True, since_start=True)
    assert last < 5e-4, last         # measured 1.5e-4 m
    # measured 0.130 m (its point moved on while it was away); 0.243 m with s_2 starting
    # at s_0 = 0, which put its point at follower 1's (DelayDynamics.join)
    assert most < 0.4, most
    assert not waited


def test_without_a_history_it_waits_at_zero_until_the_past_reaches_t_minus_tau():
    """No fill-in (a lab's own reference publisher): zero commands until its samples
    reach back to ``t − τ``; with the aligned speed law it then re-forms (0 of 300 restart
    instants drove away; with (17), 9 of 300 did, as from a start with θ̂ near π off)."""
    last, _, waited = _restart(fill_in=False, since_start=True, speed_law='aligned')
    assert 140 < len(waited) < 850, len(waited)      # measured 282 steps (5.6 s ≈ τ₂)
    assert all(c == (0.0, 0.0) for c in waited)
    assert last < 5e-4, last                         # measured 1.6e-4 m


def test_only_a_follower_that_joins_a_moving_reference_starts_its_delay_at_equilibrium():
    ref = Circle()
    # (0.02 s: a follower that came up with the convoy, its first sample a tick late: as
    # offline, from s_0; a multihost run showed τ 2.91 s off the offline run at its start)
    for since, want in ((0.0, 0.0), (0.02, 0.0), (20.0, 3.0 * (1.0 - math.exp(-1.0 / 0.25)))):
        h = ReferenceHistory()
        h.add(20.0, *ref.sample(20.0), since_start=since)
        ag = RobotAgent(1, Gains())
        ag.on_position(20.0, 0.0, 0.0)
        out = ag.step(20.0, h, (0.25, 0.0), DelayInfo())
        assert out.delay.s == (want if not want else pytest.approx(want, rel=1e-12)), since
        ag.pause()                      # a pause later keeps s: no second join
        ag.on_position(21.0, 0.0, 0.0)
        assert ag.step(21.0, h, (0.5, 0.0), DelayInfo()).delay.s != \
            pytest.approx(3.0 * (1.0 - math.exp(-1.0 / 0.5)))
