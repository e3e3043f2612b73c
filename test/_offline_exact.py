"""A lock-step convoy run against the core's offline simulation, step by step.

The runner's ``--save-series`` holds every robot's scored series; :func:`steps_apart`
runs ``sim.single`` on the plan of the same runner arguments and compares the two at every
control instant. The commands (``nu``, ``omega``) are left out: the monitor stamps an
unstamped ``Twist`` with the time it arrives, not the step's.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from formation_ros.convoy.cli import parse_args
from formation_ros.convoy.plan import make_plan
from formation_ros.convoy.predict import offline_prediction

COLUMNS = ('x', 'y', 'theta', 'ref_x', 'ref_y', 'theta_d', 'theta_hat', 'tau')


def steps_apart(series: Path, runner_args: list[str], workdir: Path) -> dict:
    """Per robot: ``steps`` (the run's) and ``offline_steps``, ``missing`` (offline
    instants the run lacks) and ``worst`` (column -> largest difference at a common
    instant; angles modulo 2 pi)."""
    a = parse_args(list(runner_args))
    workdir.mkdir(parents=True, exist_ok=True)
    off = offline_prediction(make_plan(a, workdir), a)
    run = np.load(series)
    out = {}
    for j, r in enumerate(off.robots):
        t = run[f't_{j}']
        k_run = np.round(t / 1e-6).astype(np.int64)
        k_off = np.round(r.t / 1e-6).astype(np.int64)
        common, i_run, i_off = np.intersect1d(k_run, k_off, return_indices=True)
        worst = {'t': float(np.max(np.abs(t[i_run] - r.t[i_off]), initial=0.0))}
        for c in COLUMNS:
            d = run[f'{c}_{j}'][i_run] - getattr(r, c)[i_off]
            if c.startswith('theta'):
                d = np.remainder(d + math.pi, 2 * math.pi) - math.pi
            worst[c] = float(np.max(np.abs(d), initial=0.0))
        out[r.name] = {'steps': int(t.size), 'offline_steps': int(r.t.size),
                       'missing': int(np.setdiff1d(k_off, k_run).size), 'worst': worst}
    return out
