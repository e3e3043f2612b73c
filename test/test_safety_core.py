"""core/safety.py with injected time: pose gate, watchdogs, re-anchoring, supervisor."""
from __future__ import annotations

import math

import pytest

from formation_ros.core.errors import ParameterError
from formation_ros.core.safety import (BACKWARD, DUPLICATE, FAULT, FRAME, JUMP, NONFINITE,
                                       RUNNING, WAITING, PoseGate, PoseInput, Supervisor,
                                       Watchdog)


# ----------------------------------------------------------------- PoseGate

def test_gate_accepts_a_plausible_stream():
    g = PoseGate('world', max_speed=0.5, margin=0.01)
    for k in range(100):
        assert g.check(k * 0.01, 0.004 * k, 0.0, 'world') is None
    assert g.accepted == 100 and g.rejected == 0


@pytest.mark.parametrize('x, y, t', [(math.nan, 0.0, 1.0), (0.0, math.inf, 1.0),
                                     (0.0, -math.inf, 1.0), (0.0, 0.0, math.nan)])
def test_gate_rejects_non_finite(x, y, t):
    g = PoseGate()
    assert g.check(0.5, 0.0, 0.0, 'world') is None
    assert g.check(t, x, y, 'world') == NONFINITE
    assert g.counts[NONFINITE] == 1
    # the reference point did not move: a good sample right after is accepted
    assert g.check(1.01, 0.001, 0.0, 'world') is None


def test_gate_rejects_the_first_sample_if_non_finite():
    g = PoseGate()
    assert g.check(0.0, math.nan, 0.0, 'world') == NONFINITE
    assert not g.has_last


def test_gate_rejects_a_wrong_frame_and_says_which():
    g = PoseGate('world')
    assert g.check(0.0, 0.0, 0.0, 'map') == FRAME
    assert g.check(0.1, 0.0, 0.0, '') == FRAME
    assert g.counts[FRAME] == 2 and g.accepted == 0
    assert "'world'" in g.last_detail and "''" in g.last_detail


def test_gate_drops_backward_and_duplicate_stamps_and_counts_them():
    g = PoseGate()
    assert g.check(1.0, 0.0, 0.0, 'world') is None
    assert g.check(1.0, 0.0, 0.0, 'world') == DUPLICATE
    assert g.check(0.99, 0.0, 0.0, 'world') == BACKWARD
    assert g.check(0.5, 0.0, 0.0, 'world') == BACKWARD
    assert g.check(1.01, 0.0, 0.0, 'world') is None
    assert g.counts[DUPLICATE] == 1 and g.counts[BACKWARD] == 2 and g.accepted == 2


def test_gate_jump_limit_is_max_speed_dt_plus_margin():
    g = PoseGate(max_speed=1.0, margin=0.05)
    assert g.check(0.0, 0.0, 0.0, 'world') is None
    # 0.1 s later: limit 0.15 m
    assert g.check(0.1, 0.16, 0.0, 'world') == JUMP
    assert g.check(0.1, 0.0, 0.149, 'world') is None
    # a burst 1 ms later: limit 0.051 m around the last accepted sample
    assert g.check(0.101, 0.0, 0.149 + 0.06, 'world') == JUMP
    assert g.check(0.101, 0.0, 0.149 + 0.04, 'world') is None
    assert g.counts[JUMP] == 2


def test_gate_accepts_a_real_displacement_once_the_speed_limit_allows_it():
    """A marker swap (0.5 m offset) is rejected until max_speed·Δt covers it."""
    g = PoseGate(max_speed=1.0, margin=0.05)
    assert g.check(0.0, 0.0, 0.0, 'world') is None
    ts = [0.01 * k for k in range(1, 100)]
    verdicts = [g.check(t, 0.5, 0.0, 'world') for t in ts]
    first_ok = next(i for i, v in enumerate(verdicts) if v is None)
    assert all(v == JUMP for v in verdicts[:first_ok])
    assert ts[first_ok] == pytest.approx(0.45, abs=0.011)


def test_gate_parameters_are_validated():
    with pytest.raises(ParameterError, match='max_speed'):
        PoseGate(max_speed=0.0)
    with pytest.raises(ParameterError, match='jump_margin'):
        PoseGate(margin=-1.0)


# ----------------------------------------------------------------- Watchdog

def test_watchdog_states_with_injected_time():
    w = Watchdog('own pose', 0.2)
    assert w.state(0.0) == WAITING and not w.fresh(0.0) and w.age(0.0) == math.inf
    w.feed(1.0)
    assert w.state(1.0) == RUNNING
    assert w.state(1.2) == RUNNING          # at the timeout: still fresh
    assert w.state(1.2001) == FAULT
    w.feed(1.3)
    assert w.state(1.31) == RUNNING


def test_watchdog_is_not_blinded_by_a_backward_clock():
    w = Watchdog('reference', 0.2)
    w.feed(100.0)
    assert w.fresh(5.0)             # the clock jumped back: re-based at 5.0
    assert w.fresh(5.19)
    assert not w.fresh(5.21)        # and it goes stale a timeout later


def test_watchdog_timeout_must_be_positive():
    with pytest.raises(ParameterError, match='own pose timeout'):
        Watchdog('own pose', 0.0)


# ----------------------------------------------------------------- PoseInput

def test_pose_input_feeds_the_watchdog_only_with_accepted_samples():
    p = PoseInput('own pose', 0.2)
    assert p.offer(0.0, 0.0, 0.0, 0.0, 'world')
    assert not p.offer(0.05, 0.05, math.nan, 0.0, 'world')
    assert not p.offer(0.10, 0.0, 0.0, 0.0, 'world')        # backward stamp
    assert p.watchdog.last == 0.0
    assert p.watchdog.state(0.21) == FAULT                   # bad samples do not keep it alive


def test_pose_input_reanchors_after_going_stale():
    """A mocap restart with stamps from 0 again: dropped until stale, then a fresh start."""
    p = PoseInput('own pose', 0.2, max_speed=1.0, margin=0.05)
    for k in range(10):
        assert p.offer(100.0 + 0.01 * k, 1000.0 + 0.01 * k, 0.0, 0.0, 'world')
    now = 100.1
    # stamps restart at 0: backward, dropped while the watchdog is fresh
    for k in range(15):
        now += 0.01
        assert not p.offer(now, 0.01 * k, 0.0, 0.0, 'world')
    # once stale (now − 100.09 > 0.2), the next valid sample is a fresh start
    now = 100.35
    assert p.offer(now, 0.2, 0.0, 0.0, 'world')
    assert p.offer(now + 0.01, 0.21, 0.0, 0.0, 'world')
    assert p.gate.counts[BACKWARD] == 15


def test_pose_input_keeps_the_last_accepted_position():
    p = PoseInput('pose of khepera0', 0.2)
    assert not p.received
    p.offer(0.0, 0.0, 0.3, 0.1, 'world')
    p.offer(0.01, 0.01, 9.0, 9.0, 'world')                  # a jump, rejected
    assert (p.x, p.y, p.t) == (0.3, 0.1, 0.0) and p.received


# ----------------------------------------------------------------- Supervisor

def make_sup():
    own = Watchdog('own pose', 0.2)
    ref = Watchdog('reference', 0.3)
    return Supervisor([own, ref]), own, ref


def test_supervisor_waits_then_runs():
    sup, own, ref = make_sup()
    assert not sup.ok(0.0)
    assert sup.update(0.0) is None                 # initial state is already 'waiting'
    assert sup.health.state == WAITING
    own.feed(0.0)
    ch = sup.update(0.0)
    assert ch.health.state == WAITING and ch.health.reasons == ('no reference yet',)
    assert ch.cleared == ('no own pose yet',)
    ref.feed(0.01)
    ch = sup.update(0.01)
    assert ch.health.state == RUNNING and ch.health.message == 'running'
    assert sup.ok(0.01)


def test_supervisor_reports_a_fault_once_and_its_recovery_once():
    sup, own, ref = make_sup()
    own.feed(0.0)
    ref.feed(0.0)
    sup.update(0.0)
    changes = []
    t = 0.0
    while t < 1.0:           # the own pose stops at 0.3, the reference keeps coming
        t = round(t + 0.02, 10)
        if t <= 0.3 or t >= 0.8:
            own.feed(t)
        ref.feed(t)
        ch = sup.update(t)
        if ch is not None:
            changes.append((t, ch))
    assert len(changes) == 2
    (t1, c1), (t2, c2) = changes
    assert c1.health == (FAULT, ('own pose stale',)) and c1.new_reasons == ('own pose stale',)
    assert 0.5 < t1 <= 0.52 + 1e-9          # timeout 0.2 after 0.3, seen at the next tick
    assert c2.health.state == RUNNING and c2.cleared == ('own pose stale',)
    assert t2 == pytest.approx(0.8)
    assert sup.faults == 1 and own.stale_count == 1 and ref.stale_count == 0


def test_supervisor_flags_are_faults_and_latch_until_cleared():
    sup, own, ref = make_sup()
    own.feed(0.0)
    ref.feed(0.0)
    sup.update(0.0)
    sup.raise_flag('estop', 'e-stop engaged')
    assert not sup.ok(0.0)
    ch = sup.update(0.01)
    assert ch.health == (FAULT, ('e-stop engaged',))
    own.feed(0.1)
    ref.feed(0.1)
    assert sup.update(0.1) is None and not sup.ok(0.1)     # still latched
    sup.clear_flag('estop')
    assert sup.ok(0.1)
    assert sup.update(0.1).health.state == RUNNING


def test_supervisor_lists_every_reason_and_reports_new_ones():
    sup, own, ref = make_sup()
    own.feed(0.0)
    ref.feed(0.0)
    sup.update(0.0)
    c1 = sup.update(0.25)                       # own pose stale, reference still fresh
    assert c1.health.reasons == ('own pose stale',)
    c2 = sup.update(0.35)                       # now the reference too
    assert c2.health.reasons == ('own pose stale', 'reference stale')
    assert c2.new_reasons == ('reference stale',) and c2.cleared == ()
    assert sup.faults == 1                      # one fault episode


def test_supervisor_rejects_duplicate_names():
    with pytest.raises(ParameterError):
        Supervisor([Watchdog('a', 1.0), Watchdog('a', 1.0)])
