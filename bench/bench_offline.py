"""Offline simulation speed: the paper's 3-robot 60 s run, a 50-robot convoy, and a seeded
batch of 1000 three-robot runs vectorised across runs with numpy.

Baselines in the same run, since the targets are absolute and these machines are not:

- a machine probe: a fixed pure-Python loop (float arithmetic and ``math`` calls, the kind
  of work a simulation step does) that no code of this package changes, timed before each
  3-robot repeat. The 3-robot run as a multiple of the probe tracks the code, not the
  machine.
- ``--against REV``: the 3-robot run of another git revision (checked out into a temporary
  worktree), interleaved with this one's repeats: a regression check in the same run.

    .venv/bin/python bench/bench_offline.py                  # as run_all runs it
    .venv/bin/python bench/bench_offline.py --against 9e67f6c
"""
from __future__ import annotations

import argparse
import importlib
import math
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from common import save, summary
from formation_ros.sim.batch import simulate_batch
from formation_ros.sim.single import SimConfig, simulate

ROOT = Path(__file__).resolve().parent.parent
REPEATS = 7


def probe() -> float:
    """The machine probe: a fixed workload, about 20 ms here (see the module docstring)."""
    x, s = 0.1, 0.0
    for i in range(100_000):
        x += 0.02 * math.cos(x)
        s += math.atan2(x, 1.0 + i * 1e-6) * 0.5
    return s


def _ns(fn) -> float:
    t0 = time.perf_counter_ns()
    fn()
    return (time.perf_counter_ns() - t0) / 1e9


def timed(fn, repeats):
    fn()                       # warm-up
    return [_ns(fn) for _ in range(repeats)]


def _three(sim_module):
    return lambda: sim_module.simulate(sim_module.SimConfig(followers=2, duration=60.0))


def _other_revision(rev: str, work: Path):
    """``formation_ros.sim.single`` of ``rev``, imported from a worktree under ``work``."""
    tree = work / "tree"
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(tree), rev],
                   check=True)
    saved = {k: v for k, v in sys.modules.items() if k.startswith("formation_ros")}
    for k in saved:
        del sys.modules[k]
    sys.path.insert(0, str(tree))
    try:
        mod = importlib.import_module("formation_ros.sim.single")
    finally:
        sys.path.pop(0)
        for k in [k for k in sys.modules if k.startswith("formation_ros")]:
            del sys.modules[k]
        sys.modules.update(saved)
    return mod, tree


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--against", metavar="REV", help="also time the 3-robot run of REV, interleaved")
    a = ap.parse_args(argv)
    res = {}
    run3 = _three(sys.modules[simulate.__module__])
    other, tree = None, None
    tmp = tempfile.TemporaryDirectory(prefix="bench-offline-")
    try:
        if a.against:
            other, tree = _other_revision(a.against, Path(tmp.name))
            other_run = _three(other)
            other_run()
        probe()
        run3()
        p, t3, t_other = [], [], []
        for _ in range(REPEATS):
            p.append(_ns(probe))
            t3.append(_ns(run3))
            if other is not None:
                t_other.append(_ns(other_run))
    finally:
        if tree is not None:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)],
                           check=False)
        tmp.cleanup()
    three = summary(t3)
    res["three_robots_60s"] = {**three, "target_s": 0.12, "realtime_factor": 60.0 / three["median"]}
    res["probe"] = {**summary(p), "three_robots_vs_probe": three["median"] / statistics.median(p)}
    if other is not None:
        o = summary(t_other)
        res["against"] = {"rev": a.against, **o, "ratio": three["median"] / o["median"]}
    fifty = summary(timed(lambda: simulate(SimConfig(followers=49, duration=60.0)), 3))
    res["fifty_robots_60s"] = {**fifty, "target_factor": 20.0, "realtime_factor": 60.0 / fifty["median"]}
    b = summary(timed(lambda: simulate_batch(SimConfig(followers=2, duration=60.0), 1000, seed=0), 3))
    one_run = three["median"]
    res["batch_1000_runs"] = {**b, "target_s": 30.0, "speedup_vs_sequential": 1000 * one_run / b["median"]}
    res["command"] = "python bench/bench_offline.py" + (f" --against {a.against}" if a.against else "")
    print("offline simulation (20 ms control, mocap 50 Hz, no noise):")
    r = res["three_robots_60s"]
    print(f"  3 robots, 60 s:  {r['median'] * 1000:7.1f} ms median of {REPEATS}  ({r['realtime_factor']:.0f}x real time;"
          f" target <= 120 ms: {'met' if r['median'] <= 0.12 else 'MISSED'})")
    q = res["probe"]
    print(f"  machine probe:   {q['median'] * 1000:7.1f} ms median of {REPEATS}  (the 3-robot run is "
          f"{q['three_robots_vs_probe']:.2f}x the probe)")
    if "against" in res:
        x = res["against"]
        print(f"  3 robots at {x['rev']}: {x['median'] * 1000:7.1f} ms  (this code {x['ratio']:.3f}x it)")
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
    main(sys.argv[1:])
