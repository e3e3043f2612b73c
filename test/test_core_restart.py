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

import pytest

from formation_ros.core.agent import Gains, RobotAgent
from formation_ros.core.delay import DelayInfo
from formation_ros.core.reference import Circle, ReferenceHistory
from formation_ros.core.robot import KHEPERA_III, SimRobot
from formation_ros.sim.single import default_layout

T_STOP, OFF, AFTER = 13.0, 1.0, 30.0
DT = 0.01            # mocap at 100 Hz; the reference at 50 Hz, control every 20 ms


def _restart(fill_in: bool, since_start: bool, speed_law: str = 'paper'):
    """(‖x̃‖ of the new follower 2 over its last second, the most, commands while it
    waited)."""
    ref = Circle()
    poses = default_layout(ref, 3, 0.2, None)
    robots = [SimRobot(KHEPERA_III, *p) for p in poses]

    def agent(j):
        return RobotAgent(j, Gains(), KHEPERA_III, control_period=0.02, init_heading=0.0,
                          safety_distance=KHEPERA_III.safety_distance, speed_law=speed_law)

    agents = [agent(j) for j in range(3)]
    shared, own = ReferenceHistory(), None
    delays = [None] * 3
    t_restart = T_STOP + OFF
    err, waited = [], []
    for k in range(int(round((t_restart + AFTER) / DT))):
        t = round(k * DT, 9)
        if k % 2 == 0:
            smp = ref.sample(t)
            shared.add(t, *smp)
            if own is not None:
                own.add(t, *smp, since_start=t if since_start else 0.0)
        if own is None and t >= t_restart:
            agents[2] = agent(2)
            own = ReferenceHistory()
            own.add(t, *ref.sample(t), since_start=t if since_start else 0.0)
            if fill_in:     # what /formation/reference_history holds: 5 Hz from the start
                own.prepend([(i / 5.0,) + ref.sample(i / 5.0) for i in range(int(t * 5.0))],
                            rest_before=True)
        meas = [(r.x, r.y) for r in robots]
        for j, ag in enumerate(agents):
            if j == 2 and own is None:
                if t >= T_STOP:
                    robots[2].command(0.0, 0.0)
                    continue
            ag.on_position(t, *meas[j])
            if (j and delays[j - 1] is None) or not ag.due(t):
                continue
            hist = own if j == 2 and own is not None else shared
            out = (ag.step(t, hist, meas[j - 1], delays[j - 1], meas[:j - 1]) if j
                   else ag.step(t, hist))
            delays[j] = out.delay
            robots[j].command(out.nu, out.omega)
            if j == 2 and own is not None:
                err.append((t, math.hypot(out.err_x, out.err_y)))
                if out.waiting:
                    waited.append((out.nu, out.omega))
        for r in robots:
            r.advance(DT)
    last = max(e for t, e in err if t > t_restart + AFTER - 1.0)
    return last, max(e for _, e in err), waited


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
    for since, want in ((0.0, 0.0), (20.0, 3.0 * (1.0 - math.exp(-1.0 / 0.25)))):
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
