"""One robot's whole control law: the piece a leader or follower node runs each tick.

Leader and follower are the same object; they differ only where the paper does: a follower
(index ≥ 1) runs the delay dynamics (19) and tracks ``x_d(t − τ_j)`` with the factor
``1 − τ̇_j`` of (24a); the leader tracks ``x_d(t)`` (τ = 0).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import NamedTuple, Sequence

from .controller import TrackingController
from .delay import DELAY_FORMS, LEADER_DELAY, DelayDynamics, DelayInfo, combine_delay
from .errors import ParameterError, finite, non_negative, positive
from .heading import HeadingEstimator, RobustConfig
from .observers import AttitudeObserver, VelocityObserver
from .reference import Reference
from .robot import RobotModel


@dataclass(frozen=True)
class Gains:
    """Observer, controller and delay parameters; defaults are the paper's Table 1.

    ``k_o`` is not in Table 1; 3.0 is our choice (the attitude loop then settles in about
    as long as the observer, k_a = 3). ``delay_a`` is 3 for the circle and 5 for the
    lemniscate in the paper.
    """

    k_a: float = 3.0
    k_eta: float = 4.0
    k_beta: float = 3.5
    k_o: float = 3.0
    lambda_c: float = 10.0
    kappa: float = 20.0
    zeta: float = 5.0
    delay_a: float = 3.0
    delay_b: float = 1.0
    delay_gamma: float = 1.0
    delay_s0: float = 0.0
    min_speed: float = 0.005
    max_gap: float = 2.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == 'delay_s0':
                non_negative(f.name, v)
            else:
                positive(f.name, v)

    @classmethod
    def from_mapping(cls, values: dict) -> 'Gains':
        names = {f.name for f in fields(cls)}
        unknown = set(values) - names
        if unknown:
            raise ParameterError(f'unknown gain(s): {sorted(unknown)}')
        return cls(**{k: float(v) for k, v in values.items()})


class ControlOutput(NamedTuple):
    """What one control tick produces (all SI, radians)."""

    t: float
    nu: float
    omega: float
    ref_x: float          # x_d(t − τ)
    ref_y: float
    theta_d: float        # desired heading from (17)
    theta_hat: float      # attitude observer (8)
    err_x: float          # x̃ = x_d(t − τ) − x
    err_y: float
    delay: DelayInfo
    vel_x: float          # velocity observer (28)
    vel_y: float
    held: float = 0.0     # 1 while the proximity guard holds this follower at zero
    observable: float = 1.0   # robust estimator: 1 while θ̂ is confirmed by recent travel
    waiting: bool = False     # held at zero: the reference history does not reach t − τ


#: a follower whose reference had been in motion this long [s] at its first sample joined a
#: moving convoy (a restart) and starts s_j at equilibrium (DelayDynamics.join); one that
#: came up with the convoy (its first sample a few ticks late) starts at s_0, as offline
JOIN_AFTER = 5.0

ATTITUDE_OBSERVERS = ('paper', 'robust')
OMEGA_HOLD = 0.5
"""Seconds a measured turn rate stays valid (it comes at ~10 Hz)."""


class RobotAgent:
    """Observers (28), (8), delay (19) and controller (20)–(25) for robot ``index``.

    Use: ``on_position`` for every mocap sample; ``due(t)`` tells whether a control step
    is due (the nodes and the offline simulation run the same rule); ``step`` computes the
    command. ``pause`` is called while a fault holds the robot at zero: the next step
    restarts the observers and β without jump or windup, keeping θ̂ and s.

    ``attitude_observer``: ``"paper"`` runs (28) and (8) as published (ω: the commanded
    rate, or a measured one given to :meth:`on_omega`); ``"robust"`` runs
    :class:`~formation_ros.core.heading.HeadingEstimator` (real streams: see
    docs/heading.md), configured by ``robust``. The robust estimator is scalar only.
    ``position_offset``: the tracked pivot in the robot frame when known (the robust
    estimator then does not estimate it; the axle centre is what is controlled).
    ``speed_law``: ``"paper"`` (17) or ``"aligned"`` (``controller.SPEED_LAWS``).
    ``heading_from_motion``: a speed [m/s]; the paper observer's ``θ̂`` is then set to the
    direction of travel the first time the robot is commanded to move and ``‖v̂‖`` exceeds
    it, and ``init_heading`` only serves until then (None: ``θ̂(0) = init_heading``).
    """

    def __init__(self, index: int, gains: Gains | None = None, robot: RobotModel | None = None,
                 delay_form: str = 'chain', control_period: float = 0.02,
                 init_heading=0.0, safety_distance: float = 0.0,
                 clearance: float = 0.02, xp=math, attitude_observer: str = 'paper',
                 robust: RobustConfig | None = None,
                 position_offset: tuple[float, float] | None = None,
                 speed_law: str = 'paper', heading_from_motion: float | None = None):
        if int(index) != index or index < 0:
            raise ParameterError(f'index must be an integer >= 0, got {index!r}')
        if delay_form not in DELAY_FORMS:
            raise ParameterError(f'delay_form must be one of {DELAY_FORMS}, got {delay_form!r}')
        if attitude_observer not in ATTITUDE_OBSERVERS:
            raise ParameterError(f'attitude_observer must be one of {ATTITUDE_OBSERVERS}, '
                                 f'got {attitude_observer!r}')
        if attitude_observer == 'robust' and xp is not math:
            raise ParameterError('the robust heading estimator runs one robot at a time (xp=math)')
        self.index = int(index)
        self.gains = g = gains or Gains()
        self.attitude_observer = attitude_observer
        self.robot = robot
        self.delay_form = delay_form
        self.control_period = positive('control_period', control_period)
        self.xp = xp
        self.velocity = VelocityObserver(g.kappa, g.zeta, g.max_gap, xp)
        self.attitude = AttitudeObserver(g.k_a, g.min_speed, init_heading, xp,
                                         snap_speed=heading_from_motion)
        self.offset = None
        if position_offset is not None:
            if xp is not math:
                raise ParameterError('position_offset runs one robot at a time (xp=math)')
            self.offset = (finite('position_offset x', position_offset[0]),
                           finite('position_offset y', position_offset[1]))
            if attitude_observer == 'robust':
                robust = replace(robust or RobustConfig(), lever_arm=self.offset)
        self.heading_est = HeadingEstimator(init_heading, robust) \
            if attitude_observer == 'robust' else None
        self.omega_measured = 0.0
        self.omega_t = -math.inf
        self.omega_rejected = 0
        self.speed_law = speed_law
        self.controller = TrackingController(g.k_eta, g.k_beta, g.k_o, g.lambda_c, xp=xp,
                                             speed_law=speed_law)
        self.delay_dyn = DelayDynamics(g.delay_a, g.delay_b, g.delay_gamma, g.delay_s0, xp) \
            if self.index > 0 else None
        self.delay = LEADER_DELAY
        self.omega_applied = 0.0
        self.nu_applied = 0.0
        self.last_step = -math.inf
        self.next_due = -math.inf
        self.px = self.py = 0.0
        self.pt = -math.inf
        self.has_position = False
        self.steps = 0
        self.safety_distance = non_negative('safety_distance', safety_distance)
        self.clearance = non_negative('clearance', clearance)
        self.held = 0.0
        self.rho = math.inf

    @property
    def is_leader(self) -> bool:
        return self.index == 0

    def on_position(self, t: float, x: float, y: float) -> bool:
        """One mocap position at stamp ``t``. False if skipped (stamp not after the last).

        With ``position_offset`` (the tracked pivot ``d`` in the robot frame, when known) the
        point controlled and fed to (28) is the axle centre ``x = p − R(θ̂) d``.
        """
        if self.heading_est is not None:
            self.heading_est.position(t, x, y)
        if self.offset is not None:
            est = self.heading_est
            c, s = (est.c, est.s) if est is not None else (self.attitude.c, self.attitude.s)
            dx, dy = self.offset
            x, y = x - (c * dx - s * dy), y - (s * dx + c * dy)
        ok = self.velocity.update(t, x, y)
        if ok:
            self.px, self.py, self.pt = x, y, t
            self.has_position = True
        return ok

    def on_omega(self, t: float, omega: float) -> bool:
        """A measured turn rate at stamp ``t`` on the poses' clock (align a robot clock
        first: ``streams.ClockAligner``). NaN/Inf is rejected and counted; False then."""
        if not (math.isfinite(t) and math.isfinite(omega)):
            self.omega_rejected += 1
            return False
        if self.heading_est is not None:
            return self.heading_est.omega(t, omega)
        self.omega_measured, self.omega_t = float(omega), float(t)
        return True

    def due(self, t: float) -> bool:
        """A step is due at the first sample of each control period: periods are a fixed
        grid ``k × control_period`` of the stamps, and a sample up to 10 % of a period
        early counts for the next grid instant.

        Steps are driven by the mocap sample itself (lowest latency) and stay on the grid
        whatever the mocap rate and phase: 120 Hz samples give 50 steps a second, not the
        40 a rule of "a period since the last step" gives, and every robot of a simulated
        convoy steps at the same instants (the first step, whenever it comes, re-anchors
        nothing).
        """
        return self.has_position and t >= self.next_due - 0.1 * self.control_period

    def _schedule_next(self, t: float) -> None:
        p = self.control_period
        self.next_due = (math.floor((t + 0.1 * p) / p) + 1.0) * p

    def step(self, t: float, reference: Reference,
             predecessor: tuple[float, float] | None = None,
             upstream: DelayInfo | None = None,
             others: Sequence[tuple[float, float]] = ()) -> ControlOutput:
        """One control step at time ``t`` (the reference is sampled at ``t − τ``).

        A follower needs ``predecessor`` (the robot ahead's measured position) and
        ``upstream`` (its :class:`DelayInfo`, from the delay-chain topic). ``others``: the
        positions of further robots ahead that the proximity guard also watches.
        """
        if not self.has_position:
            raise LookupError('no position received yet')
        if not math.isfinite(t):
            finite('t', t)
        xp = self.xp
        vx, vy = self.velocity.velocity
        att = self.attitude
        est = self.heading_est
        if est is None:
            w = self.omega_measured if t - self.omega_t <= OMEGA_HOLD else self.omega_applied
            # correct only while commanded to move: at rest v̂ is mocap noise
            att.update(t, w, vx, vy, 1.0, 1.0 * (abs(self.nu_applied) >= self.gains.min_speed))
            ch, sh = att.c, att.s
        else:
            est.advance(t)
            ch, sh = est.c, est.s
        x, y = self.px, self.py
        if self.delay_dyn is None:
            d = LEADER_DELAY
        else:
            if predecessor is None or upstream is None:
                raise LookupError("a follower needs the predecessor's position and delay")
            rho = xp.hypot(predecessor[0] - x, predecessor[1] - y)
            self.rho = rho
            if self.steps == 0 and getattr(reference, 'joined_after', 0.0) >= JOIN_AFTER:
                self.delay_dyn.join(rho)
            s, s_dot = self.delay_dyn.step(t, rho)
            d = combine_delay(self.delay_form, upstream, s, s_dot)
            sd = self.safety_distance
            if sd > 0.0:
                near = rho
                for ox, oy in others:
                    dd = xp.hypot(ox - x, oy - y)
                    near = 0.5 * (near + dd - abs(near - dd))       # min, branch-free
                # held below sd, released above sd + clearance, unchanged in between
                close = 1.0 * (near < sd)
                self.held = close + (1.0 - close) * self.held * (near <= sd + self.clearance)
        self.delay = d
        rx, ry, rvx, rvy = reference.sample(t - d.tau)
        covers = getattr(reference, 'covers', None)
        if covers is not None and not covers(t - d.tau):
            return self._wait(t, rx, ry, x, y, ch, sh, d, vx, vy, est)
        nu, omega, tdx, tdy, ex, ey = self.controller.step(
            t, rx, ry, rvx, rvy, 1.0 - d.tau_dot, x, y, ch, sh)
        held = self.held
        if self.robot is not None:
            nu, omega = self.robot.saturate(nu, omega)
        if self.delay_dyn is not None and self.safety_distance > 0.0:
            self.controller.hold(held, ch, sh)
            nu = nu * (1.0 - held)
            omega = omega * (1.0 - held)
        self.omega_applied = omega
        self.nu_applied = nu
        if est is not None:
            est.command(t, nu, omega)
        self.last_step = t
        self._schedule_next(t)
        self.steps += 1
        return ControlOutput(t, nu, omega, rx, ry, xp.atan2(tdy, tdx), xp.atan2(sh, ch),
                             ex, ey, d, vx, vy, held,
                             1.0 if est is None else float(est.observable))

    def _wait(self, t, rx, ry, x, y, ch, sh, d, vx, vy, est) -> ControlOutput:
        """A step whose ``x_d(t − τ)`` is not known (a node that came up with the trajectory
        in motion, before the past reaches it): zero command, the controller restarted at
        θ̂ for the first real step; the observers and the delay (19) run on. Tracking a
        reference clamped to its first sample would send the robot towards the point the
        leader had at its start, past the robots ahead of it."""
        self.controller.reset(self.xp.atan2(sh, ch))
        self.omega_applied = self.nu_applied = 0.0
        if est is not None:
            est.command(t, 0.0, 0.0)
        self.last_step = t
        self._schedule_next(t)
        self.steps += 1
        return ControlOutput(t, 0.0, 0.0, rx, ry, self.xp.atan2(sh, ch), self.xp.atan2(sh, ch),
                             rx - x, ry - y, d, vx, vy, self.held,
                             1.0 if est is None else float(est.observable), True)

    def set_gains(self, gains: Gains) -> None:
        """New gains at run time, keeping every state (x̂, μ, θ̂, β, the dirty derivative, s):
        no restart and no jump. ``delay_s0`` only matters at start and is ignored here."""
        g = gains
        v = self.velocity
        v.kappa, v.zeta, v.max_gap, v._dt = g.kappa, g.zeta, g.max_gap, -1.0
        self.attitude.k_a, self.attitude.min_speed = g.k_a, g.min_speed
        c = self.controller
        c.k_eta, c.k_beta, c.k_o, c.lam, c._dt = g.k_eta, g.k_beta, g.k_o, g.lambda_c, -1.0
        if self.delay_dyn is not None:
            d = self.delay_dyn
            d.a, d.b, d.gamma = g.delay_a, g.delay_b, g.delay_gamma
        self.gains = g

    def pause(self) -> None:
        """The robot is being held at zero: restart cleanly at the next sample and step.

        θ̂ and s are kept (a stopped robot does not turn, and the spacing it had is the best
        guess); the velocity observer restarts at rest, β and the dirty derivative restart
        at zero, and no integrator runs across the pause.
        """
        self.omega_applied = 0.0
        self.nu_applied = 0.0
        self.velocity.reset()
        self.has_position = False
        h = self.attitude.heading
        self.attitude.reset(None, None)
        if self.heading_est is not None:
            h = self.heading_est.heading
            self.heading_est.pause()
        self.controller.reset(h)
        if self.delay_dyn is not None:
            self.delay_dyn.pause()
        self.last_step = -math.inf
        self.next_due = -math.inf
