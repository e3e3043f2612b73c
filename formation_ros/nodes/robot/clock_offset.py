"""Test-only: a robot node's clock set off from the machine's (multi-host tests).

Simulated hosts (network namespaces) share one kernel clock, so a clock offset between
"computers" must be injected: with ``FORMATION_TEST_CLOCK_OFFSET=<seconds>`` in its
environment a robot node reads its time (watchdogs, control steps, reference lookup, the
stamps it publishes) ``seconds`` ahead of the machine's clock, as a computer whose clock is
off by that much would. Unset (always, outside tests) the node's own clock is used as is.
"""
from __future__ import annotations

import os

from rclpy.time import Time

ENV = 'FORMATION_TEST_CLOCK_OFFSET'


class OffsetClock:
    """``clock`` read ``offset_ns`` nanoseconds ahead; everything else is ``clock``'s."""

    def __init__(self, clock, offset_ns: int):
        self._clock = clock
        self.offset_ns = offset_ns

    def now(self) -> Time:
        t = self._clock.now()
        return Time(nanoseconds=t.nanoseconds + self.offset_ns, clock_type=t.clock_type)

    def __getattr__(self, name):
        return getattr(self._clock, name)


def now_ns_reader(clock):
    """``clock.now().nanoseconds`` as a function, without a ``Time`` object per read: the
    clock's handle read under its lock, as ``rclpy.clock.Clock.now`` reads it (an
    :class:`OffsetClock` through its own ``now``)."""
    handle = None if isinstance(clock, OffsetClock) else getattr(clock, 'handle', None)
    if handle is None:
        return lambda: clock.now().nanoseconds

    def now_ns() -> int:
        with handle:
            return handle.get_now().nanoseconds
    return now_ns


def node_clock(node):
    """The clock a robot node reads its time from: its own, offset if :data:`ENV` says so."""
    value = os.environ.get(ENV, '').strip()
    clock = node.get_clock()
    if not value:
        return clock
    return OffsetClock(clock, round(float(value) * 1e9))
