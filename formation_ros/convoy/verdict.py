"""Whether a lock-step convoy run is the offline one: every robot stepped at every
control instant, and the clock never ran on without one.

The ``sim_clock`` lets go of a pace stream quiet for ``silent_after`` wall seconds (a robot
node that stalled or hung), so that a run cannot hang; simulated time then runs on without
that robot and the figures leave the offline ones. The ``convoy`` runner fails such a run
with what these functions say: which robot stalled, and when.
"""
from __future__ import annotations

import re
from typing import Sequence

import numpy as np

_LET_GO = re.compile(r'^(\S+) at ([0-9.]+) s simulated: (.*)$')


def _owner(topic: str, robots: Sequence[str]) -> str:
    """The robot a pace topic belongs to (``/<robot>/...``), else the topic itself."""
    head = topic.strip('/').split('/', 1)[0]
    return head if head in robots else topic


def stalls(let_go: Sequence[str], robots: Sequence[str], t0: float) -> list[str]:
    """One line per let-go of the clock (:func:`formation_ros.convoy.verdict.let_go` lines, simulated
    time absolute), naming the robot (or stream) and the instant into the run."""
    out = []
    for line in let_go:
        m = _LET_GO.match(line)
        if not m:
            out.append(line)
            continue
        topic, t, why = m.group(1), float(m.group(2)), m.group(3)
        out.append(f'{_owner(topic, robots)} stalled at t={t - t0:.3f} s: the clock ran on '
                   f'without {topic} ({why})')
    return out


def missing_steps(robots: Sequence[str], times: Sequence[np.ndarray], duration: float,
                  period: float) -> list[str]:
    """For each robot with control instants ``k * period`` (0 <= k <= duration / period)
    but no step there in ``times`` (its steps, seconds into the run): the first such
    instant and how many there are."""
    want = np.arange(int(round(duration / period)) + 1)
    out = []
    for name, t in zip(robots, times):
        have = np.round(np.asarray(t, dtype=float) / period).astype(np.int64)
        lack = np.setdiff1d(want, have)
        if lack.size:
            more = f' and at {lack.size - 1} later instant(s)' if lack.size > 1 else ''
            out.append(f'{name} has no step at t={lack[0] * period:.3f} s{more}')
    return out
