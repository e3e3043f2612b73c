"""core.safety.StarvationGuard with injected time: a starved node is not a silent source (issue 11, 9).

A node ticks every control period (0.02 s) and receives mocap at 100 Hz; "stopped" spans
are times the node's process did not run (SIGSTOP): the samples published meanwhile are
delivered when it resumes, after its first (late) tick, as an executor does.
"""
from __future__ import annotations

import pytest

from formation_ros.core.errors import ParameterError
from formation_ros.core.safety import FAULT, RUNNING, PoseInput, StarvationGuard, Supervisor, Watchdog

PERIOD = 0.02
MOCAP = 0.01
TIMEOUT = 0.2       # pose_timeout's default
REF_TIMEOUT = 0.25  # reference_timeout's default


def _drive(clock, end, stopped=(), mocap_off=(), ref_off=(), queue=5):
    """Run a node to ``end``; return (time of each tick, its health state) and the supervisor.

    ``stopped``: (t0, t1) spans the node does not run; ``mocap_off``/``ref_off``: spans a
    source publishes nothing. ``queue``: samples of each topic kept while stopped (depth).
    """
    own = PoseInput('own pose', TIMEOUT, guard=clock)
    ref = Watchdog('reference', REF_TIMEOUT, clock)
    sup = Supervisor([own.watchdog, ref])

    def off(spans, t):
        return any(a <= t < b for a, b in spans)

    def running(t):
        return not off(stopped, t)

    events = []
    n = round(end / MOCAP)
    for k in range(n + 1):
        t = round(k * MOCAP, 6)
        if not off(mocap_off, t):
            events.append((t, 1, 'own', t))
        if k % 2 == 0:
            if not off(ref_off, t):
                events.append((t, 1, 'ref', t))
            events.append((t, 2, 'tick', t))
    events.sort()
    backlog: dict[str, list[float]] = {'own': [], 'ref': []}
    states = []
    for t, _, kind, stamp in events:
        if not running(t):
            if kind != 'tick':
                backlog[kind] = (backlog[kind] + [stamp])[-queue:]
            continue
        if any(backlog.values()):
            # the process resumed: its overdue tick runs first, then the queue
            sup.update(t)
            states.append((t, sup.health.state))
            for s in backlog['own']:
                own.offer(t, s, 0.0, 0.0, 'world')
            for _ in backlog['ref']:
                ref.feed(t)
            backlog = {'own': [], 'ref': []}
        if kind == 'own':
            own.offer(t, stamp, 0.0, 0.0, 'world')
        elif kind == 'ref':
            ref.feed(t)
        else:
            sup.update(t)
            states.append((t, sup.health.state))
    return states, sup


def _first_fault(states):
    return next((t for t, s in states if s == FAULT), None)


def _clock():
    return StarvationGuard(2.0 * PERIOD)


def test_plain_watchdog_faults_a_starved_node_on_its_own_queue():
    # today's behaviour, the defect: 0.3 s stopped, mocap kept publishing
    states, _ = _drive(None, 2.0, stopped=[(1.0, 1.3)])
    assert _first_fault(states) == pytest.approx(1.3)


@pytest.mark.parametrize('stop', [0.1, 0.3, 1.0, 5.0])
def test_starved_node_with_a_backlog_is_not_stale(stop):
    clock = _clock()
    states, sup = _drive(clock, 2.0 + stop, stopped=[(1.0, 1.0 + stop)])
    assert _first_fault(states) is None
    assert all(s == RUNNING for t, s in states if t > 0.1)
    assert sup.faults == 0
    assert clock.starvations == 1
    # the last observation before the stop was the 0.99 s sample
    assert clock.starved == pytest.approx(stop + MOCAP - 2.0 * PERIOD, abs=1e-9)


def test_queue_of_one_sample_is_enough():
    # sensor QoS keeps few samples: the newest one alone must clear the input
    states, _ = _drive(_clock(), 2.0, stopped=[(1.0, 1.3)], queue=1)
    assert _first_fault(states) is None


@pytest.mark.parametrize('clock', [None, _clock()], ids=['plain', 'run clock'])
def test_silent_source_is_stale_at_the_same_timeout_as_today(clock):
    states, sup = _drive(clock, 2.0, mocap_off=[(1.0, 1.5)])
    # last sample at 0.99 s: stale at the first tick more than 0.2 s later
    assert _first_fault(states) == pytest.approx(1.20)
    assert sup.faults == 1 and sup.watchdogs[0].stale_count == 1
    # recovery once samples come back at 1.5 s
    assert dict(states)[1.52] == RUNNING


def test_reference_silence_is_caught_at_its_own_timeout():
    states, sup = _drive(_clock(), 2.0, ref_off=[(1.0, 1.6)])
    assert _first_fault(states) == pytest.approx(1.24)     # last at 0.98 s, timeout 0.25 s


@pytest.mark.parametrize('blackout_start', [1.3, 1.32, 1.1])
def test_blackout_right_after_or_during_a_starvation_is_still_caught(blackout_start):
    # the node is stopped 1.0-1.3 s; the mocap goes silent at blackout_start for 0.3 s
    # and more: caught at most timeout + 2 periods after the node resumed
    states, _ = _drive(_clock(), 2.5, stopped=[(1.0, 1.3)],
                       mocap_off=[(blackout_start, 2.5)])
    first = _first_fault(states)
    assert first is not None
    assert first <= 1.3 + TIMEOUT + 2.0 * PERIOD + 1e-9
    # and never before the input had been silent, in running time, for its timeout
    assert first >= max(blackout_start, 1.3) + TIMEOUT - 2.0 * PERIOD - 1e-9


def test_blackout_of_0_3_s_after_a_starvation_is_caught_at_the_timeout():
    states, _ = _drive(_clock(), 2.5, stopped=[(1.0, 1.3)], mocap_off=[(1.5, 1.8)])
    assert _first_fault(states) == pytest.approx(1.70)
    assert dict(states)[1.82] == RUNNING


def test_an_input_stale_before_the_stop_stays_stale_through_the_hold():
    states, sup = _drive(_clock(), 2.0, stopped=[(1.0, 1.3)], mocap_off=[(0.5, 2.0)])
    assert _first_fault(states) == pytest.approx(0.70)
    assert all(s == FAULT for t, s in states if 0.70 <= t < 2.0)
    assert sup.faults == 1


def test_repeated_short_starvations_delay_detection_by_at_most_a_hold():
    # a loaded machine: the node is stopped 0.08 s of every 0.1 s, and the mocap is silent
    # from 1.0 s: each stop found an empty queue, so it counts as silence
    stops = [(round(1.0 + 0.1 * k, 3), round(1.08 + 0.1 * k, 3)) for k in range(10)]
    states, _ = _drive(_clock(), 2.5, stopped=stops, mocap_off=[(1.0, 2.5)])
    first = _first_fault(states)
    assert first is not None
    # at most one stop later than on a running node: the verdict after a stop is held as of
    # before it (0.1 s cycle), and the node acts at its next chance to run (another cycle)
    assert 0.99 + TIMEOUT < first <= 0.99 + TIMEOUT + 2 * 0.1 + 1e-9


def test_guard_notices_gaps_longer_than_max_gap():
    g = StarvationGuard(0.04)
    for t in (10.0, 10.02, 10.05):
        g.observe(t)
    assert g.starvations == 0
    g.observe(10.45)                            # 0.4 s gap
    assert g.starvations == 1 and g.resumed == 10.45
    assert g.gap == pytest.approx(0.4) and g.starved == pytest.approx(0.36)
    g.observe(9.0)                              # a clock going backwards is no gap
    g.observe(9.02)
    assert g.starvations == 1
    with pytest.raises(ParameterError):
        StarvationGuard(0.0)


def _ticks(w, t0, t1):
    """The node's tick queries of ``w`` from t0 to t1 (every 0.02 s); their verdicts."""
    n = round((t1 - t0) / PERIOD)
    return [w.fresh(round(t0 + PERIOD * k, 6)) for k in range(n + 1)]


def test_grace_after_a_stop_is_its_length_at_most_the_timeout():
    g = StarvationGuard(0.04)
    w = Watchdog('own pose', 0.2, g)
    w.feed(1.0)
    assert all(_ticks(w, 1.02, 1.14))
    # stopped 0.06 s (1.14-1.20): no sample comes; fresh until 0.06 s after the resume,
    # then judged on the node clock: 0.26 s since the sample
    assert w.fresh(1.20) and all(_ticks(w, 1.22, 1.24))
    w.fresh(1.26)                               # the grace ends here
    assert not w.fresh(1.28)
    # a long stop: the grace is the timeout
    w2 = Watchdog('own pose', 0.2, StarvationGuard(0.04))
    w2.feed(1.0)
    _ticks(w2, 1.02, 1.10)
    assert w2.fresh(1.5) and all(_ticks(w2, 1.52, 1.68))
    assert not w2.fresh(1.70)                   # 0.2 s after the resume


def test_further_stops_extend_the_grace_only_up_to_a_timeout_after_the_first():
    g = StarvationGuard(0.04)
    w = Watchdog('reference', 0.25, g)
    w.feed(1.0)
    _ticks(w, 1.02, 1.10)
    t = 1.10
    verdicts = []
    for _ in range(10):                         # stopped 0.08 s of every 0.1 s
        t = round(t + 0.08, 6)
        verdicts.append((t, w.fresh(t)))
        t = round(t + 0.02, 6)
        verdicts.append((t, w.fresh(t)))
    first_stale = next(t for t, ok in verdicts if not ok)
    # the first query once a timeout has passed since the first resume (1.18 s)
    assert first_stale == next(t for t, _ in verdicts if t >= 1.18 + 0.25) == 1.48


def test_watchdog_with_a_guard_is_not_blinded_by_a_backward_clock():
    g = StarvationGuard(0.04)
    w = Watchdog('reference', 0.2, g)
    for k in range(11):
        w.feed(100.0 + 0.02 * k)
    assert w.fresh(50.0)                           # an NTP step back
    for k in range(1, 10):
        assert w.fresh(50.0 + 0.02 * k)            # the node keeps ticking, no sample
    assert not w.fresh(50.21) and w.age(50.21) > 0.2


def test_sample_taken_in_during_the_grace_is_fresh_and_ages_on_the_node_clock():
    g = StarvationGuard(0.04)
    w = Watchdog('own pose', 0.2, g)
    w.feed(1.0)
    assert all(_ticks(w, 1.02, 1.14))
    assert w.fresh(1.5)                            # stopped 0.36 s
    w.feed(1.58)                                   # the queued sample, 80 ms after the resume
    assert all(_ticks(w, 1.58, 1.78))
    assert not w.fresh(1.80)


def test_an_input_already_stale_before_a_stop_stays_stale_in_the_grace():
    g = StarvationGuard(0.04)
    w = Watchdog('own pose', 0.2, g)
    w.feed(1.0)
    _ticks(w, 1.02, 1.20)
    assert not w.fresh(1.22)
    assert not w.fresh(1.6) and not any(_ticks(w, 1.62, 1.9))
