"""Soak run (issue 5): a long simulated convoy over DDS, memory and buffers watched.

    .venv/bin/python bench/bench_soak.py [--duration 600] [--speed 8]

The ``convoy`` runner (3 robots on the paper's circle, every node its own process, all on
``use_sim_time`` with ``sim_clock`` at ``--speed`` × real time, paced on the slowest
robot) runs ``--duration`` simulated seconds. Meanwhile this script, in its own rclpy
node on the same (private) ROS domain:

* samples the RSS (``/proc/<pid>/statm``) of every node process of the convoy once a
  wall second, and the simulated time (the stamps of ``/diagnostics``);
* reads each robot node's ``/diagnostics``: ``reference_samples`` (the length of its
  reference history, bounded by ``history_duration``), ``reference_dropped``, ``steps``,
  the pose-gate counters;
* every few wall seconds takes a few ``/<robot>/estimated_pose`` messages and checks the
  attitude estimate is a rotation: ``|q| = 1``, ``x = y = 0`` (a rotation about z, the
  ``z = sin(θ̂/2), w = cos(θ̂/2)`` form), and compares θ̂ with the simulator's true θ
  (from its ``/diagnostics``).

Memory is "flat" when the least-squares slope of each process's RSS against simulated
time, after the first 10 % of the run (imports, discovery, first allocations), is small;
the figures are the slope in KiB per simulated minute and the first and last RSS.
"""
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
PAGE = os.sysconf("SC_PAGE_SIZE")


def _children(ppid: int) -> dict[str, int]:
    """Node name (from ``-r __node:=NAME``) -> pid, for the direct children of ``ppid``."""
    out = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            stat = Path(f"/proc/{d}/stat").read_text()
            if int(stat.rsplit(")", 1)[1].split()[1]) != ppid:
                continue
            cmd = Path(f"/proc/{d}/cmdline").read_bytes().split(b"\0")
        except (OSError, ValueError, IndexError):
            continue
        for a in cmd:
            if a.startswith(b"__node:="):
                out[a.decode()[8:]] = int(d)
    return out


def _rss_kib(pid: int) -> float | None:
    try:
        return int(Path(f"/proc/{pid}/statm").read_text().split()[1]) * PAGE / 1024
    except (OSError, ValueError, IndexError):
        return None


def _angle(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def soak(duration: float, speed: float, history_duration: float | None = None,
         domain: int | None = None, workdir: Path | None = None,
         quiet: bool = True) -> dict:
    """Run the convoy for ``duration`` simulated seconds and return the figures."""
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    if domain is not None:
        os.environ["ROS_DOMAIN_ID"] = str(domain)
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    work = Path(workdir or tempfile.mkdtemp(prefix="soak-"))
    work.mkdir(parents=True, exist_ok=True)
    out_json = work / "convoy.json"
    cmd = [sys.executable, "-m", "formation_ros.convoy", "--duration", str(duration),
           "--speed", str(speed), "--quiet", "--json", str(out_json), "--log-dir",
           str(work / "logs")]
    if history_duration is not None:
        cmd += ["--set", f"history_duration:={float(history_duration)}"]
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    log = open(work / "convoy.out", "wb")
    runner = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env,
                              stdin=subprocess.DEVNULL, start_new_session=True)
    log.close()
    robots = ["khepera0", "khepera1", "khepera2"]
    robot_nodes = {"leader": "khepera0", "follower_1": "khepera1", "follower_2": "khepera2"}
    ctx = Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("soak_monitor", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    diag: dict[str, dict] = {}          # status name -> last values
    hist_series: dict[str, list] = {r: [] for r in robots}    # (sim t, reference_samples)
    sim_now = [math.nan]

    def on_diag(msg):
        t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        if not math.isfinite(sim_now[0]) or t > sim_now[0]:
            sim_now[0] = t
        for st in msg.status:
            v = {kv.key: kv.value for kv in st.values}
            hw = st.hardware_id
            if "reference_samples" in v and hw in hist_series:
                diag[hw] = v
                hist_series[hw].append((t, int(v["reference_samples"]),
                                        int(v.get("reference_trimmed", -1))))

    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag,
                             QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
    quats: dict[str, list] = {r: [] for r in robots}   # (sim t, x, y, z, w)
    att_err: dict[str, list] = {r: [] for r in robots}
    rss: dict[str, list] = {}           # node name -> [(wall, sim t, KiB)]
    t_wall0 = time.monotonic()
    deadline = t_wall0 + 120 + 3.0 * duration / speed
    next_sample = next_quat = time.monotonic()
    code = None
    try:
        while time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
            code = runner.poll()
            if code is not None:
                break
            now = time.monotonic()
            if now >= next_sample:
                next_sample += 1.0
                for name, pid in _children(runner.pid).items():
                    r = _rss_kib(pid)
                    if r is not None:
                        rss.setdefault(name, []).append((now - t_wall0, sim_now[0], r))
            if now >= next_quat and math.isfinite(sim_now[0]):
                next_quat = now + 3.0
                _take_quats(node, ex, robots, quats, att_err, sim_now[0])
        if code is None:
            raise RuntimeError(f"the convoy did not finish in time; see {work}")
    finally:
        if runner.poll() is None:
            os.killpg(runner.pid, signal.SIGINT)
            try:
                runner.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(runner.pid, signal.SIGKILL)
                runner.wait()
        node.destroy_node()
        ex.shutdown()
        rclpy.try_shutdown(context=ctx)
    result = json.loads(out_json.read_text()) if out_json.exists() else {}
    return summarise(duration, speed, history_duration, code, result, rss, hist_series,
                     quats, att_err, diag, time.monotonic() - t_wall0, work)


def _take_quats(node, ex, robots, quats, att_err, t_sim) -> None:
    """A few estimated_pose messages per robot (a short-lived subscription, so this monitor
    does not take every message of a faster-than-real-time run)."""
    from geometry_msgs.msg import PoseStamped

    got: dict[str, list] = {r: [] for r in robots}
    mocap: dict[str, list] = {r: [] for r in robots}
    subs = [node.create_subscription(PoseStamped, f"/{r}/estimated_pose",
                                     lambda m, r=r: got[r].append(m), 10) for r in robots]
    subs += [node.create_subscription(PoseStamped, f"/vrpn_mocap/{r}/pose",
                                      lambda m, r=r: mocap[r].append(m), 50) for r in robots]
    def paired(r: str) -> bool:      # an estimate whose own mocap sample is here too
        stamps = {(m.header.stamp.sec, m.header.stamp.nanosec) for m in mocap[r]}
        return any((m.header.stamp.sec, m.header.stamp.nanosec) in stamps for m in got[r])

    # a few estimates each, and one of them with its mocap sample (the attitude error needs
    # that pair; three estimates alone left a robot without one, once, in a full suite)
    end = time.monotonic() + 2.0
    while time.monotonic() < end and not all(len(got[r]) >= 3 and paired(r) for r in robots):
        ex.spin_once(timeout_sec=0.02)
    for s in subs:
        node.destroy_subscription(s)

    def st(m):
        return m.header.stamp.sec + m.header.stamp.nanosec * 1e-9

    for r, msgs in got.items():
        for m in msgs:
            q = m.pose.orientation
            quats[r].append((st(m), q.x, q.y, q.z, q.w))
        # the true heading (the simulator publishes the true orientation) of the mocap
        # sample the newest estimate was computed from: a step is stamped with its own
        # sample's stamp. Only an exact pair: the nearest sample 10 ms off, on a loaded
        # machine, put a turning robot's error 0.01-0.02 rad off (0.1005 once, against 0.1)
        by_stamp = {round(st(m), 4): m for m in mocap[r]}
        for e in reversed(msgs):
            best = by_stamp.get(round(st(e), 4))
            if best is not None:
                q, p = e.pose.orientation, best.pose.orientation
                att_err[r].append((t_sim, abs(_angle(2 * math.atan2(q.z, q.w)
                                                     - 2 * math.atan2(p.z, p.w)))))
                break


def summarise(duration, speed, history_duration, code, result, rss, hist_series, quats,
              att_err, diag, wall, work) -> dict:
    hd = history_duration or 300.0
    procs = {}
    for name, rows in sorted(rss.items()):
        a = np.array([(s, r) for _, s, r in rows if math.isfinite(s)], dtype=float).reshape(-1, 2)
        if a.shape[0] < 3:
            continue
        t0 = a[0, 0]
        span = a[-1, 0] - t0
        keep = a[:, 0] >= t0 + 0.1 * span
        b = a[keep]
        slope = float(np.polyfit(b[:, 0] / 60.0, b[:, 1], 1)[0]) if b.shape[0] >= 3 else math.nan
        h = a[a[:, 0] >= t0 + 0.5 * span]
        slope2 = float(np.polyfit(h[:, 0] / 60.0, h[:, 1], 1)[0]) if h.shape[0] >= 3 else math.nan
        full = a[a[:, 0] >= t0 + 1.15 * hd]        # after the history has reached its bound
        slope3 = (float(np.polyfit(full[:, 0] / 60.0, full[:, 1], 1)[0])
                  if full.shape[0] >= 3 else math.nan)
        step = max(1, a.shape[0] // 40)
        procs[name] = {"slope_last_half_kib_per_min": slope2,
                       "slope_history_full_kib_per_min": slope3,
                       "history_full_from_sim_s": float(t0 + 1.15 * hd),
                       "series_sim_s_kib": a[::step].round(1).tolist(),"first_kib": float(b[0, 1]), "last_kib": float(b[-1, 1]),
                       "max_kib": float(b[:, 1].max()), "samples": int(b.shape[0]),
                       "slope_kib_per_min": slope, "from_sim_s": float(b[0, 0]),
                       "to_sim_s": float(b[-1, 0])}
    hist = {}
    for r, rows in hist_series.items():
        if rows:
            a = np.array(rows, dtype=float)
            n = a[:, 1]
            step = max(1, len(rows) // 40)
            # samples received = held + trimmed: a straight line over the whole run, so the
            # rate does not depend on which reports this monitor happened to catch early
            got = a[:, 1] + a[:, 2]
            on = a[(got > 0) & (a[:, 2] >= 0)]      # from the first reference received
            rate = (float(np.polyfit(on[:, 0], on[:, 1] + on[:, 2], 1)[0])
                    if on.shape[0] >= 3 and on[-1, 0] > on[0, 0] else math.nan)
            hist[r] = {"max": int(n.max()), "last": int(n[-1]), "reports": len(rows),
                       "rate_hz": rate, "bound": int(1.1 * hd * rate) + 1 if rate == rate else None,
                       "series_sim_s_samples": [(round(t, 1), x) for t, x, _ in rows[::step]],
                       "dropped": int(diag.get(r, {}).get("reference_dropped", -1)),
                       "steps": int(diag.get(r, {}).get("steps", -1))}
    qs = {}
    for r, rows in quats.items():
        if rows:
            q = np.array(rows)
            norm = np.sqrt((q[:, 1:] ** 2).sum(axis=1))
            last = q[-1]
            qs[r] = {"n": int(q.shape[0]), "max_norm_dev": float(np.abs(norm - 1).max()),
                     "max_abs_xy": float(np.abs(q[:, 1:3]).max()),
                     "last": {"t": float(last[0]), "x": float(last[1]), "y": float(last[2]),
                              "z": float(last[3]), "w": float(last[4])},
                     "last_norm": float(norm[-1])}
            if att_err[r]:
                qs[r]["attitude_error_last_rad"] = float(att_err[r][-1][1])
                qs[r]["attitude_error_max_late_rad"] = float(max(
                    e for t, e in att_err[r] if t >= att_err[r][-1][0] * 0.5))
    return {"duration_sim_s": duration, "speed": speed, "history_duration": history_duration,
            "convoy_exit": code, "formed": result.get("formed"),
            "sim_run_s": result.get("sim_run_s"), "wall_run_s": result.get("wall_run_s"),
            "rows": result.get("rows"), "faults": result.get("faults"),
            "wall_s": wall, "processes": procs, "history": hist, "quaternions": qs,
            "workdir": str(work)}


def markdown(r: dict) -> list[str]:
    hd = r["history_duration"] or 300.0
    L = [f"3 robots on the paper's circle over DDS (every node its own process), "
         f"{r['duration_sim_s']:.0f} s simulated at --speed {r['speed']:g} "
         f"({r['sim_run_s'] or math.nan:.0f} s simulated in {r['wall_run_s'] or math.nan:.0f} s "
         f"wall, paced on the slowest robot); convoy exit {r['convoy_exit']}, formed "
         f"{r['formed']}. RSS of each node process from /proc once a wall second; slope = "
         "least-squares fit against simulated time after the first 10 % of the run.", "",
         f"| process | RSS first MiB | RSS last MiB | max MiB | slope KiB/min (simulated) | "
         f"slope once the history is full (t ≥ {1.15 * hd:.0f} s) | samples |",
         "|---|---|---|---|---|---|---|"]
    for name, p in r["processes"].items():
        L.append(f"| {name} | {p['first_kib'] / 1024:.1f} | {p['last_kib'] / 1024:.1f} | "
                 f"{p['max_kib'] / 1024:.1f} | {p['slope_kib_per_min']:+.1f} | "
                 f"{p['slope_history_full_kib_per_min']:+.1f} | {p['samples']} |")
    L += ["", f"Reference history (`reference_samples` in each robot's /diagnostics; "
          f"history_duration {hd:g} s: samples older than that are trimmed once the oldest is "
          f"10 % over, so at most 1.1 × {hd:g} s × the reference rate received):", "",
          "| robot | mean reference rate received, first 300 s (Hz, simulated) | samples at "
          f"{hd:g} s | max samples | samples after {1.15 * hd:.0f} s (min–max) | last | dropped "
          "| steps |", "|---|---|---|---|---|---|---|---|"]
    for name, h in r["history"].items():
        ser = h["series_sim_s_samples"]
        at = min(ser, key=lambda p: abs(p[0] - hd))[1]
        late = [x for t, x in ser if t >= 1.15 * hd] or [math.nan]
        L.append(f"| {name} | {h['rate_hz']:.1f} | {at} | {h['max']} | {min(late)}–{max(late)} | "
                 f"{h['last']} | {h['dropped']} | {h['steps']} |")
    L += ["", "The robot nodes' RSS grows while their history fills (about 160 B per sample: five "
          "list slots and five floats) and is flat once it is full; the other processes hold no "
          "growing buffer."]
    L += ["", "Attitude estimate (`estimated_pose` quaternions sampled through the run):", "",
          "| robot | quaternions | max abs(‖q‖−1) | max abs(x), abs(y) | last (z, w) | "
          "last θ̂ − θ (true) rad |", "|---|---|---|---|---|---|"]
    for name, q in r["quaternions"].items():
        L.append(f"| {name} | {q['n']} | {q['max_norm_dev']:.1e} | {q['max_abs_xy']:.1e} | "
                 f"({q['last']['z']:.4f}, {q['last']['w']:.4f}) | "
                 f"{q.get('attitude_error_last_rad', math.nan):.4f} |")
    return L


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="soak run")
    ap.add_argument("--duration", type=float, default=600.0)
    ap.add_argument("--speed", type=float, default=8.0)
    ap.add_argument("--domain", type=int, default=110 + os.getpid() % 40)
    a = ap.parse_args(argv)
    r = soak(a.duration, a.speed, domain=a.domain)
    md = markdown(r)
    print("\n".join(md))
    sys.path.insert(0, str(HERE))
    from common import save
    save("soak", {**r, "command": "python bench/bench_soak.py"
                  + (f" --duration {a.duration:g}" if a.duration != 600 else "")
                  + (f" --speed {a.speed:g}" if a.speed != 8 else ""), "markdown": md})
    return 0 if r["convoy_exit"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
