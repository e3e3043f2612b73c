"""A convoy bag's own counts: messages per topic, control steps per robot, receive − stamp.

    python -m formation_ros.bag.counts BAG [--duration 60]

prints the Markdown table the sample bags' READMEs carry (``test_sample_bags`` checks them
against the bags). Control steps: the distinct ``/N/desired_pose`` header stamps (one per
step) from the run's t = 0 (the reference start, as ``report``) to ``duration``, and the
largest gap between consecutive ones. Receive − stamp: the bag's receive time minus the
header stamp, over every message that has a header.
"""
from __future__ import annotations

import argparse
import sys
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from typing import Sequence

from formation_ros import contract
from formation_ros.convert import stamp_ns

from .open import Bag, open_bag
from .report.convoy import find_robots, run_origin_ns


@dataclass
class BagCounts:
    messages: dict[str, int] = field(default_factory=dict)      # per topic
    steps: dict[str, int] = field(default_factory=dict)         # per robot, in [0, duration]
    max_step_gap: dict[str, float] = field(default_factory=dict)  # per robot [s]
    lag: dict[str, tuple[float, float]] = field(default_factory=dict)  # topic: (min, max) [s]

    @property
    def worst_lag(self) -> float:
        return max((max(abs(a), abs(b)) for a, b in self.lag.values()), default=0.0)


def bag_counts(bag: Bag, duration: float | None = None) -> BagCounts:
    robots = find_robots(bag)
    origin = run_origin_ns(bag, robots)
    n: Counter[str] = Counter()
    lag: dict[str, list[int]] = {}
    stamps: dict[str, set[int]] = defaultdict(set)
    wanted = {contract.robot_topic(contract.DESIRED_POSE_TOPIC, r): r for r in robots}
    for m in bag.messages():
        n[m.topic] += 1
        header = getattr(m.msg, 'header', None)
        if header is None:
            continue
        st = stamp_ns(header.stamp)
        d = m.t_ns - st
        lo_hi = lag.setdefault(m.topic, [d, d])
        lo_hi[0], lo_hi[1] = min(lo_hi[0], d), max(lo_hi[1], d)
        if m.topic in wanted:
            stamps[wanted[m.topic]].add(st)
    out = BagCounts(messages=dict(sorted(n.items())),
                    lag={t: (a * 1e-9, b * 1e-9) for t, (a, b) in sorted(lag.items())})
    end = None if duration is None else origin + round(duration * 1e9)
    for r in robots:
        ts = sorted(t for t in stamps[r] if t >= origin and (end is None or t <= end))
        out.steps[r] = len(ts)
        out.max_step_gap[r] = max((b - a for a, b in zip(ts, ts[1:])), default=0) * 1e-9
    return out


def format_counts(c: BagCounts) -> str:
    lines = ['| topic | messages | receive − stamp [s] |', '|---|---:|---|']
    for t, k in c.messages.items():
        lo_hi = c.lag.get(t)
        span = f'{lo_hi[0]:+.3f} … {lo_hi[1]:+.3f}' if lo_hi else '(no header)'
        lines.append(f'| `{t}` | {k} | {span} |')
    lines.append('')
    lines.append('control steps (distinct `desired_pose` stamps in the scored window), largest gap: '
                 + ', '.join(f'{r} {k} ({c.max_step_gap[r]:.3f} s)' for r, k in c.steps.items()))
    lines.append(f'largest |receive − stamp| over every message with a header: {c.worst_lag:.3f} s')
    return '\n'.join(lines)


def main(args: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog='python -m formation_ros.bag.counts', description=__doc__.splitlines()[0])
    p.add_argument('bag')
    p.add_argument('--duration', type=float, default=None, help='score window [s] from t = 0 (default: to the end)')
    opts = p.parse_args(list(sys.argv[1:] if args is None else args))
    with open_bag(opts.bag) as bag:
        print(format_counts(bag_counts(bag, opts.duration)))
    return 0


if __name__ == '__main__':
    sys.exit(main())
