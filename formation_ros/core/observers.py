"""Velocity observer (28) and attitude observer on SO(2) (8), from positions only.

Both are discretised exactly, so they stay stable for any sample interval: mocap logs are
bursty (many samples within 1 ms, then gaps of up to a second) and a fixed-step Euler rule
with the paper's gains (κ = 20, k_a = 3) blows up or oscillates on steps beyond 0.1 s.
"""
from __future__ import annotations

import math

from .errors import all_finite, finite, positive
from .so2 import rotate


MIN_STEP = 1e-9
"""Steps shorter than this (ROS stamps have nanosecond resolution) count as duplicates."""


def _observer_transition(kappa: float, zeta: float, dt: float) -> tuple[float, float, float, float]:
    """``exp(A dt)`` for ``A = [[-κ, -1], [ζ, 0]]``, the error dynamics of (28).

    Closed form for the overdamped, critically damped and underdamped cases, written with
    decaying exponentials only so that it cannot overflow for any ``dt``.
    """
    m = -0.5 * kappa
    disc = m * m - zeta
    if disc > 1e-12:
        q = math.sqrt(disc)
        ep = math.exp((m + q) * dt)
        em = math.exp((m - q) * dt)
        c0 = 0.5 * (ep + em)
        c1 = 0.5 * (ep - em) / q
    elif disc < -1e-12:
        q = math.sqrt(-disc)
        e = math.exp(m * dt)
        c0 = e * math.cos(q * dt)
        c1 = e * math.sin(q * dt) / q
    else:
        e = math.exp(m * dt)
        c0 = e
        c1 = e * dt
    # Φ = c0 I + c1 (A − m I),  A − m I = [[−κ/2, −1], [ζ, κ/2]]
    h = 0.5 * kappa
    return c0 - c1 * h, -c1, c1 * zeta, c0 + c1 * h


class VelocityObserver:
    """Velocity observer (28): ``x̂̇ = κ(x − x̂) + μ``, ``μ̇ = ζ(x − x̂)``, ``v̂ = κ(x − x̂) + μ``.

    Integrated exactly between samples with the measured position taken as linear in time
    between two samples (first-order hold), from the samples' own stamps. In error
    coordinates ``e = x − x̂`` the dynamics are ``ė = ẋ − κe − μ``, ``μ̇ = ζe``: linear with a
    constant input, so one 2×2 matrix exponential per step is exact and stable for any step.

    A zero or negative step (or one under :data:`MIN_STEP`) is skipped and counted in :attr:`skipped`. A step longer than
    ``max_gap`` is not integrated across: the observer restarts at the new sample and counts
    it in :attr:`restarts`. With ``xp=numpy`` positions may be arrays (many runs sampled
    at the same instants); the update has no state-dependent branch.
    """

    __slots__ = ('kappa', 'zeta', 'max_gap', 'initialized', 't', 'x', 'y', 'ex', 'ey',
                 'mux', 'muy', 'skipped', 'restarts', '_dt', '_phi', 'xp')

    def __init__(self, kappa: float = 20.0, zeta: float = 5.0, max_gap: float = 2.0, xp=math):
        self.kappa = positive('kappa', kappa)
        self.zeta = positive('zeta', zeta)
        self.max_gap = positive('max_gap', max_gap)
        self.skipped = 0
        self.restarts = 0
        self._dt = -1.0
        self._phi = (1.0, 0.0, 0.0, 1.0)
        self.xp = xp
        self.reset()

    def reset(self) -> None:
        """Forget the state; the next sample starts the observer at rest there."""
        self.initialized = False
        self.t = 0.0
        self.x = self.y = 0.0
        self.ex = self.ey = 0.0
        self.mux = self.muy = 0.0

    def update(self, t: float, x: float, y: float) -> bool:
        """Take one position sample at time ``t``. Returns False if it was skipped.

        Raises :class:`~formation_ros.core.errors.NonFiniteError` for a NaN/Inf input,
        leaving the state untouched.
        """
        if self.xp is math:
            if not (math.isfinite(t) and math.isfinite(x) and math.isfinite(y)):
                finite('t', t), finite('x', x), finite('y', y)
        else:
            all_finite(self.xp, t=t, x=x, y=y)
        if not self.initialized:
            self._start(t, x, y)
            return True
        dt = t - self.t
        if dt < MIN_STEP:
            self.skipped += 1
            return False
        if dt > self.max_gap:
            self.restarts += 1
            self._start(t, x, y)
            return True
        if abs(dt - self._dt) > 1e-12 * dt:      # same step up to rounding: reuse Φ
            self._phi = _observer_transition(self.kappa, self.zeta, dt)
            self._dt = dt
        p11, p12, p21, p22 = self._phi
        # z = (e, μ) relaxes toward z* = (0, r), r the sample-to-sample slope.
        rx = (x - self.x) / dt
        ry = (y - self.y) / dt
        dmx = self.mux - rx
        dmy = self.muy - ry
        ex, ey = self.ex, self.ey
        self.ex = p11 * ex + p12 * dmx
        self.ey = p11 * ey + p12 * dmy
        self.mux = rx + p21 * ex + p22 * dmx
        self.muy = ry + p21 * ey + p22 * dmy
        self.t, self.x, self.y = t, x, y
        return True

    def _start(self, t: float, x: float, y: float) -> None:
        self.initialized = True
        self.t, self.x, self.y = t, x, y
        self.ex = self.ey = 0.0
        self.mux = self.muy = 0.0

    @property
    def position(self) -> tuple[float, float]:
        """The estimate ``x̂``."""
        return self.x - self.ex, self.y - self.ey

    @property
    def velocity(self) -> tuple[float, float]:
        """The estimate ``v̂ = κ(x − x̂) + μ`` of (28)."""
        k = self.kappa
        return k * self.ex + self.mux, k * self.ey + self.muy


def lyapunov(theta_hat: float, theta: float) -> float:
    """Lyapunov function (10): ``V = ½ tr(I − R̃) = 1 − cos(θ̂ − θ)``."""
    return 1.0 - math.cos(theta_hat - theta)


HEADING_FROM_MOTION = 0.03
"""The robot nodes' ``heading_from_motion`` [m/s]: θ̂ from the first motion faster than
this (mocap noise of 0.5 mm at 100 Hz gives ``‖v̂‖`` about 1 cm/s at rest). A restarted
follower's largest ‖x̃‖ over 150 offline restarts: p90 0.26 m and at most 0.96 m from
``init_heading`` 0, p90 0.10 m and at most 0.19 m with it (docs/heading.md)."""


class AttitudeObserver:
    """Attitude observer on SO(2) (8): ``R̂̇ = ω̂ S R̂``, ``ω̂ = ω + k_a vᵀ S Θ̂``.

    ``R̂`` is kept as the rotation ``Θ̂ = (cos θ̂, sin θ̂)`` and only ever multiplied by
    rotations (then projected back onto the group), so it stays a rotation. Each update over
    ``[t_prev, t]`` rotates by the angular rate ``ω`` applied in that interval, then applies
    the exact solution of the correction term ``θ̂̇ = k_a sin(θ_v − θ̂)`` for the interval with
    ``v`` frozen: ``tan(e'/2) = tan(e/2) exp(−k_a Δt)``, ``e = θ_v − θ̂``. This keeps the
    Lyapunov function (10) non-increasing (14) at any step, where a forward-Euler rule
    overshoots once ``k_a Δt > 2``.

    Below ``min_speed`` the velocity direction is meaningless and the observer propagates
    with ``ω`` alone. With ``direction < 0`` (moving backwards) the velocity is flipped.
    At exactly ``e = π`` (an unstable equilibrium of the continuous flow) the update turns
    ``θ̂`` onto ``θ_v``.

    ``xp`` is ``math`` (one robot) or ``numpy`` (many runs at once, all state as arrays):
    the update is written without state-dependent branches so the same lines serve both.
    """

    __slots__ = ('k_a', 'min_speed', 'c', 's', 't', 'initialized', 'skipped', 'omega_hat', 'xp',
                 'snap_speed', 'unset')

    def __init__(self, k_a: float = 3.0, min_speed: float = 0.005, heading: float = 0.0,
                 xp=math, snap_speed: float | None = None):
        self.k_a = positive('k_a', k_a)
        self.min_speed = positive('min_speed', min_speed)
        self.skipped = 0
        self.xp = xp
        # θ̂(0) from the first motion: at the first gated update with |v̂| above snap_speed
        # θ̂ is set to θ_v, then (8) runs as published (None: θ̂(0) = heading, the paper's)
        self.snap_speed = None if snap_speed is None else positive('snap_speed', snap_speed)
        self.unset = 0.0 if snap_speed is None else 1.0
        self.reset(heading)

    def reset(self, heading=None, t: float | None = None) -> None:
        """Set ``θ̂`` (kept if None) and forget the time of the last update."""
        if heading is not None:
            if self.xp is math:
                heading = finite('heading', heading)
            self.c, self.s = self.xp.cos(heading), self.xp.sin(heading)
        self.initialized = t is not None
        self.t = 0.0 if t is None else finite('t', t)
        self.omega_hat = 0.0

    @property
    def heading(self):
        """``θ̂`` in (−π, π]."""
        return self.xp.atan2(self.s, self.c)

    @property
    def matrix(self):
        """``R̂ = [Θ̂, SΘ̂]``."""
        return ((self.c, -self.s), (self.s, self.c))

    def update(self, t: float, omega, vx, vy, direction=1.0, gate=1.0) -> bool:
        """Advance to time ``t`` with rate ``omega`` over the interval and velocity ``(vx, vy)``.

        ``gate`` (0 or 1, per run) switches the correction off, e.g. while the commanded
        speed is zero: at rest 0.5 mm of mocap noise makes ``|v̂|`` about 1 cm/s, above any
        fixed ``min_speed`` that still lets a slow robot be corrected.

        Returns False (and counts it) for a zero or negative step. The first call only
        stores the time.
        """
        xp = self.xp
        if xp is math:
            if not (math.isfinite(t) and math.isfinite(omega) and math.isfinite(vx)
                    and math.isfinite(vy)):
                finite('t', t), finite('omega', omega), finite('vx', vx), finite('vy', vy)
        else:
            all_finite(xp, t=t, omega=omega, vx=vx, vy=vy)
        if not self.initialized:
            self.initialized = True
            self.t = t
            return True
        dt = t - self.t
        if dt < MIN_STEP:
            self.skipped += 1
            return False
        self.t = t
        c, s = self.c, self.s
        speed = xp.sqrt(vx * vx + vy * vy)
        moving = 1.0 * (speed > self.min_speed) * gate
        inv = direction * moving / (speed + (1.0 - moving))
        # v is measured at the end of the interval: compare it with Θ̂ rotated by ω Δt
        wdt = omega * dt
        cw, sw = xp.cos(wdt), xp.sin(wdt)
        c1, s1 = cw * c - sw * s, sw * c + cw * s
        sin_e = (vy * c1 - vx * s1) * inv       # vᵀ S Θ̂ = sin(θ_v − θ̂)
        cos_e = (vx * c1 + vy * s1) * inv + (1.0 - moving)   # not moving: e = 0, never ±π
        e_new = 2.0 * xp.atan2(sin_e * math.exp(-self.k_a * dt), 1.0 + cos_e)
        if self.snap_speed is not None:
            snap = self.unset * moving * (speed > self.snap_speed)
            e_new = e_new * (1.0 - snap)
            self.unset = self.unset * (1.0 - snap)
        delta = xp.atan2(sin_e, cos_e) - e_new
        self.omega_hat = omega + delta / dt
        self.c, self.s = rotate(c, s, wdt + delta, xp)
        return True
