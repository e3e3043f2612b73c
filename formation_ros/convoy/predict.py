"""The offline prediction of a ``convoy`` run: the core's simulation of the same set-up."""
from __future__ import annotations

from dataclasses import fields

from formation_ros.core.agent import Gains
from formation_ros.core.controller import ROBOT_SPEED_LAW
from formation_ros.core.observers import HEADING_FROM_MOTION
from formation_ros.core.reference import make_trajectory

from . import lab
from .plan import Plan


def offline_prediction(plan: Plan, a):
    """The core's offline simulation of ``plan`` with the runner's arguments ``a`` (initial
    postures, gains, mocap rate and noise, seed): what the DDS run should reproduce."""
    from formation_ros.sim.single import SimConfig, simulate

    m = plan.merged
    names = {f.name for f in fields(Gains)}
    gains = Gains.from_mapping({k: v for k, v in m.items() if k in names})
    traj = (make_trajectory('waypoints', m.get('waypoints_file', ''))
            if plan.trajectory == 'waypoints' else plan.trajectory)
    opts = {'speed_law': str(m.get('speed_law', ROBOT_SPEED_LAW)),
            'heading_from_motion': float(m.get('heading_from_motion', HEADING_FROM_MOTION))
            or None}
    if getattr(a, 'lab', False):
        opts.update(lab.OFFLINE)
    cfg = SimConfig(trajectory=traj, followers=len(plan.robots) - 1, duration=a.duration,
                    control_period=float(m.get('control_period', 0.02)),
                    mocap_rate=float(m.get('mocap_rate', 100.0)), mocap_noise=a.noise,
                    mocap_dropout=a.dropout, latency=0.0, seed=a.seed,
                    initial=plan.initial, heading_guess=float(m.get('init_heading', 0.0)),
                    gains=gains, delay_form=str(m.get('delay_form', 'chain')),
                    **opts)
    return simulate(cfg)
