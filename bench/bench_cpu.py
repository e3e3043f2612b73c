"""CPU per robot at a fixed convoy size, robust to other people's load (issue 15).

    .venv/bin/python bench/bench_cpu.py [--n 8] [--window 10] [--rounds 2]
        [--base GIT_REF] [--variants nodes,raw,io]

Lateness-based size searches (``bench_scale.py``) are at the mercy of the machine's other
load; the CPU a process spends per control period much less. Each variant runs at the same
fixed N with its robots in one process and the pose sources in a second, and is measured
over the same wall window (utime + stime from /proc, ``scale_harness.cpu_s``), the
variants interleaved round by round (the order reversed every other round), or with
``--together`` run at the same time (each on its own ROS domain: the nodes variants, then
the floors), so that every variant of a group sees the same load from others:

* ``nodes``: ``robot_host``'s nodes (``host --robot-host --lean``, the EventsExecutor),
  simulators and trajectory in a second process, as bench_scale's robot_host mode;
  ``nodes@REF`` (with ``--base REF``): the same from the tree of git commit REF (its
  ``bench/host.py`` and package, exported with ``git archive``);
* ``raw``: the raw floor, ``floor_relay.py --raw`` (per robot one serialized pose in, one
  ``Twist`` out);
* ``io``: the follower I/O floor, ``io_floor.py`` (per robot the DDS traffic of a robot
  node, no computation); ``io_shared``: the same without a follower's subscriptions to its
  predecessor's pose and delay (``io_floor.py --shared``).

Figures per run: the robot process's CPU in % of one core per robot, the same per
command it sent (µs of CPU per robot per control period), and the commands against the
periods of the window. A run with fewer than :data:`VALID` of its periods commanded (its
robots stopped on stale inputs under the load: fault handling instead of control) is
reported but left out of the medians.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(ROOT))

from bench_scale import _start_trajectory  # noqa: E402
from common import save  # noqa: E402
from scale_harness import (LEAN_ARGS, PERIOD, Group, analyse, cpu_s, env_for,  # noqa: E402
                           host_cmd, machine_busy)

EXECUTOR = ["--executor", "events"]
VALID = 0.98        # share of the window's control periods a run must have commanded


def _window(g: Group, robot: str, sims: str, t_from: float, t_to: float) -> dict:
    """CPU seconds of the two processes over the wall window [t_from, t_to]."""
    while time.time() < t_from:
        time.sleep(0.02)
    pr, ps = g.procs[robot].pid, g.procs[sims].pid
    c0 = (cpu_s(pr), cpu_s(ps))
    w0 = time.time()
    while time.time() < t_to:
        time.sleep(0.02)
    c1 = (cpu_s(pr), cpu_s(ps))
    w1 = time.time()
    return {"window_s": w1 - w0, "cpu_robot_s": c1[0] - c0[0], "cpu_sims_s": c1[1] - c0[1],
            "w0": w0, "w1": w1}


def nodes_once(tree: Path, n: int, window: float, work: Path, domain: int, tag: str) -> dict:
    """robot_host's nodes from ``tree`` (its bench/host.py and package), simulators and
    trajectory from this tree."""
    logdir = work / f"{tag}_{int(time.time() * 1000)}"
    logdir.mkdir(parents=True)
    env = env_for(domain)
    g = Group(logdir, env)
    wait, settle = 4.0, 2.0
    meter = logdir / "meter.npz"
    try:
        g.start("sims", host_cmd(n, "--sims-only", "--wait-start", "-1", *LEAN_ARGS, *EXECUTOR))
        if g.wait_ready(["sims"], time.monotonic() + 120):
            raise RuntimeError(f"simulators not up: {g.log('sims')[-2000:]}")
        g.env = dict(env, PYTHONPATH=str(tree) + os.pathsep + env["PYTHONPATH"])
        argv = host_cmd(n, "--robot-host", "--no-with-trajectory", "--wait-start", str(wait),
                        "--duration", str(wait + settle + window + 1.0), "--meter", str(meter),
                        *LEAN_ARGS, *EXECUTOR)
        argv[1] = str(tree / "bench" / "host.py")
        g.start("host", argv)
        g.env = env
        if g.wait_ready(["host"], time.monotonic() + 120):
            raise RuntimeError(f"host not up: {g.log('host')[-2000:]}")
        start_at = time.time() + wait
        _start_trajectory(g, start_at)
        w = _window(g, "host", "sims", start_at + settle, start_at + settle + window)
        codes = {"host": g.procs["host"].wait(timeout=60)}
        codes.update(g.stop(["sims"]))
        res = analyse([meter], w["w0"], w["w1"])
        if "bench_start: True" not in g.log("start"):
            codes["trajectory start"] = g.log("start")[-300:]
    finally:
        g.kill_all()
    return _figures(tag, n, w, res["commands"], res["missed"], res["late_tight_pct"],
                    res["median_ms"], codes)


def floor_once(kind: str, n: int, window: float, work: Path, domain: int) -> dict:
    """``raw``: floor_relay.py --raw; ``io``: io_floor.py; relays in one process, pose
    publishers in another."""
    logdir = work / f"{kind}_{int(time.time() * 1000)}"
    logdir.mkdir(parents=True)
    g = Group(logdir, env_for(domain))
    go = logdir / "go"
    script = HERE / ("floor_relay.py" if kind == "raw" else "io_floor.py")
    extra = {"raw": ["--raw"], "io_shared": ["--shared"]}.get(kind, [])
    try:
        for role in ("sims", "robots"):
            g.start(role, [sys.executable, str(script), "--role", role, "--n", str(n),
                           "--go", str(go), "--out", str(logdir / f"{role}.json"),
                           *(extra if role == "robots" or kind == "raw" else [])])
        if g.wait_ready(["sims", "robots"], time.monotonic() + 120,
                        ready=lambda log: "floor: " in log and " up" in log):
            raise RuntimeError(f"floor not up: {g.log('robots')[-1000:]}")
        t0 = time.time() + 3.0          # discovery, then measure
        t1 = t0 + window
        go.with_suffix(".tmp").write_text(f"{t0!r} {t1!r}")
        go.with_suffix(".tmp").rename(go)
        w = _window(g, "robots", "sims", t0, t1)
        codes = {}
        for k in ("robots", "sims"):
            try:
                codes[k] = g.procs[k].wait(timeout=30)
            except subprocess.TimeoutExpired:
                codes[k] = None
        r = json.loads((logdir / "robots.json").read_text())
    finally:
        g.kill_all()
    lat = sorted(r["lat_s"])
    late = 100.0 * sum(1 for x in lat if x > 0.005) / len(lat) if lat else float("nan")
    med = 1e3 * statistics.median(lat) if lat else float("nan")
    return _figures(kind, n, w, len(lat), r["missed"], late, med, codes)


def _figures(variant: str, n: int, w: dict, commands: int, missed: int, late5: float,
             median_ms: float, codes: dict) -> dict:
    win = w["window_s"]
    out = {"variant": variant, "n": n, "window_s": round(win, 2), "load": machine_busy(),
           "cpu_pct_per_robot": 100.0 * w["cpu_robot_s"] / win / n,
           "cpu_pct_sims_per_robot": 100.0 * w["cpu_sims_s"] / win / n,
           "cpu_us_per_command": 1e6 * w["cpu_robot_s"] / commands if commands else float("nan"),
           "commands": commands, "periods": int(n * win / PERIOD), "missed": missed,
           "late_5ms_pct": late5, "median_ms": median_ms,
           "exit_codes_nonzero": {k: c for k, c in codes.items() if c != 0}}
    out["valid"] = commands >= VALID * out["periods"] and not out["exit_codes_nonzero"]
    print(f"  {variant:14s} N={n}: CPU {out['cpu_pct_per_robot']:.2f} %/robot "
          f"({out['cpu_us_per_command']:.0f} us/command), sims {out['cpu_pct_sims_per_robot']:.2f}"
          f" %/robot; commands {commands}/{out['periods']}, > 5 ms {late5:.1f} %, median "
          f"{median_ms:.2f} ms; load {out['load']:.2f}"
          + (f"; nonzero exits {out['exit_codes_nonzero']}" if out["exit_codes_nonzero"] else "")
          + ("" if out["valid"] else " (left out: too few commands)"), flush=True)
    return out


def export_tree(ref: str, dest: Path) -> Path:
    """The files of git commit ``ref`` under ``dest`` (git archive, no checkout)."""
    dest.mkdir(parents=True)
    arch = subprocess.run(["git", "archive", ref], cwd=ROOT, check=True, capture_output=True)
    subprocess.run(["tar", "-x", "-C", str(dest)], input=arch.stdout, check=True)
    return dest


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=8)
    ap.add_argument("--window", type=float, default=10.0, help="measured wall seconds per run")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--variants", default="nodes,raw,io")
    ap.add_argument("--base", default=None, help="git ref: also its nodes (nodes@REF)")
    ap.add_argument("--domain", type=int, default=None,
                    help="ROS_DOMAIN_ID (default: a free one in 1..100, convoy/domains.py)")
    ap.add_argument("--name", default="cpu", help="bench/results/<name>.json")
    ap.add_argument("--together", action="store_true",
                    help="each round: the nodes variants at the same time (one domain each), "
                    "then the floors at the same time: the same load for every variant")
    a = ap.parse_args(argv)
    from formation_ros.convoy.domains import reserve
    leases = [reserve() for _ in range(6 if a.together else 1)]    # held until exit
    domains = [a.domain] if a.domain is not None else [x.domain for x in leases]
    work = Path(tempfile.mkdtemp(prefix="bench_cpu_"))
    variants = a.variants.split(",")
    trees = {"nodes": ROOT}
    if a.base:
        trees[f"nodes@{a.base}"] = export_tree(a.base, work / "base")
        variants.insert(0, f"nodes@{a.base}")
    t_start = time.monotonic()
    runs = []

    def one(v: str, r: int, domain: int) -> None:
        try:
            if v in trees:
                res = nodes_once(trees[v], a.n, a.window, work, domain, v)
            else:
                res = floor_once(v, a.n, a.window, work, domain)
        except Exception as e:  # noqa: BLE001 - one failed run is reported, not fatal
            print(f"  {v}: failed: {e}", flush=True)
            return
        res["round"] = r
        runs.append(res)

    for r in range(a.rounds):
        order = variants if r % 2 == 0 else variants[::-1]
        print(f"round {r + 1}/{a.rounds}: {', '.join(order)}", flush=True)
        if not a.together:
            for v in order:
                one(v, r, domains[0])
            continue
        for group in ([v for v in order if v in trees], [v for v in order if v not in trees]):
            threads = [threading.Thread(target=one, args=(v, r, domains[k % len(domains)]))
                       for k, v in enumerate(group)]
            for t in threads:
                t.start()
            for t in threads:
                t.join()
    med = {}
    for v in variants:
        rs = [x for x in runs if x["variant"] == v and x["valid"]]
        if rs:
            med[v] = {k: statistics.median(x[k] for x in rs)
                      for k in ("cpu_pct_per_robot", "cpu_us_per_command",
                                "cpu_pct_sims_per_robot")}
            med[v]["runs"] = len(rs)
    print(f"median over rounds (N = {a.n}, {a.window:g} s windows), robot process:")
    for v, m in med.items():
        ratio = {f: m["cpu_pct_per_robot"] / med[f]["cpu_pct_per_robot"]
                 for f in ("raw", "io") if f in med}
        print(f"  {v:14s} {m['cpu_pct_per_robot']:.2f} %/robot, {m['cpu_us_per_command']:.0f} "
              f"us/command ({m['runs']} runs)" + "".join(f"; x{x:.2f} {f}" for f, x in ratio.items()))
    path = save(a.name, {"command": " ".join(sys.argv), "n": a.n, "window_s": a.window,
                         "together": a.together,
                         "runs": runs, "median": med,
                         "wall_s": round(time.monotonic() - t_start, 1)})
    print(f"wrote {path}; {time.monotonic() - t_start:.0f} s wall")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
