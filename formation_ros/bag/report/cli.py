"""``report BAG [--out DIR]``: the paper's RMS table, figures and a CSV from a bag.

Two kinds of bag:

* a convoy run (ours: ``/N/desired_pose`` and friends present), :mod:`.convoy`;
* a foreign bag (only mocap positions and the rigid body's orientation, someone else's
  experiment, ``--pose``), :mod:`.foreign`: every topic on the receive clock, the rigid
  body's yaw offset and lever arm, and the paper's observers, the robust estimator and a
  finite-difference baseline scored side by side. The turn rate comes from an odometry,
  IMU or command topic (``--omega-topic``, or found in the bag).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Sequence

from ..cli import split_ros_args
from ..errors import BagError
from ..open import open_bag
from .convoy import convoy_report, find_robots
from .foreign import foreign_report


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
                        'as `convoy --duration` does (default: every tick from the start on)')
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
        if not opts.pose and find_robots(bag):
            robots = [r for r in opts.robots.split(',') if r] or None
            text = convoy_report(bag, robots, opts.duration, opts.threshold, opts.paper, out)
        else:
            text = foreign_report(bag, opts.pose, opts.omega_topic, t_from=opts.t_from, frame=opts.frame, out=out)
        return '\n'.join([*notes, text])


def main(args: Sequence[str] | None = None) -> int:
    """Console entry: one-line errors and a non-zero exit for bad input, never a traceback."""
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
