"""``convoy``: a whole simulated convoy over DDS, for hosts without ``ros2 launch``.

Starts, each in its own process: the ``trajectory`` node, the ``leader``, ``n`` ``follower``
nodes, ``n + 1`` ``khepera_sim`` robots and (unless ``--wall-clock``) the ``sim_clock``
that drives ``/clock`` at ``--speed`` × real time, every node with ``use_sim_time:=true``.
It waits for discovery with a deadline, starts the clock, prints one progress line per
second (simulated time, each robot's ‖x̃‖ and delay τ, the closest pair), and at the end
the paper's RMS table, scored by :mod:`formation_ros.core.metrics` on series built by
:func:`formation_ros.tools.series.build_series` — the same code as the offline simulation
and the bag report.

Processes: every child is the leader of its own process group (so a terminal's Ctrl-C
reaches only this runner, which then stops them in order: robot nodes first, so they send
their zero command while the simulators still listen) and gets ``PR_SET_PDEATHSIG`` so it
is terminated even if this runner is killed with SIGKILL. Stopping is SIGINT to the group,
then SIGKILL after ``--stop-timeout``. Exit status: 0 when the convoy formed; 1 when a child
crashed or exited unclean, the convoy did not form, or discovery timed out; 2 on bad
arguments; 130/143 after SIGINT/SIGTERM.
"""
from __future__ import annotations

import argparse
import ctypes
import json
import math
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
import yaml

from formation_ros.core.agent import Gains
from formation_ros.core.metrics import format_table, score
from formation_ros.core.reference import make_trajectory
from formation_ros.tools import dds, domains, lab, lock_step_verdict
from formation_ros.contract import DEFAULT_ROBOTS
from formation_ros.tools.plan import (PACKAGE_ROOT, ClockOptions, ConvoyPlan,
                                      NodeSpec, convoy_plan, robot_nodes)
from formation_ros.bag.topics import RECORD_PROGRESS_TOPIC
from formation_ros.tools.series import build_series, robot_label, yaw_from_quaternion

NS = 1_000_000_000

#: console script -> the module fallback (``python -m <module> [argv...]``)
EXECUTABLES = {
    "trajectory": ("formation_ros.nodes.trajectory_node", []),
    "leader": ("formation_ros.nodes.robot_node", ["leader"]),
    "follower": ("formation_ros.nodes.robot_node", ["follower"]),
    "robot_host": ("formation_ros.nodes.robot_host", []),
    "khepera_sim": ("formation_ros.nodes.khepera_sim", []),
    "sim_clock": ("formation_ros.nodes.sim_clock", []),
}

EXIT_OK, EXIT_FAIL, EXIT_USAGE = 0, 1, 2
END_MARGIN = 0.2     # simulated seconds run past --duration so every stream covers the end
#: the monitor's progress (newest instant of every robot's steps received), a pace stream
#: of the clock: a monitor that falls behind holds simulated time instead of losing data
PROGRESS_TOPIC = "/convoy_monitor/progress"
#: simulated seconds the clock may run ahead of the monitor: a few steps, so its latency is
#: off the robots' critical path, yet fewer samples than the publishers keep (depth 10 of
#: RELIABLE_QOS: 3 steps, 6 mocap samples), so a sample the monitor lacks (a lost datagram)
#: is still there to resend: none is overwritten before it got here
MONITOR_LAG = 0.06
#: the same with --lab or --dropout, where robots skip instants (no sample, no step) and
#: the progress follows the tracking errors only: a gap then holds the clock no longer
#: than this lag behind the robots' newest steps
LOOSE_MONITOR_LAG = 0.5
#: after simulated time has passed the end, wall seconds to wait for the monitor's data to
#: catch up (a robot that has stopped stepping is not waited for longer than this)
DRAIN_TIMEOUT = 5.0


def find_executable(name: str) -> list[str]:
    """How to start ``name``: its console script next to ``sys.executable`` (a venv's
    ``bin/``), else in ``<prefix>/lib/formation_ros/`` (a colcon install), else
    ``python -m`` its module with this interpreter."""
    candidates = [Path(sys.executable).parent / name]
    # colcon: <prefix>/lib/pythonX.Y/site-packages/formation_ros -> <prefix>/lib/formation_ros
    pkg = Path(__file__).resolve().parents[1]
    for parent in pkg.parents:
        if parent.name == "lib":
            candidates.append(parent / "formation_ros" / name)
            break
    for c in candidates:
        if c.is_file() and os.access(c, os.X_OK):
            return [str(c)]
    module, extra = EXECUTABLES[name]
    return [sys.executable, "-m", module, *extra]


def ros_value(v) -> str:
    """A parameter value for ``-p name:=value`` that rcl reads back with the same type
    (a float always carries a ``.`` or an exponent, so it stays a double)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"non-finite parameter value {v!r}")
        return repr(v)
    if isinstance(v, (list, tuple)):
        if v and all(isinstance(x, int) and not isinstance(x, bool) for x in v):
            return "[" + ", ".join(str(x) for x in v) + "]"
        if not all(isinstance(x, str) for x in v):
            raise ValueError(f"only lists of strings or integers are passed with -p, got {v!r}")
        return "[" + ", ".join("'" + x.replace("'", "''") + "'" for x in v) + "]"
    return str(v)


# ------------------------------------------------------------------ the plan
#: a child process of the runner: one node of :func:`formation_ros.tools.plan.convoy_plan`
Child = NodeSpec


@dataclass
class Plan:
    robots: list[str]
    trajectory: str
    duration: float
    speed: float
    sim_time: bool
    children: list[Child]
    params_files: list[str]
    initial: list[tuple[float, float, float]]
    merged: dict = field(default_factory=dict)    # every node's parameters, as far as known
    prefix: dict = field(default_factory=dict)    # child name -> command run in front of it

    def paces_monitor(self) -> bool:
        """The clock waits for the monitor's progress (lock step on simulated time)."""
        return any(PROGRESS_TOPIC in item for c in self.children if c.exe == "sim_clock"
                   for item in c.params.get("pace_topics", []))


def runner_plan(a: argparse.Namespace) -> ConvoyPlan:
    """The shared convoy plan with what only this runner adds: every node on simulated
    time with a paused clock that it starts, paced also on its monitor (or, with
    ``--wall-clock``, a trajectory that it starts and a latched e-stop that holds the robots
    until then), telemetry of every step, the simulators' noise options and ``--set``."""
    extra: dict = {"telemetry_rate": 0.0}   # the monitor scores every robot's every step
    if a.wall_clock:
        # the runner's latched e-stop holds the robots until the trajectory starts; a robot
        # whose inputs arrive before it has discovered the runner must not move meanwhile
        extra["estop_required"] = True
    for item in a.set or []:
        key, _, val = item.partition(":=")
        extra[key] = yaml.safe_load(val)
    sim_options: dict = {}
    if a.noise:
        sim_options["mocap_noise"] = float(a.noise)
    if a.random_orientation:
        sim_options["random_orientation"] = True
    if a.latency:
        sim_options["latency"] = float(a.latency)
    if a.dropout:
        sim_options["dropout"] = float(a.dropout)
    clock = None
    skips = bool(a.lab or a.dropout)          # robots skip instants: no complete steps
    if not a.wall_clock:
        # ... nor ahead of this runner's monitor: on an overloaded machine a monitor that
        # fell behind would otherwise score a run whose end it has not received
        clock = ClockOptions(speed=float(a.speed), step=a.clock_step, paused=True,
                             pace=not a.no_pace, pace_lag=a.pace_lag, latency=a.latency,
                             dropout=a.dropout, extra_subscribers=1,
                             extra_pace=[f"std_msgs/msg/Header:{PROGRESS_TOPIC}:"
                                         f"{LOOSE_MONITOR_LAG if skips else MONITOR_LAG:g}"]
                             # ... and a recorder in lock step: its receive times are then
                             # the stamps
                             + ([f"std_msgs/msg/Header:{RECORD_PROGRESS_TOPIC}"]
                                if a.record else []))
    plan = convoy_plan(params_file=a.params_file, trajectory=a.trajectory, robots=a.robots,
                       sim=True, use_sim_time=not a.wall_clock, clock=clock,
                       waypoints_file=a.waypoints, spacing=a.spacing, seed=a.seed,
                       sim_options=sim_options, common=extra, observers=1,
                       default_robots=DEFAULT_ROBOTS, lab=a.lab, host=a.host)
    if a.wall_clock:
        plan.nodes[0].params["autostart"] = False
    return plan


def make_plan(a: argparse.Namespace, workdir: Path) -> Plan:
    shared = runner_plan(a)
    overrides = workdir / "convoy_overrides.yaml"
    overrides.write_text(yaml.safe_dump({"/**": {"ros__parameters": shared.common}}))
    files = ([shared.params_file] if shared.params_file else []) + [str(overrides)]
    children = shared.nodes
    if children[0].exe == "sim_clock":
        a.clock_step = children[0].params["step"]
    elif a.clock_step is None:
        a.clock_step = float(shared.merged.get("control_period", 0.02))
    prefix = dict(getattr(a, "prefix", None) or {})
    unknown = sorted(set(prefix) - {c.name for c in children})
    if unknown:
        raise ValueError(f"--prefix for {unknown}: this convoy's processes are "
                         f"{[c.name for c in children]}")
    return Plan(shared.robots, shared.trajectory, a.duration, a.speed, not a.wall_clock,
                children, files, shared.initial, shared.merged, prefix)


def expected_endpoints(plan: Plan) -> dict[str, tuple[set, set]]:
    """node name -> (topics it must subscribe, topics it must publish), the key ones."""
    r = plan.robots
    clock = {"/clock"} if plan.sim_time else set()
    out: dict[str, tuple[set, set]] = {}
    for c in plan.children:
        if c.exe == "sim_clock":
            out[c.name] = (set(), {"/clock"})
        elif c.exe == "trajectory":
            out[c.name] = (set(clock), {"/formation/reference"})
        elif c.exe == "robot_host":
            out[c.name] = (set(), set())
        elif c.exe == "khepera_sim":
            j = c.params["index"]
            out[c.name] = ({f"/{r[j]}/cmd_vel"} | clock, {f"/vrpn_mocap/{r[j]}/pose"})
    for name, j, _ in robot_nodes(plan.children):
        subs = {f"/vrpn_mocap/{r[j]}/pose", "/formation/reference"} | clock
        if j > 0:
            subs |= {f"/vrpn_mocap/{r[j - 1]}/pose", f"/{r[j - 1]}/delay"}
        out[name] = (subs, {f"/{r[j]}/cmd_vel", f"/{r[j]}/desired_pose", f"/{r[j]}/delay"})
    return out


def child_argv(c: Child, plan: Plan) -> list[str]:
    argv = list(plan.prefix.get(c.name, [])) + find_executable(c.exe) + ["--ros-args"]
    if c.exe != "sim_clock":
        for f in plan.params_files:
            argv += ["--params-file", f]
    for k, v in c.params.items():
        argv += ["-p", f"{k}:={ros_value(v)}"]
    if c.exe != "robot_host":          # in one process it would rename every hosted node
        argv += ["-r", f"__node:={c.name}"]
    return argv


# ------------------------------------------------------------------ processes
_PR_SET_PDEATHSIG = 1


def _child_setup(parent_pid: int, libc) -> None:  # runs in the child between fork and exec
    if libc is not None:
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    if os.getppid() != parent_pid:   # the runner died before prctl took effect
        os._exit(1)


class Processes:
    """The children: each in its own session (process group), terminated with the runner."""

    def __init__(self, log_dir: Path, env: dict):
        self.log_dir = log_dir
        self.env = env
        self.procs: dict[str, subprocess.Popen] = {}
        self.groups: dict[str, str] = {}
        self.argv: dict[str, list[str]] = {}
        self.stopping: set[str] = set()
        self.logs: dict[str, Path] = {}
        self.cpu: dict[str, float] = {}     # CPU seconds (user + system) of exited children
        try:
            self.libc = ctypes.CDLL("libc.so.6", use_errno=True) if sys.platform == "linux" else None
        except OSError:
            self.libc = None

    def running(self, name: str) -> bool:
        return name in self.procs and self._reap(name) is None

    def restart(self, name: str, timeout: float) -> int:
        """Stop ``name`` (SIGINT, then SIGKILL after ``timeout``) and start it again with
        the same command; its old log is kept as ``<name>.1.log``. Returns the old
        process's exit code. Unlike the first start this forks while rclpy's threads run;
        the child only calls prctl and getppid before exec."""
        code = self.stop([name], timeout)[name]
        self.stopping.discard(name)
        log = self.logs[name]
        log.replace(log.with_name(f"{name}.1.log"))
        self.start(name, self.argv[name], self.groups[name])
        return code

    def start(self, name: str, argv: list[str], group: str) -> None:
        self.argv[name] = argv
        log = self.log_dir / f"{name}.log"
        self.logs[name] = log
        f = open(log, "wb")
        pid, libc = os.getpid(), self.libc
        try:
            p = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=f, stderr=subprocess.STDOUT,
                                 env=self.env, start_new_session=True,
                                 preexec_fn=lambda: _child_setup(pid, libc))
        finally:
            f.close()
        self.procs[name] = p
        self.groups[name] = group

    def _reap(self, name: str) -> int | None:
        """The exit code if ``name`` has exited (reaped with ``wait4`` to keep its CPU time),
        else None."""
        p = self.procs[name]
        if p.returncode is not None:
            return p.returncode
        try:
            pid, status, usage = os.wait4(p.pid, os.WNOHANG)
        except ChildProcessError:
            p.poll()
            return p.returncode
        if pid == 0:
            return None
        p.returncode = os.waitstatus_to_exitcode(status)
        self.cpu[name] = usage.ru_utime + usage.ru_stime
        return p.returncode

    def crashed(self) -> list[tuple[str, int]]:
        """Children that exited without being asked to."""
        out = []
        for n in self.procs:
            if n not in self.stopping:
                rc = self._reap(n)
                if rc is not None:
                    out.append((n, rc))
        return out

    def _signal(self, p: subprocess.Popen, sig: int) -> None:
        try:
            os.killpg(p.pid, sig)
        except (ProcessLookupError, PermissionError):
            pass

    def stop(self, names: Sequence[str], timeout: float) -> dict[str, int]:
        """SIGINT each one's group, wait up to ``timeout`` s, then SIGKILL what is left.
        Returns the exit codes; a killed child reports ``-9``."""
        for n in names:
            self.stopping.add(n)
            if self.procs[n].poll() is None:
                self._signal(self.procs[n], signal.SIGINT)
        end = time.monotonic() + timeout
        left = [n for n in names if self._reap(n) is None]
        while left and time.monotonic() < end:
            time.sleep(0.01)
            left = [n for n in left if self._reap(n) is None]
        for n in left:
            self._signal(self.procs[n], signal.SIGKILL)
        while left:
            time.sleep(0.01)
            left = [n for n in left if self._reap(n) is None]
        # anything a child left in its group (none expected) goes too
        for n in names:
            self._signal(self.procs[n], signal.SIGKILL)
        return {n: self.procs[n].returncode for n in names}

    def stop_all(self, timeout: float) -> dict[str, int]:
        codes = {}
        for group in ("node", "sim", "clock"):
            names = [n for n, g in self.groups.items() if g == group]
            if names:
                codes.update(self.stop(names, timeout))
        return codes

    def tail(self, name: str, lines: int = 15) -> str:
        try:
            text = self.logs[name].read_text(errors="replace").splitlines()
        except OSError:
            return ""
        return "\n".join(text[-lines:])


# ------------------------------------------------------------------ the monitor node
class Stop(Exception):
    def __init__(self, signum: int):
        self.signum = signum


class Monitor:
    """Subscribes to every robot's topics on ``node`` and keeps plain lists for scoring."""

    def __init__(self, node, robots: list[str], stamped: bool = False,
                 progress: bool = False, cost: float = 0.0, complete: bool = True):
        """``progress``: publish :data:`PROGRESS_TOPIC` (a ``std_msgs/Header`` stamped
        with the newest instant every robot's last message of a step has reached this
        monitor), so that the clock can keep this monitor in its lock step. ``cost``:
        seconds slept in every callback, for tests that need a monitor slower than the
        convoy it watches."""
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
        from geometry_msgs.msg import PoseStamped, Twist, TwistStamped, Vector3Stamped
        from sensor_msgs.msg import JointState
        from trajectory_msgs.msg import MultiDOFJointTrajectory

        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

        # A deep reliable history on every subscription: this monitor must not lose
        # samples when it falls behind for a moment (each publisher is reliable, the mocap
        # one included), or the scores would have holes. Robot nodes use sensor-data QoS.
        deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        # statuses are latched: a monitor that matches late still gets each robot's last
        deep_latched = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                                  durability=DurabilityPolicy.TRANSIENT_LOCAL)

        self.node = node
        self.clock = node.get_clock()
        self.robots = robots
        n = len(robots)
        self.mocap = [[] for _ in range(n)]
        self.desired = [[] for _ in range(n)]
        self.estimated = [[] for _ in range(n)]
        self.cmd = [[] for _ in range(n)]
        self.delay = [[] for _ in range(n)]
        self.err = [math.nan] * n
        self.tau = [math.nan] * n
        self.status: list[tuple[int, str]] = [(-1, "no status yet")] * n
        self.faults = [0] * n
        self.t_start: float | None = None
        self.subs = []
        # per robot, the newest stamp on each topic it is scored on (mocap, desired,
        # estimated, delay, tracking error); its steps are in up to the smallest. Not
        # ``complete`` (robots skip instants: lab streams, dropouts): the tracking error,
        # a step's last message, alone
        self.topic_t = [[-math.inf] * 5 for _ in range(n)]
        self.progress_topics = range(5) if complete else (4,)
        self.step_t = [-math.inf] * n
        self.progress_t = -math.inf
        self.progress_pub = None
        if progress:
            from std_msgs.msg import Header

            from formation_ros.nodes.common import RELIABLE_QOS, repeat_while_held
            self._progress = Header()
            self.progress_pub = node.create_publisher(Header, PROGRESS_TOPIC, RELIABLE_QOS)

            # the clock's subscription may match after a progress message went out, and
            # the clock then waits for it: while time is held, the newest again
            repeat_while_held(node, self._repeat_progress)

        def sub(typ, topic, cb, qos):
            if cost > 0:
                def cb(m, inner=cb):
                    time.sleep(cost)
                    inner(m)
            return node.create_subscription(typ, topic, cb, qos)

        def st(m):
            return m.header.stamp.sec + m.header.stamp.nanosec * 1e-9

        for j, name in enumerate(robots):
            # While simulated time is held the simulators and robots repeat their newest
            # message (same stamp) for late subscribers: kept once.
            def on_mocap(m, j=j):
                t, ser = st(m), self.mocap[j]
                if ser and ser[-1][0] == t:
                    return
                p, q = m.pose.position, m.pose.orientation
                ser.append((t, p.x, p.y, q.x, q.y, q.z, q.w))
                self._stepped(j, 0, t)

            def on_desired(m, j=j):
                t, ser = st(m), self.desired[j]
                if ser and ser[-1][0] == t:
                    return
                p, q = m.pose.position, m.pose.orientation
                ser.append((t, p.x, p.y, 2.0 * math.atan2(q.z, q.w)))
                self._stepped(j, 1, t)

            def on_est(m, j=j):
                t, ser = st(m), self.estimated[j]
                if ser and ser[-1][0] == t:
                    return
                q = m.pose.orientation
                ser.append((t, 2.0 * math.atan2(q.z, q.w)))
                self._stepped(j, 2, t)

            def on_cmd(m, j=j):
                tw = m.twist if stamped else m
                self.cmd[j].append((self.clock.now().nanoseconds * 1e-9, tw.linear.x, tw.angular.z))

            def on_delay(m, j=j):
                if m.position and not (self.delay[j] and self.delay[j][-1][0] == st(m)):
                    self.delay[j].append((st(m), m.position[0]))
                    self.tau[j] = m.position[0]
                    self._stepped(j, 3, st(m))

            def on_err(m, j=j):
                self.err[j] = m.vector.z
                self._stepped(j, 4, st(m))

            error = ord(DiagnosticStatus.ERROR)

            def on_status(m, j=j):
                level = m.level if isinstance(m.level, int) else ord(m.level)  # a 'byte' field
                if level == error and self.status[j][0] != error:
                    self.faults[j] += 1
                self.status[j] = (level, m.message)

            self.subs += [
                sub(PoseStamped, f"/vrpn_mocap/{name}/pose", on_mocap, deep),
                sub(PoseStamped, f"/{name}/desired_pose", on_desired, deep),
                sub(PoseStamped, f"/{name}/estimated_pose", on_est, deep),
                sub(TwistStamped if stamped else Twist, f"/{name}/cmd_vel", on_cmd, deep),
                sub(JointState, f"/{name}/delay", on_delay, deep),
                sub(Vector3Stamped, f"/{name}/tracking_error", on_err, deep),
                sub(DiagnosticStatus, f"/{name}/status", on_status, deep_latched),
            ]

        # each robot node's own counters from its 1 Hz /diagnostics (its step count is the
        # truth the received desired poses are checked against)
        self.node_counts: dict[str, dict[str, str]] = {}

        def on_diag(m):
            for status in m.status:
                self.node_counts[status.name.lstrip("/")] = {kv.key: kv.value
                                                             for kv in status.values}

        self.diag_sub = sub(DiagnosticArray, "/diagnostics", on_diag, deep)

        def on_ref(m):
            if self.t_start is None and m.points:
                tfs = m.points[0].time_from_start
                if tfs.sec or tfs.nanosec:
                    self.t_start = st(m) - (tfs.sec + tfs.nanosec * 1e-9)

        self.subs.append(sub(MultiDOFJointTrajectory, "/formation/reference", on_ref, deep))

    def _stepped(self, j: int, k: int, t: float) -> None:
        """Robot ``j``'s topic ``k`` has reached ``t``: the progress is the instant every
        robot's every scored topic has reached (while time is held at the start, each
        publisher repeats its newest message until it has matched this monitor)."""
        ts = self.topic_t[j]
        if t <= ts[k]:
            return
        ts[k] = t
        step = min(ts[i] for i in self.progress_topics)
        if step <= self.step_t[j]:
            return
        self.step_t[j] = step
        low = min(self.step_t)
        if low > self.progress_t:
            self.progress_t = low
            if self.progress_pub is not None:
                from formation_ros.nodes.common import sec_to_stamp
                sec_to_stamp(low, self._progress.stamp)
                self.progress_pub.publish(self._progress)

    def _repeat_progress(self) -> None:
        if self.progress_t > -math.inf:
            self.progress_pub.publish(self._progress)

    def data_time(self) -> float:
        """The newest instant every robot's steps have reached this monitor."""
        return self.progress_t

    def unmatched(self) -> list[str]:
        return [s.topic_name for s in self.subs if s.get_publisher_count() == 0]

    def now(self) -> float:
        return self.clock.now().nanoseconds * 1e-9

    def positions(self) -> list[tuple[float, float] | None]:
        return [(m[-1][1], m[-1][2]) if m else None for m in self.mocap]

    def min_gap(self) -> float:
        pos = [p for p in self.positions() if p is not None]
        d = [math.dist(pos[i], pos[k]) for i in range(len(pos)) for k in range(i + 1, len(pos))]
        return min(d) if d else math.nan

    def series(self, t_from: float, t_to: float, orientation_is_true: bool = True):
        out = []
        for j in range(len(self.robots)):
            d = np.array(self.desired[j], dtype=float).reshape(-1, 4)
            m = np.array(self.mocap[j], dtype=float).reshape(-1, 7)
            e = np.array(self.estimated[j], dtype=float).reshape(-1, 2)
            c = np.array(self.cmd[j], dtype=float).reshape(-1, 3)
            tau = np.array(self.delay[j], dtype=float).reshape(-1, 2)
            th = (yaw_from_quaternion(m[:, 3], m[:, 4], m[:, 5], m[:, 6]) if orientation_is_true
                  else np.full(m.shape[0], np.nan))
            out.append(build_series(robot_label(j), (d[:, 0], d[:, 1], d[:, 2], d[:, 3]),
                                    (m[:, 0], m[:, 1], m[:, 2], th), (e[:, 0], e[:, 1]),
                                    (c[:, 0], c[:, 1], c[:, 2]), (tau[:, 0], tau[:, 1]),
                                    t0=t_from, t_range=(t_from, t_to)))
        return out


# ------------------------------------------------------------------ main
def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(
        prog="convoy", description="Run a simulated convoy over DDS: trajectory, leader, "
        "followers and one khepera_sim per robot, each its own process; live progress and "
        "the paper's RMS table at the end.")
    ap.add_argument("--robots", type=int, default=None,
                    help="robots in the convoy, leader included (default: the params file's "
                    "robots list, else 3)")
    ap.add_argument("--duration", type=float, default=60.0, help="simulated seconds of "
                    "trajectory (default 60, the paper's runs)")
    ap.add_argument("--trajectory", choices=("circle", "lemniscate", "waypoints"), default=None,
                    help="default: the params file's, else circle")
    ap.add_argument("--waypoints", default=None, help="waypoint file for --trajectory waypoints")
    ap.add_argument("--params-file", default=None, help="ROS params file for every node "
                    "(default: the package's config/convoy.yaml)")
    ap.add_argument("--speed", type=float, default=1.0, help="simulated seconds per wall "
                    "second (default 1 = real time); e.g. 4 runs the 60 s circle in 15 s")
    ap.add_argument("--clock-step", type=float, default=None,
                    help="simulated seconds per /clock message; default the control period "
                    "(one control instant a tick, the simulators emit every mocap sample "
                    "the tick spans): every /clock message costs every node a callback")
    ap.add_argument("--no-pace", action="store_true",
                    help="let simulated time run at --speed even when the convoy falls behind "
                    "(default: the clock waits for the slowest robot)")
    # tests only: seconds slept in every monitor callback (a monitor slower than the run)
    ap.add_argument("--monitor-cost", type=float, default=0.0, help=argparse.SUPPRESS)
    ap.add_argument("--pace-lag", type=float, default=None, metavar="S",
                    help="simulated seconds the clock may run ahead of the slowest robot "
                    "(default: lock step, one control period less one clock step; three "
                    "control periods with --dropout)")
    ap.add_argument("--wall-clock", action="store_true", help="no /clock: every node on the "
                    "system clock, as in the lab (real time only)")
    ap.add_argument("--noise", type=float, default=0.0, help="mocap noise std per axis [m]")
    ap.add_argument("--latency", type=float, default=0.0, help="mocap latency [s]")
    ap.add_argument("--dropout", type=float, default=0.0, help="mocap dropout probability")
    ap.add_argument("--random-orientation", action="store_true",
                    help="the simulators publish random orientations (robot nodes must not "
                    "care; orientation scores are then not available)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the initial postures and noise")
    ap.add_argument("--spacing", type=float, default=0.2,
                    help="initial spacing along the path start [m] (default 0.2)")
    ap.add_argument("--set", action="append", metavar="NAME:=VALUE",
                    help="extra parameter for every node (repeatable)")
    ap.add_argument("--record", default=None, metavar="DIR", help="record the run to a bag in DIR")
    ap.add_argument("--form-threshold", type=float, default=0.01,
                    help="the convoy formed if every robot's RMS ||x~|| over the last 10%% of "
                    "the run is below this [m] (default 0.01)")
    ap.add_argument("--startup-timeout", type=float, default=90.0,
                    help="wall seconds to wait for every process and topic (default 90)")
    ap.add_argument("--start-timeout", type=float, default=60.0,
                    help="wall seconds from the start of motion until every robot has sent "
                    "control output (default 60)")
    ap.add_argument("--restart-unseen", type=float, default=30.0, metavar="S",
                    help="restart, once, a child still not discovered after S wall seconds "
                    "(its log and stacks are printed first; 0: never; default 30)")
    ap.add_argument("--prefix", action="append", default=[], metavar="NAME=CMD",
                    help="run child NAME (e.g. follower_1) under CMD, as launch's prefix does "
                    "(e.g. 'valgrind', 'python -X importtime'); repeatable")
    ap.add_argument("--stop-timeout", type=float, default=10.0,
                    help="wall seconds a child gets to exit after SIGINT before SIGKILL")
    ap.add_argument("--log-dir", default=None, help="keep each child's output here "
                    "(default: a temporary folder, removed after a clean run)")
    ap.add_argument("--json", default=None, metavar="FILE", help="write the figures as JSON")
    ap.add_argument("--save-series", default=None, metavar="FILE.npz",
                    help="save every robot's scored series (numpy .npz) for plotting")
    ap.add_argument("--quiet", action="store_true", help="no progress lines")
    ap.add_argument("--host", action="store_true", help="every robot node in one robot_host "
                    "process (one executor) instead of one process each")
    ap.add_argument("--lab", action="store_true", help="real-lab streams: the simulated robots "
                    "on the stream preset 'lab' (bursts, gaps, pivot off the axle, glitches, "
                    "odometry on the robot's clock), the robots on the robust estimator with "
                    "that odometry")
    a = ap.parse_args(argv)
    if a.robots is not None and not 1 <= a.robots <= 200:
        ap.error(f"--robots must be in 1..200, got {a.robots}")
    for name in ("duration", "speed", "spacing", "form_threshold", "startup_timeout",
                 "start_timeout", "stop_timeout"):
        v = getattr(a, name)
        if not (math.isfinite(v) and v > 0):
            ap.error(f"--{name.replace('_', '-')} must be > 0, got {v}")
    if not (math.isfinite(a.restart_unseen) and a.restart_unseen >= 0):
        ap.error(f"--restart-unseen must be >= 0, got {a.restart_unseen}")
    prefixes = {}
    for item in a.prefix:
        name, sep, cmd = item.partition("=")
        words = shlex.split(cmd) if sep else []
        if not name or not words:
            ap.error(f"--prefix wants NAME=CMD, got {item!r}")
        prefixes[name] = words
    a.prefix = prefixes
    if a.clock_step is not None and not (math.isfinite(a.clock_step) and a.clock_step > 0):
        ap.error(f"--clock-step must be > 0, got {a.clock_step}")
    if a.pace_lag is not None and not (math.isfinite(a.pace_lag) and a.pace_lag >= 0.001):
        ap.error(f"--pace-lag must be >= 0.001, got {a.pace_lag}")
    for name in ("noise", "latency"):
        v = getattr(a, name)
        if not (math.isfinite(v) and v >= 0):
            ap.error(f"--{name} must be >= 0, got {v}")
    if not 0 <= a.dropout < 1:
        ap.error(f"--dropout must be in [0, 1), got {a.dropout}")
    if a.wall_clock and a.speed != 1.0:
        ap.error("--wall-clock runs in real time: drop --speed")
    for item in a.set or []:
        if ":=" not in item or not item.partition(":=")[0]:
            ap.error(f"--set wants NAME:=VALUE, got {item!r}")
    if a.record:
        rec = Path(a.record)
        if rec.exists():
            ap.error(f"--record {a.record}: exists already (a bag is never overwritten)")
        if not rec.resolve().parent.is_dir():
            ap.error(f"--record {a.record}: folder {rec.resolve().parent} does not exist")
    if a.params_file and not Path(a.params_file).is_file():
        ap.error(f"--params-file {a.params_file}: no such file")
    if a.waypoints and not Path(a.waypoints).is_file():
        ap.error(f"--waypoints {a.waypoints}: no such file")
    return a


class Runner:
    def __init__(self, a: argparse.Namespace):
        self.a = a
        self.stop_signal: int | None = None
        self.t_wall0 = time.monotonic()
        self.keep_logs = a.log_dir is not None
        self.log_dir = Path(a.log_dir) if a.log_dir else Path(tempfile.mkdtemp(prefix="convoy-"))
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.plan = make_plan(a, self.log_dir)
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(
            [str(PACKAGE_ROOT)] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
        # Two simulated convoys in one DDS domain would drive each other's robots (and
        # share /clock): unless ROS_DOMAIN_ID says which, take a random domain.
        self.domain_given = "ROS_DOMAIN_ID" in os.environ
        self.domain_lease = None
        if not self.domain_given:
            # 1..100 (clear of Linux's ephemeral ports), reserved against other convoys on
            # this machine until this runner exits
            self.domain_lease = domains.reserve()
            os.environ["ROS_DOMAIN_ID"] = str(self.domain_lease.domain)
        env["ROS_DOMAIN_ID"] = os.environ["ROS_DOMAIN_ID"]
        # A simulated convoy stays on this host unless asked otherwise: with Jazzy's default
        # (SUBNET) its /<name>/cmd_vel would reach real robots on the lab network.
        env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")  # this monitor
        # On LOCALHOST only 32 participants of a domain discover each other unless Fast
        # DDS is given a wider range of initial peers; this convoy has 2N + 3 (tools/dds.py)
        self.participants = len(self.plan.children) + 1      # the children and this runner
        self.dds_profile = dds.localhost_profile_env(env, participants=self.participants)
        dds.localhost_profile_env(os.environ, participants=self.participants)
        env.setdefault("PYTHONUNBUFFERED", "1")
        env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
        self.procs = Processes(self.log_dir, env)
        self.failures: list[str] = []
        self.recorder = None
        self.estop_pub = None
        self.warned_others = False
        self.crashed: set[str] = set()
        self.result: dict = {}
        self.codes: dict[str, int] = {}

    def say(self, text: str) -> None:
        print(text, flush=True)

    def wall(self) -> float:
        return time.monotonic() - self.t_wall0

    def _on_signal(self, signum, frame):
        # only a flag: every wait loop checks it (check_children), so no exception is ever
        # raised from inside an rclpy call
        if self.stop_signal is None:
            self.stop_signal = signum

    def check_children(self) -> None:
        """Raise :class:`Stop` after SIGINT/SIGTERM, RuntimeError if a child exited."""
        if self.stop_signal is not None:
            raise Stop(self.stop_signal)
        bad = self.procs.crashed()
        if bad:
            for name, rc in bad:
                self.crashed.add(name)
                self.failures.append(f"{name} exited with code {rc} before the end")
            raise RuntimeError("a process of the convoy exited: " + ", ".join(
                f"{n} (code {rc})" for n, rc in bad))

    def stop_children(self) -> None:
        codes = self.procs.stop_all(self.a.stop_timeout)
        self.codes.update(codes)

    def run(self) -> int:
        a, plan = self.a, self.plan
        signal.signal(signal.SIGINT, self._on_signal)
        signal.signal(signal.SIGTERM, self._on_signal)
        node = ex = mon = None
        code = EXIT_FAIL
        try:
            mode = (f"simulated time at {a.speed:g}x real time" if plan.sim_time
                    else "the wall clock (real time)")
            self.say(f"convoy: {len(plan.robots)} robots {plan.robots} on the {plan.trajectory}, "
                     f"{a.duration:g} s on {mode}; ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']}"
                     + ("" if self.domain_given else " (random; set it to choose)")
                     + f"; logs in {self.log_dir}")
            risk = domains.unsafe_reason(int(os.environ["ROS_DOMAIN_ID"])) \
                if os.environ["ROS_DOMAIN_ID"].isdigit() else None
            if risk:
                self.say(f"convoy: WARNING: {risk}")
            participants = self.participants
            if (self.dds_profile is None and participants > dds.LOCALHOST_PEERS
                    and self.procs.env.get("ROS_AUTOMATIC_DISCOVERY_RANGE") == "LOCALHOST"):
                self.say(f"convoy: WARNING: {participants} DDS participants on LOCALHOST "
                         f"discovery and a Fast DDS profile of your own: past "
                         f"{dds.LOCALHOST_PEERS} they only meet if its maxInitialPeersRange "
                         f"covers them (config/{dds.PROFILE})")
            for c in plan.children:      # before rclpy starts its threads (fork safety)
                self.check_children()
                self.procs.start(c.name, child_argv(c, plan), c.group)
            node, ex, mon = self._start_ros()
            self._wait_discovery(node, ex, mon)
            self._start_motion(node, ex, mon)
            self._run_loop(ex, mon)
            self.stop_children()
            code = self._finish(mon, interrupted=False)
        except Stop:
            self.say(f"\nconvoy: {signal.Signals(self.stop_signal).name}: stopping")
            self.stop_children()
            if mon is not None and mon.t_start is not None:
                try:
                    self._finish(mon, interrupted=True)
                except Exception as e:  # noqa: BLE001 - partial data; still clean up
                    self.say(f"convoy: no table ({e})")
            code = 128 + self.stop_signal
        except RuntimeError as e:
            self.say(f"convoy: {e}")
            code = EXIT_FAIL
        finally:
            # a second Ctrl-C must not leave orphans: ignore signals until all are stopped
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
            self.stop_children()
            unclean = {n: rc for n, rc in self.codes.items() if rc != 0 and n not in self.crashed}
            if unclean:
                for n, rc in unclean.items():
                    self.say(f"convoy: {n} did not exit cleanly (code {rc}); its last lines:\n"
                             + self.procs.tail(n))
                if code == EXIT_OK:
                    code = EXIT_FAIL
            for name in sorted(self.crashed):
                self.say(f"--- {name} (last lines of {self.procs.logs.get(name)}):\n"
                         + self.procs.tail(name))
            self.result["exit_codes"] = self.codes
            self.result["failures"] = self.failures
            self.result["exit"] = code
            if node is not None:
                try:
                    self._close_recorder()
                except Exception as e:  # noqa: BLE001 - report it, still clean up
                    self.say(f"convoy: closing the bag failed: {e}")
                    self.failures.append("bag not closed")
                    code = self.result["exit"] = EXIT_FAIL
            if a.json:
                Path(a.json).write_text(json.dumps(self.result, indent=2, default=float))
            if code == EXIT_OK and not self.keep_logs:
                shutil.rmtree(self.log_dir, ignore_errors=True)
            elif code != EXIT_OK:
                self.say(f"convoy: logs kept in {self.log_dir}")
            if node is not None:
                self._close_ros(node, ex, code)
            signal.signal(signal.SIGINT, signal.SIG_DFL)
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
        return code

    # ---- ROS side
    def _start_ros(self):
        import rclpy
        from rclpy.node import Node
        from rclpy.parameter import Parameter
        from rclpy.signals import SignalHandlerOptions

        rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
        self.rclpy = rclpy
        node = Node("convoy_monitor", parameter_overrides=[
            Parameter("use_sim_time", value=self.plan.sim_time)])
        stamped = bool(self.plan.merged.get("cmd_vel_stamped", False))
        mon = Monitor(node, self.plan.robots, stamped=stamped,
                      progress=self.plan.paces_monitor(), cost=self.a.monitor_cost,
                      complete=not (self.a.lab or self.a.dropout))
        self.estop_pub = None
        if not self.plan.sim_time:
            from std_msgs.msg import Bool

            from formation_ros.bag.topics import ESTOP_STATE_TOPIC, ESTOP_TOPIC
            from formation_ros.nodes.common import LATCHED_QOS
            from formation_ros.nodes.estop import EstopRelay
            self.estop_pub = node.create_publisher(Bool, ESTOP_TOPIC, LATCHED_QOS)
            self.estop_pub.publish(Bool(data=True))
            # the nodes take the command topic volatile: the latched state reaches them
            self.estop_state = EstopRelay(node, None, ESTOP_STATE_TOPIC)
            self.estop_state.command(True, force=True)
        if self.a.record:
            self.recorder = self._start_recorder(node)
        try:
            from rclpy.experimental import EventsExecutor
            ex = EventsExecutor()
        except ImportError:
            from rclpy.executors import SingleThreadedExecutor
            ex = SingleThreadedExecutor()
        ex.add_node(node)
        return node, ex, mon

    def _start_recorder(self, node):
        try:
            from formation_ros.bag.record import Recorder  # the bag branch's recorder
            from formation_ros.bag.writer import BagWriter
        except ImportError as e:
            raise RuntimeError(f"--record needs formation_ros.bag ({e})") from None
        out = Path(self.a.record)
        stamped = bool(self.plan.merged.get("cmd_vel_stamped", False))
        try:
            writer = BagWriter(out, custom_data={"formation_ros.robots": ",".join(self.plan.robots)})
        except Exception as e:  # noqa: BLE001 - BagError: exists, no parent folder
            raise RuntimeError(f"--record: {e}") from None
        self.say(f"convoy: recording to {out}")
        paced = any(RECORD_PROGRESS_TOPIC in item for c in self.plan.children
                    for item in c.params.get("pace_topics", []))
        return Recorder(node, writer, self.plan.robots, cmd_vel_stamped=stamped,
                        include_clock=self.plan.sim_time,
                        progress_topic=RECORD_PROGRESS_TOPIC if paced else "")

    def _lock_step_let_go(self, t_end: float) -> list[str]:
        """The sim_clock's 'lock step let go of <topic> at <t> s simulated' warnings up to
        ``t_end`` (simulated time ran on without a pace stream: a robot, the reference or
        this monitor), from its log; later ones are the robots being stopped."""
        log = self.procs.logs.get("sim_clock")
        try:
            text = log.read_text(errors="replace") if log is not None else ""
        except OSError:
            return []
        out = []
        for ln in text.splitlines():
            m = re.search(r"lock step let go of (\S+) at ([0-9.]+) s simulated: (.*)$", ln)
            if m and float(m.group(2)) <= t_end + 1e-6:
                out.append(f"{m.group(1)} at {m.group(2)} s simulated: {m.group(3).strip()}")
        return out

    def _close_recorder(self) -> None:
        if self.recorder is not None:
            self.recorder.close()
            n = sum(self.recorder.received.values())
            self.say(f"convoy: wrote {n} messages to {self.recorder.writer.path}")
            self.result["recorded_messages"] = n

    def _close_ros(self, node, ex, code: int) -> None:
        """The monitor's DDS teardown, last of all (the figures are out), bounded like every
        node's (nodes.common.TeardownGuard): this process exits with ``code`` regardless."""
        from formation_ros.nodes.common import TEARDOWN_TIMEOUT, TeardownGuard

        guard = TeardownGuard(TEARDOWN_TIMEOUT, code)
        try:
            ex.shutdown()
            node.destroy_node()
            self.rclpy.try_shutdown()
        finally:
            guard.cancel()

    def _spin(self, ex, seconds: float) -> None:
        end = time.monotonic() + seconds
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return
            ex.spin_once(timeout_sec=min(left, 0.05))

    def _other_publishers(self, node) -> list[str]:
        """Topics with more publishers than this convoy starts (one each)."""
        topics = ["/formation/reference"] + [f"/vrpn_mocap/{r}/pose" for r in self.plan.robots] \
            + [f"/{r}/cmd_vel" for r in self.plan.robots]
        if self.plan.sim_time:
            topics.append("/clock")
        return [t for t in topics if node.count_publishers(t) > 1]

    def _wait_discovery(self, node, ex, mon: Monitor) -> None:
        """Until every child node is seen with its key endpoints (by node name, so that
        short-lived probe nodes and stale participants cannot stand in for it) and every
        subscription of this monitor has a publisher."""
        want = expected_endpoints(self.plan)
        t0 = time.monotonic()
        deadline = t0 + self.a.startup_timeout
        last_note = 0.0
        restarted: list[str] = []
        while True:
            self.check_children()
            seen = set(node.get_node_names())
            lacking = {}
            for name, (subs, pubs) in want.items():
                if name not in seen:
                    lacking[name] = "not seen"
                    continue
                try:
                    have_s = {t for t, _ in node.get_subscriber_names_and_types_by_node(name, "/")}
                    have_p = {t for t, _ in node.get_publisher_names_and_types_by_node(name, "/")}
                except Exception:  # noqa: BLE001 - the node left the graph meanwhile
                    lacking[name] = "not seen"
                    continue
                miss = sorted(subs - have_s) + sorted(pubs - have_p)
                if miss:
                    lacking[name] = ", ".join(miss)
            unmatched = mon.unmatched()
            extra = self._other_publishers(node)
            if extra and not self.warned_others:
                self.warned_others = True
                self.say(f"convoy: WARNING: more publishers than this convoy has on {extra}: "
                         "another convoy in this ROS_DOMAIN_ID? Its robots and clock would mix "
                         "with these.")
                self.result["other_publishers"] = extra
            if not lacking and not unmatched:
                self.say(f"convoy: all {len(want)} processes up and discovered "
                         f"({self.wall():.1f} s)")
                return
            unseen = [n for n, w in sorted(lacking.items())
                      if w == "not seen" and n not in restarted and n in self.procs.procs]
            if (unseen and self.a.restart_unseen > 0
                    and time.monotonic() - t0 > self.a.restart_unseen
                    and time.monotonic() < deadline):
                # A process that is up but that nobody discovers: seen twice in CI, never
                # reproduced here. A new process (a new DDS participant) costs a few seconds
                # before anything moves; what the old one shows is printed first.
                self.say(f"convoy: WARNING: {unseen} not discovered after "
                         f"{time.monotonic() - t0:.0f} s; restarting them once"
                         + self._why_unseen(unseen, node, want))
                for n in unseen:
                    code = self.procs.restart(n, self.a.stop_timeout)
                    self.say(f"convoy: {n} restarted (the old process exited with {code})")
                restarted += unseen
                self.result["restarted"] = list(restarted)
            if time.monotonic() > deadline:
                self.failures.append("discovery timed out")
                raise RuntimeError(
                    f"discovery timed out after {self.a.startup_timeout:g} s: "
                    + "; ".join(f"{n}: {w}" for n, w in sorted(lacking.items()))
                    + (f"; nothing published yet on {unmatched}" if unmatched else "")
                    + self._why_unseen(sorted(lacking), node, want))
            if time.monotonic() - last_note > 5.0 and self.wall() > 5.0 and not self.a.quiet:
                last_note = time.monotonic()
                self.say(f"convoy: waiting for {len(lacking)} node(s) {sorted(lacking)[:4]} "
                         f"and {len(unmatched)} topic(s) ({self.wall():.0f} s)")
            self._spin(ex, 0.1)

    #: mocap samples of each robot a recording holds before the start (its initial posture)
    RECORD_BEFORE_START = 3

    def _wait_recorder_poses(self, ex, deadline: float) -> None:
        """With --record on wall clock, the bag starts with every robot at rest: wait until
        the recorder has each robot's first mocap samples (its subscriptions can match
        after discovery has seen the nodes, and a slow machine then loses the start of the
        run). On simulated time nothing moves before the clock starts, and the simulators
        publish on the clock."""
        if self.recorder is None or self.plan.sim_time:
            return
        from formation_ros.bag.topics import mocap_topic
        topics = [mocap_topic(r) for r in self.plan.robots]
        while True:
            self.check_children()
            short = [t for t in topics
                     if self.recorder.received.get(t, 0) < self.RECORD_BEFORE_START]
            if not short:
                return
            if time.monotonic() > deadline:
                raise RuntimeError(f"--record: fewer than {self.RECORD_BEFORE_START} mocap "
                                   f"samples recorded yet on {short}")
            self._spin(ex, 0.05)

    def _start_motion(self, node, ex, mon: Monitor) -> None:
        """Unpause the clock (simulated time) or call the trajectory's ~/start (wall)."""
        deadline = time.monotonic() + 30.0
        self._wait_recorder_poses(ex, deadline)
        if self.plan.sim_time:
            from rclpy.parameter import Parameter
            from rclpy.parameter_client import AsyncParameterClient
            client = AsyncParameterClient(node, "sim_clock")
            while not client.services_are_ready():
                self.check_children()
                if time.monotonic() > deadline:
                    raise RuntimeError("the sim_clock's parameter service never appeared")
                self._spin(ex, 0.05)
            fut = client.set_parameters([Parameter("paused", value=False)])
            what = "start the clock"
        else:
            from std_srvs.srv import Trigger
            # the robots are held by the e-stop (latched, sent at start-up) so that they
            # stay at their initial postures until the trajectory starts, as with
            # simulated time; wait until each one reports it
            while True:
                self.check_children()
                held = [r for r, (lvl, msg) in zip(self.plan.robots, mon.status)
                        if "e-stop" not in msg]
                if not held:
                    break
                if time.monotonic() > deadline:
                    raise RuntimeError(f"robots not held by the e-stop: {held}")
                self._spin(ex, 0.05)
            cli = node.create_client(Trigger, "/trajectory/start")
            while not cli.service_is_ready():
                self.check_children()
                if time.monotonic() > deadline:
                    raise RuntimeError("the trajectory's ~/start service never appeared")
                self._spin(ex, 0.05)
            fut = cli.call_async(Trigger.Request())
            what = "start the trajectory"
        while not fut.done():
            self.check_children()
            if time.monotonic() > deadline:
                raise RuntimeError(f"could not {what}: no answer")
            self._spin(ex, 0.05)
        if self.estop_pub is not None:
            from std_msgs.msg import Bool
            self.estop_pub.publish(Bool(data=False))     # release: the run begins
            self.estop_state.command(False, force=True)
            mon.faults = [0] * len(mon.faults)           # the e-stop hold is not a fault
        self.t_motion_wall = time.monotonic()
        self.say(f"convoy: {what}: go ({self.wall():.1f} s)")

    def _run_loop(self, ex, mon: Monitor) -> None:
        a = self.a
        first_deadline = time.monotonic() + max(a.start_timeout, 10.0 / a.speed)
        # a generous bound on the whole run: it must not hang if simulated time stalls
        run_deadline = time.monotonic() + 3.0 * a.duration / a.speed + 120.0
        next_print = time.monotonic() + 1.0
        while True:
            self._spin(ex, 0.1)
            self.check_children()
            now_wall = time.monotonic()
            if mon.t_start is None or not all(mon.desired):
                if now_wall > first_deadline:
                    silent = [r for r, d in zip(self.plan.robots, mon.desired) if not d]
                    self.failures.append("convoy did not form")
                    why = [f"no control output from {silent}"] if silent else []
                    if mon.t_start is None:
                        # in lock step the clock waits at the first step for every robot
                        why.append("no reference in motion")
                    raise RuntimeError("the convoy did not start: " + "; ".join(why)
                                       + self._why_silent(mon, silent))
            else:
                t = mon.now() - mon.t_start
                if t >= a.duration + END_MARGIN:    # the clock is past the end
                    self.t_end_wall = now_wall
                    self._drain(ex, mon)
                    return
            if now_wall > run_deadline:
                self.failures.append("run stalled")
                raise RuntimeError("the run stalled: simulated time did not reach the end")
            if not a.quiet and now_wall >= next_print:
                next_print += 1.0
                self.say(self._progress(mon))

    def _drain(self, ex, mon: Monitor) -> None:
        """Simulated time has passed the end; spin until this monitor has every robot's
        steps up to it too. A monitor paced by the clock is at most a step behind; one
        that is not (``--no-pace``, wall clock) can be seconds behind on a loaded
        machine, and its figures would miss the end of the run. A robot that stopped
        stepping is waited for until no data has come for DRAIN_TIMEOUT wall seconds."""
        target = mon.t_start + self.a.duration + 0.5 * END_MARGIN
        last, since = mon.data_time(), time.monotonic()
        while mon.data_time() < target:
            self._spin(ex, 0.05)
            self.check_children()
            now = time.monotonic()
            if mon.data_time() != last:
                last, since = mon.data_time(), now
            elif now - since > DRAIN_TIMEOUT:
                self.say(f"convoy: the monitor's data stops at t="
                         f"{last - mon.t_start:.2f} s, not the end of the run")
                break
        self._spin(ex, 0.05)     # what else of the last step is on its way
        self.result["drain_wall_s"] = round(time.monotonic() - self.t_end_wall, 3)

    def _why_unseen(self, names: list[str], node=None, want: dict | None = None) -> str:
        """For each child the monitor never saw: whether its process is alive, how many
        publishers its topics have here (its DDS participant may be known while its node
        name is not), and the end of its log after it was asked (SIGUSR1) to print its
        threads' stacks."""
        alive = [n for n in names if self.procs.running(n)]
        for n in alive:
            try:
                os.kill(self.procs.procs[n].pid, signal.SIGUSR1)
            except ProcessLookupError:
                pass
        if alive:
            time.sleep(1.0)            # let faulthandler write
        lines = []
        for n in names:
            if n not in self.procs.procs:
                continue
            state = "running" if n in alive else f"exited ({self.procs.procs[n].returncode})"
            lines.append(f"  {n}: process {self.procs.procs[n].pid} {state}; "
                         f"the end of {self.procs.logs.get(n)}:")
            if node is not None and want and n in want:
                counts = [f"{t} {node.count_publishers(t)}" for t in sorted(want[n][1])]
                lines.insert(len(lines) - 1, f"  {n}: publishers seen here of its topics: "
                             + ", ".join(counts))
            lines += [f"    | {t}" for t in self.procs.tail(n, 40).splitlines()]
        return ("\n" + "\n".join(lines)) if lines else ""

    def _why_silent(self, mon: Monitor, silent: list[str]) -> str:
        """Each silent robot's last status and the last lines of its node's log: what a
        user (or a CI log) needs to see why it never moved."""
        lines = []
        for j, r in enumerate(self.plan.robots):
            if r not in silent:
                continue
            lvl, msg = mon.status[j]
            proc = next((spec.name for _, k, spec in robot_nodes(self.plan.children)
                         if k == j), "?")
            level = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}.get(lvl, "none")
            lines.append(f"  {r} ({proc}): last status {level}: {msg}")
            log = self.procs.logs.get(proc)
            try:
                tail = log.read_text(errors="replace").splitlines()[-4:] if log else []
            except OSError:
                tail = []
            lines += [f"    | {t}" for t in tail]
        return ("\n" + "\n".join(lines)) if lines else ""

    def _progress(self, mon: Monitor) -> str:
        t = mon.now() - mon.t_start if mon.t_start is not None else math.nan
        errs = " ".join(f"{e * 100:5.2f}" if math.isfinite(e) else "  -  " for e in mon.err)
        taus = " ".join(f"{x:4.2f}" if math.isfinite(x) else " -  " for x in mon.tau[1:])
        bad = [f"{self.plan.robots[j]}: {m}" for j, (lvl, m) in enumerate(mon.status) if lvl >= 2]
        line = (f"t={t:6.1f} s (wall {time.monotonic() - self.t_motion_wall:5.1f} s) | "
                f"|x~| cm: {errs} | tau s: {taus or '-'} | closest {mon.min_gap():.3f} m")
        if bad:
            line += " | " + "; ".join(bad)
        return line

    def _finish(self, mon: Monitor, interrupted: bool) -> int:
        a, plan = self.a, self.plan
        if mon.t_start is None:
            raise RuntimeError("no data: the trajectory never started")
        t0 = mon.t_start
        end = t0 + a.duration
        robots = mon.series(t0, end, orientation_is_true=not a.random_orientation)
        if any(r.t.size == 0 for r in robots):
            raise RuntimeError("no data from " + ", ".join(
                plan.robots[j] for j, r in enumerate(robots) if r.t.size == 0))
        m = score(robots, threshold=a.form_threshold)
        if a.save_series:
            cols = ("t", "x", "y", "theta", "ref_x", "ref_y", "theta_d", "theta_hat", "nu",
                    "omega", "tau")
            np.savez(a.save_series, robots=np.array(plan.robots), **{
                f"{c}_{j}": getattr(r, c) for j, r in enumerate(robots) for c in cols})
        paper = plan.trajectory if len(plan.robots) == 3 and plan.trajectory in (
            "circle", "lemniscate") else None
        wall_run = getattr(self, "t_end_wall", time.monotonic()) - self.t_motion_wall
        sim_run = min(mon.now() - t0, a.duration)
        self.say("")
        self.say(f"RMS over the run ({sim_run:.1f} s simulated in {wall_run:.1f} s wall, "
                 f"{sim_run / wall_run:.2f}x real time; formed = every robot's final RMS "
                 f"||x~|| < {a.form_threshold:g} m):")
        self.say(format_table(m, paper))
        try:
            off = score(offline_prediction(plan, a).robots, threshold=a.form_threshold)
            self.say("offline simulation of the same set-up (core.sim, no DDS): distance "
                     + " ".join(f"{r.rms_distance:.4f}" for r in off.robots) + ", orientation "
                     + " ".join(f"{r.rms_orientation:.4f}" for r in off.robots)
                     + ", observation " + " ".join(f"{r.rms_observation:.4f}" for r in off.robots))
            self.result["offline"] = [{"name": r.name, "rms_distance": r.rms_distance,
                                       "rms_orientation": r.rms_orientation,
                                       "rms_observation": r.rms_observation}
                                      for r in off.robots]
        except Exception as e:  # noqa: BLE001 - a comparison only; never fail the run on it
            self.say(f"(no offline comparison: {e})")
        period = float(plan.merged.get("control_period", 0.02))
        rates = [s.t.size / a.duration for s in robots]
        self.say("control steps per second: " + " ".join(f"{x:.1f}" for x in rates)
                 + f" (nominal {1.0 / period:g})")
        own = []
        for name, _, _ in robot_nodes(plan.children):
            k = mon.node_counts.get(name, {})
            own.append((name, k.get("steps", "?"), k.get("own_pose.accepted", "?")))
        if own:
            self.say("robot nodes' own counts (last 1 Hz report): steps " + " ".join(
                x[1] for x in own) + ", own mocap samples accepted " + " ".join(x[2] for x in own)
                + " of " + " ".join(str(len(x)) for x in mon.mocap) + " received here")
            self.result["node_counts"] = {n: {"steps": st, "mocap_accepted": acc}
                                          for n, st, acc in own}
        formed = all(r.final_distance < a.form_threshold for r in m.robots)
        broken: list[str] = []
        if plan.sim_time:
            let_go = self._lock_step_let_go(t0 + a.duration)
            self.result["lock_step_let_go"] = let_go
            self.say("lock step: held throughout" if not let_go else
                     f"lock step: LET GO {len(let_go)} time(s), so this run is not the offline "
                     "one: " + "; ".join(let_go))
            # in lock step every robot steps at every instant (not with dropouts, nor on
            # lab streams, whose delivery gaps silence a robot for seconds)
            if plan.paces_monitor() and not (a.lab or a.dropout):
                broken = (lock_step_verdict.stalls(let_go, plan.robots, t0)
                          + lock_step_verdict.missing_steps(
                              plan.robots, [r.t for r in robots], a.duration, period))
                self.result["lock_step_broken"] = broken
        self.say("faults seen (status ERROR): " + ", ".join(
            f"{plan.robots[j]} {k}" for j, k in enumerate(mon.faults)))
        cpu = dict(self.procs.cpu)
        if cpu:
            import resource
            ru = resource.getrusage(resource.RUSAGE_SELF)
            cpu["convoy (this runner)"] = ru.ru_utime + ru.ru_stime
            self.say(f"CPU seconds: {sum(cpu.values()):.1f} in all (" + ", ".join(
                f"{n} {c:.1f}" for n, c in cpu.items()) + ")")
        self.result["cpu_s"] = cpu
        self.result["received"] = {
            name: {"mocap": len(mon.mocap[j]), "desired_pose": len(mon.desired[j]),
                   "estimated_pose": len(mon.estimated[j]), "cmd_vel": len(mon.cmd[j]),
                   "delay": len(mon.delay[j])} for j, name in enumerate(plan.robots)}
        self.result.update({
            "robots": plan.robots, "trajectory": plan.trajectory, "speed": a.speed,
            "sim_time": plan.sim_time, "duration": a.duration, "t_start": t0,
            "wall_run_s": wall_run, "sim_run_s": sim_run,
            "wall_total_s": self.wall(), "formed": formed, "interrupted": interrupted,
            "faults": mon.faults, "min_spacing": m.min_spacing,
            "min_spacing_formed": m.min_spacing_formed, "formed_time": m.formed_time,
            "initial": plan.initial,
            "rows": [{"name": r.name, "rms_distance": r.rms_distance,
                      "rms_orientation": r.rms_orientation, "rms_observation": r.rms_observation,
                      "converge_time": r.converge_time, "final_distance": r.final_distance,
                      "samples": int(s.t.size), "steps_per_s": rate}
                     for r, s, rate in zip(m.robots, robots, rates)],
        })
        if interrupted:
            return EXIT_FAIL
        if broken:
            self.failures.append("lock step broken")
            self.say("convoy: FAILED: lock step broke, so this run is not the offline one: "
                     + "; ".join(broken))
            return EXIT_FAIL
        if not formed:
            self.failures.append("convoy did not form")
            self.say("convoy: the convoy did not form (final RMS ||x~|| "
                     + ", ".join(f"{r.final_distance:.4f}" for r in m.robots) + " m)")
            return EXIT_FAIL
        self.say(f"convoy: formed; {self.wall():.1f} s wall in all")
        return EXIT_OK


def offline_prediction(plan: Plan, a: argparse.Namespace):
    """The core's offline simulation of the same set-up (initial postures, gains, mocap
    rate and noise, seed): what the DDS run should reproduce."""
    from dataclasses import fields

    from formation_ros.core.sim import SimConfig, simulate

    m = plan.merged
    names = {f.name for f in fields(Gains)}
    gains = Gains.from_mapping({k: v for k, v in m.items() if k in names})
    traj = (make_trajectory("waypoints", m.get("waypoints_file", ""))
            if plan.trajectory == "waypoints" else plan.trajectory)
    cfg = SimConfig(trajectory=traj, followers=len(plan.robots) - 1, duration=a.duration,
                    control_period=float(m.get("control_period", 0.02)),
                    mocap_rate=float(m.get("mocap_rate", 100.0)), mocap_noise=a.noise,
                    mocap_dropout=a.dropout, latency=0.0, seed=a.seed,
                    initial=plan.initial, heading_guess=float(m.get("init_heading", 0.0)),
                    gains=gains, delay_form=str(m.get("delay_form", "chain")),
                    **(lab.OFFLINE if getattr(a, "lab", False) else {}))
    return simulate(cfg)


def main(argv: Sequence[str] | None = None) -> int:
    a = parse_args(argv)
    try:
        runner = Runner(a)
    except ValueError as e:
        print(f"convoy: error: {e}", file=sys.stderr)
        return 2
    return runner.run()


if __name__ == "__main__":
    sys.exit(main())
