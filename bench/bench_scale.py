"""Convoy size on one machine (issues 6 and 15).

    .venv/bin/python bench/bench_scale.py [--quick]

Four modes, over real Fast DDS on loopback, wall clock (no /clock), 20 ms control period:

* **single**: every robot node, every simulator and the trajectory in one
  ``bench/host.py`` process with one executor;
* **split**: every robot node and the trajectory in one ``host`` process, every simulator
  in a second one (in a lab the mocap driver and the robots' drivers are other processes);
* **robot_host**: every robot node in one process made as the ``robot_host`` executable
  makes them (``host --robot-host``: ``formation_ros.nodes.robot_host``'s ``HostedRobot``
  and ``RobotHostNode``, one control-rate timer for all), the simulators and the
  trajectory in a second one;
* **multi**: one process per robot node, one per simulator, one for the trajectory, each
  ``host --only j`` (the same RobotNode / KheperaSim classes as the ``follower`` and
  ``khepera_sim`` executables).

Every ``host`` adds the tick meter and puts the simulators' timers in phase with their
sample instants (the stock executable emits a sample up to one mocap period after its
stamp, which would count as lateness of the robot).

Tick lateness, per command a robot publishes in response to its own mocap sample:
``L = t_after − t_stamp``, ``t_stamp`` the header stamp of that mocap sample (its capture
instant on the simulator's clock), ``t_after`` the system clock read right after the robot
node's own-pose callback returned (the command, the delay for the robot behind and the
telemetry published); the same system clock. A size passes if fewer than 1 % of the
commands are later than 10 ms, no control period was missed (one command per robot per
20 ms over the window) and — in the confirmation run, long enough to form — every robot's
RMS ‖x̃‖ over the last 10 % of the window is below 1 cm. The share later than 5 ms is
reported beside it (``scale_harness.py``).

The path: a circle of radius ``max(1.2, 0.04 N)`` m (a waypoint file). So that N robots
form in about N seconds rather than 3N, it runs at 0.188 m/s with ``delay_a = 1`` (the
paper: 0.0628 m/s, a = 3): the same equilibrium spacing (≈ 0.187 m), three times faster.
The search (doubling, then bisection) uses short runs measuring lateness only, since the
message load per tick is the same before and after forming; the largest passing size is
then confirmed by a run long enough to form.

**The floor**, in the same run (``floor_once``, ``bench/floor_relay.py``): each mode's
processes and topics again, with a bare relay per robot node (pose in, ``Twist`` out, no
computation) and a bare pose publisher per simulator, serialized (raw) messages searched
for the largest passing size (typed ones measured once at the nodes' size). split and
robot_host have the same processes and topics, so one floor search serves both. The
targets (issue 15), each a ratio within this run: robot_host's N ≥ 0.6 × its floor's N,
robot_host's CPU per robot ≤ 3 × the floor's, and one process per node N ≥ 0.6 × its floor's.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

from common import save  # noqa: E402
from scale_harness import (LATE_MS, LATE_MS_TIGHT, LEAN_ARGS, PERIOD, Group,  # noqa: E402
                           analyse, cpu_s, env_for, host_cmd, lateness, machine_busy, passes,
                           rss_kib, search)
import scale_report  # noqa: E402

#: the modes whose robot nodes share one process, with the simulators elsewhere
TWO_PROCESS = ("split", "robot_host")


# ------------------------------------------------------------------ one run
def run_once(mode: str, n: int, motion: float, work: Path, domain: int,
             executor: str = "events", lean: bool = True) -> dict:
    """One convoy of ``n`` robots in ``mode``, ``motion`` wall seconds of trajectory;
    returns the figures."""
    tag = f"{mode}_{n}_{executor}_{'lean' if lean else 'default'}_{int(time.time())}"
    logdir = work / tag
    logdir.mkdir(parents=True)
    g = Group(logdir, env_for(domain))
    opts = (LEAN_ARGS if lean else []) + ["--executor", executor]
    settle = 2.0
    load0 = machine_busy()
    t_wall0 = time.monotonic()
    try:
        if mode != "multi":
            wait = 3.0 if mode == "single" else 5.0
            meter = logdir / "meter.npz"
            if mode in TWO_PROCESS:
                # robot_host: the trajectory with the simulators, held until the robots are up
                traj = (["--wait-start", "-1"] if mode == "robot_host"
                        else ["--no-with-trajectory"])
                g.start("sims", host_cmd(n, "--sims-only", *traj, *opts))
                if g.wait_ready(["sims"], time.monotonic() + 120 + 1.0 * n):
                    raise RuntimeError(f"simulators not up: {g.log('sims')[-2000:]}")
            extra = {"single": ["--with-sim"], "split": [],
                     "robot_host": ["--robot-host", "--no-with-trajectory"]}[mode]
            g.start("host", host_cmd(n, *extra, "--wait-start", str(wait),
                                     "--duration", str(wait + motion + 1.0),
                                     "--meter", str(meter), *opts))
            missing = g.wait_ready(["host"], time.monotonic() + 120 + 1.0 * n)
            if missing:
                raise RuntimeError(f"host not up: {g.log('host')[-2000:]}")
            t_ready = time.time()
            if mode == "robot_host":
                _start_trajectory(g, t_ready + wait)
            robots_pids, sims_pids = ["host"], (["sims"] if mode in TWO_PROCESS else [])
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
            robots_pids = [f"robot{j}" for j in range(n)]
            sims_pids = [f"sim{j}" for j in range(n)]
        pids = {k: p.pid for k, p in g.procs.items()}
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
        if mode != "multi":
            codes = {"host": g.procs["host"].wait(timeout=60 + 0.5 * n)}
            if mode in TWO_PROCESS:
                codes.update(g.stop(["sims"], timeout=30))
        else:
            codes = g.stop(robots_pids, timeout=30 + n)
            codes.update(g.stop(sims_pids + ["trajectory"], timeout=30))
        bad = {k: c for k, c in codes.items() if c != 0}
        res = analyse(meters, t_from, min(t_to, w1))
        if mode == "robot_host" and "bench_start: True" not in g.log("start"):
            bad["trajectory start"] = g.log("start")[-300:]
    finally:
        g.kill_all()
    win = w1 - w0
    robot_cpu = sum(c1[k] - c0[k] for k in robots_pids) / win * 100.0
    sim_cpu = sum(c1[k] - c0[k] for k in sims_pids) / win * 100.0
    robot_rss = sum(max(rss[k]) for k in robots_pids)
    sim_rss = sum(max(rss[k]) for k in sims_pids)
    out = {"mode": mode, "n": n, "executor": executor, "lean": lean, "motion_s": motion,
           "window_s": round(win, 2), "loadavg_before": load0, "loadavg_after": machine_busy(),
           "wall_s": round(time.monotonic() - t_wall0, 1), "exit_codes_nonzero": bad,
           **{k: v for k, v in res.items() if k != "per_robot"},
           "cpu_pct_per_robot": (robot_cpu + sim_cpu) / n,
           "cpu_pct_total": robot_cpu + sim_cpu,
           "rss_mib_per_robot": (robot_rss + sim_rss) / 1024 / n,
           "rss_mib_total": (robot_rss + sim_rss) / 1024}
    out["pass_lateness"] = passes(out)
    if mode != "single":
        out.update({"cpu_pct_robot_process": robot_cpu / n, "cpu_pct_sim_process": sim_cpu / n,
                    "rss_mib_robot_process": robot_rss / 1024 / n,
                    "rss_mib_sim_process": sim_rss / 1024 / n})
    out["worst_robots"] = sorted(res["per_robot"].items(),
                                 key=lambda kv: -(kv[1]["late"] + kv[1]["missed"]))[:3]
    print(f"  {mode:10s} N={n:3d} {executor:6s} {'lean' if lean else 'default'}: "
          f"> {LATE_MS:g} ms {out['late_pct']:6.2f} %, > {LATE_MS_TIGHT:g} ms "
          f"{out['late_tight_pct']:6.2f} % of {out['commands']}, missed {out['missed']}; "
          f"median {out['median_ms']:.2f} ms, p99 {out['p99_ms']:.2f} ms; max final RMS |x~| "
          f"{out['max_final_rms_err'] * 100:.2f} cm; CPU {out['cpu_pct_per_robot']:.1f} %/robot, "
          f"RSS {out['rss_mib_per_robot']:.1f} MiB/robot; load {load0:.2f}; "
          f"{out['wall_s']:.0f} s wall" + (f"; nonzero exits {bad}" if bad else ""), flush=True)
    return out


def _start_trajectory(g: Group, at: float) -> None:
    """robot_host mode: the trajectory (in the simulators' process, held at its first
    point) is started by its ``~/start`` service at epoch ``at``, as the convoy runner
    starts it."""
    code = ("import sys, time, rclpy; from std_srvs.srv import Trigger; rclpy.init(); "
            "n = rclpy.create_node('bench_start'); "
            "c = n.create_client(Trigger, '/trajectory/start'); "
            "ok = c.wait_for_service(timeout_sec=60); "
            "time.sleep(max(0.0, float(sys.argv[1]) - time.time())); "
            "f = c.call_async(Trigger.Request()); "
            "rclpy.spin_until_future_complete(n, f, timeout_sec=30); "
            "print('bench_start:', ok and f.result() is not None and f.result().success)")
    g.start("start", [sys.executable, "-c", code, repr(at)])


# ------------------------------------------------------------------ the floor
FLOOR = HERE / "floor_relay.py"


def floor_once(mode: str, n: int, raw: bool, motion: float, work: Path, domain: int) -> dict:
    """The same topology as :func:`run_once` in ``mode`` with bare relays for the robot
    nodes and bare pose publishers for the simulators (``floor_relay.py``): what rclpy and
    Fast DDS alone cost on this machine, with no computation and no other topic."""
    kind = "raw" if raw else "typed"
    logdir = work / f"floor_{mode}_{n}_{kind}_{int(time.time())}"
    logdir.mkdir(parents=True)
    g = Group(logdir, env_for(domain))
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
        elif mode in TWO_PROCESS:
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
    missed = 0
    for k in relays:
        r = res.get(k, {})
        if "expected" in r:
            lat_l += r["lat_s"]
            missed += r["missed"]
        else:                       # no figures from it: every tick it owed is missed
            missed += int((1 if mode == "multi" else n) * motion / PERIOD)
    cpu_r = sum(res[k].get("cpu_pct", 0.0) for k in relays if k in res)
    cpu_s_ = sum(res[k].get("cpu_pct", 0.0) for k in sims if k in res)
    rss = sum(res[k]["rss_mib"] for k in res)
    out = {"mode": mode, "n": n, "kind": kind, "window_s": motion, "loadavg_before": load0,
           "loadavg_after": machine_busy(),
           "wall_s": round(time.monotonic() - t_wall0, 1), "exit_codes_nonzero": bad,
           **lateness(np.array(lat_l) * 1e3, missed),
           "cpu_pct_per_robot": (cpu_r + cpu_s_) / n, "cpu_pct_relays_per_robot": cpu_r / n,
           "cpu_pct_total": cpu_r + cpu_s_, "rss_mib_per_robot": rss / n}
    out["pass_lateness"] = passes(out)
    print(f"  floor {mode:10s} N={n:3d} {kind:5s}: > {LATE_MS:g} ms {out['late_pct']:6.2f} %, "
          f"> {LATE_MS_TIGHT:g} ms {out['late_tight_pct']:6.2f} % of {out['commands']}, "
          f"missed {missed}; median {out['median_ms']:.2f} ms, p99 {out['p99_ms']:.2f} ms; "
          f"CPU {out['cpu_pct_per_robot']:.2f} %/robot ({out['cpu_pct_total']:.0f} % in all); "
          f"load {load0:.2f}; {out['wall_s']:.0f} s wall"
          + (f"; nonzero exits {bad}" if bad else ""), flush=True)
    return out


# ------------------------------------------------------------------ the benchmark
#: per mode: first size of the search, its cap, its time budget [s] (once a size passed)
SEARCH = {"single": (8, 128, 150), "split": (8, 128, 150), "robot_host": (8, 128, 150),
          "multi": (4, 64, 200)}
#: sizes a confirmation tries before the mode is reported as passing none
CONFIRM_TRIES = 4
#: the floor's topology for each mode (split and robot_host have the same one)
FLOOR_OF = {"single": "single", "split": "split", "robot_host": "split", "multi": "multi"}


def confirm(mode: str, best: int, motion: float, work: Path, domain: int, t0: float,
            runs: list[dict]) -> tuple[int, dict | None]:
    """The largest size from ``best`` down (× 0.8 each time, at most
    :data:`CONFIRM_TRIES` sizes) that passes a run long enough to form: (size or 0, the
    last run)."""
    n, run = best, None
    for _ in range(CONFIRM_TRIES):
        run = run_once(mode, n, max(motion, 1.3 * n + 20.0), work, domain)
        runs.append(run)
        if run["pass_lateness"] and run["formed"]:
            return n, run
        n = int(n * 0.8)
        if n < 1 or time.monotonic() - t0 > 40 * 60:
            break
    return 0, run


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="short runs (development)")
    ap.add_argument("--modes", default="single,split,robot_host,multi")
    ap.add_argument("--domain", type=int, default=None,
                    help="ROS_DOMAIN_ID (default: a free one in 1..100, convoy/domains.py)")
    a = ap.parse_args(argv)
    if a.domain is None:
        from formation_ros.convoy.domains import reserve
        lease = reserve()             # held until exit
        a.domain = lease.domain
    motion = 12.0 if a.quick else 20.0
    floor_motion = 8.0 if a.quick else 15.0
    work = Path(tempfile.mkdtemp(prefix="bench-scale-"))
    t0 = time.monotonic()
    print(f"scale: logs in {work}; ROS_DOMAIN_ID={a.domain}", flush=True)
    # baseline in the same run: the stock SingleThreadedExecutor and the default load
    # against the executor and settings used for the search, at a small size
    baseline = [run_once("single", 10, motion, work, a.domain, executor=ex, lean=lean)
                for ex, lean in (("single", False), ("events", True))]
    modes = a.modes.split(",")
    results = {}
    for mode in modes:
        start, cap, budget = SEARCH[mode]
        best, runs = search(lambda k, m=mode: run_once(m, k, motion, work, a.domain),
                            start, cap, budget, mode)
        n, c = confirm(mode, best, motion, work, a.domain, t0, runs) if best else (0, None)
        results[mode] = {"largest": n, "confirm": c, "runs": runs}
    floors = {}
    for mode in dict.fromkeys(FLOOR_OF[m] for m in modes):
        at = max([results[m]["largest"] for m in modes if FLOOR_OF[m] == mode] + [1])
        typed = floor_once(mode, at, False, floor_motion, work, a.domain)
        start = {"single": 40, "split": 32, "multi": 16}[mode]
        best, runs = search(lambda k, m=mode: floor_once(m, k, True, floor_motion, work,
                                                         a.domain),
                            start, 256, 300, f"floor {mode}")
        floors[mode] = {"typed_at_nodes_n": typed, "raw_runs": runs, "raw_largest": best}
    for mode, r in results.items():
        r["floor"] = FLOOR_OF[mode]
    targets = scale_report.targets(results, floors)
    wall = time.monotonic() - t0
    md = scale_report.markdown(results, floors, targets, baseline, wall)
    print("\n".join(md))
    save("scale", {"command": "python bench/bench_scale.py" + (" --quick" if a.quick else ""),
                   "definition": __doc__, "late_ms": LATE_MS, "late_ms_tight": LATE_MS_TIGHT,
                   "period_s": PERIOD, "baseline": baseline, "results": results,
                   "floors": floors, "targets": targets, "wall_s": wall, "markdown": md})
    return 0


if __name__ == "__main__":
    sys.exit(main())
