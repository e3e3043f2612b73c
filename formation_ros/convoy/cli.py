"""``convoy``: a whole simulated convoy over DDS, for hosts without ``ros2 launch``.

Starts, each in its own process: the ``trajectory`` node, the ``leader``, ``n`` ``follower``
nodes, ``n + 1`` ``khepera_sim`` robots and (unless ``--wall-clock``) the ``sim_clock``
that drives ``/clock`` at ``--speed`` × real time, every node with ``use_sim_time:=true``.
It waits for discovery with a deadline, starts the clock, prints one progress line per
second (simulated time, each robot's ‖x̃‖ and delay τ, the closest pair), and at the end
the paper's RMS table, scored by :mod:`formation_ros.analysis.metrics` on series built by
:func:`formation_ros.analysis.series.build_series`: the same code as the offline simulation
and the bag report.

The children and how they are stopped: :mod:`.processes`. Exit status: 0 when the convoy
formed; 1 when a child crashed or exited unclean, the convoy did not form, or discovery
timed out; 2 on bad arguments; 130/143 after SIGINT/SIGTERM.
"""
from __future__ import annotations

import argparse
import math
import shlex
import sys
from pathlib import Path
from typing import Sequence

from .results import EXIT_USAGE
from .runner import Runner


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog='convoy', description='Run a simulated convoy over DDS: trajectory, leader, '
        'followers and one khepera_sim per robot, each its own process; live progress and '
        "the paper's RMS table at the end.")
    ap.add_argument('--robots', type=int, default=None,
                    help="robots in the convoy, leader included (default: the params file's "
                    'robots list, else 3)')
    ap.add_argument('--duration', type=float, default=60.0, help='simulated seconds of '
                    "trajectory (default 60, the paper's runs)")
    ap.add_argument('--trajectory', choices=('circle', 'lemniscate', 'waypoints'), default=None,
                    help="default: the params file's, else circle")
    ap.add_argument('--waypoints', default=None, help='waypoint file for --trajectory waypoints')
    ap.add_argument('--params-file', default=None, help='ROS params file for every node '
                    "(default: the package's config/convoy.yaml)")
    ap.add_argument('--speed', type=float, default=1.0, help='simulated seconds per wall '
                    'second (default 1 = real time); e.g. 4 runs the 60 s circle in 15 s')
    ap.add_argument('--clock-step', type=float, default=None,
                    help='simulated seconds per /clock message; default the control period '
                    '(one control instant a tick, the simulators emit every mocap sample '
                    'the tick spans): every /clock message costs every node a callback')
    ap.add_argument('--no-pace', action='store_true',
                    help='let simulated time run at --speed even when the convoy falls behind '
                    '(default: the clock waits for the slowest robot)')
    # tests only: seconds slept in every monitor callback (a monitor slower than the run)
    ap.add_argument('--monitor-cost', type=float, default=0.0, help=argparse.SUPPRESS)
    ap.add_argument('--pace-lag', type=float, default=None, metavar='S',
                    help='simulated seconds the clock may run ahead of the slowest robot '
                    '(default: lock step, one control period less one clock step; three '
                    'control periods with --dropout)')
    ap.add_argument('--pace-silent', type=float, default=None, metavar='S',
                    help='wall seconds the clock waits for a robot that has gone quiet '
                    '(stalled, crashed, in fault) before it runs on without it, which fails '
                    "a lock-step run (default: sim_clock's silent_after, 10 s; 3 s with --lab)")
    ap.add_argument('--wall-clock', action='store_true', help='no /clock: every node on the '
                    'system clock, as in the lab (real time only)')
    ap.add_argument('--noise', type=float, default=0.0, help='mocap noise std per axis [m]')
    ap.add_argument('--latency', type=float, default=0.0, help='mocap latency [s]')
    ap.add_argument('--dropout', type=float, default=0.0, help='mocap dropout probability')
    ap.add_argument('--random-orientation', action='store_true',
                    help='the simulators publish random orientations (robot nodes must not '
                    'care; orientation scores are then not available)')
    ap.add_argument('--seed', type=int, default=0, help='seed of the initial postures and noise')
    ap.add_argument('--spacing', type=float, default=0.2,
                    help='initial spacing along the path start [m] (default 0.2)')
    ap.add_argument('--set', action='append', metavar='NAME:=VALUE',
                    help='extra parameter for every node (repeatable)')
    ap.add_argument('--record', default=None, metavar='DIR', help='record the run to a bag in DIR')
    ap.add_argument('--form-threshold', type=float, default=0.01,
                    help="the convoy formed if every robot's RMS ||x~|| over the last 10%% of "
                    'the run is below this [m] (default 0.01)')
    ap.add_argument('--startup-timeout', type=float, default=90.0,
                    help='wall seconds to wait for every process and topic (default 90)')
    ap.add_argument('--start-timeout', type=float, default=60.0,
                    help='wall seconds from the start of motion until every robot has sent '
                    'control output (default 60)')
    ap.add_argument('--restart-unseen', type=float, default=30.0, metavar='S',
                    help='restart, once, a child still not discovered after S wall seconds '
                    '(its log and stacks are printed first; 0: never; default 30)')
    ap.add_argument('--prefix', action='append', default=[], metavar='NAME=CMD',
                    help="run child NAME (e.g. follower_1) under CMD, as launch's prefix does "
                    "(e.g. 'valgrind', 'python -X importtime'); repeatable")
    ap.add_argument('--stop-timeout', type=float, default=10.0,
                    help='wall seconds a child gets to exit after SIGINT before SIGKILL')
    ap.add_argument('--log-dir', default=None, help="keep each child's output here "
                    '(default: a temporary folder, removed after a clean run)')
    ap.add_argument('--json', default=None, metavar='FILE', help='write the figures as JSON')
    ap.add_argument('--save-series', default=None, metavar='FILE.npz',
                    help="save every robot's scored series (numpy .npz) for plotting")
    ap.add_argument('--quiet', action='store_true', help='no progress lines')
    ap.add_argument('--host', action='store_true', help='every robot node in one robot_host '
                    'process (one executor) instead of one process each')
    ap.add_argument('--lab', action='store_true', help='real-lab streams: the simulated robots '
                    "on the stream preset 'lab' (bursts, gaps, pivot off the axle, glitches, "
                    "odometry on the robot's clock), the robots on the robust estimator with "
                    'that odometry')
    return ap


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    """The runner's arguments, checked (a bad one exits 2 with argparse's message)."""
    ap = _parser()
    a = ap.parse_args(argv)
    if a.robots is not None and not 1 <= a.robots <= 200:
        ap.error(f'--robots must be in 1..200, got {a.robots}')
    for name in ('duration', 'speed', 'spacing', 'form_threshold', 'startup_timeout',
                 'start_timeout', 'stop_timeout'):
        v = getattr(a, name)
        if not (math.isfinite(v) and v > 0):
            ap.error(f"--{name.replace('_', '-')} must be > 0, got {v}")
    if not (math.isfinite(a.restart_unseen) and a.restart_unseen >= 0):
        ap.error(f'--restart-unseen must be >= 0, got {a.restart_unseen}')
    prefixes = {}
    for item in a.prefix:
        name, sep, cmd = item.partition('=')
        words = shlex.split(cmd) if sep else []
        if not name or not words:
            ap.error(f'--prefix wants NAME=CMD, got {item!r}')
        prefixes[name] = words
    a.prefix = prefixes
    if a.clock_step is not None and not (math.isfinite(a.clock_step) and a.clock_step > 0):
        ap.error(f'--clock-step must be > 0, got {a.clock_step}')
    if a.pace_lag is not None and not (math.isfinite(a.pace_lag) and a.pace_lag >= 0.001):
        ap.error(f'--pace-lag must be >= 0.001, got {a.pace_lag}')
    if a.pace_silent is not None and not (math.isfinite(a.pace_silent) and a.pace_silent > 0):
        ap.error(f'--pace-silent must be > 0, got {a.pace_silent}')
    for name in ('noise', 'latency'):
        v = getattr(a, name)
        if not (math.isfinite(v) and v >= 0):
            ap.error(f'--{name} must be >= 0, got {v}')
    if not 0 <= a.dropout < 1:
        ap.error(f'--dropout must be in [0, 1), got {a.dropout}')
    if a.wall_clock and a.speed != 1.0:
        ap.error('--wall-clock runs in real time: drop --speed')
    for item in a.set or []:
        if ':=' not in item or not item.partition(':=')[0]:
            ap.error(f'--set wants NAME:=VALUE, got {item!r}')
    if a.record:
        rec = Path(a.record)
        if rec.exists():
            ap.error(f'--record {a.record}: exists already (a bag is never overwritten)')
        if not rec.resolve().parent.is_dir():
            ap.error(f'--record {a.record}: folder {rec.resolve().parent} does not exist')
    if a.params_file and not Path(a.params_file).is_file():
        ap.error(f'--params-file {a.params_file}: no such file')
    if a.waypoints and not Path(a.waypoints).is_file():
        ap.error(f'--waypoints {a.waypoints}: no such file')
    return a


def main(argv: Sequence[str] | None = None) -> int:
    a = parse_args(argv)
    try:
        runner = Runner(a)
    except ValueError as e:
        print(f'convoy: error: {e}', file=sys.stderr)
        return EXIT_USAGE
    return runner.run()


if __name__ == '__main__':
    sys.exit(main())
