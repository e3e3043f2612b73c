"""``report`` on a convoy run (ours: ``/N/desired_pose`` and friends present): its RMS table.

Each robot's series is taken at its control ticks (the ``desired_pose`` stamps) and scored by
``analysis.metrics.score``: distance ``‖x̃‖``, orientation ``θ_d − θ``, observation ``θ − θ̂``
(θ from the cameras), and the minimum inter-robot distance. No equation is here: this
module reads and aligns; the math is the core's.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from formation_ros import contract
from formation_ros.contract import COMMAND_TYPES, JOINT_STATE, MULTI_DOF_TRAJECTORY, POSE_STAMPED, POSE_TYPES
from formation_ros.convert import NS

from ..decode import Timed, read_topic
from ..errors import BagError
from ..open import Bag

_topic = contract.robot_topic


def robot_of(topic: str, template: str = contract.DESIRED_POSE_TOPIC) -> str | None:
    """The robot name a per-robot topic is of (``/N/desired_pose`` -> ``N``), else None."""
    prefix, _, suffix = template.partition('{name}')
    if not (topic.startswith(prefix) and topic.endswith(suffix)) or len(topic) <= len(prefix) + len(suffix):
        return None
    name = topic[len(prefix):len(topic) - len(suffix)]
    return None if '/' in name else name


def find_robots(bag: Bag) -> list[str]:
    """Robot names of a convoy bag: those with ``/N/desired_pose``, leader (sorted first) first."""
    return sorted(name for name in map(robot_of, bag.topics) if name)


def run_origin_ns(bag: Bag, robots: Sequence[str]) -> int:
    """t = 0 of the run: the reference's start (stamp − time_from_start) from the first
    ``/formation/reference`` point with a non-zero ``time_from_start`` (as the live ``convoy``
    runner takes it: a reference published before the clock started says nothing), else the
    first reference, else the first tick."""
    ref = contract.REFERENCE_TOPIC
    if ref in bag.topics and bag.topics[ref] == MULTI_DOF_TRAJECTORY:
        refs = read_topic(bag, ref, columns=('time_from_start_ns',))
        if len(refs):
            tfs = refs['time_from_start_ns'].astype(np.int64)
            moving = np.flatnonzero(tfs)
            k = int(moving[0]) if moving.size else 0
            return int(refs.stamps[k] - tfs[k])
    ticks = [read_topic(bag, _topic(contract.DESIRED_POSE_TOPIC, r), columns=()) for r in robots]
    first = [int(t.stamps[0]) for t in ticks if len(t)]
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
    """Each robot's ``analysis.metrics.RobotSeries`` at its control ticks, built by
    :func:`formation_ros.analysis.series.build_series` — the function and the inputs the live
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
    from formation_ros.analysis.series import build_series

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
        des = _poses(bag, _topic(contract.DESIRED_POSE_TOPIC, name), (POSE_STAMPED,))
        moc = _poses(bag, contract.mocap_topic(name), POSE_TYPES)
        est = _poses(bag, _topic(contract.ESTIMATED_POSE_TOPIC, name), (POSE_STAMPED,))
        cmd = None
        cmd_topic = _topic(contract.CMD_VEL_TOPIC, name)
        if cmd_topic in bag.topics:
            c = read_topic(bag, cmd_topic, COMMAND_TYPES, ('nu', 'omega'))
            cmd = (_seconds(c.recv_ns, base), c['nu'], c['omega'])
        delay = None
        delay_topic = _topic(contract.DELAY_TOPIC, name)
        if delay_topic in bag.topics and bag.topics[delay_topic] == JOINT_STATE:
            d = read_topic(bag, delay_topic, columns=('tau',))
            delay = (_seconds(d.stamps, base), d['tau'])
        series.append(build_series(
            contract.robot_label(j),
            (_seconds(des.stamps, base), des['x'], des['y'], des['yaw']),
            (_seconds(moc.stamps, base), moc['x'], moc['y'], moc['yaw']),
            (_seconds(est.stamps, base), est['yaw']), cmd, delay, t0=t0, t_range=t_range))
    return series, names, origin


def _poses(bag: Bag, topic: str, types: Sequence[str]) -> Timed:
    """x, y, yaw of a pose topic at its header stamps (receive times for a Pose2D)."""
    return read_topic(bag, topic, types, ('x', 'y', 'yaw'))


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


def convoy_report(bag: Bag, robots: Sequence[str] | None, duration: float | None, threshold: float,
                  paper: str | None, out: Path | None) -> str:
    """The text ``report`` prints for a convoy run; figures and CSV into ``out`` if given."""
    from formation_ros.analysis.metrics import format_table, score

    from .figures import write_convoy_figures

    series, names, _ = convoy_series(bag, robots, duration)
    table = format_table(score(series, threshold), paper)
    notes = []
    if duration is None:
        t_end = max((float(s.t[-1]) for s in series if s.t.size), default=0.0)
        notes.append(f'note: scored every tick from the reference start to the end of the bag '
                     f'(t = {t_end:.2f} s), the stop included; for the table a '
                     f'`convoy --duration D` run printed, pass --duration D')
    else:
        notes.append(f'scored t in [0, {duration:g}] s from the reference start')
    text = '\n'.join([*notes, f'convoy run {bag.path}: ' + ', '.join(f'{s.name} = {n}' for s, n in zip(series, names)),
                      table])
    if out is not None:
        files = write_convoy_figures(series, names, out)
        files.append(write_convoy_csv(series, names, out / 'timeseries.csv'))
        text += '\nwrote ' + ', '.join(str(f) for f in files)
    return text
