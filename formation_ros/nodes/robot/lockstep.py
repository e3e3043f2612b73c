"""Lock step on simulated time: a robot steps at ``t`` only once it has the inputs of ``t``.

The offline simulation steps robot j at ``t`` with the reference of ``t`` and, for a
follower, the positions of ``t`` of its predecessor (and of the robots ahead its proximity
guard watches) and its predecessor's delay of ``t``. Over DDS these arrive in any order, so
a step that falls due before them is held here and run when the last one comes (or, if the
own next sample comes first, with what there is: counted as ``forced``, as the run is then
not the offline one). The positions come from the simulators, whatever the robot nodes
do, so they are waited for even when the predecessor's node does not run (at the start,
its "waiting" status can reach us after its first delay). On wall time no step waits:
waiting would add the sources' latency to the robot's own.
"""
from __future__ import annotations

import math
from typing import Any, Callable

#: seconds by which an input's stamp may fall short of the step time and still be "of it"
EPS = 1e-4


class LockStep:
    """Holds at most one due step. ``step(t, stamp, clock_t)`` runs a step at step time
    ``t`` (``stamp`` its message form or None), judged on the node clock ``clock_t``;
    ``clock()`` reads that clock for a held step run later."""

    def __init__(self, sim_time: bool, history, pred, step: Callable[[float, Any, float], None],
                 clock: Callable[[], float], others=()):
        self.sim_time = sim_time
        self.history = history        # the reference received (core ReferenceHistory)
        self.pred = pred              # the predecessor's PoseInput, None for the leader
        self.others = list(others)    # PoseInputs of the robots ahead the guard watches
        self.forced = 0               # held steps run without every input of their instant
        self.first_forced: float | None = None    # the instant of the first of them
        self._step = step
        self._clock = clock
        self.pending: tuple | None = None     # (t, stamp) of the held step
        self.upstream_t = -math.inf   # stamp of the newest delay-chain message
        self.pred_running = False     # the predecessor's last status said running
        self.pred_heard = False       # ... and it has said anything yet

    def waits(self, t: float) -> bool:
        """A step at ``t`` must wait: the reference of ``t`` is missing, a position of ``t``
        it reads (the predecessor's, the guarded robots'), or (a follower whose predecessor
        runs) its predecessor's delay of ``t``."""
        if not self.sim_time:
            return False
        span = self.history.span
        if span is None or span[1] < t - EPS:
            return True
        if self.pred is None:
            return False
        lo = t - EPS
        # (not >=: the predecessor's position never received is NaN; a guarded robot's
        # never received is not waited for, as a robot ahead may not be on the floor)
        if not self.pred.t >= lo or any(o.t < lo for o in self.others):
            return True
        if self.pred_heard and not self.pred_running:
            return False      # (a status not heard yet, across hosts, is no reason not to)
        return not self.upstream_t >= lo

    def offer(self, t: float, stamp, clock_t: float) -> None:
        """A step due at ``t``: run now, or held until its inputs are there."""
        if self.waits(t):
            self.pending = (t, stamp)
        else:
            self._step(t, stamp, clock_t)

    def retry(self) -> None:
        """An input came: run the held step if it no longer waits."""
        if self.pending is not None and not self.waits(self.pending[0]):
            self.flush()

    def flush(self) -> None:
        """Run the held step now, with the inputs there are."""
        if self.pending is not None:
            t, stamp = self.pending
            self.pending = None
            if self.waits(t):
                self.forced += 1
                if self.first_forced is None:
                    self.first_forced = t
            self._step(t, stamp, self._clock())

    def on_delay(self, stamp_t: float) -> None:
        self.upstream_t = stamp_t

    def on_pred_status(self, running: bool) -> None:
        """The predecessor's status: the delay of one that does not run is not waited for
        (its position still is)."""
        self.pred_heard = True
        self.pred_running = running
        if not running:
            self.retry()
