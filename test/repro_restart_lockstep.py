"""Reproduction of an open defect, not part of the suite (the name is not ``test_*.py``).

A follower restarted in a lock-stepped convoy that is moving (the test owns ``/clock``):
in about 3 of 8 runs the restarted node, though it reports "running" with every input of
the held instant, sends no command for it within 20 s, and the held clock waits for it
(``no command in the period up to ... from ['khepera2']``). When it does step, this checks
the restart itself: the fill-in from ``/formation/reference_history``, re-formed within
30 s, ‖x̃‖ after the restart under 1 m (measured 0.07-0.30 m; 4-7 s to re-form). Run:

    .venv/bin/python -m pytest test/repro_restart_lockstep.py -s -n 0
"""
from __future__ import annotations

import signal
import time

import pytest

from _nodes_support import NodeProcess, wait_for
from test_estop_dds import NS, PERIOD_NS, ROBOTS, convoy, robot_cmd  # noqa: F401 (the fixture)

pytestmark = [pytest.mark.dds, pytest.mark.slow]


def test_a_follower_restarted_mid_run_fills_in_the_past_and_re_forms(convoy):  # noqa: F811
    """Follower 2 stopped with SIGTERM, 1 s without it, started again: its new node knows
    ``x_d(t − τ)`` from before its start (the trajectory's latched reference history), so
    it never tracks the reference clamped to its first sample (the leader's point, ahead
    of follower 1: that drove a restarted follower 4-11 m away, 2 of ~17 full runs)."""
    b, r2 = convoy.bench, ROBOTS[2]
    errs, err = b.errs, b.errs[r2]

    def formed(robots=ROBOTS):
        return all(max((v for t, v in errs[r] if t > b.t_ns - NS), default=1.0) < 0.005
                   for r in robots)
    # formed first (the tests before leave the convoy where their e-stops left it)
    b.step_to(b.t_ns + 2 * NS)
    while not formed():
        assert b.t_ns < 60 * NS, {r: e[-1:] for r, e in errs.items()}
        b.step_to(b.t_ns + NS)
    p = convoy.procs[r2]
    t_sig = b.t_ns
    p.signal(signal.SIGTERM)
    assert p.wait(30) == 0, convoy.dump()
    # its last word is a zero command (time is held: nothing after it)
    assert wait_for(lambda: b.commands_after(r2, t_sig - PERIOD_NS)
                    and b.cmds[r2][-1][1:] == (0.0, 0.0), 5), b.cmds[r2][-3:]
    b.step_to(b.t_ns + NS, robots=ROBOTS[:2])
    q = convoy.procs[r2] = NodeProcess(robot_cmd(2), convoy.work, r2 + '_restarted')
    assert wait_for(lambda: 'filled in' in q.output(), 60), convoy.dump()
    # and running, with every input of the held instant (time does not move meanwhile)
    t_w = time.monotonic()
    assert wait_for(lambda: b.status[r2] is not None and b.status[r2].message.startswith(
        'running') and 'running' in q.output(), 90), convoy.dump()
    print(f'restarted follower running {time.monotonic() - t_w:.1f} s (wall) after its fill-in')
    t_back = b.t_ns
    # (it may have held at zero for want of the past, if the stream came first: at the
    # same simulated instant, since the clock waited for the fill-in)
    try:
        b.step_to(t_back + 4 * NS)
        while not formed((r2,)):
            # re-formed in 4-5 s of 6 runs; a follower driving away grew 0.4 -> 4.1 m
            assert b.t_ns < t_back + 30 * NS, err[-1:]
            b.step_to(b.t_ns + NS)
    except AssertionError as e:
        raise AssertionError(f'{e}\n{convoy.dump()}') from None
    after = [v for t, v in err if t > t_back]
    print(f'restarted follower: formed {(b.t_ns - t_back) / NS:.0f} s after its restart, '
          f'|x~| at most {max(after):.3f} m')
    # measured 0.07-0.43 m (its point moved on while it was away, and it learns θ̂ by
    # moving); 1.09 m once before θ̂ was taken from its first motion
    assert max(after) < 1.0, (max(after), q.output()[-2000:])
