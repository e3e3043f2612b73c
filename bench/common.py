"""Shared bits of the benchmarks: machine description, timing, result records."""
from __future__ import annotations

import json
import os
import platform
import statistics
import subprocess
import time
from datetime import datetime, timezone
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"


def machine() -> dict:
    model = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    return {"cores": os.cpu_count(), "cpu": model, "python": platform.python_version(),
            "load average (1, 5, 15 min)": load,
            "date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
            "commit": _git_rev()}


def _git_rev() -> str:
    """HEAD, with ``+changes`` when tracked code differs from it (the results and
    BENCHMARKS.md themselves do not count), so a figure never names a commit that does
    not hold the code it was measured with (Markdown files, BENCHMARKS.md and the README
among them, do not count either)."""
    here = Path(__file__).parent
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, cwd=here, check=True).stdout.strip()
        changed = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "--", ":/",
             ":(exclude,top)bench/results", ":(exclude,glob)**/*.md"],
            capture_output=True, text=True, cwd=here, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return rev + ("+changes" if changed else "")


def per_call_ns(fn, n: int, repeats: int = 7, warmup: int = 2000) -> list[float]:
    """``fn(i)`` timed ``repeats`` times over ``n`` calls each, after a warm-up; ns per call."""
    for i in range(warmup):
        fn(i)
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        for i in range(n):
            fn(i)
        out.append((time.perf_counter_ns() - t0) / n)
    return out


def summary(samples: list[float]) -> dict:
    s = sorted(samples)
    return {"median": statistics.median(s), "min": s[0], "max": s[-1], "n": len(s)}


def save(name: str, record: dict) -> Path:
    RESULTS.mkdir(exist_ok=True)
    record = {"machine": machine(), **record}
    path = RESULTS / f"{name}.json"
    path.write_text(json.dumps(record, indent=2, default=float) + "\n")
    return path
