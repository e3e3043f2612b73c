"""Faster than real time over DDS: the paper's 3-robot 60 s circle through the `convoy`
runner at --speed 1 (sim time paced at real time) and at --speed 4, in the same run;
wall time of the 60 simulated seconds and the RMS figures of both."""
from __future__ import annotations

import json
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


def main() -> dict:
    slow, fast = run(1.0), run(4.0)
    lines = ["The paper's 3-robot 60 s circle over DDS through `convoy` (every node its own "
             "process, `use_sim_time` on a `/clock` from `sim_clock`, paced on the slowest "
             "robot). Wall time of the 60 simulated seconds (start-up excluded), and the RMS "
             "figures of both runs (fast relative to real time).", "",
             "| run | wall time of 60 s | formed | target |", "|---|---|---|---|",
             f"| --speed 1 | {slow['wall_run_s']:.1f} s | {slow['formed']} | |",
             f"| --speed 4 | {fast['wall_run_s']:.1f} s | {fast['formed']} | ≤ {TARGET_WALL_S:g} s: "
             f"{'met' if fast['wall_run_s'] <= TARGET_WALL_S else '**missed**'} |", "",
             "| robot | RMS distance real time / fast | orientation | observation |", "|---|---|---|---|"]
    worst = 0.0
    keys = [k for k in ("rms_distance", "rms_orientation", "rms_observation") if k in slow["rows"][0]]
    for a, b in zip(slow["rows"], fast["rows"]):
        cells = []
        for k in keys:
            rel = abs(b[k] - a[k]) / a[k] if a[k] else 0.0
            worst = max(worst, rel)
            cells.append(f"{a[k]:.4f} / {b[k]:.4f} ({rel * 100:.0f} % apart)")
        lines.append(f"| {a.get('name', '?')} | " + " | ".join(cells) + " |")
    lines += ["", f"Largest relative difference: {worst * 100:.0f} % (target within 10 %: "
              f"{'met' if worst <= 0.10 else '**missed**'}). The followers' RMS is dominated by "
              "the start-up queue, which depends on DDS timing in the first seconds."]
    res = {"speed1": {k: slow[k] for k in ("wall_run_s", "formed", "rows")},
           "speed4": {k: fast[k] for k in ("wall_run_s", "formed", "rows")},
           "worst_relative_rms_difference": worst, "markdown": lines,
           "command": "python bench/bench_fast.py"}
    print("\n".join(lines))
    save("fast", res)
    return res


if __name__ == "__main__":
    main()
