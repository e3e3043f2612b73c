"""``report BAG [--out DIR]``: the paper's RMS table, figures and a CSV from a bag.

Two kinds of bag:

* a convoy run (ours: ``/N/desired_pose`` and friends present): each robot's series is taken
  at its control ticks (the ``desired_pose`` stamps) and scored by ``core.metrics.score``:
  distance ``‖x̃‖``, orientation ``θ_d − θ``, observation ``θ − θ̂`` (θ from the cameras), and
  the minimum inter-robot distance;
* a foreign bag (only mocap positions and the rigid body's orientation, someone else's
  experiment, ``--pose``): :mod:`.foreign` puts every topic on the receive clock, estimates
  the rigid body's yaw offset and lever arm, and scores the paper's observers, the robust
  estimator and a finite-difference baseline side by side. The turn rate comes from an
  odometry, IMU or command topic (``--omega-topic``, or found in the bag).

No equation is implemented here: the math is the core's. This module reads, aligns, prints
and draws (matplotlib, non-interactive Agg backend).
"""

from __future__ import annotations

import argparse
import csv
import fnmatch
import math
import os
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .errors import BagError
from .foreign import format_foreign, pick_omega_topic, score_foreign, write_foreign_outputs
from .decode import Timed, read_topic
from .open import Bag, open_bag
from .topics import (
    COMMAND_TYPES, JOINT_STATE, MULTI_DOF_TRAJECTORY, ODOMETRY, POSE_STAMPED, POSE_TYPES, RATE_TYPES,
    mocap_topic,
)

NS = 1_000_000_000


# --------------------------------------------------------------------------- reading


def find_robots(bag: Bag) -> list[str]:
    """Robot names of a convoy bag: those with ``/N/desired_pose``, leader (sorted first) first."""
    names = []
    for topic in bag.topics:
        if fnmatch.fnmatchcase(topic, '/*/desired_pose') and topic.count('/') == 2:
            names.append(topic.split('/')[1])
    return sorted(names)


def run_origin_ns(bag: Bag, robots: Sequence[str]) -> int:
    """t = 0 of the run: the reference's start (stamp − time_from_start) from the first
    ``/formation/reference`` point with a non-zero ``time_from_start`` (as the live ``convoy``
    runner takes it: a reference published before the clock started says nothing), else the
    first reference, else the first tick."""
    ref = '/formation/reference'
    if ref in bag.topics and bag.topics[ref] == MULTI_DOF_TRAJECTORY:
        refs = read_topic(bag, ref, columns=('time_from_start_ns',))
        if len(refs):
            tfs = refs['time_from_start_ns'].astype(np.int64)
            moving = np.flatnonzero(tfs)
            k = int(moving[0]) if moving.size else 0
            return int(refs.stamps[k] - tfs[k])
    first = [int(ticks.stamps[0]) for ticks in (read_topic(bag, f'/{r}/desired_pose', columns=()) for r in robots)
             if len(ticks)]
    if not first:
        raise BagError('no control tick in the bag: every /N/desired_pose topic is empty')
    return min(first)


def _seconds(t_ns: np.ndarray, base_ns: int) -> np.ndarray:
    """``t_ns − base_ns`` in float seconds computed as ``sec + nanosec·1e-9``, exactly as the
    live runner converts a ``builtin_interfaces/Time`` (so a sim-time bag, base 0, gives the
    live run's floats bit for bit). ``base_ns`` is whole seconds: an epoch stamp (1.7e9 s)
    as a float would keep only ~0.2 µs."""
    d = np.asarray(t_ns, dtype=np.int64) - np.int64(base_ns)
    return (d // NS).astype(float) + (d % NS).astype(float) * 1e-9


def convoy_series(bag: Bag, robots: Sequence[str] | None = None, duration: float | None = None,
                  ) -> tuple[list[Any], list[str], int]:
    """Each robot's ``core.metrics.RobotSeries`` at its control ticks, built by
    :func:`formation_ros.tools.series.build_series` — the function and the inputs the live
    ``convoy`` runner scores with, so a recorded run reports the table the run printed:

    * ticks: ``/N/desired_pose`` stamps (x_d(t − τ_j), θ_d);
    * x, y, θ: the mocap ``/vrpn_mocap/N/pose`` (the true pose) interpolated to each tick
      by header stamp; θ̂ from ``/N/estimated_pose``; τ from ``/N/delay`` (``tau``);
    * ν, ω: the first ``/N/cmd_vel`` received at or after the tick (bag receive time; the
      live runner uses its own receive time — the recorder runs on the same node, same clock);
    * window: ticks in ``[t0, t0 + duration]`` (the live run scores ``--duration`` seconds
      from the reference's start t0), every tick from t0 on if ``duration`` is None.

    Returns (series, robot names, origin in ns).
    """
    from formation_ros.tools.series import build_series

    names = list(robots) if robots else find_robots(bag)
    if not names:
        raise BagError(f'{bag.path} is not a convoy run (no /N/desired_pose topic); for a foreign bag name '
                       f'its pose topic with --pose; it has: {bag.describe_topics()}')
    origin = run_origin_ns(bag, names)
    base = 0 if origin < 1_000_000 * NS else (origin // NS) * NS
    t0 = float(_seconds(np.array([origin]), base)[0])
    t_range = (t0, t0 + duration if duration is not None else math.inf)
    series = []
    for j, name in enumerate(names):
        des = _poses(bag, f'/{name}/desired_pose', (POSE_STAMPED,))
        moc = _poses(bag, mocap_topic(name), POSE_TYPES)
        est = _poses(bag, f'/{name}/estimated_pose', (POSE_STAMPED,))
        cmd = None
        cmd_topic = f'/{name}/cmd_vel'
        if cmd_topic in bag.topics:
            c = read_topic(bag, cmd_topic, COMMAND_TYPES, ('nu', 'omega'))
            cmd = (_seconds(c.recv_ns, base), c['nu'], c['omega'])
        delay = None
        delay_topic = f'/{name}/delay'
        if delay_topic in bag.topics and bag.topics[delay_topic] == JOINT_STATE:
            d = read_topic(bag, delay_topic, columns=('tau',))
            delay = (_seconds(d.stamps, base), d['tau'])
        series.append(build_series(
            'leader' if j == 0 else f'follower {j}',
            (_seconds(des.stamps, base), des['x'], des['y'], des['yaw']),
            (_seconds(moc.stamps, base), moc['x'], moc['y'], moc['yaw']),
            (_seconds(est.stamps, base), est['yaw']), cmd, delay, t0=t0, t_range=t_range))
    return series, names, origin


def _poses(bag: Bag, topic: str, types: Sequence[str]) -> Timed:
    """x, y, yaw of a pose topic at its header stamps (receive times for a Pose2D)."""
    return read_topic(bag, topic, types, ('x', 'y', 'yaw'))


# --------------------------------------------------------------------------- output


def _plt():
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    return plt


def _label(s: Any, names: Sequence[str], j: int) -> str:
    return f'{s.name} ({names[j]})' if names else s.name


def write_convoy_figures(series: Sequence[Any], names: Sequence[str], out: Path) -> list[Path]:
    """PNGs like the paper's Figures 3–10."""
    plt = _plt()
    paths = []
    colors = plt.rcParams['axes.prop_cycle'].by_key()['color']

    def save(fig: Any, name: str) -> None:
        fig.tight_layout()
        p = out / name
        fig.savefig(p, dpi=120)
        plt.close(fig)
        paths.append(p)

    # paths with the robots drawn at two instants
    fig, ax = plt.subplots(figsize=(6.4, 6.0))
    lead = series[0]
    ax.plot(lead.ref_x, lead.ref_y, 'k--', lw=1, label='desired path $x_d(t)$')
    t_all = np.concatenate([s.t for s in series if s.t.size])
    instants = [float(np.nanmin(t_all)) + 0.25 * float(np.nanmax(t_all) - np.nanmin(t_all)),
                float(np.nanmax(t_all))]
    for j, s in enumerate(series):
        c = colors[j % len(colors)]
        ax.plot(s.x, s.y, color=c, lw=1.2, label=_label(s, names, j))
        for k, ti in enumerate(instants):
            if not s.t.size:
                continue
            i = int(np.argmin(np.abs(s.t - ti)))
            ax.add_patch(plt.Circle((s.x[i], s.y[i]), 0.065, fill=k == 1, alpha=0.35 if k == 1 else 0.9,
                                    color=c, lw=1.2))
            if np.isfinite(s.theta[i]):
                ax.annotate('', xy=(s.x[i] + 0.08 * math.cos(s.theta[i]), s.y[i] + 0.08 * math.sin(s.theta[i])),
                            xytext=(s.x[i], s.y[i]), arrowprops=dict(arrowstyle='->', color=c))
    ax.set_aspect('equal', adjustable='datalim')
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    ax.set_title(f'Paths; robots drawn at t = {instants[0]:.1f} s (outline) and {instants[1]:.1f} s (filled)')
    ax.legend(loc='upper right', fontsize=8)
    ax.grid(True, alpha=0.3)
    save(fig, 'paths.png')

    def over_time(name: str, key: Any, ylabel: str, title: str, skip_leader: bool = False) -> None:
        fig, ax = plt.subplots(figsize=(7.0, 3.6))
        for j, s in enumerate(series):
            if skip_leader and j == 0:
                continue
            ax.plot(s.t, key(s), color=colors[j % len(colors)], lw=1.0, label=_label(s, names, j))
        ax.set_xlabel('t [s]')
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.legend(fontsize=8)
        ax.grid(True, alpha=0.3)
        save(fig, name)

    over_time('distance_error.png', lambda s: s.distance_error, r'$\|\tilde{x}\|$ [m]', 'Distance error')
    over_time('orientation_error.png', lambda s: s.orientation_error, r'$\tilde{\theta} = \theta_d - \theta$ [rad]',
              'Orientation error')
    over_time('observation_error.png', lambda s: s.observation_error, r'$\bar{\theta} = \theta - \hat{\theta}$ [rad]',
              'Observation error')
    over_time('delays.png', lambda s: s.tau, r'$\tau_j$ [s]', 'Delays', skip_leader=len(series) > 1)
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7.0, 5.4), sharex=True)
    for j, s in enumerate(series):
        a1.plot(s.t, s.nu, color=colors[j % len(colors)], lw=1.0, label=_label(s, names, j))
        a2.plot(s.t, s.omega, color=colors[j % len(colors)], lw=1.0, label=_label(s, names, j))
    a1.set_ylabel(r'$\nu$ [m/s]')
    a2.set_ylabel(r'$\omega$ [rad/s]')
    a2.set_xlabel('t [s]')
    a1.set_title('Linear and angular velocity commands')
    a1.legend(fontsize=8)
    for a in (a1, a2):
        a.grid(True, alpha=0.3)
    save(fig, 'velocities.png')
    return paths


def write_convoy_csv(series: Sequence[Any], names: Sequence[str], path: Path) -> Path:
    with path.open('w', newline='') as fh:
        w = csv.writer(fh)
        w.writerow(['robot', 'name', 't', 'x', 'y', 'theta', 'ref_x', 'ref_y', 'theta_d', 'theta_hat',
                    'nu', 'omega', 'tau', 'distance_error', 'orientation_error', 'observation_error'])
        for j, s in enumerate(series):
            cols = (s.t, s.x, s.y, s.theta, s.ref_x, s.ref_y, s.theta_d, s.theta_hat, s.nu, s.omega, s.tau,
                    s.distance_error, s.orientation_error, s.observation_error)
            for row in zip(*cols):
                w.writerow([s.name, names[j] if names else '', *(f'{v:.9g}' for v in row)])
    return path


# --------------------------------------------------------------------------- CLI


def _parse(argv: Sequence[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog='report', description="The paper's RMS table, figures and CSV from a bag.")
    p.add_argument('bag', help='rosbag2 folder (MCAP or sqlite3), .mcap file or ROS 1 .bag')
    p.add_argument('--out', '-o', default='', help='folder for the PNG figures and the CSV (none if not given)')
    p.add_argument('--robots', default='', help='convoy robot names, leader first (default: found in the bag)')
    p.add_argument('--paper', choices=['circle', 'lemniscate'], default=None,
                   help="print the paper's Table 2 (circle) or 3 (lemniscate) beside ours")
    p.add_argument('--threshold', type=float, default=0.01, help='convergence threshold on ||x~|| [m]')
    p.add_argument('--duration', type=float, default=None,
                   help='convoy run: score the ticks of the first DURATION s from the reference start, '
                        "as `convoy --duration` does (default: every tick from the start on)")
    p.add_argument('--pose', nargs='+', default=[], metavar='TOPIC',
                   help='foreign bag: pose topic(s) with positions and true orientation to score')
    p.add_argument('--omega-topic', default='', help='foreign bag: turn-rate topic (nav_msgs/Odometry, sensor_msgs/Imu, Twist[Stamped])')
    p.add_argument('--frame', default='world', help='frame for Pose2D topics (no header)')
    p.add_argument('--t-from', type=float, default=5.0,
                   help='foreign bag: also give the heading RMS from this many seconds on (default 5)')
    return p.parse_args(list(argv))


def report(argv: Sequence[str]) -> str:
    """Run the report; returns the text it prints. Raises BagError for bad input."""
    opts = _parse(argv)
    out = Path(opts.out) if opts.out else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    with open_bag(opts.bag) as bag:
        notes = [f'warning: {w}' for w in bag.warnings]
        convoy = not opts.pose and bool(find_robots(bag))
        if convoy:
            from formation_ros.core.metrics import format_table, score

            robots = [r for r in opts.robots.split(',') if r] or None
            series, names, _ = convoy_series(bag, robots, opts.duration)
            table = format_table(score(series, opts.threshold), opts.paper)
            if opts.duration is None:
                t_end = max((float(s.t[-1]) for s in series if s.t.size), default=0.0)
                notes.append(f'note: scored every tick from the reference start to the end of the bag '
                             f'(t = {t_end:.2f} s), the stop included; for the table a '
                             f'`convoy --duration D` run printed, pass --duration D')
            else:
                notes.append(f'scored t in [0, {opts.duration:g}] s from the reference start')
            text = '\n'.join([*notes, f'convoy run {bag.path}: ' + ', '.join(f'{s.name} = {n}' for s, n in zip(series, names)),
                              table])
            if out is not None:
                files = write_convoy_figures(series, names, out)
                files.append(write_convoy_csv(series, names, out / 'timeseries.csv'))
                text += '\nwrote ' + ', '.join(str(f) for f in files)
            return text
        # mocap poses by default; an Odometry topic is a turn rate unless it is all there is
        found = [n for n, t in sorted(bag.topics.items()) if t in POSE_TYPES
                 and not n.endswith(('/estimated_pose', '/desired_pose'))]
        topics = opts.pose or [n for n in found if bag.topics[n] != ODOMETRY] or found
        if not topics:
            raise BagError(f'{bag.path} has no pose topic to score; it has: {bag.describe_topics()}')
        scores = []
        for topic in topics:
            om = opts.omega_topic or pick_omega_topic(bag, topic)
            if opts.omega_topic:
                bag.require(opts.omega_topic, RATE_TYPES)
            scores.append(score_foreign(bag, topic, om, t_from=opts.t_from, frame=opts.frame))
        text = '\n'.join([*notes, f'foreign bag {bag.path}:', format_foreign(scores)])
        if out is not None:
            files = write_foreign_outputs(scores, out, _plt())
            text += '\nwrote ' + ', '.join(str(f) for f in files)
        return text


def main(args: Sequence[str] | None = None) -> int:
    """Console entry: one-line errors and a non-zero exit for bad input, never a traceback."""
    from .cli import split_ros_args

    argv, _ = split_ros_args(list(sys.argv[1:] if args is None else args))
    try:
        print(report(argv))
        return 0
    except BagError as err:
        print(f'report: {err}', file=sys.stderr)
        return 1
    except Exception as err:  # noqa: BLE001 - one line, never a traceback
        if os.environ.get('FORMATION_ROS_DEBUG'):
            raise
        print(f'report: unexpected {type(err).__name__}: {" ".join(str(err).split())} '
              f'(FORMATION_ROS_DEBUG=1 shows the traceback)', file=sys.stderr)
        return 1


if __name__ == '__main__':
    sys.exit(main())
