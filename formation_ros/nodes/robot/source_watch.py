"""Whether the reference has a source: a robot node notices the trajectory node gone.

The reference watchdog judges samples on the node clock; on simulated time in lock step
that clock holds when the reference stops (the clock waits for it), and before the first
sample a robot only waits. So :func:`watch_source` looks at DDS instead, on a wall-clock
timer: the number of publishers matched with the robot's reference subscription, and
whether any reference has arrived at all.

- it had a publisher and has none now: the trajectory node exited (or crashed);
- it never had one after :data:`SOURCE_GRACE` wall seconds: no trajectory node is running
  (a refused one, say ``trajectory:=waypoints`` without a ``waypoints_file``).

:class:`SourcePresence` is the decision, free of ROS; the node reports each change once.
"""
from __future__ import annotations

import time
from typing import Callable

#: wall seconds a robot waits for a reference publisher before it says there is none
#: (DDS discovery between processes on a loaded machine takes a few seconds)
SOURCE_GRACE = 5.0
#: wall seconds between two looks at the graph
SOURCE_PERIOD = 0.5

GONE, ABSENT = 'gone', 'absent'


class SourcePresence:
    """``update(publishers, wall, heard)`` -> None (a source is there, or it is early),
    ``GONE`` (there was one, or its data was ``heard``, and there is none now) or ``ABSENT``
    (none for ``grace`` s since ``t0``)."""

    def __init__(self, t0: float, grace: float = SOURCE_GRACE) -> None:
        self.t0, self.grace = t0, grace
        self.seen = False

    def update(self, publishers: int, wall: float, heard: bool = False) -> str | None:
        if publishers > 0 or heard:
            self.seen = True
        if publishers > 0:
            return None
        if self.seen:
            return GONE
        return ABSENT if wall - self.t0 >= self.grace else None


def describe(kind: str | None, topic: str, grace: float = SOURCE_GRACE) -> str | None:
    if kind == GONE:
        return f'trajectory gone: nothing publishes {topic} any more (the trajectory node exited)'
    if kind == ABSENT:
        return (f'no trajectory: nothing publishes {topic} after {grace:g} s (is the trajectory '
                'node running? it exits at once on a bad parameter, e.g. trajectory:=waypoints '
                'without a valid waypoints_file)')
    return None


def watch_source(node, subscription, report: Callable[[str | None, str | None], None],
                 heard: Callable[[], bool] = lambda: False, grace: float = SOURCE_GRACE,
                 period: float = SOURCE_PERIOD) -> SourcePresence:
    """Every ``period`` wall seconds, count the publishers matched with ``subscription``;
    call ``report(kind, text)`` when the verdict changes (kind None: a source is back).
    ``heard()``: data has arrived (a source that left before a look still counts)."""
    from rclpy.clock import Clock, ClockType

    presence = SourcePresence(time.monotonic(), grace)
    last = [None]

    def check() -> None:
        kind = presence.update(subscription.get_publisher_count(), time.monotonic(), heard())
        if kind != last[0]:
            last[0] = kind
            report(kind, describe(kind, subscription.topic_name, grace))

    node.create_timer(period, check, clock=Clock(clock_type=ClockType.STEADY_TIME))
    return presence
