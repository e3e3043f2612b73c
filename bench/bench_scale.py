"""Convoy size on one machine (issue 6, item 3).

    .venv/bin/python bench/bench_scale.py [--quick]

Two modes, over real Fast DDS on loopback, wall clock (no /clock), 20 ms control period:

* **multi-process**: one process per robot node, one per simulator, one for the
  trajectory. Each is ``bench/host.py`` hosting exactly one node
  (``--only j``): the same RobotNode / KheperaSim classes as the ``follower`` and
  ``khepera_sim`` executables, plus the tick meter, and with the simulator's timer in
  phase with its sample instants (the stock executable emits a sample up to one mocap
  period after its stamp, which would be counted as lateness of the robot);
* **single-process**: every robot node, every simulator and the trajectory in one
  ``host`` process with one executor;
* **split**: every robot node and the trajectory in one ``host`` process with one
  executor, every simulator in a second one (in a lab the mocap driver and the robots'
  drivers are other processes too): the "many robot nodes in one process" of the issue.

Tick lateness, per command a robot publishes in response to its own mocap sample:
``L = t_after − t_stamp``, ``t_stamp`` the header stamp of that mocap sample (its capture
instant on the simulator's clock), ``t_after`` the system clock read right after the robot
node's own-pose callback returned (the command, the delay for the robot behind and the
telemetry published). Both are the same system clock. A tick is late if ``L > 5 ms``; a
tick that never happened (expected ``window / 20 ms`` per robot) counts as late too:
``late % = (late commands + missed ticks) / expected ticks``. A size passes if late % < 1
and — for the confirmation run, long enough to form — every robot's RMS ‖x̃‖ over the last
10 % of the window is below 1 cm.

The path: a circle of radius ``max(1.2, 0.04 N)`` m (a waypoint file; the trajectory node
has no radius parameter; the paper's 0.3 m circle holds about 10 robots at 0.19 m spacing).
So that N robots form in about N seconds rather than 3N, the path runs at 0.188 m/s with
``delay_a = 1`` (the paper: 0.0628 m/s, a = 3): the same equilibrium spacing (≈ 0.187 m),
three times faster. The search (doubling, then bisection) uses short runs measuring
lateness only, since the message load per tick is the same before and after forming; the
largest passing size is then confirmed by a run long enough to form.

**The floor**, in the same run (``floor_once``, ``bench/floor_relay.py``): each mode's
processes and topics again, with a bare relay per robot node (pose in, ``Twist`` out, no
computation) and a bare pose publisher per simulator, typed at the target size, and
serialized (raw) messages searched for the largest passing size. What it cannot pass,
no rclpy node with one pose topic and one command topic per robot can.
"""
# Longer than 400 lines: its three modes, the floor runs and the size search share one
# process-group harness and one report; issue 15 rewrites it (the robot_host mode, lateness
# at 5 and 10 ms) and splits the harness from the modes then.
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(ROOT))

from common import save  # noqa: E402

from formation_ros.convoy.dds import localhost_profile_env  # noqa: E402

PERIOD = 0.02
LATE_MS = 5.0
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
def _env(domain: int) -> dict:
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
def analyse(meters: list[Path], t_from: float, t_to: float) -> dict:
    """Lateness and convergence over the wall window [t_from, t_to] (epoch seconds)."""
    lo, hi = int(t_from * 1e9), int(t_to * 1e9)
    expected = int((t_to - t_from) / PERIOD)
    lat_all, per_robot = [], {}
    late = missed = 0
    for mp in meters:
        d = np.load(mp)
        for name in d["names"]:
            st, la, er = d[f"stamp_{name}"], d[f"late_{name}"], d[f"err_{name}"]
            k = (st >= lo) & (st < hi)
            lms = la[k] / 1e6
            lat_all.append(lms)
            nl = int((lms > LATE_MS).sum())
            miss = max(0, expected - int(k.sum()))
            late += nl
            missed += miss
            e = er[k]
            tail = e[int(0.9 * e.size):] if e.size else e
            per_robot[str(name)] = {
                "commands": int(k.sum()), "late": nl, "missed": miss,
                "median_ms": float(np.median(lms)) if lms.size else math.nan,
                "final_rms_err": float(np.sqrt(np.mean(tail ** 2))) if tail.size else math.nan}
    lat = np.concatenate(lat_all) if lat_all else np.zeros(0)
    n = len(per_robot)
    exp_all = expected * n
    errs = [r["final_rms_err"] for r in per_robot.values()]
    return {"robots_metered": n, "expected_ticks": exp_all, "commands": int(lat.size),
            "late": late, "missed": missed,
            "late_pct": 100.0 * (late + missed) / exp_all if exp_all else math.nan,
            "median_ms": float(np.median(lat)) if lat.size else math.nan,
            "p99_ms": float(np.percentile(lat, 99)) if lat.size else math.nan,
            "max_ms": float(lat.max()) if lat.size else math.nan,
            "max_final_rms_err": float(max(errs)) if errs else math.nan,
            "formed": bool(errs) and all(e < FORM_M for e in errs),
            "per_robot": per_robot}


# ------------------------------------------------------------------ one run
def run_once(mode: str, n: int, motion: float, work: Path, domain: int,
             executor: str = "events", lean: bool = True) -> dict:
    """One convoy of ``n`` robots in ``mode`` (multi | single), ``motion`` wall seconds
    of trajectory; returns the figures."""
    tag = f"{mode}_{n}_{executor}_{'lean' if lean else 'default'}_{int(time.time())}"
    logdir = work / tag
    logdir.mkdir(parents=True)
    g = Group(logdir, _env(domain))
    opts = (LEAN_ARGS if lean else []) + ["--executor", executor]
    settle = 2.0
    load0 = machine_busy()
    t_wall0 = time.monotonic()
    try:
        if mode in ("single", "split"):
            wait = 3.0 if mode == "single" else 5.0
            meter = logdir / "meter.npz"
            if mode == "split":
                g.start("sims", host_cmd(n, "--sims-only", "--no-with-trajectory", *opts))
                if g.wait_ready(["sims"], time.monotonic() + 120 + 1.0 * n):
                    raise RuntimeError(f"simulators not up: {g.log('sims')[-2000:]}")
            g.start("host", host_cmd(n, *(["--with-sim"] if mode == "single" else []),
                                     "--wait-start", str(wait),
                                     "--duration", str(wait + motion + 1.0),
                                     "--meter", str(meter), *opts))
            missing = g.wait_ready(["host"], time.monotonic() + 120 + 1.0 * n)
            if missing:
                raise RuntimeError(f"host not up: {g.log('host')[-2000:]}")
            t_ready = time.time()
            pids = {k: p.pid for k, p in g.procs.items()}
            robots_pids, sims_pids = ["host"], (["sims"] if mode == "split" else [])
            meters = [meter]
            start_at = t_ready + wait
        else:
            names = []
            for j in range(n):
                g.start(f"sim{j}", host_cmd(n, "--sims-only", "--only", str(j),
                                            "--no-with-trajectory", *opts))
                names.append(f"sim{j}")
            meters = []
            for j in range(n):
                m = logdir / f"meter{j}.npz"
                meters.append(m)
                g.start(f"robot{j}", host_cmd(n, "--only", str(j), "--no-with-trajectory",
                                              "--meter", str(m), *opts))
                names.append(f"robot{j}")
            missing = g.wait_ready(names, time.monotonic() + 120 + 3.0 * n)
            if missing:
                raise RuntimeError(f"not up after the deadline: {missing[:5]}")
            # discovery between 2n+1 participants: give it time before motion (the robots
            # run their watchdogs and wait; they start when every input is fresh)
            wait = 5.0 + 0.15 * n
            g.start("trajectory", host_cmd(n, "--only", "none", "--wait-start", str(wait),
                                           *opts))
            if g.wait_ready(["trajectory"], time.monotonic() + 60):
                raise RuntimeError("trajectory not up")
            start_at = time.time() + wait
            pids = {k: p.pid for k, p in g.procs.items()}
            robots_pids = [f"robot{j}" for j in range(n)]
            sims_pids = [f"sim{j}" for j in range(n)]
        t_from = start_at + settle
        t_to = start_at + motion
        while time.time() < t_from:
            time.sleep(0.05)
        c0 = {k: cpu_s(pids[k]) for k in robots_pids + sims_pids}
        w0 = time.time()
        rss = {k: [] for k in robots_pids + sims_pids}
        next_rss = w0
        while time.time() < t_to:
            if time.time() >= next_rss:
                for k in rss:
                    rss[k].append(rss_kib(pids[k]))
                next_rss += 2.0
            time.sleep(0.05)
        c1 = {k: cpu_s(pids[k]) for k in robots_pids + sims_pids}
        w1 = time.time()
        for k in rss:
            rss[k].append(rss_kib(pids[k]))
        if mode in ("single", "split"):
            codes = {"host": g.procs["host"].wait(timeout=60 + 0.5 * n)}
            if mode == "split":
                codes.update(g.stop(["sims"], timeout=30))
        else:
            codes = g.stop(robots_pids, timeout=30 + n)
            codes.update(g.stop(sims_pids + ["trajectory"], timeout=30))
        bad = {k: c for k, c in codes.items() if c != 0}
        res = analyse(meters, t_from, min(t_to, w1))
    finally:
        g.kill_all()
    win = w1 - w0
    robot_cpu = sum(c1[k] - c0[k] for k in robots_pids) / win * 100.0
    sim_cpu = sum(c1[k] - c0[k] for k in sims_pids) / win * 100.0
    robot_rss = sum(max(rss[k]) for k in robots_pids)
    sim_rss = sum(max(rss[k]) for k in sims_pids)
    out = {"mode": mode, "n": n, "executor": executor, "lean": lean, "motion_s": motion,
           "window_s": round(win, 2), "loadavg_before": load0,
           "wall_s": round(time.monotonic() - t_wall0, 1), "exit_codes_nonzero": bad,
           **{k: v for k, v in res.items() if k != "per_robot"},
           "pass_lateness": res["late_pct"] < 100 * LATE_FRACTION and not bad,
           "cpu_pct_per_robot": (robot_cpu + sim_cpu) / n,
           "cpu_pct_total": robot_cpu + sim_cpu,
           "rss_mib_per_robot": (robot_rss + sim_rss) / 1024 / n,
           "rss_mib_total": (robot_rss + sim_rss) / 1024}
    if mode in ("multi", "split"):
        out.update({"cpu_pct_robot_process": robot_cpu / n, "cpu_pct_sim_process": sim_cpu / n,
                    "rss_mib_robot_process": robot_rss / 1024 / n,
                    "rss_mib_sim_process": sim_rss / 1024 / n})
    out["worst_robots"] = sorted(res["per_robot"].items(),
                                 key=lambda kv: -(kv[1]["late"] + kv[1]["missed"]))[:3]
    print(f"  {mode:6s} N={n:3d} {executor:6s} {'lean' if lean else 'default'}: late "
          f"{out['late_pct']:6.2f} % (late {out['late']}, missed {out['missed']} of "
          f"{out['expected_ticks']}), median {out['median_ms']:.2f} ms, p99 "
          f"{out['p99_ms']:.2f} ms; max final RMS |x~| {out['max_final_rms_err'] * 100:.2f} cm; "
          f"CPU {out['cpu_pct_per_robot']:.1f} %/robot, RSS {out['rss_mib_per_robot']:.1f} "
          f"MiB/robot; load before {load0:.2f}; {out['wall_s']:.0f} s wall"
          + (f"; nonzero exits {bad}" if bad else ""), flush=True)
    return out


# ------------------------------------------------------------------ the floor
FLOOR = HERE / "floor_relay.py"


def floor_once(mode: str, n: int, raw: bool, motion: float, work: Path, domain: int) -> dict:
    """The same topology as :func:`run_once` in ``mode`` with bare relays for the robot
    nodes and bare pose publishers for the simulators (``floor_relay.py``): what rclpy and
    Fast DDS alone cost on this machine, with no computation and no other topic."""
    kind = "raw" if raw else "typed"
    logdir = work / f"floor_{mode}_{n}_{kind}_{int(time.time())}"
    logdir.mkdir(parents=True)
    g = Group(logdir, _env(domain))
    go = logdir / "go"
    relays, sims = [], []

    def start(name: str, role: str, k: int, off: int) -> None:
        g.start(name, [sys.executable, str(FLOOR), "--role", role, "--n", str(k),
                       "--offset", str(off), "--go", str(go),
                       "--out", str(logdir / f"{name}.json")] + (["--raw"] if raw else []))
        (sims if role == "sims" else relays).append(name)

    load0 = machine_busy()
    t_wall0 = time.monotonic()
    try:
        if mode == "single":
            start("both", "both", n, 0)
        elif mode == "split":
            start("sims", "sims", n, 0)
            start("robots", "robots", n, 0)
        else:
            for j in range(n):
                start(f"sim{j}", "sims", 1, j)
                start(f"robot{j}", "robots", 1, j)
        names = relays + sims
        missing = g.wait_ready(names, time.monotonic() + 120 + 3.0 * len(names),
                               ready=lambda log: "floor: " in log and " up" in log)
        if missing:
            raise RuntimeError(f"floor not up: {missing[:5]}")
        t0 = time.time() + 3.0 + 0.1 * len(names)       # discovery, then measure
        t1 = t0 + motion
        tmp = go.with_suffix(".tmp")
        tmp.write_text(f"{t0!r} {t1!r}")
        tmp.rename(go)
        codes = {}
        for k in names:
            try:
                codes[k] = g.procs[k].wait(timeout=max(1.0, t1 - time.time()) + 30 + n)
            except subprocess.TimeoutExpired:
                codes[k] = None
    finally:
        g.kill_all()
    bad = {k: c for k, c in codes.items() if c != 0}
    res = {k: json.loads((logdir / f"{k}.json").read_text())
           for k in names if (logdir / f"{k}.json").is_file()}
    lat_l: list[float] = []
    expected = late = missed = 0
    for k in relays:
        r = res.get(k, {})
        if "expected" in r:
            lat_l += r["lat_s"]
            expected += r["expected"]
            late += r["late"]
            missed += r["missed"]
        else:                       # no figures from it: every tick it owed is missed
            owed = int((1 if mode == "multi" else n) * motion / PERIOD)
            expected += owed
            missed += owed
    lat = np.array(lat_l) * 1e3
    cpu_r = sum(res[k].get("cpu_pct", 0.0) for k in relays if k in res)
    cpu_s = sum(res[k].get("cpu_pct", 0.0) for k in sims if k in res)
    rss = sum(res[k]["rss_mib"] for k in res)
    exp_all = max(1, expected)
    out = {"mode": mode, "n": n, "kind": kind, "window_s": motion, "loadavg_before": load0,
           "wall_s": round(time.monotonic() - t_wall0, 1), "exit_codes_nonzero": bad,
           "expected_ticks": exp_all, "commands": int(lat.size), "late": late,
           "missed": missed, "late_pct": 100.0 * (late + missed) / exp_all,
           "median_ms": float(np.median(lat)) if lat.size else math.nan,
           "p99_ms": float(np.percentile(lat, 99)) if lat.size else math.nan,
           "cpu_pct_per_robot": (cpu_r + cpu_s) / n, "cpu_pct_relays_per_robot": cpu_r / n,
           "cpu_pct_total": cpu_r + cpu_s, "rss_mib_per_robot": rss / n}
    out["pass_lateness"] = out["late_pct"] < 100 * LATE_FRACTION and not bad
    print(f"  floor {mode:6s} N={n:3d} {kind:5s}: late {out['late_pct']:6.2f} % (late {late}, "
          f"missed {missed} of {exp_all}), median {out['median_ms']:.2f} ms, p99 "
          f"{out['p99_ms']:.2f} ms; CPU {out['cpu_pct_per_robot']:.1f} %/robot "
          f"({out['cpu_pct_total']:.0f} % in all); load before {load0:.2f}; "
          f"{out['wall_s']:.0f} s wall" + (f"; nonzero exits {bad}" if bad else ""), flush=True)
    return out


def search(mode: str, start: int, cap: int, motion: float, work: Path, domain: int,
           budget_s: float, run=None) -> tuple[int, list[dict]]:
    """Largest N passing the lateness criterion: doubling from ``start``, then bisection
    to within 10 %; stops early when ``budget_s`` wall seconds are spent. ``run(n)``
    measures one size (default: :func:`run_once` of the nodes in ``mode``)."""
    if run is None:
        def run(k: int) -> dict:
            return run_once(mode, k, motion, work, domain)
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
        if time.monotonic() - t0 > budget_s:
            print(f"  ({mode}: search budget of {budget_s:.0f} s spent)")
            break
    return lo, runs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="short runs (development)")
    ap.add_argument("--domain", type=int, default=None,
                    help="ROS_DOMAIN_ID (default: a free one in 1..100, convoy/domains.py)")
    a = ap.parse_args(argv)
    lease = None
    if a.domain is None:
        from formation_ros.convoy.domains import reserve
        lease = reserve()
        a.domain = lease.domain
    motion = 15.0 if a.quick else 30.0
    work = Path(tempfile.mkdtemp(prefix="bench-scale-"))
    t0 = time.monotonic()
    print(f"scale: logs in {work}; ROS_DOMAIN_ID={a.domain}", flush=True)
    baseline = []
    # baseline in the same run: the stock SingleThreadedExecutor and the default load
    # against the executor and settings used for the search, at a small size
    for ex, lean in (("single", False), ("single", True), ("events", False), ("events", True)):
        baseline.append(run_once("single", 10, motion, work, a.domain, executor=ex, lean=lean))
    results = {}
    for mode, start, cap, target, budget in (("single", 16, 128, 100, 150),
                                             ("split", 16, 256, 100, 240),
                                             ("multi", 8, 64, 30, 240)):
        best, runs = search(mode, start, cap, motion, work, a.domain, budget)
        confirm = None
        n = best
        while n >= 1:
            form_motion = max(motion, 1.3 * n + 20.0)
            confirm = run_once(mode, n, form_motion, work, a.domain)
            runs.append(confirm)
            if confirm["pass_lateness"] and confirm["formed"]:
                break
            n = int(n * 0.8)
            if time.monotonic() - t0 > 20 * 60:
                break
        ok = confirm is not None and confirm["pass_lateness"] and confirm["formed"]
        results[mode] = {"largest": n if ok else 0, "target": target, "met": ok and n >= target,
                         "confirm": confirm, "runs": runs}
    # the floor in the same run: bare relays and bare pose publishers in the same topology,
    # typed messages at the target size, and the largest size at which even serialized
    # (raw) messages pass
    floor_motion = 10.0 if a.quick else 20.0
    for mode, r in results.items():
        typed = floor_once(mode, r["target"], False, floor_motion, work, a.domain)
        best, runs = search(mode, r["target"], 4 * r["target"], floor_motion, work, a.domain,
                            300, run=lambda k, m=mode: floor_once(m, k, True, floor_motion,
                                                                  work, a.domain))
        r["floor"] = {"typed_at_target": typed, "raw_runs": runs, "raw_largest": best,
                      "raw_at_target": next((x for x in runs if x["n"] == r["target"]), None)}
    wall = time.monotonic() - t0
    md = markdown(results, baseline, wall)
    print("\n".join(md))
    save("scale", {"command": "python bench/bench_scale.py" + (" --quick" if a.quick else ""),
                   "definition": __doc__, "late_ms": LATE_MS, "period_s": PERIOD,
                   "baseline": baseline, "results": results, "wall_s": wall, "markdown": md})
    return 0


MODE_LABEL = {"single": "all in one process (nodes and simulators)",
              "split": "robot nodes in one process, simulators in another",
              "multi": "one process per node"}


def markdown(results: dict, baseline: list[dict], wall: float) -> list[str]:
    L = ["Tick lateness, per command: the system clock right after the robot node's own-pose "
         "callback returned (command, delay and telemetry published) minus the header stamp of "
         "the mocap sample that triggered it. Late: > 5 ms; a tick that did not happen (expected "
         "one per 20 ms per robot over the window) counts as late. Pass: < 1 % late, and, in "
         "the confirmation run long enough to form, every robot's RMS ‖x̃‖ over the last 10 % "
         "< 1 cm. Real Fast DDS on loopback, wall clock. Path: circle of radius max(1.2, 0.04 N) m "
         f"at {PATH_SPEED} m/s with delay_a = {DELAY_A} (spacing ≈ 0.187 m as in the paper, "
         "forming in ≈ N s instead of 3N s). Search: doubling then bisection with "
         "30 s runs (lateness only), then the confirmation run. The machine is shared: the "
         "1-minute load average before each run is given.", "",
         "Settings (existing parameters only, `host --lean`): simulators at mocap_rate 50 Hz "
         "(one sample per control period), guard_ahead 1 (proximity guard on the predecessor "
         "only: two pose subscriptions fewer per follower), reference publish_rate 10 Hz "
         "(Hermite-interpolated by each robot), no parameter/type-description services on the "
         "nodes, telemetry_rate 10 Hz (estimated/desired pose and tracking error every 5th "
         "step; command and delay chain every step); executor: rclpy's EventsExecutor. "
         "Baseline in the same run, 10 robots in one process (nodes and simulators):", "",
         "| executor | settings | late % | median ms | p99 ms | CPU %/robot | RSS MiB/robot | load |",
         "|---|---|---|---|---|---|---|---|"]
    for r in baseline:
        L.append(f"| {r['executor']} | {'lean' if r['lean'] else 'default'} | {r['late_pct']:.2f} | "
                 f"{r['median_ms']:.2f} | {r['p99_ms']:.2f} | {r['cpu_pct_per_robot']:.1f} | "
                 f"{r['rss_mib_per_robot']:.1f} | {r['loadavg_before']:.2f} |")
    L += ["", "| mode | largest N passing | target | | figures at N | late % | median ms | p99 ms | "
          "max final RMS ‖x̃‖ cm | CPU % of a core per robot | RSS MiB per robot |",
          "|---|---|---|---|---|---|---|---|---|---|---|"]
    for mode, r in results.items():
        c = r["confirm"] or {}
        # no size passed: the figures are of the last (failing) confirmation run, say so
        at = c.get("n", "–") if r["largest"] else f"{c['n']} (failed)" if c else "–"
        L.append(f"| {MODE_LABEL[mode]} | "
                 f"{r['largest'] or 'none'} | ≥ {r['target']} | {'met' if r['met'] else '**missed**'} | {at} | "
                 + " | ".join(_num(c.get(k, math.nan) * scale, spec) for k, scale, spec in (
                     ("late_pct", 1, ".2f"), ("median_ms", 1, ".2f"), ("p99_ms", 1, ".2f"),
                     ("max_final_rms_err", 100, ".2f"), ("cpu_pct_per_robot", 1, ".1f"),
                     ("rss_mib_per_robot", 1, ".1f"))) + " |")
    sp = results.get("split", {}).get("confirm") or {}
    if sp:
        L += ["", f"Robot nodes in one process, at N = {sp['n']}: that process "
              f"{sp['cpu_pct_robot_process']:.1f} % of a core per robot, the simulators' "
              f"process {sp['cpu_pct_sim_process']:.1f} % per robot."]
    m = results.get("multi", {}).get("confirm") or {}
    if m:
        L += ["", f"One process per node, at N = {m['n']}: robot process {m['cpu_pct_robot_process']:.1f} % "
              f"CPU and {m['rss_mib_robot_process']:.1f} MiB RSS, simulator process "
              f"{m['cpu_pct_sim_process']:.1f} % and {m['rss_mib_sim_process']:.1f} MiB."]
    L += floor_lines(results)
    L += why_missed(results)
    L += ["", "Every run:", "", "| mode | N | window s | late % | late | missed | median ms | p99 ms | "
          "max final RMS ‖x̃‖ cm | CPU %/robot | RSS MiB/robot | load |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for mode, r in results.items():
        for x in r["runs"]:
            L.append(f"| {mode} | {x['n']} | {x['window_s']:.0f} | {x['late_pct']:.2f} | {x['late']} | "
                     f"{x['missed']} | {x['median_ms']:.2f} | {x['p99_ms']:.2f} | "
                     f"{x['max_final_rms_err'] * 100:.2f} | {x['cpu_pct_per_robot']:.1f} | "
                     f"{x['rss_mib_per_robot']:.1f} | {x['loadavg_before']:.2f} |")
    L += ["", f"Whole benchmark: {wall / 60:.1f} min wall."]
    return L


def floor_lines(results: dict) -> list[str]:
    """The floor table: what rclpy and Fast DDS alone allow in each mode (floor_once)."""
    if not any("floor" in r for r in results.values()):
        return []
    L = ["", "The floor, in the same run: the same processes and topics with a bare relay for "
         "each robot node (pose in, `Twist` out, no computation, no other topic) and a bare "
         "pose publisher for each simulator (one burst of all poses every 20 ms, stamped at "
         "its start, as a mocap frame), rclpy's EventsExecutor, the same lateness and the same "
         "criterion (`bench/floor_relay.py`). Typed: rclpy's message objects, as every ROS "
         "Python node; raw: serialized messages in and out, the least rclpy can do per "
         "message.", "",
         "| mode | target | typed at the target: late % | median ms | p99 ms | CPU %/robot | "
         "raw at the target: late % | median ms | p99 ms | CPU %/robot | largest N the raw "
         "floor passes | largest N the nodes pass |",
         "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for mode, r in results.items():
        f = r.get("floor")
        if not f:
            continue
        t, w = f["typed_at_target"], f["raw_at_target"] or {}
        L.append(f"| {MODE_LABEL[mode]} | {r['target']} | {t['late_pct']:.2f} | "
                 f"{t['median_ms']:.2f} | {t['p99_ms']:.2f} | {t['cpu_pct_per_robot']:.2f} | "
                 f"{w.get('late_pct', math.nan):.2f} | {w.get('median_ms', math.nan):.2f} | "
                 f"{w.get('p99_ms', math.nan):.2f} | {w.get('cpu_pct_per_robot', math.nan):.2f} | "
                 f"{_passed(f['raw_largest'], f['raw_runs'])} | {r['largest'] or 'none'} |")
    L += ["", "Floor runs (raw, the search):", "",
          "| mode | N | late % | late | missed | median ms | p99 ms | CPU %/robot | CPU % in all | load |",
          "|---|---|---|---|---|---|---|---|---|---|"]
    for mode, r in results.items():
        for x in (r.get("floor") or {}).get("raw_runs", []):
            L.append(f"| {mode} | {x['n']} | {x['late_pct']:.2f} | {x['late']} | {x['missed']} | "
                     f"{x['median_ms']:.2f} | {x['p99_ms']:.2f} | {x['cpu_pct_per_robot']:.2f} | "
                     f"{x['cpu_pct_total']:.0f} | {x['loadavg_before']:.2f} |")
    for mode, r in results.items():
        f = r.get("floor")
        if f and not r["met"] and f["raw_largest"] < r["target"]:
            raw = (f"pass up to N = {f['raw_largest']} here" if f["raw_largest"] else
                   f"failed at every size tried (smallest N = {min(x['n'] for x in f['raw_runs'])}) "
                   "within the search's time budget")
            L += ["", f"{MODE_LABEL[mode].capitalize()}: even the floor misses the target of "
                  f"{r['target']}: bare relays with serialized messages {raw}, and typed ones are "
                  f"{f['typed_at_target']['late_pct']:.1f} % late at N = {r['target']}. No "
                  f"node that takes one pose topic and publishes one command topic per robot "
                  f"through rclpy can do better on this machine, whatever it computes."]
    return L


def _num(x: float, spec: str) -> str:
    return format(x, spec) if math.isfinite(x) else "–"


def _passed(largest: int, runs: list[dict]) -> str:
    """A search's result for a table: the largest size that passed, or, if none did, the
    smallest size tried (the search may have stopped on its time budget before going lower)."""
    if largest:
        return str(largest)
    return f"none (smallest tried: {min(x['n'] for x in runs)})" if runs else "none"


def _cpu_and_fit(mode_result: dict, cpu_key: str) -> tuple[float, float, float]:
    """Median CPU per robot (``cpu_key``) over a mode's runs, and the least-squares line
    ``median lateness = icpt + slope × N``: (cpu, slope, icpt)."""
    runs = [x for x in mode_result["runs"] if math.isfinite(x["median_ms"])]
    ns = np.array([x["n"] for x in runs], float)
    med = np.array([x["median_ms"] for x in runs], float)
    cpu = float(np.median([x[cpu_key] for x in runs]))
    slope, icpt = np.polyfit(ns, med, 1) if len(set(ns)) > 1 else (math.nan, math.nan)
    return cpu, slope, icpt


def why_missed(results: dict) -> list[str]:
    """The reason for each missed target, from this run's own figures: CPU per robot
    against what the mode can have, and how the median lateness grows with N."""
    out = []
    single = results.get("single")
    if single and not single["met"]:
        cpu, slope, icpt = _cpu_and_fit(single, "cpu_pct_per_robot")
        t = single["target"]
        out += ["", f"Why {t} in one process is missed: one process is one GIL, at most 100 % of "
                f"one core, and each robot (its node and its simulator, both in that process here) "
                f"costs {cpu:.1f} % of a "
                f"core here (median over the runs), so {t} robots would need about "
                f"{cpu * t:.0f} % of one core. The lateness grows with N because one executor "
                f"thread handles each mocap burst robot by robot: a least-squares fit over these "
                f"runs gives a median of {icpt:.2f} ms + {slope:.3f} ms per robot, "
                f"{icpt + slope * t:.1f} ms at N = {t} against the 5 ms bound."]
    split = results.get("split")
    if split and not split["met"]:
        cpu, slope, icpt = _cpu_and_fit(split, "cpu_pct_robot_process")
        t = split["target"]
        out += ["", f"Why {t} robot nodes in one process are missed: the robot nodes' process "
                f"(one GIL, at most 100 % of one core) spends {cpu:.2f} % of a core per robot "
                f"here (median over the runs), so {t} robots would need about {cpu * t:.0f} % "
                f"of one core; and the median lateness, fitted over these runs, is "
                f"{icpt:.2f} ms + {slope:.3f} ms per robot: {icpt + slope * t:.1f} ms at N = {t} "
                f"against the 5 ms bound, since one executor thread answers the robots of a "
                f"mocap burst one after another."]
    multi = results.get("multi")
    if multi and not multi["met"]:
        runs = multi["runs"]
        cpu = float(np.median([x["cpu_pct_per_robot"] for x in runs]))
        t = multi["target"]
        cores = os.cpu_count() or 1
        out += ["", f"Why {t} with a process per node is missed: each robot's two processes (node "
                f"and simulator) cost {cpu:.1f} % of a core here (median over the runs), so "
                f"{t} robots would need about {cpu * t:.0f} % against the {cores * 100} % "
                f"this {cores}-core machine has, before the trajectory, the clock and any "
                f"headroom for the 5 ms bound; the late share rises long before that (the runs "
                f"above)."]
    return out


if __name__ == "__main__":
    sys.exit(main())
