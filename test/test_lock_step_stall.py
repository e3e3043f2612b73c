"""A robot node that stalls in lock step fails the run, naming the robot and the instant.

Wall clock (one small test): the robot is stopped with SIGSTOP, and the sim_clock lets go
of a pace stream quiet for ``silent_after`` (10 s wall) so that the run cannot hang; the
runner must then not report a run that is no longer the offline one as a success.
"""
from __future__ import annotations

import json
import os
import re
import signal

import pytest

from _nodes_support import wait_for
from test_convoy_runner import Run

pytestmark = [pytest.mark.dds, pytest.mark.slow]


def wait_for_log(log, text: str, timeout: float = 60.0) -> None:
    """Until ``text`` is in ``log`` (the deadline allows a loaded machine)."""
    assert wait_for(lambda: text in log.read_text(errors='replace'), timeout, 0.05), (
        text, log.read_text(errors='replace'))


def test_a_robot_that_stalls_fails_the_run_naming_it_and_the_instant(tmp_path):
    # two robots (6 processes, not 8): the stalled follower and the leader ahead of it
    run = Run(tmp_path, '--robots', '2', '--duration', '10', '--speed', '4', '--quiet')
    victim = None
    try:
        run.wait_running()
        victim = next(pid for pid, name in run.children().items() if name == 'follower_1')
        log = tmp_path / 'logs' / 'sim_clock.log'
        # once the clock runs (before, it waits for every pace stream to match it)
        wait_for_log(log, 'running at')
        os.kill(victim, signal.SIGSTOP)
        wait_for_log(log, 'let go of /khepera1/desired_pose')    # silent_after, 10 s on
        os.kill(victim, signal.SIGCONT)
        rc = run.finish(timeout=180)
    finally:
        if victim is not None:
            try:
                os.kill(victim, signal.SIGCONT)
            except ProcessLookupError:
                pass
        if run.p.poll() is None:
            os.killpg(run.p.pid, signal.SIGKILL)
    text = run.text()
    assert rc == 1, text
    # the convoy recovers after SIGCONT and runs to its end (every run but one seen), or it
    # does not and the runner's deadline ends it (once in a loaded full suite: 0.74 s of 10
    # in 128 s, the clock letting go of the leader and the reference too; cause unknown):
    # either way the verdict says lock step broke, and whom it let go of first
    assert ('convoy: FAILED: lock step broke' in text
            or re.search(r'convoy: the run stalled: .*; lock step broke: khepera1 stalled', text)), text
    broken = json.loads(run.json.read_text())['lock_step_broken']
    # the first robot named is the one stopped (the monitor's progress stops with it, and
    # the robot behind it may stall next: its lock step waits on the stopped one)
    first = [m for m in map(re.compile(r'khepera1 stalled at t=([0-9.]+) s: the clock ran on '
                                       r'without /khepera1/desired_pose').match, broken) if m]
    assert first and 0.0 <= float(first[0].group(1)) < 10.0, broken
    named = [b for b in broken if not b.startswith('/convoy_monitor/progress')]
    assert named[0].startswith('khepera1 stalled'), broken
    print("the runner's verdict:", '; '.join(broken))
