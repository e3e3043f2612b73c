"""Faster than real time over DDS: the paper's 3-robot 60 s circle through the `convoy`
runner at --speed 1 (sim time paced at real time) and at --speed 4, in the same run;
wall time of the 60 simulated seconds and the RMS figures of both."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from common import save

BIN = Path(sys.executable).parent
TARGET_WALL_S = 20.0


def run(speed: float) -> dict:
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "run.json"
        p = subprocess.run([str(BIN / "convoy"), "--duration", "60", "--speed", str(speed),
                            "--json", str(out), "--quiet"], capture_output=True, text=True,
                           timeout=600)
        r = json.loads(out.read_text())
        r["returncode"] = p.returncode
        return r


FAST_RUNS = 2


def main() -> dict:
    slow = run(1.0)
    fasts = [run(4.0) for _ in range(FAST_RUNS)]
    lines = ["The paper's 3-robot 60 s circle over DDS through `convoy` (every node its own "
             "process, `use_sim_time` on a `/clock` from `sim_clock`, in lock step with the "
             "slowest robot). Wall time of the 60 simulated seconds (start-up excluded), and "
             f"the RMS figures of one real-time run and {FAST_RUNS} runs at --speed 4 "
             "(each relative to the real-time one).", "",
             "| run | wall time of 60 s | formed | control steps/s (L/F1/F2) | target |",
             "|---|---|---|---|---|",
             f"| --speed 1 | {slow['wall_run_s']:.1f} s | {slow['formed']} | "
             + "/".join(f"{r['steps_per_s']:.1f}" for r in slow["rows"]) + " | |"]
    for k, fast in enumerate(fasts, 1):
        ok = fast["wall_run_s"] <= TARGET_WALL_S
        lines.append(f"| --speed 4, run {k} | {fast['wall_run_s']:.1f} s | {fast['formed']} | "
                     + "/".join(f"{r['steps_per_s']:.1f}" for r in fast["rows"])
                     + f" | ≤ {TARGET_WALL_S:g} s: {'met' if ok else '**missed**'} |")
    lines += ["", "| robot | RMS distance real time / fast runs | orientation | observation |",
              "|---|---|---|---|"]
    worst = 0.0
    keys = [k for k in ("rms_distance", "rms_orientation", "rms_observation") if k in slow["rows"][0]]
    for i, a in enumerate(slow["rows"]):
        cells = []
        for k in keys:
            parts = []
            for fast in fasts:
                b = fast["rows"][i]
                rel = abs(b[k] - a[k]) / a[k] if a[k] else 0.0
                worst = max(worst, rel)
                parts.append(f"{b[k]:.4f} ({rel * 100:.0f} %)")
            cells.append(f"{a[k]:.4f} / " + ", ".join(parts))
        lines.append(f"| {a.get('name', '?')} | " + " | ".join(cells) + " |")
    slowest = max(f["wall_run_s"] for f in fasts)
    lines += ["", f"Slowest fast run: {slowest:.1f} s (target ≤ {TARGET_WALL_S:g} s: "
              f"{'met' if slowest <= TARGET_WALL_S else '**missed**'}). Largest relative RMS "
              f"difference: {worst * 100:.0f} % (target within 10 %: "
              f"{'met' if worst <= 0.10 else '**missed**'})."]
    busy = [sum(f["cpu_s"].values()) / f["wall_total_s"] for f in fasts if f.get("cpu_s")]
    cores = os.cpu_count() or 1
    if slowest > TARGET_WALL_S and busy:
        lines += ["", f"Why missed: the fast runs kept {min(busy):.2f}-{max(busy):.2f} of the "
                  f"machine's {cores} cores busy over their whole wall time (CPU seconds of all "
                  "processes, start-up included, over wall time in all); lock step paces the "
                  "clock on the slowest robot, so on a machine this loaded a step waits for CPU"
                  + (", not for the clock." if max(busy) > 0.7 * cores else
                     "; the cores were not saturated, so part of the wait is not CPU.")]
    keep = ("wall_run_s", "wall_total_s", "formed", "rows", "cpu_s")
    res = {"speed1": {k: slow.get(k) for k in keep},
           "speed4_runs": [{k: f.get(k) for k in keep} for f in fasts],
           "slowest_fast_wall_s": slowest,
           "worst_relative_rms_difference": worst, "markdown": lines,
           "command": "python bench/bench_fast.py"}
    print("\n".join(lines))
    save("fast", res)
    return res


if __name__ == "__main__":
    main()
