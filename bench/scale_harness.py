"""The harness of ``bench_scale.py``: process groups, per-process CPU and RSS, the
lateness analysis of the tick meters, and the size search.

Lateness of a command: ``L = t_after − t_stamp`` (``bench_scale`` says how each is read).
Counted at two bounds, :data:`LATE_MS` (the pass criterion) and :data:`LATE_MS_TIGHT`
(reported beside it). A size passes the lateness criterion if fewer than
:data:`LATE_FRACTION` of the commands are later than :data:`LATE_MS`, no control period
was missed (every robot commanded once per 20 ms over the window) and every process
exited 0; the confirmation run also wants every robot formed (:data:`FORM_M`).
"""
from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

from formation_ros.convoy.dds import localhost_profile_env  # noqa: E402

PERIOD = 0.02
LATE_MS = 10.0
LATE_MS_TIGHT = 5.0
LATE_FRACTION = 0.01
FORM_M = 0.01
PATH_SPEED = 0.188
DELAY_A = 1.0
CLK = os.sysconf("SC_CLK_TCK")
PAGE = os.sysconf("SC_PAGE_SIZE")
LEAN_ARGS = ["--lean"]


def radius_for(n: int) -> float:
    return max(1.2, 0.04 * n)


# ------------------------------------------------------------------ processes
def env_for(domain: int) -> dict:
    e = dict(os.environ)
    e["ROS_DOMAIN_ID"] = str(domain)
    e["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    localhost_profile_env(e)      # past 32 processes LOCALHOST discovery splits (convoy/dds.py)
    e["PYTHONPATH"] = str(ROOT) + os.pathsep + e.get("PYTHONPATH", "")
    e["PYTHONUNBUFFERED"] = "1"
    e["RCUTILS_COLORIZED_OUTPUT"] = "0"
    return e


def _pdeathsig():
    import ctypes
    try:
        ctypes.CDLL("libc.so.6").prctl(1, signal.SIGTERM, 0, 0, 0)
    except OSError:
        pass


class Group:
    """Children, each the leader of its own process group, all killed on exit."""

    def __init__(self, logdir: Path, env: dict):
        self.logdir, self.env = logdir, env
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self, name: str, argv: list[str]) -> subprocess.Popen:
        log = open(self.logdir / f"{name}.log", "wb")
        p = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                             env=self.env, start_new_session=True, preexec_fn=_pdeathsig)
        log.close()
        self.procs[name] = p
        return p

    def log(self, name: str) -> str:
        try:
            return (self.logdir / f"{name}.log").read_text(errors="replace")
        except OSError:
            return ""

    def wait_ready(self, names, deadline: float, ready=None) -> list[str]:
        """Names whose log does not have the ready line (the host's, or ``ready(log)``)
        by ``deadline``."""
        if ready is None:
            def ready(log: str) -> bool:
                return "host: " in log and " in pid " in log
        left = set(names)
        while left and time.monotonic() < deadline:
            for n in list(left):
                if ready(self.log(n)):
                    left.discard(n)
                elif self.procs[n].poll() is not None:
                    raise RuntimeError(f"{n} exited early:\n{self.log(n)[-2000:]}")
            if left:
                time.sleep(0.05)
        return sorted(left)

    def stop(self, names, timeout: float = 30.0) -> dict[str, int]:
        for n in names:
            p = self.procs[n]
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGINT)
                except ProcessLookupError:
                    pass
        end = time.monotonic() + timeout
        codes = {}
        for n in names:
            p = self.procs[n]
            try:
                codes[n] = p.wait(timeout=max(0.1, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                codes[n] = p.wait()
        return codes

    def kill_all(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.wait()


def cpu_s(pid: int) -> float:
    """utime + stime of ``pid`` from /proc/<pid>/stat [s]."""
    with open(f"/proc/{pid}/stat") as f:
        rest = f.read().rsplit(")", 1)[1].split()
    return (int(rest[11]) + int(rest[12])) / CLK


def rss_kib(pid: int) -> float:
    with open(f"/proc/{pid}/statm") as f:
        return int(f.read().split()[1]) * PAGE / 1024


def host_cmd(n: int, *extra: str) -> list[str]:
    return [sys.executable, str(HERE / "host.py"), "--robots", str(n),
            "--circle-radius", str(radius_for(n)), "--path-speed", str(PATH_SPEED),
            "--set", f"delay_a:={DELAY_A}", *extra]


def machine_busy() -> float:
    """Load average (1 min) of the machine, others included."""
    return float(Path("/proc/loadavg").read_text().split()[0])


# ------------------------------------------------------------------ analysis
def lateness(lat_ms: np.ndarray, missed: int) -> dict:
    """The figures of one run's lateness samples [ms] and missed control periods."""
    n = int(lat_ms.size)
    late = int((lat_ms > LATE_MS).sum())
    tight = int((lat_ms > LATE_MS_TIGHT).sum())
    return {"commands": n, "late": late, "late_tight": tight, "missed": int(missed),
            "late_pct": 100.0 * late / n if n else math.nan,
            "late_tight_pct": 100.0 * tight / n if n else math.nan,
            "median_ms": float(np.median(lat_ms)) if n else math.nan,
            "p99_ms": float(np.percentile(lat_ms, 99)) if n else math.nan,
            "max_ms": float(lat_ms.max()) if n else math.nan}


def passes(r: dict) -> bool:
    """The lateness criterion (the module docstring)."""
    return (r["commands"] > 0 and r["late_pct"] < 100 * LATE_FRACTION and r["missed"] == 0
            and not r["exit_codes_nonzero"])


def analyse(meters: list[Path], t_from: float, t_to: float) -> dict:
    """Lateness and convergence over the wall window [t_from, t_to] (epoch seconds)."""
    lo, hi = int(t_from * 1e9), int(t_to * 1e9)
    expected = int((t_to - t_from) / PERIOD)
    lat_all, per_robot = [], {}
    missed = 0
    for mp in meters:
        d = np.load(mp)
        for name in d["names"]:
            st, la, er = d[f"stamp_{name}"], d[f"late_{name}"], d[f"err_{name}"]
            k = (st >= lo) & (st < hi)
            lms = la[k] / 1e6
            lat_all.append(lms)
            miss = max(0, expected - int(k.sum()))
            missed += miss
            e = er[k]
            tail = e[int(0.9 * e.size):] if e.size else e
            per_robot[str(name)] = {
                "commands": int(k.sum()), "late": int((lms > LATE_MS).sum()), "missed": miss,
                "median_ms": float(np.median(lms)) if lms.size else math.nan,
                "final_rms_err": float(np.sqrt(np.mean(tail ** 2))) if tail.size else math.nan}
    lat = np.concatenate(lat_all) if lat_all else np.zeros(0)
    errs = [r["final_rms_err"] for r in per_robot.values()]
    return {"robots_metered": len(per_robot), "expected_ticks": expected * len(per_robot),
            **lateness(lat, missed),
            "max_final_rms_err": float(max(errs)) if errs else math.nan,
            "formed": bool(errs) and all(e < FORM_M for e in errs),
            "per_robot": per_robot}


# ------------------------------------------------------------------ the search
def search(run: Callable[[int], dict], start: int, cap: int, budget_s: float,
           label: str) -> tuple[int, list[dict]]:
    """Largest N whose ``run(N)`` passes (``pass_lateness``): doubling from ``start`` (or
    halving while nothing passed), then bisection to within 10 %. ``budget_s`` wall seconds
    end the search early only once some size has passed: a search that has found nothing
    goes on down to N = 1."""
    runs = []
    t0 = time.monotonic()
    lo, hi = 0, None
    n = start
    while True:
        r = run(n)
        runs.append(r)
        if r["pass_lateness"]:
            lo = n
        else:
            hi = n
        if hi is None:
            if n >= cap:
                break
            n = min(cap, n * 2)
        else:
            if hi - lo <= max(1, int(0.1 * max(lo, 1))):
                break
            n = (lo + hi) // 2 if lo else max(1, hi // 2)
            if n in (lo, hi):
                break
        if lo and time.monotonic() - t0 > budget_s:
            print(f"  ({label}: search budget of {budget_s:.0f} s spent)", flush=True)
            break
    return lo, runs
