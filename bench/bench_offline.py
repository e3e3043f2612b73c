"""Offline simulation speed: the paper's 3-robot 60 s run, a 50-robot convoy, and a seeded
batch of 1000 three-robot runs vectorised across runs with numpy."""
from __future__ import annotations

import time

from common import save, summary
from formation_ros.core.batch import simulate_batch
from formation_ros.core.sim import SimConfig, simulate


def timed(fn, repeats):
    fn()                       # warm-up
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        fn()
        out.append((time.perf_counter_ns() - t0) / 1e9)
    return out


def main() -> dict:
    res = {}
    three = summary(timed(lambda: simulate(SimConfig(followers=2, duration=60.0)), 7))
    res["three_robots_60s"] = {**three, "target_s": 0.12, "realtime_factor": 60.0 / three["median"]}
    fifty = summary(timed(lambda: simulate(SimConfig(followers=49, duration=60.0)), 3))
    res["fifty_robots_60s"] = {**fifty, "target_factor": 20.0, "realtime_factor": 60.0 / fifty["median"]}
    b = summary(timed(lambda: simulate_batch(SimConfig(followers=2, duration=60.0), 1000, seed=0), 3))
    one_run = three["median"]
    res["batch_1000_runs"] = {**b, "target_s": 30.0, "speedup_vs_sequential": 1000 * one_run / b["median"]}
    res["command"] = "python bench/bench_offline.py"
    print("offline simulation (20 ms control, mocap 50 Hz, no noise):")
    r = res["three_robots_60s"]
    print(f"  3 robots, 60 s:  {r['median'] * 1000:7.1f} ms median of 7  ({r['realtime_factor']:.0f}x real time;"
          f" target <= 120 ms: {'met' if r['median'] <= 0.12 else 'MISSED'})")
    r = res["fifty_robots_60s"]
    print(f"  50 robots, 60 s: {r['median']:7.2f} s median of 3   ({r['realtime_factor']:.0f}x real time;"
          f" target >= 20x: {'met' if r['realtime_factor'] >= 20 else 'MISSED'})")
    r = res["batch_1000_runs"]
    print(f"  1000 x 3 robots, 60 s, numpy batch: {r['median']:6.2f} s median of 3"
          f"  ({r['speedup_vs_sequential']:.0f}x faster than 1000 single runs; target <= 30 s:"
          f" {'met' if r['median'] <= 30 else 'MISSED'})")
    save("offline", res)
    return res


if __name__ == "__main__":
    main()
