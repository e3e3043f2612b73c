"""Per-tick cost of one robot: velocity observer, attitude observer, delay, reference lookup
at t − τ and controller — the work a follower node does per mocap-triggered command.

Baseline in the same run: the same call sequence with empty bodies (call overhead alone).
Variant: the same core on numpy (xp=numpy, the batch mode) fed single values, to compare
plain floats with numpy for 2-vectors.
"""
from __future__ import annotations

import math

import numpy as np

from common import per_call_ns, save, summary
from formation_ros.core.agent import RobotAgent
from formation_ros.core.delay import DelayInfo
from formation_ros.core.reference import Circle, ReferenceHistory

N = 20000
TARGET_US = 20.0


def _setup(xp):
    ref = Circle()
    hist = ReferenceHistory()
    for k in range(20000):
        hist.add(k * 0.02, *ref.sample(k * 0.02))
    ag = RobotAgent(1, xp=xp, safety_distance=0.16)
    up = DelayInfo(0.0, 0.0, 0.0, 0.0)
    pts = [ref.sample(50.0 + i * 0.02 - 3.0) for i in range(N + 5000)]
    pred = [ref.sample(50.0 + i * 0.02) for i in range(N + 5000)]
    return ag, hist, up, pts, pred


def full_tick(xp=math):
    ag, hist, up, pts, pred = _setup(xp)
    conv = (lambda v: np.float64(v)) if xp is np else float

    def tick(i):
        t = 50.0 + i * 0.02
        p = pts[i % len(pts)]
        q = pred[i % len(pred)]
        ag.on_position(t, conv(p[0]), conv(p[1]))
        ag.step(t, hist, (q[0], q[1]), up)
    return tick


class _Empty:
    def on_position(self, t, x, y):
        return True

    def step(self, t, reference, predecessor=None, upstream=None, others=()):
        return None


def empty_tick():
    ag = _Empty()
    _, hist, up, pts, pred = _setup(math)

    def tick(i):
        t = 50.0 + i * 0.02
        p = pts[i % len(pts)]
        q = pred[i % len(pred)]
        ag.on_position(t, float(p[0]), float(p[1]))
        ag.step(t, hist, (q[0], q[1]), up)
    return tick


def vec2_micro():
    """One β update (21) on 2-vectors: plain floats versus numpy arrays of shape (2,)."""
    bx, by, ex, ey = 0.1, 0.2, 0.01, -0.02
    b = np.array([0.1, 0.2])
    e = np.array([0.01, -0.02])
    g, d = 0.53, 0.87

    def floats(i):
        return -g * ex + (bx + g * ex) * d, -g * ey + (by + g * ey) * d

    def arrays(i):
        return -g * e + (b + g * e) * d
    return floats, arrays


def main() -> dict:
    res = {}
    for name, fn in (("empty", empty_tick()), ("float", full_tick(math)), ("numpy", full_tick(np))):
        res[name] = summary([ns / 1000.0 for ns in per_call_ns(fn, N if name != "numpy" else N // 4)])
    floats, arrays = vec2_micro()
    res["vec2_floats"] = summary([ns / 1000.0 for ns in per_call_ns(floats, 200000)])
    res["vec2_numpy"] = summary([ns / 1000.0 for ns in per_call_ns(arrays, 200000)])
    f, e, n = res["float"]["median"], res["empty"]["median"], res["numpy"]["median"]
    res["ratio_float_to_empty"] = f / e
    res["ratio_numpy_to_float"] = n / f
    res["target_us"] = TARGET_US
    res["meets_target"] = f <= TARGET_US
    res["command"] = "python bench/bench_tick.py"
    res["samples"] = f"7 repeats of {N} ticks (numpy variant {N // 4}), after 2000 warm-up ticks"
    print(f"per-tick cost (median of 7 x {N} ticks):")
    print(f"  empty bodies (call overhead): {e:7.2f} us")
    print(f"  full tick, plain floats:      {f:7.2f} us   ({f / e:.1f}x the empty tick; target <= {TARGET_US:g} us:"
          f" {'met' if f <= TARGET_US else 'MISSED'})")
    print(f"  full tick, numpy (xp=numpy):  {n:7.2f} us   ({n / f:.1f}x plain floats)")
    print(f"  beta update on 2-vectors: floats {res['vec2_floats']['median'] * 1000:.0f} ns, "
          f"numpy {res['vec2_numpy']['median'] * 1000:.0f} ns")
    save("tick", res)
    return res


if __name__ == "__main__":
    main()
