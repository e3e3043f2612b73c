"""Restarted followers and arbitrary starts, offline: the figures of docs/heading.md,
"Starting and restarting".

    .venv/bin/python bench/bench_restart.py restart [--away 1] [--law aligned]
        [--fill-in] [--snap 0.03] [--from 4] [--to 34] [--every 0.1]
    .venv/bin/python bench/bench_restart.py start [--runs 60] [--law aligned] [--snap 0.03]

``restart``: the 3-robot circle convoy; at each instant from ``--from`` to ``--to`` (s)
follower 2 stops for ``--away`` s (its node killed) and a new agent starts with θ̂(0) = 0
and a history from its own start (``--fill-in``: plus the trajectory's
``reference_history``, 5 Hz from the start). Counted: restarts not re-formed 30 s later
(‖x̃‖ > 5 cm over the last second), and the largest ‖x̃‖ after the restart.

``start``: ``--runs`` convoys from the default layout moved up to 10 cm, true headings
uniform in (−π, π], θ̂(0) = 0, 40 s. Counted: convoys with a robot not formed at 40 s, and
the largest ‖x̃‖ after 2 s.

Both on the core agents and the robot model only (``test/test_core_restart.py`` pins one
restart instant of each kind).
"""
from __future__ import annotations

import argparse
import math
import random
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from formation_ros.core.agent import Gains, RobotAgent  # noqa: E402
from formation_ros.core.reference import Circle, ReferenceHistory  # noqa: E402
from formation_ros.core.robot import KHEPERA_III, SimRobot  # noqa: E402
from formation_ros.sim.single import SimConfig, default_layout, simulate  # noqa: E402

DT = 0.01          # mocap at 100 Hz; the reference at 50 Hz, control every 20 ms


def restart(t_stop: float, away: float, law: str, fill_in: bool, snap: float | None,
            after: float = 30.0, since_start: bool = True) -> tuple[float, float, list]:
    """(‖x̃‖ of the new follower 2 over its last second, the largest after its restart,
    its commands while it waited for the past). ``since_start`` False: its stream does
    not say the trajectory was moving (the node before ``time_from_start`` was read)."""
    ref = Circle()
    robots = [SimRobot(KHEPERA_III, *p) for p in default_layout(ref, 3, 0.2, None)]

    def agent(j):
        return RobotAgent(j, Gains(), KHEPERA_III, control_period=0.02, init_heading=0.0,
                          safety_distance=KHEPERA_III.safety_distance, speed_law=law,
                          heading_from_motion=snap)

    agents = [agent(j) for j in range(3)]
    shared, own = ReferenceHistory(), None
    delays = [None] * 3
    t_back = t_stop + away
    err, waited = [], []
    for k in range(int(round((t_back + after) / DT))):
        t = round(k * DT, 9)
        if k % 2 == 0:
            shared.add(t, *ref.sample(t))
            if own is not None:
                own.add(t, *ref.sample(t), since_start=t if since_start else 0.0)
        if own is None and t >= t_back:
            agents[2] = agent(2)
            own = ReferenceHistory()
            own.add(t, *ref.sample(t), since_start=t if since_start else 0.0)
            if fill_in:
                own.prepend([(i / 5.0,) + ref.sample(i / 5.0) for i in range(int(t * 5.0))],
                            rest_before=True)
        meas = [(r.x, r.y) for r in robots]
        for j, ag in enumerate(agents):
            if j == 2 and own is None and t >= t_stop:
                robots[2].command(0.0, 0.0)
                continue
            ag.on_position(t, *meas[j])
            if (j and delays[j - 1] is None) or not ag.due(t):
                continue
            hist = own if j == 2 and own is not None else shared
            out = (ag.step(t, hist, meas[j - 1], delays[j - 1], meas[:j - 1]) if j
                   else ag.step(t, hist))
            delays[j] = out.delay
            robots[j].command(out.nu, out.omega)
            if j == 2 and own is not None:
                err.append((t, math.hypot(out.err_x, out.err_y)))
                if out.waiting:
                    waited.append((out.nu, out.omega))
        for r in robots:
            r.advance(DT)
    return (max(e for t, e in err if t > t_back + after - 1.0), max(e for _, e in err), waited)


def start(seed: int, law: str, snap: float | None) -> tuple[bool, float]:
    """(a robot not formed at 40 s, the largest ‖x̃‖ after 2 s)."""
    rng = random.Random(seed)
    base = default_layout(Circle(), 3, 0.2, None)
    init = [(x + rng.uniform(-0.1, 0.1), y + rng.uniform(-0.1, 0.1),
             rng.uniform(-math.pi, math.pi)) for x, y, _ in base]
    r = simulate(SimConfig(duration=40.0, initial=init, speed_law=law,
                           heading_from_motion=snap))
    bad = any(float(rb.distance_error[-50:].max()) > 0.05 for rb in r.robots)
    return bad, max(float(rb.distance_error[rb.t > 2.0].max()) for rb in r.robots)


def _summary(worst: list[float]) -> str:
    w = np.array(worst)
    return (f'largest |x~|: median {np.median(w):.3f}, p90 {np.percentile(w, 90):.3f}, '
            f'max {w.max():.3f} m')


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog='bench_restart', description=__doc__.splitlines()[0])
    p.add_argument('what', choices=('restart', 'start'))
    p.add_argument('--law', default='aligned', choices=('paper', 'aligned'))
    p.add_argument('--snap', type=float, default=0.03, help='heading_from_motion; 0 = off')
    p.add_argument('--away', type=float, default=1.0)
    p.add_argument('--fill-in', action='store_true')
    p.add_argument('--from', dest='t0', type=float, default=4.0)
    p.add_argument('--to', dest='t1', type=float, default=34.0)
    p.add_argument('--every', type=float, default=0.1)
    p.add_argument('--runs', type=int, default=60)
    a = p.parse_args(argv)
    snap = a.snap or None
    if a.what == 'restart':
        bad, worst = [], []
        for ts in np.arange(a.t0, a.t1, a.every):
            last, most, _ = restart(float(ts), a.away, a.law, a.fill_in, snap)
            worst.append(most)
            if last > 0.05:
                bad.append(f'{ts:.1f} s: {last:.2f} m')
        print(f'restart, away {a.away:g} s, {a.law}, fill-in {a.fill_in}, snap {snap}: '
              f'{len(bad)} of {len(worst)} not re-formed {bad[:8]}; {_summary(worst)}')
    else:
        runs = [start(s, a.law, snap) for s in range(a.runs)]
        print(f'start, {a.law}, snap {snap}: {sum(b for b, _ in runs)} of {a.runs} not '
              f'formed at 40 s; after 2 s {_summary([w for _, w in runs])}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
