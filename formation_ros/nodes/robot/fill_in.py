"""A follower that comes up with the reference in motion (a restart): the trajectory's
latched recent past (``/formation/reference_history``, serialized) filled in before the
first reference sample it holds, so that it knows ``x_d(t − τ)`` at once."""
from __future__ import annotations

import math

from ...core.errors import NonFiniteError
from .. import cdr


def fill_in(node, raw: bytes) -> None:
    """One reference history for ``node`` (a RobotNode); read only while it is needed, and
    kept until the stream's first sample says whether it is (put in before that, its
    newest sample took the stream's first, of the same stamp, for a repeat)."""
    hist = node.history
    if hist.stream_first == math.inf:
        node._history_raw = raw
        return
    node._history_raw = None
    if node._history_done or not hist.joined_in_motion:
        return
    try:
        sec, nanosec, pts = cdr.history_points(raw)
        t0 = sec + nanosec * 1e-9
        samples = [(t0 + p[0],) + p[1:] for p in pts]
        n = hist.prepend(samples, rest_before=bool(pts) and pts[0][0] == 0.0)
    except (ValueError, NonFiniteError):
        node.counts['reference_rejected'] += 1
        return
    if n:
        node.get_logger().info(f'reference history: {n} samples of t={samples[0][0]:.3f}'
                               f'-{samples[-1][0]:.3f} s filled in')
        # done once it reaches the stream (one comes every second of motion)
        node._history_done = samples[-1][0] >= hist.stream_first - 1.0
        node._after_pred_input(node._now())
