"""Whether a lock-step convoy run is the offline one: every robot stepped at every
control instant, and the clock never ran on without one.

The ``sim_clock`` lets go of a pace stream quiet for ``silent_after`` wall seconds (a robot
node that stalled or hung), so that a run cannot hang; simulated time then runs on without
that robot and the figures leave the offline ones. The ``convoy`` runner fails such a run
with what these functions say: which robot stalled, and when.
"""
from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Sequence

import numpy as np

_LET_GO = re.compile(r'^(\S+) at ([0-9.]+) s simulated: (.*)$')
#: the sim_clock's log line when it lets go of a pace stream
_CLOCK_LET_GO = re.compile(r'lock step let go of (\S+) at ([0-9.]+) s simulated: (.*)$')


def let_go(clock_log: Path | None, t_end: float) -> list[str]:
    """The sim_clock's 'lock step let go of <topic> at <t> s simulated' warnings up to
    ``t_end`` (simulated time ran on without a pace stream: a robot, the reference or the
    monitor), from its log ``clock_log``; later ones are the robots being stopped."""
    try:
        text = clock_log.read_text(errors='replace') if clock_log is not None else ''
    except OSError:
        return []
    out = []
    for ln in text.splitlines():
        m = _CLOCK_LET_GO.search(ln)
        if m and float(m.group(2)) <= t_end + 1e-6:
            out.append(f'{m.group(1)} at {m.group(2)} s simulated: {m.group(3).strip()}')
    return out


def _owner(topic: str, robots: Sequence[str]) -> str:
    """The robot a pace topic belongs to (``/<robot>/...``), else the topic itself."""
    head = topic.strip('/').split('/', 1)[0]
    return head if head in robots else topic


def stalls(let_go: Sequence[str], robots: Sequence[str], t0: float) -> list[str]:
    """One line per let-go of the clock (:func:`let_go` lines, simulated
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


def unfinished(clock_log: Path | None, robots: Sequence[str], t0: float | None, now: float,
               duration: float) -> tuple[str, list[str]]:
    """For a run that never reached its end: where it got to, and (:func:`stalls`) whom
    the clock let go of on the way (a robot that stalled and never recovered), as the
    text to add to 'the run stalled' and the stall lines."""
    if t0 is None:
        return '', []
    stalled = stalls(let_go(clock_log, math.inf), robots, t0)
    return (f' (t={now - t0:.3f} s of {duration:g})'
            + ('; lock step broke: ' + '; '.join(stalled) if stalled else ''), stalled)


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


#: what a step computes (desired point, heading estimate, delay), beside the measured
#: position; the monitor's ν, ω come from unstamped Twists and are not compared
STEP_COLUMNS = ('ref_x', 'ref_y', 'theta_hat', 'tau')


def departures(dds, offline, period: float, tol: float = 1e-9) -> list[str]:
    """For each robot whose steps leave the offline run's: the first control instant where
    its measured position or what its step computed (:data:`STEP_COLUMNS`) differs by
    more than ``tol``, and by how much. ``dds``, ``offline``: RobotSeries lists, times in
    seconds into the run. In lock step there is none (every input of every step is the
    offline one). Which differs first tells the cause: the position (the simulated robot
    moved otherwise: a command that took effect at another instant) or the step alone
    (the node stepped on other inputs)."""
    out = []
    for d, o in zip(dds, offline):
        kd = np.round(np.asarray(d.t, dtype=float) / period).astype(np.int64)
        ko = np.round(np.asarray(o.t, dtype=float) / period).astype(np.int64)
        common, id_, io = np.intersect1d(kd, ko, return_indices=True)
        if not common.size:
            continue
        dpos = np.hypot(d.x[id_] - o.x[io], d.y[id_] - o.y[io])
        diffs = np.nan_to_num(np.abs(np.stack(
            [getattr(d, c)[id_] - getattr(o, c)[io] for c in STEP_COLUMNS])), nan=0.0)
        dstep = diffs.max(axis=0)
        bad = np.flatnonzero((dpos > tol) | (dstep > tol))
        if bad.size:
            i = bad[0]
            worst = STEP_COLUMNS[int(np.argmax(diffs[:, i]))]
            what = ('its position' if dpos[i] > tol else f'its step alone ({worst} '
                    f'{dstep[i]:.3g} apart)')
            out.append(f'{d.name} left the offline run at t={common[i] * period:.3f} s '
                       f'({what} first: position {dpos[i]:.3g} m apart; {bad.size} of '
                       f'{common.size} steps differ)')
    return out
