"""The stream model: what a mocap lab delivers, and how its robots really move.

One model used everywhere (``sim.single``, the numpy batch via ``sim.timeline``, the
``khepera_sim`` node and the seeded bag generator), so every consumer sees the same shapes.
The facts behind each field are in docs/heading.md ("What real streams look like").

API (kept stable; the bag generator and ``khepera_sim`` build on it):

- :class:`StreamModel` — frozen dataclass of every imperfection; presets
  ``stream_preset("ideal")`` (today's behaviour: every sample delivered at its capture
  instant, nothing else) and ``stream_preset("lab")`` (typical OptiTrack lab, each value's
  source in :data:`LAB_SOURCES`). ``model.replace(**changes)`` for variants.
- :class:`MocapChannel` ``(model, rng, t0=0.0)`` — one robot's pose topic.
  ``capture(t, x, y, theta)`` takes the axle-centre pose at capture instant ``t`` and queues
  the rigid body's pivot ``p = x + R(θ) d`` with noise and glitches;
  ``deliver(t_now) -> list[Sample]`` hands out what has arrived by ``t_now`` (bursts, gaps).
  ``Sample(stamp, t_recv, x, y, yaw)``: ``stamp`` is the capture time when the model is
  ``stamped``, else the receive time (Pose2D); both on the recorder's clock.
- :class:`OmegaSensor` ``(model, rng)`` — the robot's measured turn rate (odometry/IMU).
  ``sample(t, omega_true) -> OmegaSample | None`` at ``omega_rate`` on the robot's clock:
  ``OmegaSample(stamp, t_recv, omega)``, ``stamp = t + clock_offset ± jitter``; the value
  under-reads by ``omega_scale`` and is quantised by ``omega_quant``.
- :class:`LabRobot` ``(robot_model, stream_model, rng, x, y, theta)`` — a ``SimRobot`` with
  first-order motor lag, wheel-speed quantisation and slip (same ``command``/``advance``).
- Scripted manoeuvres: :data:`SCRIPTS` (``name -> list[Segment(duration, nu, omega)]``),
  :func:`script_command` ``(segments, t) -> (nu, omega)``.
- :func:`generate` ``(segments, model, seed, ...) -> StreamRun``: a whole seeded open-loop
  run (truth at every capture instant, delivered mocap samples, ω samples, commands).
- :func:`clock_offset` ``(t_recv, stamps) -> float``: median of receive − stamp;
  :class:`ClockAligner` ``.local(stamp, t_recv)`` the same, online.
"""
from __future__ import annotations

import math
import random
from dataclasses import dataclass, fields, replace
from typing import NamedTuple, Sequence

import numpy as np

from .errors import ParameterError, lookup, non_negative, positive
from .robot import KHEPERA_III, RobotModel, SimRobot, unicycle_step


@dataclass(frozen=True)
class StreamModel:
    """Every imperfection of a real mocap stream and robot; zero means "not modelled"."""

    name: str = 'ideal'
    capture_rate: float = 50.0        # Hz; frames are captured evenly
    stamped: bool = True              # header stamps = capture times; False: receive times only
    burst_period: float = 0.0         # s between delivery bursts (0: each frame on capture)
    burst_spread: float = 0.0         # s over which one burst's frames arrive
    gap_rate: float = 0.0             # long delivery gaps per second (frames in a gap are lost)
    gap_min: float = 1.0              # s
    gap_max: float = 5.0              # s
    position_noise: float = 0.0       # std per axis [m]
    dropout: float = 0.0              # probability a frame is lost
    lever_arm: tuple[float, float] = (0.0, 0.0)   # pivot in the robot frame (ahead, left) [m]
    glitch_rate: float = 0.0          # probability a frame's position jumps (one sample)
    glitch_size: float = 0.0          # m
    yaw_glitch_rate: float = 0.0      # probability a frame's yaw jumps (one sample)
    yaw_glitch: float = 0.0           # rad
    clock_offset: float = 0.0         # robot clock − recorder clock [s]
    clock_jitter: float = 0.0         # std of the robot's stamps around that offset [s]
    omega_rate: float = 10.0          # Hz of the measured turn rate
    omega_scale: float = 1.0          # true ω / measured ω (1.2: odometry under-reads 20 %)
    omega_quant: float = 0.0          # rad/s quantum of the measured ω
    omega_noise: float = 0.0          # rad/s std of the measured ω
    motor_tau: float = 0.0            # s, first-order wheel-speed lag
    wheel_quant: float = 0.0          # m/s quantum of a commanded wheel speed
    slip: float = 0.0                 # std of the travelled/commanded wheel ratio, per wheel

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in ('name', 'stamped', 'lever_arm'):
                continue
            if f.name in ('capture_rate', 'omega_rate', 'omega_scale', 'gap_min', 'gap_max'):
                positive(f.name, v)
            elif f.name != 'clock_offset':
                non_negative(f.name, v)
        if not 0.0 <= self.dropout < 1.0:
            raise ParameterError(f'dropout must be in [0, 1), got {self.dropout!r}')
        if self.gap_max < self.gap_min:
            raise ParameterError('gap_max must be >= gap_min')
        if len(self.lever_arm) != 2 or not all(math.isfinite(float(v)) for v in self.lever_arm):
            raise ParameterError(f'lever_arm must be two finite numbers, got {self.lever_arm!r}')

    def replace(self, **changes) -> 'StreamModel':
        return replace(self, **changes)

    @property
    def is_ideal(self) -> bool:
        """True when delivery is today's: each frame on capture, pivot on the axle, robot exact."""
        return (self.burst_period == 0.0 and self.gap_rate == 0.0 and self.lever_arm == (0.0, 0.0)
                and self.glitch_rate == 0.0 and self.motor_tau == 0.0 and self.wheel_quant == 0.0
                and self.slip == 0.0)


IDEAL = StreamModel()

LAB = StreamModel(
    name='lab', capture_rate=120.0, stamped=False, burst_period=0.1, burst_spread=0.001,
    gap_rate=1.0 / 60.0, gap_min=1.0, gap_max=5.0, position_noise=0.0005, dropout=0.0,
    lever_arm=(0.03, 0.015), glitch_rate=0.002, glitch_size=0.05, yaw_glitch_rate=0.002,
    yaw_glitch=0.8, clock_offset=3.2e5, clock_jitter=0.001, omega_rate=10.0, omega_scale=1.2,
    omega_quant=math.radians(0.2), omega_noise=0.0, motor_tau=0.05, wheel_quant=0.001,
    slip=0.02)

LAB_SOURCES = {
    # where each ``LAB`` value comes from: docs/heading.md ("What real streams look like"),
    # or an assumption where it says so
    'capture_rate': "frames captured evenly at 100-240 Hz; 120 Hz is OptiTrack's default",
    'stamped': "mocap_optitrack's Pose2D has no header: receive times are all there is",
    'burst_period': 'up to ~13 samples within 1 ms, then ~0.1 s of nothing',
    'burst_spread': 'a burst arrives within 1 ms',
    'gap_rate': 'occasional gaps of 1-5 s (one a minute: assumed)',
    'position_noise': '0.5 mm of mocap noise',
    'lever_arm': ("a Khepera III's markers sit on its 0.13 m body, so its pivot is a few cm off "
                  'the axle (assumed 3 cm ahead, 1.5 cm left); the 0.1-0.17 m of the docs are '
                  'of larger robots: set lever_arm for those'),
    'glitch_rate': 'single-sample position jumps inside a burst (rate, size assumed)',
    'yaw_glitch': 'single-sample yaw jumps of 0.8 rad',
    'clock_offset': "robot clock 1e5-1e6 s from the recorder's, +-1 ms jitter",
    'omega_rate': "odometry omega at 10 Hz on the robot's clock",
    'omega_scale': 'odometry under-reads omega by ~20 % (factor 1.2)',
    'omega_quant': 'quantised at 0.2 deg/s',
    'motor_tau': 'assumed: Khepera wheel speed PID settles in ~0.1-0.2 s',
    'wheel_quant': 'assumed: Khepera firmware speed units of about 1 mm/s',
    'slip': 'assumed: 2 % travel error per wheel on a lab floor',
}

PRESETS = {'ideal': IDEAL, 'lab': LAB}


def stream_preset(name: str) -> StreamModel:
    return lookup('stream preset', PRESETS, name)


class Sample(NamedTuple):
    """One delivered mocap frame (recorder's clock)."""

    stamp: float      # capture time if the model is stamped, else t_recv
    t_recv: float
    x: float          # the rigid body's pivot
    y: float
    yaw: float        # the rigid body's yaw (θ, with glitches)
    t_capture: float  # truth, for scoring only


class MocapChannel:
    """One robot's pose topic under ``model`` (see the module docstring)."""

    def __init__(self, model: StreamModel, rng: random.Random, t0: float = 0.0):
        self.model = model
        self.rng = rng
        self.queue: list[Sample] = []
        self.phase = rng.uniform(0.0, model.burst_period) if model.burst_period else 0.0
        self.gap_until = -math.inf
        self.next_gap = t0 + (rng.expovariate(model.gap_rate) if model.gap_rate else math.inf)
        self.burst_key = None
        self.burst_index = 0
        self.lost = 0

    def capture(self, t: float, x: float, y: float, theta: float) -> None:
        m, rng = self.model, self.rng
        if t >= self.next_gap:
            self.gap_until = self.next_gap + rng.uniform(m.gap_min, m.gap_max)
            self.next_gap = self.gap_until + rng.expovariate(m.gap_rate)
        if t < self.gap_until or (m.dropout and rng.random() < m.dropout):
            self.lost += 1
            return
        dx, dy = m.lever_arm
        c, s = math.cos(theta), math.sin(theta)
        px, py = x + c * dx - s * dy, y + s * dx + c * dy
        if m.position_noise:
            px += rng.gauss(0.0, m.position_noise)
            py += rng.gauss(0.0, m.position_noise)
        if m.glitch_rate and rng.random() < m.glitch_rate:
            a = rng.uniform(-math.pi, math.pi)
            px += m.glitch_size * math.cos(a)
            py += m.glitch_size * math.sin(a)
        yaw = theta
        if m.yaw_glitch_rate and rng.random() < m.yaw_glitch_rate:
            yaw += m.yaw_glitch if rng.random() < 0.5 else -m.yaw_glitch
        t_recv = t
        if m.burst_period:
            k = math.ceil((t - self.phase) / m.burst_period - 1e-9)
            if k != self.burst_key:
                self.burst_key, self.burst_index = k, 0
            t_recv = k * m.burst_period + self.phase + self.burst_index * m.burst_spread / 13.0
            self.burst_index += 1
        self.queue.append(Sample(t if m.stamped else t_recv, t_recv, px, py, yaw, t))

    def deliver(self, t_now: float) -> list[Sample]:
        """The frames received by ``t_now`` (plus the rest of a burst that has begun)."""
        q = self.queue
        if not q or q[0].t_recv > t_now + self.model.burst_spread + 1e-12:
            return []
        k = 0
        lim = q[0].t_recv + self.model.burst_spread + 1e-12
        while k < len(q) and q[k].t_recv <= max(t_now, lim):
            k += 1
        out, self.queue = q[:k], q[k:]
        return out


class OmegaSample(NamedTuple):
    stamp: float      # robot's clock
    t_recv: float     # recorder's clock
    omega: float      # measured (under-read, quantised)


class OmegaSensor:
    """The robot's measured turn rate at ``omega_rate``, stamped on the robot's clock."""

    def __init__(self, model: StreamModel, rng: random.Random, t0: float = 0.0):
        self.model = model
        self.rng = rng
        self.next_t = t0

    def sample(self, t: float, omega_true: float) -> OmegaSample | None:
        if t + 1e-12 < self.next_t:
            return None
        m = self.model
        self.next_t += 1.0 / m.omega_rate
        w = omega_true / m.omega_scale + (self.rng.gauss(0.0, m.omega_noise) if m.omega_noise else 0.0)
        if m.omega_quant:
            w = m.omega_quant * round(w / m.omega_quant)
        jitter = self.rng.gauss(0.0, m.clock_jitter) if m.clock_jitter else 0.0
        return OmegaSample(t + m.clock_offset + jitter, t, w)


class LabRobot(SimRobot):
    """A ``SimRobot`` whose wheels quantise their command, lag it (first order, ``motor_tau``)
    and slip (each wheel travels a seeded ``1 + N(0, slip)`` times what it turns, redrawn
    every second). ``nu``/``omega`` are the commanded values; ``true_nu``/``true_omega``
    what the body does."""

    __slots__ = ('stream', 'rng', 'wl', 'wr', 'tl', 'tr', 'sl', 'sr', 'slip_t',
                 'true_nu', 'true_omega')

    def __init__(self, model: RobotModel, stream: StreamModel, rng: random.Random,
                 x: float = 0.0, y: float = 0.0, theta: float = 0.0):
        super().__init__(model, x, y, theta)
        self.stream, self.rng = stream, rng
        self.wl = self.wr = self.tl = self.tr = 0.0
        self.sl = self.sr = 1.0
        self.slip_t = 0.0
        self.true_nu = self.true_omega = 0.0

    def command(self, nu: float, omega: float) -> None:
        super().command(nu, omega)
        q = self.stream.wheel_quant
        left, right = self.model.wheel_speeds(self.nu, self.omega)
        if q:
            left, right = q * round(left / q), q * round(right / q)
        self.tl, self.tr = left, right

    def advance(self, dt: float) -> None:
        if dt <= 0.0:
            return
        st = self.stream
        tau = st.motor_tau
        a = math.exp(-dt / tau) if tau else 0.0
        # wheel speeds move exponentially toward the target; use the interval's mean speed
        ml = self.tl + (self.wl - self.tl) * (tau / dt * (1.0 - a) if tau else 0.0)
        mr = self.tr + (self.wr - self.tr) * (tau / dt * (1.0 - a) if tau else 0.0)
        self.wl = self.tl + (self.wl - self.tl) * a
        self.wr = self.tr + (self.wr - self.tr) * a
        self.slip_t += dt
        if st.slip and self.slip_t >= 1.0:
            self.slip_t = 0.0
            self.sl = 1.0 + self.rng.gauss(0.0, st.slip)
            self.sr = 1.0 + self.rng.gauss(0.0, st.slip)
        ml, mr = ml * self.sl, mr * self.sr
        nu, om = 0.5 * (ml + mr), (mr - ml) / self.model.axle_length
        self.true_nu, self.true_omega = nu, om
        self.x, self.y, self.theta = unicycle_step(self.x, self.y, self.theta, nu, om, dt)


# ---- scripted manoeuvres -------------------------------------------------------------------

class Segment(NamedTuple):
    duration: float
    nu: float
    omega: float


SCRIPTS: dict[str, list[Segment]] = {
    # start from rest, turn in place, drive, reverse, stop and go: the estimator's test run
    'lab_run': [Segment(2.0, 0.0, 0.0), Segment(4.0, 0.0, 0.35), Segment(5.0, 0.1, 0.0),
                Segment(4.0, 0.08, 0.3), Segment(2.0, 0.0, 0.0), Segment(4.0, -0.08, 0.0),
                Segment(3.0, -0.06, -0.25), Segment(3.0, 0.0, -0.35), Segment(1.0, 0.0, 0.0),
                Segment(5.0, 0.1, 0.1), Segment(3.0, 0.0, 0.35), Segment(4.0, 0.1, -0.2)],
    'rest': [Segment(10.0, 0.0, 0.0)],
    'turn_in_place': [Segment(10.0, 0.0, 0.35)],
    'reverse': [Segment(3.0, 0.1, 0.0), Segment(6.0, -0.08, 0.1)],
    # the paper's circle (27) from rest: turn toward the path, then 60 s around it
    'paper_circle': [Segment(1.0, 0.0, 0.0), Segment(2.0, 0.0, 0.5),
                     Segment(60.0, 0.3 * math.pi / 15.0, math.pi / 15.0)],
    'stop_and_go': [Segment(3.0, 0.1, 0.0), Segment(2.0, 0.0, 0.0), Segment(3.0, 0.1, 0.2),
                    Segment(2.0, 0.0, 0.0), Segment(3.0, 0.1, -0.2)],
}


def script_duration(segments: Sequence[Segment]) -> float:
    return sum(s.duration for s in segments)


def script_command(segments: Sequence[Segment], t: float) -> tuple[float, float]:
    """The commanded ``(ν, ω)`` at time ``t`` (zero after the script ends)."""
    acc = 0.0
    for seg in segments:
        acc += seg.duration
        if t < acc:
            return seg.nu, seg.omega
    return 0.0, 0.0


@dataclass
class StreamRun:
    """A generated open-loop run (all arrays numpy)."""

    model: StreamModel
    t: np.ndarray             # capture instants (truth)
    x: np.ndarray             # axle centre
    y: np.ndarray
    theta: np.ndarray
    nu_cmd: np.ndarray        # commanded at each capture instant
    omega_cmd: np.ndarray
    samples: list[Sample]     # delivered mocap frames in receive order
    omega: list[OmegaSample]  # measured turn rate (robot's clock)
    segments: list[Segment]   # the script that was driven

    def truth_heading(self, t):
        """θ at times ``t`` (unwrapped interpolation)."""
        return np.interp(t, self.t, np.unwrap(self.theta))


def generate(segments: Sequence[Segment] | str, model: StreamModel = LAB, seed: int = 0,
             duration: float | None = None, pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
             robot: RobotModel = KHEPERA_III) -> StreamRun:
    """A seeded open-loop run of a script under ``model``: truth, mocap frames and ω samples."""
    segs = SCRIPTS[segments] if isinstance(segments, str) else list(segments)
    T = script_duration(segs) if duration is None else positive('duration', duration)
    rng = random.Random(seed)
    bot = LabRobot(robot, model, random.Random(rng.random()), *pose)
    chan = MocapChannel(model, random.Random(rng.random()))
    gyro = OmegaSensor(model, random.Random(rng.random()))
    h = 1.0 / model.capture_rate
    steps = int(round(T / h))
    out_t, out_x, out_y, out_th, out_nu, out_om = [], [], [], [], [], []
    samples: list[Sample] = []
    omegas: list[OmegaSample] = []
    for k in range(steps + 1):
        t = k * h
        chan.capture(t, bot.x, bot.y, bot.theta)
        samples.extend(chan.deliver(t))
        nu, om = script_command(segs, t)
        bot.command(nu, om)
        w = gyro.sample(t, bot.true_omega)
        if w is not None:
            omegas.append(w)
        out_t.append(t), out_x.append(bot.x), out_y.append(bot.y), out_th.append(bot.theta)
        out_nu.append(nu), out_om.append(om)
        bot.advance(h)
    samples.extend(chan.deliver(math.inf))
    a = np.asarray
    return StreamRun(model, a(out_t), a(out_x), a(out_y), a(out_th), a(out_nu), a(out_om),
                     samples, omegas, segs)


class ClockAligner:
    """Maps a robot-clock stamp onto the recorder's clock with a *measured* offset: the median
    of (receive − stamp) over the first ``window`` messages, then held (``offset``)."""

    def __init__(self, window: int = 20):
        self.window = int(window)
        self.diffs: list[float] = []
        self.offset: float | None = None

    def local(self, stamp: float, t_recv: float) -> float:
        if len(self.diffs) < self.window:
            self.diffs.append(t_recv - stamp)
            self.offset = float(np.median(self.diffs))
        return stamp + self.offset


def clock_offset(t_recv: Sequence[float], stamps: Sequence[float]) -> float:
    """The constant offset receive − stamp between two clocks: the median, robust to jitter."""
    d = np.asarray(t_recv, dtype=float) - np.asarray(stamps, dtype=float)
    if d.size == 0:
        raise ParameterError('clock_offset needs at least one stamped message')
    return float(np.median(d))
