"""Putting a topic's header stamps on the receiver's clock (docs/heading.md, "Two clocks").

A robot's odometry or IMU is stamped by the robot's clock; the recorder (or a node) stamps
receive times with its own. The difference is a constant (10^5-10^6 s on real robots) plus delivery
delay and jitter, so it is measured as the median of ``receive − stamp``, never assumed.
A topic whose difference is not constant (a clock that drifts, jumps or restarts) cannot be
aligned, and that is an error to report, not a value to use.

This is the whole-topic fit with its check, for ``report``; nodes measure the same median
message by message with ``core.streams.ClockAligner``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import FormationError

NS = 1_000_000_000

DEFAULT_TOLERANCE = 0.5
"""Largest change of ``receive − stamp`` [s] over a topic that still counts as constant:
mocap bursts delay samples by up to about 0.1 s, gaps of 1-5 s lose samples, not delay them."""


class ClockError(FormationError):
    """A topic's header stamps cannot be put on the receive clock by one constant offset."""


@dataclass(frozen=True)
class ClockFit:
    offset_ns: int     # median of receive − stamp
    jitter: float      # half the 5-95 % width of (receive − stamp − offset) [s]
    drift: float       # median of the last tenth minus median of the first tenth [s]
    samples: int

    @property
    def offset(self) -> float:
        return self.offset_ns / NS

    def describe(self) -> str:
        return f'header stamp {self.offset:+.4f} s (jitter ±{1e3 * self.jitter:.1f} ms)'


def fit_offset(topic: str, recv_ns, stamp_ns, tolerance: float = DEFAULT_TOLERANCE) -> ClockFit:
    """The constant offset ``receive − stamp`` of one topic, in integer nanoseconds (epoch
    stamps as floats keep only ~0.2 µs). Raises :class:`ClockError` naming the topic and the
    offsets found when the difference is not constant to ``tolerance`` seconds."""
    d = np.asarray(recv_ns, dtype=np.int64) - np.asarray(stamp_ns, dtype=np.int64)
    if d.size == 0:
        raise ClockError(f'{topic}: no message to measure its clock offset from')
    med = int(np.median(d))
    r = (d - med) / NS
    k = max(1, d.size // 10)
    first, last = float(np.median(r[:k])), float(np.median(r[-k:]))
    lo, hi = np.percentile(r, [5.0, 95.0])
    fit = ClockFit(med, 0.5 * float(hi - lo), last - first, int(d.size))
    if abs(fit.drift) > tolerance or hi - lo > 2.0 * tolerance:
        raise ClockError(
            f'{topic}: header stamps cannot be aligned to the receive clock by one offset: receive − stamp '
            f'is {med / NS + first:.3f} s over the first tenth, {med / NS + last:.3f} s over the last, '
            f'5-95 % spread {hi - lo:.3f} s (tolerance {tolerance:g} s)')
    return fit
