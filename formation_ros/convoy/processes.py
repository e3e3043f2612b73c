"""The convoy's child processes: how each executable is started, and the process groups.

Every child is the leader of its own process group (so a terminal's Ctrl-C reaches only the
runner, which then stops them in order: robot nodes first, so they send their zero command
while the simulators still listen) and gets ``PR_SET_PDEATHSIG`` so it is terminated even
if the runner is killed with SIGKILL. Stopping is SIGINT to the group, then SIGKILL after a
timeout.
"""
from __future__ import annotations

import ctypes
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Sequence

from formation_ros.contract import ROBOT_EXES

from . import dds, domains
from .plan import PACKAGE_ROOT, NodeSpec

#: console script -> the module fallback (``python -m <module> [argv...]``)
EXECUTABLES = {
    'trajectory': ('formation_ros.nodes.trajectory', []),
    **{exe: ('formation_ros.nodes.robot.node', [exe]) for exe in ROBOT_EXES},
    'robot_host': ('formation_ros.nodes.robot_host', []),
    'khepera_sim': ('formation_ros.nodes.khepera_sim', []),
    'sim_clock': ('formation_ros.nodes.sim_clock', []),
}
#: the order children are stopped in, by :attr:`NodeSpec.group`
STOP_ORDER = ('node', 'sim', 'clock')
#: wall seconds a child that did not stop gets to write its stacks before SIGKILL
STACKS_WAIT = 0.5


def convoy_env(participants: int):
    """The children's environment, with this process's set to match (it is the monitor):
    ``(env, domain lease or None, DDS profile or None)``."""
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join(
        [str(PACKAGE_ROOT)] + [p for p in env.get('PYTHONPATH', '').split(os.pathsep) if p])
    # Two simulated convoys in one DDS domain would drive each other's robots (and share
    # /clock): unless ROS_DOMAIN_ID says which, reserve a free one in 1..100.
    lease = None
    if 'ROS_DOMAIN_ID' not in os.environ:
        lease = domains.reserve()
        os.environ['ROS_DOMAIN_ID'] = str(lease.domain)
    env['ROS_DOMAIN_ID'] = os.environ['ROS_DOMAIN_ID']
    # A simulated convoy stays on this host unless asked otherwise: with Jazzy's default
    # (SUBNET) its cmd_vel topics would reach real robots on the lab network.
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    # past 32 participants LOCALHOST discovery needs the package's profile (convoy/dds.py)
    profile = dds.localhost_profile_env(env, participants=participants)
    dds.localhost_profile_env(os.environ, participants=participants)
    env.setdefault('PYTHONUNBUFFERED', '1')
    env.setdefault('RCUTILS_COLORIZED_OUTPUT', '0')
    return env, lease, profile


def find_executable(name: str) -> list[str]:
    """How to start ``name``: its console script next to ``sys.executable`` (a venv's
    ``bin/``), else in ``<prefix>/lib/formation_ros/`` (a colcon install), else
    ``python -m`` its module with this interpreter."""
    candidates = [Path(sys.executable).parent / name]
    # colcon: <prefix>/lib/pythonX.Y/site-packages/formation_ros -> <prefix>/lib/formation_ros
    pkg = Path(__file__).resolve().parents[1]
    for parent in pkg.parents:
        if parent.name == 'lib':
            candidates.append(parent / 'formation_ros' / name)
            break
    for c in candidates:
        if c.is_file() and os.access(c, os.X_OK):
            return [str(c)]
    module, extra = EXECUTABLES[name]
    return [sys.executable, '-m', module, *extra]


def ros_value(v) -> str:
    """A parameter value for ``-p name:=value`` that rcl reads back with the same type
    (a float always carries a ``.`` or an exponent, so it stays a double)."""
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f'non-finite parameter value {v!r}')
        return repr(v)
    if isinstance(v, (list, tuple)):
        if v and all(isinstance(x, int) and not isinstance(x, bool) for x in v):
            return '[' + ', '.join(str(x) for x in v) + ']'
        if not all(isinstance(x, str) for x in v):
            raise ValueError(f'only lists of strings or integers are passed with -p, got {v!r}')
        return '[' + ', '.join("'" + x.replace("'", "''") + "'" for x in v) + ']'
    return str(v)


def child_argv(c: NodeSpec, plan) -> list[str]:
    """The command line of node ``c`` of ``plan`` (a :class:`~.plan.Plan`): its prefix,
    executable, the params files and its own parameters."""
    argv = list(plan.prefix.get(c.name, [])) + find_executable(c.exe) + ['--ros-args']
    if c.exe != 'sim_clock':
        for f in plan.params_files:
            argv += ['--params-file', f]
    for k, v in c.params.items():
        argv += ['-p', f'{k}:={ros_value(v)}']
    if c.exe != 'robot_host':          # in one process it would rename every hosted node
        argv += ['-r', f'__node:={c.name}']
    return argv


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
        self.dumped: set[str] = set()    # children that did not stop and were asked for stacks
        self.logs: dict[str, Path] = {}
        self.cpu: dict[str, float] = {}     # CPU seconds (user + system) of exited children
        try:
            self.libc = ctypes.CDLL('libc.so.6', use_errno=True) if sys.platform == 'linux' else None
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
        log.replace(log.with_name(f'{name}.1.log'))
        self.start(name, self.argv[name], self.groups[name])
        return code

    def start(self, name: str, argv: list[str], group: str) -> None:
        self.argv[name] = argv
        log = self.log_dir / f'{name}.log'
        self.logs[name] = log
        f = open(log, 'wb')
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
        """SIGINT each one's group, wait up to ``timeout`` s, then SIGKILL what is left,
        after asking it (SIGUSR1: faulthandler, which every node registers) to write its
        threads' stacks to its log (:attr:`dumped`). Returns the exit codes; a killed child
        reports ``-9``."""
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
            self._signal(self.procs[n], signal.SIGUSR1)
            self.dumped.add(n)
        end = time.monotonic() + (STACKS_WAIT if left else 0.0)
        while left and time.monotonic() < end:        # faulthandler writes from C at once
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
        for group in STOP_ORDER:
            names = [n for n, g in self.groups.items() if g == group]
            if names:
                codes.update(self.stop(names, timeout))
        return codes

    def tail(self, name: str, lines: int = 15) -> str:
        try:
            text = self.logs[name].read_text(errors='replace').splitlines()
        except OSError:
            return ''
        return '\n'.join(text[-lines:])
