"""Tracking controller of the leader (20)–(23) and the followers (24)–(25)."""
from __future__ import annotations

import math

from .errors import ParameterError, finite, positive


#: Below this desired speed ‖u‖ [m/s] the desired heading Θ_d is held and ν = 0: ``Θ_d =
#: u/‖u‖`` of a residue (a follower parked on a reference at rest) turns with the last
#: millimetre of error and noise, and k_o would spin the robot in place after it. A Khepera
#: cannot execute 1 mm/s, and a moving reference (the paper's 6 cm/s) is never near it.
MIN_DESIRED_SPEED = 1e-3

SPEED_LAWS = ('paper', 'aligned')
ROBOT_SPEED_LAW = 'aligned'
"""The robot nodes' (and so ``convoy``'s and ``formation_sim``'s) default: from a start with
``θ̂`` near π off, (17) drove 6 of 60 offline convoys away (a robot placed facing −x with
``init_heading`` 0), ``aligned`` none (docs/heading.md, "Starting and restarting")."""
"""``paper``: (17) as published, ``ν = ‖u‖``. ``aligned``: ``ν = ‖u‖ max(0, cos(θ_d − θ̂))``,
the same once ``θ̂`` is on ``θ_d``; when ``Θ_d`` flips behind the robot (an overshoot of a
reference at rest, at the 10 Hz of bursty lab streams) the robot turns before it drives
instead of driving off pointing away, where ``k_o sin(θ_d − θ̂)`` hardly turns it
(docs/heading.md, "The controller under bursts")."""


class TrackingController:
    """Position/attitude tracking without attitude measurement.

    Per step, with ``x̃ = x_r − x`` the error to the (possibly delayed) reference point:

    - auxiliary state (21)/(25): ``η = x̃ + β``, ``β̇ = −K_β β − K_η η``, integrated exactly
      with ``x̃`` held over the step (a stable first-order system for any step);
    - position law (22a) for the leader, (24a) for follower j:
      ``u = scale · ẋ_r − K_β β``, where ``scale = 1`` for the leader and ``1 − τ̇_j`` for a
      follower, ``ẋ_r`` the reference velocity at ``t − τ_j``;
    - (17): ``Θ_d = u/‖u‖``, ``ν = ‖u‖`` (``Θ_d`` is held, and ``ν = 0``, while ``‖u‖`` is
      below ``nu_eps``, :data:`MIN_DESIRED_SPEED` by default);
    - ``Θ̇_d`` by the dirty derivative ``λ s/(s + λ)`` (the paper's low-pass filter), exactly
      discretised with ``Θ_d`` linear over the step (a zero-order hold would overstate
      ``ω_d`` by ``λΔt/2``, 10 % at the paper's 20 ms and λ = 10);
    - (23): ``ω_d = Θ_dᵀ Sᵀ Θ̇_d``; (22b)/(24b): ``ω = ω_d + k_o Θ_dᵀ S Θ̂``;
    - ``speed_law="aligned"`` (not the paper's, :data:`SPEED_LAWS`): ``ν`` scaled by
      ``max(0, Θ_dᵀ Θ̂)``.

    The sign of ``K_β β`` in (22a) is the one that makes (26) hold; with the other sign the
    position loop is a saddle (``beta_sign=+1`` builds that controller for
    ``test_core_controller``; never use it to drive a robot).

    ``xp`` is ``math`` for one robot or ``numpy`` for many runs at once (state as arrays,
    the time step shared); the step has no state-dependent branch.
    """

    __slots__ = ('k_eta', 'k_beta', 'k_o', 'lam', 'nu_eps', 'bx', 'by', 'wx', 'wy',
                 'tdx', 'tdy', 't', 'initialized', '_dt', '_decay_b', '_decay_l', 'xp',
                 'beta_sign', 'aligned')

    def __init__(self, k_eta: float = 4.0, k_beta: float = 3.5, k_o: float = 3.0,
                 lam: float = 10.0, nu_eps: float = MIN_DESIRED_SPEED, xp=math,
                 beta_sign: float = -1.0, speed_law: str = 'paper'):
        if speed_law not in SPEED_LAWS:
            raise ParameterError(f'speed_law must be one of {SPEED_LAWS}, got {speed_law!r}')
        self.aligned = speed_law == 'aligned'
        self.k_eta = positive('k_eta', k_eta)
        self.k_beta = positive('k_beta', k_beta)
        self.k_o = positive('k_o', k_o)
        self.lam = positive('lambda', lam)
        self.nu_eps = positive('nu_eps', nu_eps)
        self._dt = -1.0
        self._decay_b = self._decay_l = 1.0
        self.xp = xp
        self.beta_sign = float(beta_sign)     # the sign of K_β β in (22a): -1 (see above)
        self.reset()

    def reset(self, heading=None) -> None:
        """Zero β and restart the dirty derivative (no windup after a pause)."""
        self.bx = self.by = 0.0
        self.initialized = False
        self.t = 0.0
        h = 0.0 if heading is None else heading
        if self.xp is math:
            h = finite('heading', h)
        self.tdx, self.tdy = self.xp.cos(h), self.xp.sin(h)
        self.wx, self.wy = self.tdx, self.tdy

    def hold(self, held, ch, sh) -> None:
        """Where ``held`` is 1 (the robot is held at zero), zero β and restart the dirty
        derivative at ``Θ̂ = (ch, sh)``; where 0, change nothing."""
        keep = 1.0 - held
        self.bx = self.bx * keep
        self.by = self.by * keep
        self.tdx = self.tdx * keep + ch * held
        self.tdy = self.tdy * keep + sh * held
        self.wx = self.wx * keep + ch * held
        self.wy = self.wy * keep + sh * held

    def step(self, t: float, rx: float, ry: float, rvx: float, rvy: float, scale: float,
             x: float, y: float, ch: float, sh: float) -> tuple[float, float, float, float, float, float]:
        """One control step at time ``t``.

        ``(rx, ry)``, ``(rvx, rvy)``: reference point and velocity; ``scale``: 1 or ``1 − τ̇``;
        ``(x, y)``: measured position; ``(ch, sh)``: ``Θ̂`` from the attitude observer.
        Returns ``(ν, ω, Θ_d,x, Θ_d,y, x̃_x, x̃_y)``. A step at a time not after the previous
        one is taken with ``Δt = 0`` (no integration).
        """
        ex = rx - x
        ey = ry - y
        if not self.initialized:
            self.initialized = True
            self.t = t
            dt = 0.0
            self.tdx, self.tdy = ch, sh
            self.wx, self.wy = ch, sh
        else:
            dt = t - self.t
            if dt < 0.0:
                dt = 0.0
            else:
                self.t = t
        kb = self.k_beta
        if dt > 0.0:
            if abs(dt - self._dt) > 1e-12 * dt:  # same step up to rounding: reuse the decays
                self._dt = dt
                self._decay_b = math.exp(-(kb + self.k_eta) * dt)
                self._decay_l = math.exp(-self.lam * dt)
            # (21): β̇ = −(K_β + K_η) β − K_η x̃, equilibrium β* = −K_η x̃ / (K_β + K_η)
            g = self.k_eta / (kb + self.k_eta)
            d = self._decay_b
            self.bx = -g * ex + (self.bx + g * ex) * d
            self.by = -g * ey + (self.by + g * ey) * d
        # (22a) / (24a)
        kbs = self.beta_sign * kb
        ux = scale * rvx + kbs * self.bx
        uy = scale * rvy + kbs * self.by
        nu = self.xp.sqrt(ux * ux + uy * uy)
        ok = 1.0 * (nu > self.nu_eps)                   # (17); Θ_d held while u is a residue
        inv = ok / (nu + (1.0 - ok))
        tdx = ux * inv + self.tdx * (1.0 - ok)
        tdy = uy * inv + self.tdy * (1.0 - ok)
        nu = nu * ok
        lam = self.lam
        if dt > 0.0:
            # dirty derivative ẇ = λ(Θ_d − w), y = λ(Θ_d − w), exact for Θ_d linear over the
            # step (first-order hold): z = w − Θ_d + r/λ obeys ż = −λz, r = ΔΘ_d/Δt.
            rx_ = (tdx - self.tdx) / (lam * dt)
            ry_ = (tdy - self.tdy) / (lam * dt)
            dl = self._decay_l
            self.wx = tdx - rx_ + (self.wx - self.tdx + rx_) * dl
            self.wy = tdy - ry_ + (self.wy - self.tdy + ry_) * dl
        self.tdx, self.tdy = tdx, tdy
        dtdx = lam * (tdx - self.wx)
        dtdy = lam * (tdy - self.wy)
        omega_d = tdx * dtdy - tdy * dtdx                       # (23): Θ_dᵀ Sᵀ Θ̇_d
        omega = omega_d + self.k_o * (tdy * ch - tdx * sh)      # (22b): k_o sin(θ_d − θ̂)
        if self.aligned:
            c = tdx * ch + tdy * sh                             # cos(θ_d − θ̂)
            nu = nu * 0.5 * (c + abs(c))
        return nu, omega, tdx, tdy, ex, ey
