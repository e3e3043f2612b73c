"""Offline convoy simulation, without DDS: the same agents and robot model as the nodes.

Timing mirrors the nodes: mocap samples arrive every ``1/mocap_rate`` s (noisy, possibly
dropped); a robot steps when its own sample arrives and a control step is due
(:meth:`RobotAgent.due`); its command reaches the robot ``latency`` s later; the trajectory
is published into a :class:`ReferenceHistory` every control period, as the trajectory node
does.
"""
from __future__ import annotations

import math
import random
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from .agent import Gains, RobotAgent
from .delay import DelayInfo
from .errors import ParameterError, non_negative, positive
from .metrics import RobotSeries
from .reference import Reference, ReferenceHistory, make_trajectory
from .robot import KHEPERA_III, RobotModel, SimRobot

Pose = tuple[float, float, float]


@dataclass
class SimConfig:
    trajectory: str | Reference = "circle"
    followers: int = 2
    duration: float = 60.0
    control_period: float = 0.02
    mocap_rate: float = 50.0            # Hz
    mocap_noise: float = 0.0            # std of each position axis [m]
    mocap_dropout: float = 0.0          # probability a sample is lost
    latency: float = 0.0                # command latency [s]
    seed: int = 0
    initial: Sequence[Pose] | None = None   # given postures; default: a seeded layout
    random_initial: bool = True         # perturb the default layout (seeded)
    heading_guess: float | None = 0.0   # θ̂(0) of every robot; None = the true heading
    gains: Gains = field(default_factory=Gains)
    robot: RobotModel = KHEPERA_III
    delay_form: str = "chain"
    spacing: float = 0.2                # default layout: metres between robots along the start
    safety_distance: float | None = None    # proximity guard; None = body diameter + 3 cm, 0 = off
    guard_ahead: int = 3                # robots ahead the guard watches (1 = the predecessor only)

    def validate(self) -> None:
        if int(self.followers) != self.followers or not 0 <= self.followers <= 500:
            raise ParameterError(f"followers must be an integer in 0..500, got {self.followers!r}")
        positive("duration", self.duration)
        positive("control_period", self.control_period)
        positive("mocap_rate", self.mocap_rate)
        non_negative("mocap_noise", self.mocap_noise)
        non_negative("latency", self.latency)
        if not 0.0 <= self.mocap_dropout < 1.0:
            raise ParameterError(f"mocap_dropout must be in [0, 1), got {self.mocap_dropout!r}")
        if self.initial is not None and len(self.initial) != self.followers + 1:
            raise ParameterError(f"initial needs {self.followers + 1} postures, got {len(self.initial)}")


def default_layout(ref: Reference, n: int, spacing: float, rng: random.Random | None) -> list[Pose]:
    """Robots in a line behind the start of the path, heading along it, ``spacing`` apart;
    with ``rng``, each is moved up to 4 cm and turned up to 0.8 rad at random."""
    x0, y0, vx, vy = ref.sample(0.0)
    sp = math.hypot(vx, vy)
    if sp < 1e-9:
        x1, y1, _, _ = ref.sample(1.0)
        vx, vy, sp = x1 - x0, y1 - y0, max(math.hypot(x1 - x0, y1 - y0), 1e-9)
    ux, uy = vx / sp, vy / sp
    heading = math.atan2(uy, ux)
    out = []
    for j in range(n):
        x, y, th = x0 - j * spacing * ux, y0 - j * spacing * uy, heading
        if rng is not None:
            x += rng.uniform(-0.04, 0.04)
            y += rng.uniform(-0.04, 0.04)
            th += rng.uniform(-0.8, 0.8)
        out.append((x, y, th))
    return out


@dataclass
class SimResult:
    config: SimConfig
    robots: list[RobotSeries]
    samples_dropped: int
    wall_time: float = math.nan


def simulate(cfg: SimConfig) -> SimResult:
    """Run one experiment; returns every robot's time series at its control steps."""
    cfg.validate()
    ref = make_trajectory(cfg.trajectory) if isinstance(cfg.trajectory, str) else cfg.trajectory
    n = cfg.followers + 1
    rng = random.Random(cfg.seed)
    poses = list(cfg.initial) if cfg.initial is not None else default_layout(
        ref, n, cfg.spacing, rng if cfg.random_initial else None)
    robots = [SimRobot(cfg.robot, *p) for p in poses]
    guard = cfg.robot.body_diameter + 0.03 if cfg.safety_distance is None else cfg.safety_distance
    agents = [RobotAgent(j, cfg.gains, cfg.robot, cfg.delay_form, cfg.control_period,
                         p[2] if cfg.heading_guess is None else cfg.heading_guess, guard)
              for j, p in enumerate(poses)]
    history = ReferenceHistory(max(300.0, 2.0 * cfg.duration))
    h = 1.0 / cfg.mocap_rate
    steps = int(round(cfg.duration / h))
    noise = cfg.mocap_noise
    drop = cfg.mocap_dropout
    latency = cfg.latency
    gauss = rng.gauss
    rand = rng.random
    period = cfg.control_period
    ref_k = 0
    meas: list[tuple[float, float] | None] = [None] * n
    delays: list[DelayInfo | None] = [None] * n
    pending: list[list[tuple[float, float, float]]] = [[] for _ in range(n)]
    records: list[list[tuple]] = [[] for _ in range(n)]
    dropped = 0
    for k in range(steps + 1):
        t = k * h
        while ref_k * period <= t + 1e-9:          # no accumulated rounding in the stamps
            history.add(ref_k * period, *ref.sample(ref_k * period))
            ref_k += 1
        for j in range(n):
            rb = robots[j]
            ag = agents[j]
            if drop and rand() < drop:
                dropped += 1
                continue
            if noise:
                mx, my = rb.x + gauss(0.0, noise), rb.y + gauss(0.0, noise)
            else:
                mx, my = rb.x, rb.y
            meas[j] = (mx, my)
            ag.on_position(t, mx, my)
            if j > 0 and (meas[j - 1] is None or delays[j - 1] is None):
                continue
            if ag.due(t):
                if j:
                    ahead = [m for m in meas[max(0, j - cfg.guard_ahead):j - 1] if m is not None]
                    out = ag.step(t, history, meas[j - 1], delays[j - 1], ahead)
                else:
                    out = ag.step(t, history)
                delays[j] = out.delay
                if latency:
                    pending[j].append((t + latency, out.nu, out.omega))
                else:
                    rb.command(out.nu, out.omega)
                records[j].append((rb.x, rb.y, rb.theta, out))
        t_end = t + h
        for j in range(n):
            rb = robots[j]
            q = pending[j]
            tc = t
            while q and q[0][0] < t_end:
                ta, nu, om = q.pop(0)
                if ta > tc:
                    rb.advance(ta - tc)
                    tc = ta
                rb.command(nu, om)
            rb.advance(t_end - tc)
    return SimResult(cfg, [_series(j, records[j]) for j in range(n)], dropped)


def _series(j: int, rec: list[tuple]) -> RobotSeries:
    name = "leader" if j == 0 else f"follower {j}"
    if not rec:
        e = np.zeros(0)
        return RobotSeries(name, e, e, e, e, e, e, e, e, e, e, e)
    a = np.array([(o.t, x, y, th, o.ref_x, o.ref_y, o.theta_d, o.theta_hat, o.nu, o.omega,
                   o.delay.tau) for x, y, th, o in rec])
    return RobotSeries(name, *(a[:, i] for i in range(11)))
