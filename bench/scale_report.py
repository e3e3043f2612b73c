"""The BENCHMARKS.md section of ``bench_scale.py``: its tables, the targets judged as
ratios within the run, and what the run says about a missed one."""
from __future__ import annotations

import math

from scale_harness import DELAY_A, LATE_MS, LATE_MS_TIGHT, PATH_SPEED

MODE_LABEL = {"single": "all in one process (nodes and simulators)",
              "split": "robot nodes (host.py) in one process, simulators in another",
              "robot_host": "`robot_host` (all robot nodes) in one process, simulators in another",
              "multi": "one process per node"}
FLOOR_LABEL = {"single": "one process", "split": "two processes (relays; pose publishers)",
               "multi": "one process per relay and per pose publisher"}


def _num(x, spec: str) -> str:
    return format(x, spec) if isinstance(x, (int, float)) and math.isfinite(x) else "–"


def _late_cells(r: dict) -> str:
    """The lateness columns every table shares: > 10 ms %, > 5 ms %, missed, median, p99."""
    return (f"{_num(r['late_pct'], '.2f')} | {_num(r['late_tight_pct'], '.2f')} | "
            f"{r['missed']} | {_num(r['median_ms'], '.2f')} | {_num(r['p99_ms'], '.2f')}")


def _median_load(runs: list[dict]) -> str:
    loads = sorted(x["loadavg_before"] for x in runs)
    return f"{loads[len(loads) // 2]:.1f}" if loads else "–"


def _ratio(a, b) -> float:
    return a / b if a and b and math.isfinite(a) and math.isfinite(b) else math.nan


def floor_run(floor: dict) -> dict | None:
    """The floor's run at its largest passing size (the last such run)."""
    ok = [x for x in floor["raw_runs"] if x["pass_lateness"] and x["n"] == floor["raw_largest"]]
    return ok[-1] if ok else None


def compare(results: dict, floors: dict) -> dict:
    """Per mode, the nodes against their floor: sizes, CPU per robot and the ratios."""
    out = {}
    for mode, r in results.items():
        f = floors[r["floor"]]
        fr = floor_run(f) or {}
        c = r["confirm"] if r["largest"] else {}
        cpu_all, fcpu_all = c.get("cpu_pct_per_robot", math.nan), fr.get("cpu_pct_per_robot", math.nan)
        # the robot nodes' own processes against the relays' (single: one process for all)
        cpu_rob = c.get("cpu_pct_robot_process", cpu_all)
        fcpu_rob = fr.get("cpu_pct_relays_per_robot", fcpu_all) if mode != "single" else fcpu_all
        out[mode] = {"nodes_n": r["largest"], "floor_n": f["raw_largest"],
                     "n_ratio": _ratio(r["largest"], f["raw_largest"]) if f["raw_largest"] else math.nan,
                     "cpu_robot": cpu_rob, "floor_cpu_robot": fcpu_rob,
                     "cpu_ratio": _ratio(cpu_rob, fcpu_rob),
                     "cpu_all": cpu_all, "floor_cpu_all": fcpu_all,
                     "cpu_all_ratio": _ratio(cpu_all, fcpu_all)}
    return out


def targets(results: dict, floors: dict) -> dict:
    """Issue 15's targets, each a ratio within this run: met (True/False) and its figure."""
    cmp = compare(results, floors)
    t = {"compare": cmp, "judged": []}

    def judge(name: str, mode: str, key: str, ok) -> None:
        if mode in cmp:
            x = cmp[mode][key]
            t["judged"].append({"target": name, "mode": mode, "value": x,
                                "met": bool(math.isfinite(x) and ok(x))})

    judge("robot_host N ≥ 0.6 × its floor's N", "robot_host", "n_ratio", lambda x: x >= 0.6)
    judge("robot_host CPU per robot ≤ 3 × its floor's", "robot_host", "cpu_ratio",
          lambda x: x <= 3.0)
    judge("one process per node: N ≥ 0.6 × its floor's N", "multi", "n_ratio",
          lambda x: x >= 0.6)
    return t


def markdown(results: dict, floors: dict, tg: dict, baseline: list[dict], wall: float) -> list[str]:
    cmp = tg["compare"]
    L = [f"Tick lateness, per command: the system clock right after the robot node's own-pose "
         "callback returned (command, delay and telemetry published) minus the header stamp of "
         f"the mocap sample that triggered it. Pass: fewer than 1 % of the commands later than "
         f"{LATE_MS:g} ms, no missed control period (one command per robot per 20 ms over the "
         "window), every process exiting 0, and, in the confirmation run long enough to form, "
         f"every robot's RMS ‖x̃‖ over the last 10 % < 1 cm; the share later than {LATE_MS_TIGHT:g} "
         "ms is given beside it. Real Fast DDS on loopback, wall clock. Path: circle of radius "
         f"max(1.2, 0.04 N) m at {PATH_SPEED} m/s with delay_a = {DELAY_A} (spacing ≈ 0.187 m as "
         "in the paper, forming in ≈ N s instead of 3N s). Search: doubling (or halving while "
         "nothing passes) then bisection with 20 s runs (lateness only), then the confirmation "
         "run. The machine is shared with other engineers' test runs: the 1-minute load average "
         "before each run is given (`/proc/loadavg`).", "",
         "Settings (existing parameters only, `host --lean`): simulators at mocap_rate 50 Hz, "
         "guard_ahead 1, reference publish_rate 10 Hz, no parameter/type-description services, "
         "telemetry_rate 10 Hz (estimated/desired pose and tracking error only to subscribed "
         "topics); the command and the delay chain go out serialized every step; executor: "
         "rclpy's EventsExecutor. Baseline in the same run, 10 robots in one process:", "",
         f"| executor | settings | > {LATE_MS:g} ms % | > {LATE_MS_TIGHT:g} ms % | missed | "
         "median ms | p99 ms | CPU %/robot | RSS MiB/robot | load |",
         "|---|---|---|---|---|---|---|---|---|---|"]
    for r in baseline:
        L.append(f"| {r['executor']} | {'lean' if r['lean'] else 'default'} | "
                 f"{_late_cells(r)} | "
                 f"{r['cpu_pct_per_robot']:.1f} | {r['rss_mib_per_robot']:.1f} | "
                 f"{r['loadavg_before']:.2f} |")
    L += ["", "The nodes against the floor (bare relays, serialized messages, the same processes "
          "and topics; below) in the same run. CPU: % of one core per robot, over the "
          "measurement window of the largest passing run; \"robot side\" is the robot nodes' "
          "process(es) against the relays' (all in one process: everything), \"all\" adds the "
          "simulators against the pose publishers:", "",
          "| mode | largest N: nodes | floor | nodes / floor | CPU robot side: nodes | floor | "
          "ratio | CPU all: nodes | floor | ratio |", "|---|---|---|---|---|---|---|---|---|---|"]
    for mode, c in cmp.items():
        L.append(f"| {MODE_LABEL[mode]} | {c['nodes_n'] or 'none'} | {c['floor_n'] or 'none'} | "
                 f"{_num(c['n_ratio'], '.2f')} | {_num(c['cpu_robot'], '.2f')} | "
                 f"{_num(c['floor_cpu_robot'], '.2f')} | {_num(c['cpu_ratio'], '.1f')} | "
                 f"{_num(c['cpu_all'], '.2f')} | {_num(c['floor_cpu_all'], '.2f')} | "
                 f"{_num(c['cpu_all_ratio'], '.1f')} |")
    L += ["", "The load is not the same for the nodes and their floor, even in one run (other "
          "engineers' suites come and go): median 1-minute load average before the runs of "
          "each search, nodes | floor: " + "; ".join(
              f"{mode} {_median_load(r['runs'])} | {_median_load(floors[r['floor']]['raw_runs'])}"
              for mode, r in results.items()) + "."]
    L += ["", "Targets (issue 15), each judged as a ratio within this run:", ""]
    for j in tg["judged"]:
        L.append(f"- {j['target']}: {_num(j['value'], '.2f')} — "
                 f"{'met' if j['met'] else '**missed**'}")
    L += ["", "The confirmation runs (the largest passing N of each mode):", "",
          f"| mode | N | > {LATE_MS:g} ms % | > {LATE_MS_TIGHT:g} ms % | missed | median ms | "
          "p99 ms | max final RMS ‖x̃‖ cm | RSS MiB/robot | load |",
          "|---|---|---|---|---|---|---|---|---|---|"]
    for mode, r in results.items():
        c = r["confirm"]
        if not c:
            L.append(f"| {MODE_LABEL[mode]} | none passed | | | | | | | | |")
            continue
        n = c["n"] if r["largest"] else f"{c['n']} (failed)"
        L.append(f"| {MODE_LABEL[mode]} | {n} | {c['late_pct']:.2f} | {c['late_tight_pct']:.2f} | "
                 f"{c['missed']} | {c['median_ms']:.2f} | {c['p99_ms']:.2f} | "
                 f"{c['max_final_rms_err'] * 100:.2f} | {c['rss_mib_per_robot']:.1f} | "
                 f"{c['loadavg_before']:.2f} |")
    L += _why(results, floors, tg)
    L += ["", "Floor typed (rclpy's message objects in and out, as a ROS Python node) at the "
          "nodes' largest N, for comparison with the raw floor:", "",
          f"| floor | N | > {LATE_MS:g} ms % | > {LATE_MS_TIGHT:g} ms % | missed | median ms | "
          "p99 ms | CPU %/robot |", "|---|---|---|---|---|---|---|---|"]
    for mode, f in floors.items():
        t = f["typed_at_nodes_n"]
        L.append(f"| {FLOOR_LABEL[mode]} | {t['n']} | {_late_cells(t)} | "
                 f"{t['cpu_pct_per_robot']:.2f} |")
    L += ["", "Every run of the nodes:", "",
          f"| mode | N | window s | > {LATE_MS:g} ms % | > {LATE_MS_TIGHT:g} ms % | missed | "
          "median ms | p99 ms | max final RMS ‖x̃‖ cm | CPU %/robot | RSS MiB/robot | load | pass |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for mode, r in results.items():
        for x in r["runs"]:
            L.append(f"| {mode} | {x['n']} | {x['window_s']:.0f} | {_late_cells(x)} | "
                     f"{_num(x['max_final_rms_err'] * 100, '.2f')} | {x['cpu_pct_per_robot']:.1f} | "
                     f"{x['rss_mib_per_robot']:.1f} | {x['loadavg_before']:.2f} | "
                     f"{'yes' if x['pass_lateness'] else 'no'} |")
    L += ["", "Every run of the raw floor (its search):", "",
          f"| floor | N | > {LATE_MS:g} ms % | > {LATE_MS_TIGHT:g} ms % | missed | median ms | "
          "p99 ms | CPU %/robot | CPU % in all | load | pass |",
          "|---|---|---|---|---|---|---|---|---|---|---|"]
    for mode, f in floors.items():
        for x in f["raw_runs"]:
            L.append(f"| {mode} | {x['n']} | {_late_cells(x)} | "
                     f"{x['cpu_pct_per_robot']:.2f} | {x['cpu_pct_total']:.0f} | "
                     f"{x['loadavg_before']:.2f} | {'yes' if x['pass_lateness'] else 'no'} |")
    L += ["", f"Whole benchmark: {wall / 60:.1f} min wall."]
    return L


def _why(results: dict, floors: dict, tg: dict) -> list[str]:
    """For each missed target, the run's own figures that show why: the first size above
    the nodes' largest that failed, and what failed in it."""
    out = []
    for j in tg["judged"]:
        if j["met"]:
            continue
        mode = j["mode"]
        r, c = results[mode], tg["compare"][mode]
        above = sorted((x for x in r["runs"] if not x["pass_lateness"] and x["n"] > r["largest"]),
                       key=lambda x: x["n"])
        if "CPU" in j["target"]:
            out += ["", f"{j['target']} — missed: " + (
                f"the robot side costs {_num(c['cpu_robot'], '.2f')} % of a core per robot at "
                f"N = {c['nodes_n']}, the relays {_num(c['floor_cpu_robot'], '.2f')} % at "
                f"N = {c['floor_n']}." if c["nodes_n"] and c["floor_n"] else
                "no passing run of the nodes and of the floor to compare.")]
            continue
        searched = [x["n"] for x in r["runs"] if x["pass_lateness"]]
        why = (f"N = {r['largest']} passed" if r["largest"] else
               f"N = {max(searched)} passed the search's lateness but no confirmation run "
               "passed" if searched else "no size passed")
        if above:
            x = above[0]
            why += (f"; N = {x['n']} failed with {x['late_pct']:.2f} % of commands later than "
                    f"{LATE_MS:g} ms and {x['missed']} missed periods (median "
                    f"{_num(x['median_ms'], '.2f')} ms, CPU {x['cpu_pct_per_robot']:.1f} % per "
                    f"robot, load {x['loadavg_before']:.2f})")
        floor = f"passed N = {c['floor_n']}" if c["floor_n"] else "passed no size tried"
        out += ["", f"{j['target']} — missed ({_num(j['value'], '.2f')}): {why}; the floor "
                f"{floor}."]
    return out
