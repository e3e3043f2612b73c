"""Robust heading estimator for real mocap streams (``attitude_observer: robust``).

Equations: ``docs/heading.md``. The paper's observers (8) and (28) stay in ``observers.py``
(``attitude_observer: paper``); this one replaces them when streams are real: bursty
receive times, a pivot off the axle, turns in place, reversing, an imperfect measured ω and
single-sample glitches (docs/heading.md, "What real streams look like").

API (stable; the nodes and ``report`` build on it):

- ``HeadingEstimator(heading=0.0, config=RobustConfig())``
- ``position(t, x, y) -> bool``: one mocap position (the rigid body's pivot) at stamp ``t``
  (capture or receive time, recorder's clock). False when rejected: non-finite (counted in
  ``rejected["nonfinite"]``), older than the last (``"stale"``) or a single-sample jump
  (``"jump"``).
- ``omega(t, omega) -> bool``: a measured turn rate [rad/s] at stamp ``t`` *already on the
  recorder's clock* (align a robot clock first: ``streams.clock_offset``). Held for at most
  ``config.omega_hold`` s; its scale is estimated online. False (and counted) if non-finite.
- ``command(t, nu, omega) -> None``: the commanded (or measured) ``(ν, ω)`` applied from
  ``t`` on. The sign of ν tells forward from reverse; ω is the turn rate used while no
  measured ω is valid.
- ``advance(t) -> float``: propagate to ``t`` and return ``θ̂`` in (−π, π].
- ``pause()``: the robot is held; keep θ̂, drop the open chord.
- Outputs: ``heading`` (θ̂), ``c, s`` (``Θ̂`` on SO(2)), ``observable`` (a chord confirmed θ̂
  within ``config.observable_window`` s and σ_θ is small), ``sigma`` (σ_θ), ``scale``
  (true/measured ω), ``lever_arm`` (pivot in the robot frame), ``rejected``, ``updates``.

A small EKF on ``[θ, b, d_x, d_y]`` (heading, ω scale, lever arm), updated from position
chords, not from velocities.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import positive
from .so2 import rotate


@dataclass(frozen=True)
class RobustConfig:
    """Tuning of :class:`HeadingEstimator`; defaults suit the ``lab`` stream preset."""

    chord: float = 0.03             # m: a translation chord at least this long
    rot_chord: float = 0.3          # rad: a rotation chord turns at least this much
    # rad: σ_θ below which rotation chords, ω scale and lever arm are updated (a wrong θ̂ misleads)
    rot_sigma: float = 0.15
    chord_turn: float = 0.5         # rad: a translation chord turns at most this much
    lever_max: float = 0.3          # m: |d| is kept below this (bigger than any tracked robot)
    chord_max_time: float = 3.0     # s: a chord older than this is dropped unused
    nu_min: float = 0.01            # m/s: below this |ν| counts as standing/turning in place
    position_noise: float = 0.0005  # m, std per axis
    omega_hold: float = 0.5         # s a measured ω stays valid
    follow_command: bool = True     # a held measured ω follows the command's steps since it
    q_theta_meas: float = 0.02      # rad/√s heading random walk with measured ω
    q_theta_cmd: float = 0.06       # rad/√s with commanded ω only
    q_scale: float = 0.002          # 1/√s drift of the ω scale
    sigma_theta0: float = 1.5       # rad, initial uncertainty of θ̂
    sigma_scale0: float = 0.3
    sigma_lever0: float = 0.1       # m, per axis
    gate: float = 16.0              # χ² gate on a chord's innovation
    reopen_after: int = 4           # consecutive gated chords before P_θ is reopened
    jump: float = 0.02              # m beyond v_max·Δt that makes a sample a jump
    v_max: float = 1.0              # m/s
    jump_accept: int = 3            # consecutive jumps that are a real move, not a glitch
    observable_window: float = 5.0  # s
    lever_arm: tuple[float, float] | None = None   # known pivot offset: not estimated

    def __post_init__(self) -> None:
        for name in ('chord', 'rot_chord', 'rot_sigma', 'chord_turn', 'lever_max', 'chord_max_time', 'nu_min', 'position_noise',
                     'omega_hold', 'q_theta_meas', 'q_theta_cmd', 'q_scale', 'sigma_theta0',
                     'sigma_scale0', 'sigma_lever0', 'gate', 'jump', 'v_max',
                     'observable_window'):
            positive(name, getattr(self, name))


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


class HeadingEstimator:
    """EKF on ``[θ, b, d_x, d_y]`` from position chords (see the module docstring)."""

    def __init__(self, heading: float = 0.0, config: RobustConfig | None = None):
        self.config = cfg = config or RobustConfig()
        self.c, self.s = math.cos(heading), math.sin(heading)
        self.b = 1.0
        d = cfg.lever_arm or (0.0, 0.0)
        self.d = [float(d[0]), float(d[1])]
        s_d = 1e-6 if cfg.lever_arm is not None else cfg.sigma_lever0
        self.P = np.diag([cfg.sigma_theta0 ** 2, cfg.sigma_scale0 ** 2, s_d ** 2, s_d ** 2])
        self.t = None                  # time θ̂ refers to
        self.nu_cmd = 0.0
        self.omega_cmd = 0.0
        self.omega_meas = 0.0
        self._cmd_at_omega = 0.0
        self.omega_t = -math.inf
        self.has_measured = False
        self.last_p = None             # (t, x, y) of the last accepted sample
        self.jumps = 0
        self.anchor = None             # (t, x, y) where the current chord starts
        self._omega_int = 0.0          # ∫ω_meas dt since the anchor (measured units)
        self._cmd_int = 0.0            # ∫ω_cmd dt since the anchor
        self._nu_lo = self._nu_hi = 0.0
        self._cx = self._cy = 0.0            # ∫|ν| Θ̂ dt since the anchor
        self.last_confirm = -math.inf
        self.gated = 0
        self.held_rot: list[list[float]] = []     # turns in place seen before θ̂ was known
        self.updates = 0
        self.rejected = {'nonfinite': 0, 'stale': 0, 'jump': 0, 'gate': 0}

    # ---- outputs --------------------------------------------------------------------------
    @property
    def heading(self) -> float:
        return math.atan2(self.s, self.c)

    @property
    def sigma(self) -> float:
        return math.sqrt(self.P[0, 0])

    @property
    def scale(self) -> float:
        return self.b

    @property
    def lever_arm(self) -> tuple[float, float]:
        return self.d[0], self.d[1]

    @property
    def observable(self) -> bool:
        if self.t is None:
            return False
        return (self.t - self.last_confirm <= self.config.observable_window
                and self.sigma < 0.3)

    # ---- inputs ---------------------------------------------------------------------------
    def command(self, t: float, nu: float, omega: float) -> None:
        if not (math.isfinite(t) and math.isfinite(nu) and math.isfinite(omega)):
            self.rejected['nonfinite'] += 1
            return
        self.advance(t)
        self.nu_cmd, self.omega_cmd = nu, omega
        self._track_nu(nu)

    def omega(self, t: float, omega: float) -> bool:
        if not (math.isfinite(t) and math.isfinite(omega)):
            self.rejected['nonfinite'] += 1
            return False
        self.advance(t)
        self.omega_meas, self.omega_t = omega, t
        self._cmd_at_omega = self.omega_cmd
        self.has_measured = True
        return True

    def pause(self) -> None:
        """The robot is held at zero: keep θ̂, forget the command and the open chord."""
        self.nu_cmd = self.omega_cmd = 0.0
        self.anchor = None
        self.last_p = None

    def advance(self, t: float) -> float:
        """Propagate θ̂ (and P) to ``t``; a ``t`` before the current one changes nothing."""
        if not math.isfinite(t):
            self.rejected['nonfinite'] += 1
            return self.heading
        if self.t is None:
            self.t = t
            return self.heading
        dt = t - self.t
        if dt <= 0.0:
            return self.heading
        cfg = self.config
        measured = self.has_measured and t - self.omega_t <= cfg.omega_hold
        P = self.P
        if measured:
            w = self.omega_meas
            self._omega_int += w * dt
            for h in self.held_rot:
                h[4] += w * dt
            # a held sample is stale once the command steps: add the step (true units)
            step = (self.omega_cmd - self._cmd_at_omega) * dt if cfg.follow_command else 0.0
            self._cmd_int += step
            for h in self.held_rot:
                h[5] += step
            dth = self.b * w * dt + step
            # θ += b ω dt: F = I + (ω dt) e_θ e_bᵀ
            f = w * dt
            P[0, :] += f * P[1, :]
            P[:, 0] += f * P[:, 1]
            P[0, 0] += cfg.q_theta_meas ** 2 * dt
            P[1, 1] += cfg.q_scale ** 2 * dt
        else:
            dth = self.omega_cmd * dt
            self._cmd_int += dth
            for h in self.held_rot:
                h[5] += dth
            P[0, 0] += cfg.q_theta_cmd ** 2 * dt
        # the axle's travel direction over the chord: ∫|ν| Θ̂ dt (midpoint heading per step)
        sp = abs(self.nu_cmd) * dt
        if sp:
            hc, hs = rotate(self.c, self.s, 0.5 * dth)
            self._cx += sp * hc
            self._cy += sp * hs
        self.c, self.s = rotate(self.c, self.s, dth)
        self.t = t
        return self.heading

    def position(self, t: float, x: float, y: float) -> bool:
        if not (math.isfinite(t) and math.isfinite(x) and math.isfinite(y)):
            self.rejected['nonfinite'] += 1
            return False
        cfg = self.config
        if self.last_p is not None:
            t0, x0, y0 = self.last_p
            if t < t0:
                self.rejected['stale'] += 1
                return False
            if math.hypot(x - x0, y - y0) > cfg.v_max * (t - t0) + cfg.jump:
                self.jumps += 1
                if self.jumps < cfg.jump_accept:
                    self.rejected['jump'] += 1
                    return False
                self.anchor = None              # a real move: restart the chord here
        self.jumps = 0
        self.advance(t)
        self.last_p = (t, x, y)
        if self.anchor is None:
            self._new_anchor(t, x, y)
            return True
        self._chord(t, x, y)
        return True

    # ---- chords ---------------------------------------------------------------------------
    def _track_nu(self, nu: float) -> None:
        self._nu_lo = min(self._nu_lo, nu)
        self._nu_hi = max(self._nu_hi, nu)

    def _new_anchor(self, t: float, x: float, y: float) -> None:
        self.anchor = (t, x, y)
        self._omega_int = self._cmd_int = 0.0
        self._cx = self._cy = 0.0
        self._nu_lo = self._nu_hi = self.nu_cmd

    def _chord(self, t: float, x: float, y: float) -> None:
        cfg = self.config
        t1, x1, y1 = self.anchor
        dpx, dpy = x - x1, y - y1
        turn = self.b * self._omega_int + self._cmd_int
        lo, hi = self._nu_lo, self._nu_hi
        forward, backward = lo >= cfg.nu_min, hi <= -cfg.nu_min
        still = max(abs(lo), abs(hi)) < cfg.nu_min
        if (forward or backward) and math.hypot(dpx, dpy) >= cfg.chord \
                and abs(turn) <= cfg.chord_turn:
            used = self._update(dpx, dpy, self._omega_int, self._cmd_int,
                                1.0 if forward else -1.0, t - t1, self._mid_back(turn))
            if used:
                self.last_confirm = t
                if self.held_rot and self.sigma < cfg.rot_sigma:
                    self._replay()
            self._new_anchor(t, x, y)
        elif still and abs(turn) >= cfg.rot_chord:
            # a turn in place tells the lever arm only relative to θ: no use until θ is fixed
            if self.sigma < cfg.rot_sigma:
                self._update(dpx, dpy, self._omega_int, self._cmd_int, 0.0, t - t1)
            elif len(self.held_rot) < 8:
                self.held_rot.append([dpx, dpy, self._omega_int, self._cmd_int, 0.0, 0.0, t - t1])
            self._new_anchor(t, x, y)
        elif t - t1 > cfg.chord_max_time or not (forward or backward or still) \
                or (not still and abs(turn) > cfg.chord_turn):
            # unusable, and it would stay so (a translation chord that turned too far before
            # it was long enough, e.g. a spin-up at start): start a new one here
            self._new_anchor(t, x, y)

    def _mid_back(self, turn: float) -> float:
        """How far back from θ̂ the chord's travel direction lies: ``Δθ/2`` on a constant
        arc; ``θ̂ − ∠∫|ν| Θ̂ dt`` when ω varied within the chord (as in a closed loop)."""
        if math.hypot(self._cx, self._cy) < 1e-9:
            return 0.5 * turn
        return _wrap(self.heading - math.atan2(self._cy, self._cx))

    def _replay(self) -> None:
        """Use the turns in place seen before θ̂ was known, now that it is: each is
        evaluated at its own end, ``θ_end = θ̂ − (b Ω_since + Ω_cmd_since)``."""
        held, self.held_rot = self.held_rot, []
        c, s = self.c, self.s
        for dpx, dpy, om, oc, om_since, oc_since, dur in held:
            back = self.b * om_since + oc_since
            self.c, self.s = rotate(c, s, -back)
            self._update(dpx, dpy, om, oc, 0.0, dur)
            c, s = rotate(self.c, self.s, back)
        self.c, self.s = c, s

    def _residual(self, z, dpx, dpy, turn_meas, turn_cmd, sign, back=None):
        """Residual of one chord for the state ``z = (θ2, b, d_x, d_y)``.

        Axle chord ``Δx = Δp − (R(θ2) − R(θ1)) d``, ``θ1 = θ2 − Δθ``, ``θ_m = θ2 − Δθ/2``.
        Translation (sign ±1): ``ℓ·wrap(∠Δx + π[sign<0] − θ_m)``, ``ℓ = |Δx|``.
        Rotation in place (sign 0): ``R(θ_m)ᵀ Δx`` (both components are zero).
        """
        th2, b, dx, dy = z
        dth = b * turn_meas + turn_cmd
        if back is None:
            thm = th2 - 0.5 * dth
        else:                             # the travel direction's lag scales with the turn
            now = self.b * turn_meas + turn_cmd
            thm = th2 - back * (dth / now if abs(now) > 1e-9 else 1.0)
        th1 = th2 - dth
        c1, s1, c2, s2 = math.cos(th1), math.sin(th1), math.cos(th2), math.sin(th2)
        ax = dpx - ((c2 - c1) * dx - (s2 - s1) * dy)
        ay = dpy - ((s2 - s1) * dx + (c2 - c1) * dy)
        if sign == 0.0:
            cm, sm = math.cos(thm), math.sin(thm)
            return np.array([cm * ax + sm * ay, -sm * ax + cm * ay])
        ang = math.atan2(ay, ax) + (math.pi if sign < 0 else 0.0)
        return np.array([math.hypot(ax, ay) * _wrap(ang - thm)])

    def _update(self, dpx, dpy, turn_meas, turn_cmd, sign, duration, back=None) -> bool:
        cfg = self.config
        th2 = self.heading
        z0 = np.array([th2, self.b, self.d[0], self.d[1]])
        r0 = self._residual(z0, dpx, dpy, turn_meas, turn_cmd, sign, back)
        H = np.empty((r0.size, 4))
        for i, eps in enumerate((1e-6, 1e-6, 1e-7, 1e-7)):
            z = z0.copy()
            z[i] += eps
            H[:, i] = (self._residual(z, dpx, dpy, turn_meas, turn_cmd, sign, back) - r0) / eps
        if self.sigma >= cfg.rot_sigma:
            H[:, 1:] = 0.0                # θ first: b and d only once θ̂ is known
        ell = math.hypot(dpx, dpy)
        q = cfg.q_theta_meas if self.has_measured else cfg.q_theta_cmd
        sig = (2.0 * cfg.position_noise + 0.0005) ** 2 + (0.02 * ell) ** 2 \
            + 0.25 * q * q * duration * ell * ell
        if sign == 0.0:
            sig += 0.002 ** 2        # a turn in place still creeps a little (lag, slip)
        P = self.P
        S = H @ P @ H.T + sig * np.eye(r0.size)
        innov = -r0                       # the measurement is zero residual
        d2 = float(innov @ np.linalg.solve(S, innov))
        if d2 > cfg.gate * r0.size:
            self.rejected['gate'] += 1
            self.gated += 1
            if self.gated >= cfg.reopen_after:
                self.P[0, 0] += cfg.sigma_theta0 ** 2
                self.gated = 0
            return False
        self.gated = 0
        K = P @ H.T @ np.linalg.inv(S)
        dz = K @ innov
        if cfg.lever_arm is not None:
            dz[2:] = 0.0
        self.c, self.s = rotate(self.c, self.s, float(dz[0]))
        self.b = min(max(self.b + float(dz[1]), 0.5), 2.0)
        dx, dy = self.d[0] + float(dz[2]), self.d[1] + float(dz[3])
        k = min(1.0, cfg.lever_max / max(math.hypot(dx, dy), 1e-12))
        self.d = [dx * k, dy * k]
        IKH = np.eye(4) - K @ H
        self.P = IKH @ P @ IKH.T + K @ (sig * np.eye(r0.size)) @ K.T
        self.updates += 1
        return True


def track(run, est: HeadingEstimator, command=None, use_omega: bool = True):
    """Feed a generated :class:`~formation_ros.core.streams.StreamRun` to ``est`` in receive
    order: the commands ``command(t) -> (ν, ω)`` (the script's, if None), the measured ω
    (its robot clock aligned by a measured offset) and the mocap frames.

    Returns arrays ``(t, θ̂, observable)`` at every frame's stamp.
    """
    from .streams import ClockAligner, script_command

    events = [(s.t_recv, 1, s) for s in run.samples]
    if command is None:
        segs = run.segments
        command = lambda t: script_command(segs, t)        # noqa: E731
        edge = 0.0
        for seg in segs:                                    # commands change on time, in gaps too
            events.append((edge, -1, None))
            edge += seg.duration
    if use_omega:
        events += [(w.t_recv, 0, w) for w in run.omega]
    events.sort(key=lambda e: (e[0], e[1]))
    clock = ClockAligner()
    last = None
    ts, th, ob = [], [], []
    for t_recv, kind, e in events:
        cmd = command(t_recv)
        if cmd != last:
            est.command(t_recv, *cmd)
            last = cmd
        if kind < 0:
            continue
        if kind == 0:
            est.omega(clock.local(e.stamp, e.t_recv), e.omega)
        else:
            est.position(e.stamp, e.x, e.y)
            ts.append(e.stamp)
            th.append(est.heading)
            ob.append(est.observable)
    return np.array(ts), np.array(th), np.array(ob, dtype=bool)
