"""Offline convoy simulation, without DDS: the same agents and robot model as the nodes.

Timing mirrors the nodes: mocap samples arrive every ``1/mocap_rate`` s (noisy, possibly
dropped), or as a :class:`~formation_ros.core.streams.StreamModel` delivers them (``stream``:
bursts, gaps, a pivot off the axle, glitches, a robot with motor lag and slip); a robot
steps when its own sample arrives and a control step is due (:meth:`RobotAgent.due`); its
command reaches the robot ``latency`` s later; the trajectory is published into a
:class:`ReferenceHistory` every control period, as the trajectory node does. The loop is
:meth:`.timeline.Timeline.run`; this module gives it the robots and their streams.
"""
from __future__ import annotations

import math
import random
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from formation_ros.analysis.metrics import RobotSeries
from formation_ros.contract import robot_label
from formation_ros.core.agent import Gains, RobotAgent
from formation_ros.core.errors import ParameterError, non_negative, positive
from formation_ros.core.reference import Reference, ReferenceHistory, make_trajectory
from formation_ros.core.robot import KHEPERA_III, RobotModel, SimRobot
from formation_ros.core.streams import IDEAL, ClockAligner, LabRobot, MocapChannel, OmegaSensor, StreamModel, stream_preset
from .timeline import Delivery, Timeline

Pose = tuple[float, float, float]
POSE_TIMEOUT = 0.2
"""The robot node's default ``pose_timeout`` [s]: under a stream model a robot whose own or
predecessor's pose is older than this is held at zero, as the node holds it."""


@dataclass
class SimConfig:
    trajectory: str | Reference = 'circle'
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
    delay_form: str = 'chain'
    spacing: float = 0.2                # default layout: metres between robots along the start
    safety_distance: float | None = None    # proximity guard; None = the robot model's, 0 = off
    guard_ahead: int = 3                # robots ahead the guard watches (1 = the predecessor only)
    stream: str | StreamModel | None = None     # None or "ideal": the fields above; "lab" or a model
    attitude_observer: str = 'paper'    # "paper" (8), (28) or "robust" (core.heading)
    measured_omega: bool = False        # feed the robots' measured ω (stream model) to the agents
    speed_law: str = 'paper'            # "paper" (17) or "aligned" (controller.SPEED_LAWS)
    heading_from_motion: float | None = None    # RobotAgent's: θ̂ from the first motion

    @property
    def stream_model(self) -> StreamModel | None:
        """The stream model, None for today's (rate, noise and dropout from the fields above)."""
        if self.stream is None:
            return None
        m = stream_preset(self.stream) if isinstance(self.stream, str) else self.stream
        return None if m == IDEAL else m

    def validate(self) -> None:
        if int(self.followers) != self.followers or not 0 <= self.followers <= 500:
            raise ParameterError(f'followers must be an integer in 0..500, got {self.followers!r}')
        positive('duration', self.duration)
        positive('control_period', self.control_period)
        positive('mocap_rate', self.mocap_rate)
        non_negative('mocap_noise', self.mocap_noise)
        non_negative('latency', self.latency)
        if not 0.0 <= self.mocap_dropout < 1.0:
            raise ParameterError(f'mocap_dropout must be in [0, 1), got {self.mocap_dropout!r}')
        self.stream_model
        if self.initial is not None and len(self.initial) != self.followers + 1:
            raise ParameterError(f'initial needs {self.followers + 1} postures, got {len(self.initial)}')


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
    model = cfg.stream_model
    guard = cfg.robot.safety_distance if cfg.safety_distance is None else cfg.safety_distance
    agents = [RobotAgent(j, cfg.gains, cfg.robot, cfg.delay_form, cfg.control_period,
                         p[2] if cfg.heading_guess is None else cfg.heading_guess, guard,
                         attitude_observer=cfg.attitude_observer, speed_law=cfg.speed_law,
                         heading_from_motion=cfg.heading_from_motion)
              for j, p in enumerate(poses)]
    history = ReferenceHistory(max(300.0, 2.0 * cfg.duration))
    if model is None:
        tl = Timeline(cfg.duration, cfg.mocap_rate, cfg.control_period, cfg.latency, n)
        stream = _IdealStream(cfg, rng, [SimRobot(cfg.robot, *p) for p in poses])
    else:
        tl = Timeline(cfg.duration, model.capture_rate, cfg.control_period, cfg.latency, n)
        stream = _ModelStream(cfg, model, poses, agents, tl)
    robots = stream.robots
    records: list[list[tuple]] = [[] for _ in range(n)]

    def record(j, out):
        rb = robots[j]
        x, y = (rb.x, rb.y) if model is None else pivot(rb, model.lever_arm)
        records[j].append((x, y, rb.theta, out))

    def apply(j, nu, om):
        robots[j].command(nu, om)

    def move(j, dt):
        robots[j].advance(dt)

    tl.run(agents, history, cfg.guard_ahead, stream.sense, record, apply, move, ref=ref)
    return SimResult(cfg, [_series(j, records[j]) for j in range(n)], stream.dropped)


class _IdealStream:
    """Today's stream: every robot's position at every instant, noisy, maybe lost."""

    def __init__(self, cfg: SimConfig, rng: random.Random, robots: list[SimRobot]):
        self.robots = robots
        self.noise = cfg.mocap_noise
        self.drop = cfg.mocap_dropout
        self.gauss = rng.gauss
        self.rand = rng.random
        self.dropped = 0

    def sense(self, j: int, t: float):
        if self.drop and self.rand() < self.drop:
            self.dropped += 1
            return ()
        rb = self.robots[j]
        if self.noise:
            gauss, noise = self.gauss, self.noise
            return (Delivery(t, t, rb.x + gauss(0.0, noise), rb.y + gauss(0.0, noise)),)
        return (Delivery(t, t, rb.x, rb.y),)


class _ModelStream:
    """Robots on a stream model: the samples their agents receive (and measured ω); a
    stale own or predecessor pose holds the robot, as the node's pose watchdogs do."""

    def __init__(self, cfg: SimConfig, model: StreamModel, poses, agents, tl: Timeline):
        n = len(poses)
        srng = [random.Random(cfg.seed * 7919 + 3 * j + 1) for j in range(n)]
        self.robots = [LabRobot(cfg.robot, model, srng[j], *p) for j, p in enumerate(poses)]
        self.channels = [MocapChannel(model, random.Random(srng[j].random())) for j in range(n)]
        self.gyros = [OmegaSensor(model, random.Random(srng[j].random())) for j in range(n)] \
            if cfg.measured_omega else None
        self.clocks = [ClockAligner() for _ in range(n)]
        self.last_rx = [0.0] * n
        self.held = [False] * n
        self.agents, self.tl, self.latency = agents, tl, cfg.latency

    @property
    def dropped(self) -> int:
        return sum(c.lost for c in self.channels)

    def sense(self, j: int, t: float):
        rb, ag, last_rx = self.robots[j], self.agents[j], self.last_rx
        if self.gyros is not None:
            w = self.gyros[j].sample(t, rb.true_omega)
            if w is not None:
                ag.on_omega(self.clocks[j].local(w.stamp, w.t_recv), w.omega)
        ch = self.channels[j]
        ch.capture(t, rb.x, rb.y, rb.theta)
        frames = ch.deliver(t)
        if frames:
            last_rx[j] = t
        stale = t - last_rx[j] > POSE_TIMEOUT or (j > 0 and t - last_rx[j - 1] > POSE_TIMEOUT)
        if stale and not self.held[j]:
            self.held[j] = True
            ag.pause()
            self.tl.queue(j, t + self.latency, 0.0, 0.0)
        if stale:
            return ()
        self.held[j] = False
        return frames


def pivot(rb, d) -> tuple[float, float]:
    """The tracked point ``x + R(θ) d`` of a robot (what the cameras score)."""
    c, s = math.cos(rb.theta), math.sin(rb.theta)
    return rb.x + c * d[0] - s * d[1], rb.y + s * d[0] + c * d[1]


def _series(j: int, rec: list[tuple]) -> RobotSeries:
    name = robot_label(j)
    if not rec:
        e = np.zeros(0)
        return RobotSeries(name, e, e, e, e, e, e, e, e, e, e, e)
    a = np.array([(o.t, x, y, th, o.ref_x, o.ref_y, o.theta_d, o.theta_hat, o.nu, o.omega,
                   o.delay.tau) for x, y, th, o in rec])
    return RobotSeries(name, *(a[:, i] for i in range(11)))
