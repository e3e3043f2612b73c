"""``formation_sim``: run one offline experiment (no DDS) and print the paper's metrics.

``formation_sim --paper`` reproduces the paper's two experiments (circle a = 3, lemniscate
a = 5, two followers) with lab-like mocap noise and command latency, and prints our RMS
table beside the paper's Tables 2 and 3. ``--paper --lab`` runs both on the ``lab`` stream
preset (core.streams) and prints the paper observer and the robust estimator side by side.
"""
from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path

from formation_ros.analysis.metrics import PAPER_TABLES, format_table, score
from formation_ros.core.agent import Gains
from formation_ros.core.controller import ROBOT_SPEED_LAW, SPEED_LAWS
from formation_ros.core.observers import HEADING_FROM_MOTION
from formation_ros.core.errors import FormationError
from formation_ros.core.reference import make_trajectory
from formation_ros.core.robot import preset
from .single import SimConfig, SimResult, simulate

# What a Khepera III + OptiTrack lab sees (our statement, not the paper's): 0.5 mm position
# noise per axis, mocap at 100 Hz, 30 ms from camera exposure to the wheels (Matlab + WiFi),
# 1 % of samples lost, every robot's θ̂ starting at 0 (the observer is not told the heading).
LAB = dict(mocap_noise=0.0005, mocap_rate=100.0, latency=0.03, mocap_dropout=0.01)

PAPER_RUNS = (('circle', 3.0), ('lemniscate', 5.0))

WHY_DIFFERENT = """\
Why the figures differ from the paper's:
- the paper's robots have motor dynamics, wheel slip, WiFi jitter and packet loss that the
  unicycle model does not: its leader's RMS (3.3 cm) is about ten times ours, which is
  mostly the leader's first second off the path;
- the RMS is over the whole run, so it depends on the initial postures, which the paper
  does not give; ours are a seeded line behind the start point (see --seed). Until the
  reference history reaches back to t - tau every follower is sent to the path's first
  point, so followers queue there, held by the proximity guard (not in the paper), and
  their distance and orientation RMS carry that start (orientation error is large while
  a held robot stands still);
- k_o is not in the paper's Table 1 (we use 3.0), and the paper's mocap noise and latency
  are not stated (ours are stated above).
"""


def _args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog='formation_sim', description=__doc__.splitlines()[0])
    p.add_argument('--trajectory', default='circle', help='circle, lemniscate or waypoints')
    p.add_argument('--waypoints-file', default='')
    p.add_argument('--speed', type=float, default=None, help='waypoint path speed [m/s]')
    p.add_argument('--followers', type=int, default=2)
    p.add_argument('--duration', type=float, default=60.0)
    p.add_argument('--control-period', type=float, default=0.02)
    p.add_argument('--mocap-rate', type=float, default=50.0)
    p.add_argument('--noise', type=float, default=0.0, help='mocap noise std per axis [m]')
    p.add_argument('--dropout', type=float, default=0.0, help='probability a mocap sample is lost')
    p.add_argument('--latency', type=float, default=0.0, help='command latency [s]')
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--delay-form', default='chain', choices=('chain', 'paper'))
    p.add_argument('--a', type=float, default=None, help='delay gain a (default 3, lemniscate 5)')
    p.add_argument('--k-o', type=float, default=3.0)
    p.add_argument('--robot', default='khepera3', help='khepera3 or khepera4')
    p.add_argument('--guard-ahead', type=int, default=3)
    p.add_argument('--threshold', type=float, default=0.01, help='convergence threshold [m]')
    p.add_argument('--csv', type=Path, default=None, help='write the time series here')
    p.add_argument('--paper', action='store_true', help="reproduce the paper's two experiments")
    p.add_argument('--lab', action='store_true',
                   help="real-lab streams (stream preset 'lab': bursts, gaps, pivot off the axle, "
                        'glitches, motor lag, slip); with --paper: paper observer beside robust')
    p.add_argument('--attitude-observer', default='paper', choices=('paper', 'robust'))
    p.add_argument('--measured-omega', action='store_true',
                   help="give the agents the robots' measured turn rate (stream model)")
    p.add_argument('--speed-law', default=None, choices=SPEED_LAWS,
                   help='nu = |u| (paper, (17)) or |u| max(0, cos(theta_d - theta_hat)) '
                        '(aligned); default aligned, as the robot nodes run; --paper runs (17)')
    p.add_argument('--heading-from-motion', type=float, default=HEADING_FROM_MOTION,
                   help='theta_hat from the first motion faster than this [m/s], as the robot '
                        'nodes do; 0 = theta_hat(0) = 0 (--paper runs the paper\'s)')
    return p.parse_args(argv)


def write_csv(result: SimResult, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open('w', newline='') as f:
        w = csv.writer(f)
        w.writerow(['robot', 't', 'x', 'y', 'theta', 'ref_x', 'ref_y', 'theta_d', 'theta_hat',
                    'nu', 'omega', 'tau'])
        for r in result.robots:
            for row in zip(r.t, r.x, r.y, r.theta, r.ref_x, r.ref_y, r.theta_d, r.theta_hat,
                           r.nu, r.omega, r.tau):
                w.writerow([r.name, *(f'{v:.6f}' for v in row)])


def run_one(cfg: SimConfig, threshold: float, paper: str | None) -> str:
    t0 = time.perf_counter()
    result = simulate(cfg)
    wall = time.perf_counter() - t0
    m = score(result.robots, threshold)
    return (format_table(m, paper) + f'\nsimulated {cfg.duration:g} s of {cfg.followers + 1} '
            f'robots in {wall:.3f} s wall ({cfg.duration / wall:.0f}x real time)'), result


def lab_tables(a: argparse.Namespace) -> str:
    """The paper's two runs on lab streams: paper observer and robust estimator side by side
    with the paper's Tables 2 and 3 (RMS over the whole run)."""
    law = a.speed_law or 'aligned'
    out = [f"Lab streams (stream preset 'lab', {a.duration:g} s, seed {a.seed}, "
           f"30 ms command latency, measured omega {'on' if a.measured_omega else 'off'}, "
           f'speed law {law}):',
           'RMS distance [m] / observation [rad], whole run\n']
    for name, aa in PAPER_RUNS:
        table = 'Table 2' if name == 'circle' else 'Table 3'
        scores = {}
        for obs in ('paper', 'robust'):
            cfg = SimConfig(trajectory=name, followers=2, duration=a.duration, seed=a.seed,
                            gains=Gains(delay_a=aa, k_o=a.k_o), stream='lab', latency=0.03,
                            attitude_observer=obs, measured_omega=a.measured_omega,
                            speed_law=law)
            scores[obs] = score(simulate(cfg).robots, a.threshold)
        out.append(f'== {name}, a = {aa:g}')
        out.append(f"{'robot':<12} {'paper obs':>17} {'robust':>17} | {'paper ' + table:>17}")
        for k, row in enumerate(PAPER_TABLES[name]):
            p, r = scores['paper'].robots[k], scores['robust'].robots[k]
            out.append(f'{row[0]:<12} {p.rms_distance:8.4f} {p.rms_observation:8.4f} '
                       f'{r.rms_distance:8.4f} {r.rms_observation:8.4f} | {row[1]:8.4f} {row[3]:8.4f}')
        out.append('')
    return '\n'.join(out)


def main(argv: list[str] | None = None) -> int:
    a = _args(argv)
    try:
        if a.paper and a.lab:
            print(lab_tables(a))
            return 0
        if a.paper:
            print("Reproduction of the paper's experiments (Khepera III model, Table 1 gains,"
                  f' k_o = {a.k_o}, 20 ms control period, two followers, {a.duration:g} s),')
            print(f"lab conditions: mocap {LAB['mocap_rate']:g} Hz, noise "
                  f"{LAB['mocap_noise'] * 1000:g} mm per axis, {LAB['latency'] * 1000:g} ms command "
                  f"latency, {LAB['mocap_dropout'] * 100:g} % samples lost, seed {a.seed}.\n")
            for name, aa in PAPER_RUNS:
                table = 'Table 2' if name == 'circle' else 'Table 3'
                cfg = SimConfig(trajectory=name, followers=2, duration=a.duration, seed=a.seed,
                                gains=Gains(delay_a=aa, k_o=a.k_o), **LAB)
                text, _ = run_one(cfg, a.threshold, name)
                print(f"== {name}, a = {aa:g} (paper's {table} on the right)\n{text}\n")
            print(WHY_DIFFERENT)
            return 0
        aa = a.a if a.a is not None else (5.0 if a.trajectory == 'lemniscate' else 3.0)
        traj = make_trajectory(a.trajectory, a.waypoints_file, a.speed)
        cfg = SimConfig(trajectory=traj, followers=a.followers, duration=a.duration,
                        control_period=a.control_period, mocap_rate=a.mocap_rate,
                        mocap_noise=a.noise, mocap_dropout=a.dropout, latency=a.latency,
                        seed=a.seed, delay_form=a.delay_form, robot=preset(a.robot),
                        gains=Gains(delay_a=aa, k_o=a.k_o), guard_ahead=a.guard_ahead,
                        stream='lab' if a.lab else None, attitude_observer=a.attitude_observer,
                        measured_omega=a.measured_omega,
                        speed_law=a.speed_law or ROBOT_SPEED_LAW,
                        heading_from_motion=a.heading_from_motion or None)
        paper = a.trajectory if a.followers == 2 and a.trajectory in ('circle', 'lemniscate') else None
        text, result = run_one(cfg, a.threshold, paper)
        print(text)
        if a.csv:
            write_csv(result, a.csv)
            print(f'time series written to {a.csv}')
        return 0
    except FormationError as e:
        print(f'formation_sim: {e}', file=sys.stderr)
        return 2


if __name__ == '__main__':
    sys.exit(main())
