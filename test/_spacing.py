"""The closest two robots came, from their true (simulated mocap) positions, by stamp.

Each sample of one robot is set against where each other robot was at that sample's
stamp: interpolated between the other's two samples around it. Against the other's newest
sample instead, a starved simulator's gap makes a false approach: a loaded run paired
khepera2 with khepera1 as it was 0.47 s earlier, 0.149 m, while the two kept their
spacing. A stamp outside the other's samples is not compared.
"""
from __future__ import annotations

import bisect
import math

#: (distance [m], stamp [s], robot, other robot, the other's sample gap there [s])
Closest = tuple[float, float | None, str | None, str | None, float | None]


def closest(tracks: dict[str, list[tuple[float, float, float]]],
            t0: float = -math.inf, t1: float = math.inf) -> Closest:
    """``tracks``: robot -> [(stamp, x, y)]; the smallest distance at stamps in [t0, t1]."""
    tr = {r: sorted(v) for r, v in tracks.items()}
    stamps = {r: [s for s, _, _ in v] for r, v in tr.items()}
    best: Closest = (math.inf, None, None, None, None)
    for r, samples in tr.items():
        for st, x, y in samples:
            if not t0 <= st <= t1:
                continue
            for q, qs in tr.items():
                if q == r or not qs:
                    continue
                k = bisect.bisect_left(stamps[q], st)
                if k == len(qs):
                    continue
                s1, x1, y1 = qs[k]
                if s1 == st:
                    qx, qy, gap = x1, y1, 0.0
                elif k == 0:
                    continue
                else:
                    s0, x0, y0 = qs[k - 1]
                    w = (st - s0) / (s1 - s0)
                    qx, qy, gap = x0 + w * (x1 - x0), y0 + w * (y1 - y0), s1 - s0
                d = math.hypot(x - qx, y - qy)
                if d < best[0]:
                    best = (d, st, r, q, gap)
    return best
