"""BENCHMARKS.md from bench/results/*.json (called by run_all.py)."""
from __future__ import annotations

import json
import statistics
from pathlib import Path

HERE = Path(__file__).resolve().parent
OUT = HERE.parent / "BENCHMARKS.md"


def _load(name: str) -> dict | None:
    p = HERE / "results" / f"{name}.json"
    return json.loads(p.read_text()) if p.exists() else None


def _machine(r: dict) -> str:
    m = r["machine"]
    load = m.get("load average (1, 5, 15 min)")
    load = f", load average {load} at the end" if load else ""
    return (f"*{m['cores']} cores, {m['cpu']}, Python {m['python']}, {m['date']}, commit "
            f"{m['commit']}{load}; command `{r.get('command', '?')}`*")


def _ok(flag: bool) -> str:
    return "met" if flag else "**missed**"


def tick(r: dict) -> list[str]:
    f, e, n = r["float"], r["empty"], r["numpy"]
    return [
        "## Per-tick cost of one robot",
        _machine(r), "",
        "One follower's full control tick: velocity observer (28) on the new sample, attitude "
        "observer (8), delay (19), reference lookup at t − τ (Hermite interpolation in the "
        "history), controller (24) and saturation. Baseline in the same run: the same calls with "
        f"empty bodies. {r['samples']}; `perf_counter_ns`; median of the repeats.", "",
        "| variant | µs per tick | vs. empty |", "|---|---|---|",
        f"| empty bodies (call overhead) | {e['median']:.2f} | 1.0× |",
        f"| **plain floats (used)** | **{f['median']:.2f}** | {r['ratio_float_to_empty']:.1f}× |",
        f"| numpy, same core with `xp=numpy` on single values | {n['median']:.2f} | "
        f"{n['median'] / e['median']:.1f}× |", "",
        f"Target ≤ {r['target_us']:g} µs: {_ok(r['meets_target'])}. Plain floats are "
        f"{r['ratio_numpy_to_float']:.1f}× faster than numpy for 2-vectors (a β update: "
        f"{r['vec2_floats']['median'] * 1000:.0f} ns with floats, {r['vec2_numpy']['median'] * 1000:.0f} ns "
        "with numpy arrays of shape (2,)), so the nodes run on floats; numpy is used where it wins, "
        "across many runs at once (below).", ""]


def offline(r: dict) -> list[str]:
    a, b, c = r["three_robots_60s"], r["fifty_robots_60s"], r["batch_1000_runs"]
    return [
        "## Offline simulation speed (no DDS)",
        _machine(r), "",
        "The paper's experiment (circle, leader + 2 followers, 60 s, 20 ms control, Table 1 gains) "
        "through the same core the nodes run; wall time of `simulate()`, median of 7 after a "
        "warm-up. The batch runs 1000 seeded three-robot experiments in lock-step on numpy arrays "
        "through the same classes (`xp=numpy`); `test_core_batch.py` checks it reproduces single "
        "runs to 1e-9.", "",
        "| run | wall time | × real time | target | |", "|---|---|---|---|---|",
        f"| 3 robots, 60 s | {a['median'] * 1000:.1f} ms | {a['realtime_factor']:.0f}× | ≤ 120 ms | {_ok(a['median'] <= 0.12)} |",
        f"| 50 robots, 60 s | {b['median']:.2f} s | {b['realtime_factor']:.0f}× | ≥ 20× | {_ok(b['realtime_factor'] >= 20)} |",
        f"| 1000 × 3 robots, 60 s, numpy batch | {c['median']:.2f} s | {60000 / c['median']:.0f}× | ≤ 30 s | {_ok(c['median'] <= 30)} |",
        "", f"The batch is {c['speedup_vs_sequential']:.0f}× faster than 1000 single runs one after the other.", ""
    ] + _offline_baselines(r)


def _offline_baselines(r: dict) -> list[str]:
    """The same-run baselines of bench_offline: the machine probe and ``--against``."""
    out = []
    q = r.get("probe")
    if q:
        out += [f"Machine probe in the same run (a fixed pure-Python loop of float arithmetic and "
                f"`math` calls that no code here changes, timed before each 3-robot repeat): "
                f"{q['median'] * 1000:.1f} ms; the 3-robot run is {q['three_robots_vs_probe']:.2f}× "
                "the probe. A slower machine moves both; slower code moves the ratio.", ""]
    x = r.get("against")
    if x:
        out += [f"Regression check, interleaved in the same run: the 3-robot run of revision "
                f"`{x['rev']}` took {x['median'] * 1000:.1f} ms (median of {x['n']}); this code is "
                f"{x['ratio']:.3f}× it.", ""]
    a, b = r["three_robots_60s"], r["fifty_robots_60s"]
    missed = []
    if a["median"] > a["target_s"]:
        missed.append(f"the 3-robot run took {a['median'] * 1000:.1f} ms against "
                      f"{a['target_s'] * 1000:.0f} ms")
    if b["realtime_factor"] < b["target_factor"]:
        missed.append(f"the 50-robot run ran at {b['realtime_factor']:.1f}× real time against "
                      f"{b['target_factor']:.0f}×")
    if missed:
        why = (f" The code of `{x['rev']}` is as slow in this run ({x['median'] * 1000:.1f} ms for "
               "3 robots, the same core code paths), so the misses are this machine's speed "
               "today, not a change in the code." if x and x["ratio"] < 1.1 else "")
        out += [f"Missed: {'; '.join(missed)}.{why}", ""]
    return out


def latency(r: dict) -> list[str]:
    lines = ["## Latency: mocap sample to command over DDS", _machine(r), "",
             "The harness publishes `PoseStamped` at 100 Hz (for the follower, its own and its "
             "predecessor's rigid bodies in one burst, alternating which comes first, and the "
             "predecessor's delay 1 ms later), the reference at 50 Hz 5 ms out of phase with the "
             "mocap, and timestamps each publish and each "
             "`Twist` received with `perf_counter_ns`; a command is matched to the last pose "
             "published before it. Baseline: a bare rclpy relay (pose in, Twist out, no computation, "
             "same QoS, same executor), measured before and after the nodes. Nodes and relay spin in "
             "rclpy's EventsExecutor (the default; with the SingleThreadedExecutor the same harness "
             "measured the leader at 1.6x and the follower at 2.5x the relay).", "",
             "| process | median µs | p99 µs | commands | median vs relay | p99 vs relay | |",
             "|---|---|---|---|---|---|---|"]
    for k in ("relay_before", "relay_after", "leader", "follower"):
        x = r[k]
        if k.startswith("relay"):
            lines.append(f"| bare relay ({k.split('_')[1]}) | {x['median_us']:.0f} | {x['p99_us']:.0f} | {x['n']} | | | |")
        else:
            lines.append(f"| {k} | {x['median_us']:.0f} | {x['p99_us']:.0f} | {x['n']} | "
                         f"{x['median_ratio']:.2f}× | {x['p99_ratio']:.2f}× | {_ok(x['meets_target'])} |")
    base = (r["relay_before"]["median_us"] + r["relay_after"]["median_us"]) / 2
    gap = {k: r[k]["median_us"] - base for k in ("leader", "follower")}
    missed = [k for k in ("leader", "follower") if not r[k]["meets_target"]]
    lines += ["", "Targets: median within 1.3× and p99 within 2× of the relay. The nodes are "
              "event-driven: a pose that finds a control step due (the first sample of each 20 ms "
              "period of a fixed grid) is answered in its own callback, so no timer wait is "
              "added. Measured separately, in-process, the node's Python work before it publishes the command is "
              "46 µs (median; step, gate, clock reads), against medians "
              f"{gap['leader']:.0f} µs (leader) and {gap['follower']:.0f} µs (follower) above "
              "the relay in this run, and the ratios swing between rounds (below)."
              + (f" Missed here: {', '.join(missed)}; not found: where the rest of the gap "
                 "goes (a run without the visualisation topics did not settle it: 2 rounds, "
                 "leader worse, follower better)." if missed else ""), ""]
    if r.get("note"):
        lines += [r["note"], ""]
    if r.get("paired"):
        lines += ["The control, in the same run: the node and a bare relay at once, both on the "
                  "same pose topic (the relay answers on a topic of its own), so both see the "
                  "machine at the same instants; ratios over the poses both answered (the "
                  "sequential relay runs above see it a minute apart, and the machine drifts).", "",
                  "| process | median µs | relay median µs | p99 µs | relay p99 µs | pairs | "
                  "median vs relay | p99 vs relay | per round | |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for k, x in r["paired"].items():
            lines.append(f"| {k} | {x['median_us']:.0f} | {x['relay_median_us']:.0f} | "
                         f"{x['p99_us']:.0f} | {x['relay_p99_us']:.0f} | {x['n']} | "
                         f"{x['median_ratio']:.2f}× | {x['p99_ratio']:.2f}× | "
                         f"{x['ratios_per_round']} | {_ok(x['meets_target'])} |")
        pm = [k for k, x in r["paired"].items() if not x["meets_target"]]
        seq = ", ".join(f"{k} {r[k]['median_ratio']:.2f}×" for k in ("leader", "follower"))
        par = ", ".join(f"{k} {x['median_ratio']:.2f}×" for k, x in r["paired"].items())
        alone = (r["relay_before"]["median_us"] + r["relay_after"]["median_us"]) / 2
        shared = statistics.median(x["relay_median_us"] for x in r["paired"].values())
        lines += ["", "How to read the two: the sequential ratios compare runs a minute apart "
                  f"and swing from round to round (per round above; in this run {seq}); the "
                  "relay's own median moved by "
                  f"{abs(r['relay_before']['median_us'] - r['relay_after']['median_us']):.0f} µs "
                  "between its runs before and after the nodes. In the paired runs relay and "
                  "node see every instant of load together, and the ratios "
                  f"({par}) are the node's own added cost. The price: the two share the cores "
                  "and the harness's executor, so the relay answers slower than alone (median "
                  f"{shared:.0f} µs against {alone:.0f} µs). Both are shown; neither target is "
                  "lowered. "
                  + ("Against the paired control both targets are met."
                     if not pm else f"Against the paired control missed: {', '.join(pm)}.")]
        lines.append("")
    return lines


def generic(name: str, title: str):
    def fmt(r: dict) -> list[str]:
        return [f"## {title}", _machine(r), "", *r.get("markdown", ["(no figures)"]), ""]
    return fmt


SECTIONS = [("tick", tick), ("offline", offline), ("latency", latency),
            ("fast", generic("fast", "Faster than real time over DDS")),
            ("scale", generic("scale", "Convoy size on one machine")),
            ("soak", generic("soak", "Soak run"))]


def write() -> Path:
    lines = ["# Benchmarks", "",
             "Measured with `.venv/bin/python bench/run_all.py` (one command runs them all and "
             "rewrites this file from `bench/results/*.json`). Benchmarks are not tests: they print "
             "figures and ratios, and CI does not run them. These machines are shared and noisy, so "
             "every speed is also given as a ratio to a baseline measured in the same run.", ""]
    for name, fmt in SECTIONS:
        r = _load(name)
        if r is None:
            lines += [f"## {name}", "", "Not measured yet in this checkout.", ""]
        else:
            lines += fmt(r)
    OUT.write_text("\n".join(lines) + "\n" + hand_written())
    return OUT


#: the first line of the sections written by hand: a rewrite keeps them and what follows
HAND_WRITTEN = "The sections below are written by hand:"


def hand_written() -> str:
    """The hand-written end of the current BENCHMARKS.md (from :data:`HAND_WRITTEN` on)."""
    text = OUT.read_text() if OUT.exists() else ""
    at = text.find(HAND_WRITTEN)
    return "\n---\n\n" + text[at:] if at >= 0 else ""


if __name__ == "__main__":
    print(write())
