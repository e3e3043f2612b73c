"""The pace streams of ``sim_clock``: the topics it does not run ahead of (lock step).

Each ``pace_topics`` item names a stream whose messages start with a ``std_msgs/Header``;
only its newest stamp is read, from the serialized message (:mod:`.cdr`). :func:`behind`
says which streams hold the clock, :func:`let_go` which ones lock step has stopped
waiting for. A stream paced on the clock (``Type:/topic`` or ``Type:/topic:LAG``) may lag
the clock by ``max_lag`` (or LAG); one that *follows* another pace stream
(``Type:/topic:/other``) must only reach that stream's newest stamp: a simulator's
acknowledgement of the command of its robot's newest step, which a robot that does not
step does not owe.
"""
from __future__ import annotations

import math
import threading
import time

from formation_ros.nodes.cdr import header_stamp_ns


def pace_item(item: str) -> tuple[str, str, float | str | None]:
    """``'pkg/msg/Type:/topic'``, ``'pkg/msg/Type:/topic:LAG'`` or
    ``'pkg/msg/Type:/topic:/followed'`` -> (type, topic, lag in simulated seconds, or the
    followed topic, or None for ``max_lag``). ValueError if malformed."""
    typ, sep, rest = item.partition(':')
    topic, sep2, lag_s = rest.partition(':')
    if not sep or typ.count('/') != 2 or not topic.startswith('/'):
        raise ValueError(f"want 'pkg/msg/Type:/topic[:LAG|:/followed]' items, got {item!r}")
    if not sep2:
        return typ, topic, None
    if lag_s.startswith('/'):
        if lag_s == topic:
            raise ValueError(f'{item!r} follows itself')
        return typ, topic, lag_s
    try:
        lag = float(lag_s)
    except ValueError:
        lag = math.nan
    if not (math.isfinite(lag) and lag > 0):
        raise ValueError(f'the LAG of {item!r} must be a number of seconds > 0')
    return typ, topic, lag


def pace_list(v) -> list[str]:
    """``pace_topics``: ``pkg/msg/Type:/topic[:LAG|:/followed]`` items (an empty string
    means none); a followed topic must be one of them."""
    out, topics, followed = [], set(), []
    for item in v:
        if not item:
            continue
        _, topic, lag = pace_item(item)
        topics.add(topic)
        if isinstance(lag, str):
            followed.append((item, lag))
        out.append(item)
    for item, lag in followed:
        if lag not in topics:
            raise ValueError(f'{item!r} follows {lag}, which is not a pace topic')
    return out


def starts_with_header(typ: str, cls) -> bool:
    """A pace type: ``std_msgs/msg/Header`` itself (the convoy runner's progress) or a
    message whose first field is a ``std_msgs/Header``; either way its CDR begins with
    the stamp that :func:`.cdr.header_stamp_ns` reads."""
    if typ == 'std_msgs/msg/Header':
        return True
    fields = cls.get_fields_and_field_types()
    return next(iter(fields), None) == 'header' and fields['header'] == 'std_msgs/Header'


class PaceStream:
    """The newest stamp of one paced topic, and when (wall) it last published."""

    __slots__ = ('topic', 'stamp_ns', 'wall_ns', 'wake', 'sub', 'lag_ns', 'follows')

    def __init__(self, topic: str, wake: threading.Event | None = None,
                 lag_ns: int | None = None, follows: 'PaceStream | None' = None):
        self.topic = topic
        self.lag_ns = lag_ns        # its own max_lag, or None for the clock's
        self.follows = follows      # the stream whose newest stamp it must reach, if any
        self.sub = None
        self.stamp_ns: int | None = None
        self.wall_ns = 0
        self.wake = wake

    def on_raw(self, raw: bytes) -> None:
        """Only a newer stamp counts as the stream publishing: the nodes repeat their
        newest message while the clock is held (for a subscriber that matched late), and
        a stream that repeats without moving on must still go quiet after silent_after,
        or a robot that has stopped stepping would hold the clock for ever."""
        st = header_stamp_ns(raw)
        if st is None or (self.stamp_ns is not None and st <= self.stamp_ns):
            return
        self.stamp_ns = st
        self.wall_ns = time.monotonic_ns()
        if self.wake is not None:
            self.wake.set()


def _short(s: PaceStream, sim_ns: int, max_lag_ns: int) -> bool:
    """``s`` (which has published) is short of where it must be: more than its lag behind
    ``sim_ns``, or (a following stream) before its followed stream's newest stamp."""
    if s.follows is not None:
        return s.follows.stamp_ns is not None and s.stamp_ns < s.follows.stamp_ns
    return sim_ns - s.stamp_ns > (max_lag_ns if s.lag_ns is None else s.lag_ns)


def _owed(s: PaceStream) -> bool:
    """A stream that never published is owed: unless it follows one that has not either."""
    return s.follows is None or s.follows.stamp_ns is not None


def behind(streams, sim_ns: int, max_lag_ns: int, silent_ns: int, wall_ns: int,
           first_since_ns: int | None = None, first_wait_ns: int = 0):
    """The streams short of where they must be (:func:`_short`); a stream quiet for
    ``silent`` wall time is not waited for. A stream that never published is not waited
    for either, unless ``first_since_ns`` (the wall time the clock started running) is
    given: then it is, for ``first_wait_ns`` of wall time from there (``wait_for_first``)."""
    out = []
    for s in streams:
        if s.stamp_ns is None:
            if (first_since_ns is not None and wall_ns - first_since_ns < first_wait_ns
                    and _owed(s)):
                out.append(s)
        elif wall_ns - s.wall_ns < silent_ns and _short(s, sim_ns, max_lag_ns):
            out.append(s)
    return out


def let_go(streams, sim_ns: int, max_lag_ns: int, silent_ns: int, wall_ns: int,
           first_since_ns: int | None = None, first_wait_ns: int = 0):
    """The streams that lock step has let go of: more than their lag behind ``sim_ns``
    but quiet for ``silent`` wall time, or (``first_since_ns`` given) never heard once
    ``first_wait_ns`` has passed. :func:`behind` no longer waits for them, so simulated
    time runs on without them and the run is no longer the offline one."""
    out = []
    for s in streams:
        if s.stamp_ns is None:
            if (first_since_ns is not None and wall_ns - first_since_ns >= first_wait_ns
                    and _owed(s)):
                out.append(s)
        elif wall_ns - s.wall_ns >= silent_ns and _short(s, sim_ns, max_lag_ns):
            out.append(s)
    return out
