"""Scoring heading estimators on a recorded robot (someone else's experiment).

The recording gives the tracked point ``p`` (the rigid body's pivot), the rigid body's yaw
``ψ`` and perhaps a measured turn rate. The pivot sits at ``d`` from the axle centre ``x``
in the robot frame and the rigid body is turned by ``φ`` from the robot's forward axis
(docs/heading.md, "What real streams look like"):

    p = x + R(θ) d,    ψ = θ + φ,    (SΘ)ᵀ ẋ = 0 (no lateral slip)

Everything here is geometric, on chords between samples, so burst timing does not enter:

* ``φ``: from fast straight chords, whose direction is the heading (or its opposite when
  reversing) whatever ``d`` is; the axial mode of ``ψ − chord direction``, its sign from the
  direction travelled most;
* ``d``: from turns in place, where the axle stands still and ``p_k = c + R(ψ_k) R(−φ) d``
  is linear in (c, d) (a stretch that does not fit to the noise also travelled: left out).
  Without a turn in place only ``d_x`` is seen, by the no-slip constraint on turning chords:
  ``n_mᵀ Δp = n_mᵀ (R(θ_j) − R(θ_i)) d`` with ``θ_m`` the midpoint heading (exact on an arc),
  which for small turns is ``Δθ d_x``: a sideways ``d_y`` only moves ``p`` along the heading,
  indistinguishable from driving. ``φ`` and ``d`` are refined together, outliers dropped;
* scores: ``θ − θ̂`` with ``θ = ψ − φ``, RMS weighted by time (a burst of 13 samples in 1 ms
  is 1 ms of run, not 13 samples), over the whole run and from ``t0 + t_from``.

The estimators themselves are the core's: :func:`run_paper` replays (28) and (8) with ω
integrated over its own stamps, :func:`finite_difference` is the baseline.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from formation_ros.core.agent import Gains
from formation_ros.core.observers import AttitudeObserver, VelocityObserver


def _wrap(a):
    return np.arctan2(np.sin(a), np.cos(a))


@dataclass(frozen=True)
class Chords:
    i: np.ndarray
    j: np.ndarray


def chords(x, y, yaw, min_len: float = 0.02, max_turn: float = 0.1, max_steps: int = 400) -> Chords:
    """Consecutive chords: from sample i to the first j where the point has moved ``min_len``
    or the body has turned ``max_turn``; a run of ``max_steps`` samples with neither (at
    rest) is skipped."""
    n = len(x)
    out_i, out_j = [], []
    i = 0
    while i < n - 1:
        j = i + 1
        xi, yi, wi = x[i], y[i], yaw[i]
        while j < n and j - i <= max_steps:
            if math.hypot(x[j] - xi, y[j] - yi) >= min_len or abs(math.remainder(yaw[j] - wi, 2 * math.pi)) >= max_turn:
                break
            j += 1
        if j < n and j - i <= max_steps:
            out_i.append(i)
            out_j.append(j)
            i = j
        else:
            i += max_steps // 2
    return Chords(np.array(out_i, dtype=int), np.array(out_j, dtype=int))


def _axial_mode(a, w, half_width: float = 0.15) -> float:
    """The mode of the angles ``a`` modulo π (weights ``w``): a histogram of 2a, then the
    weighted circular mean of the samples within ``half_width`` of its peak."""
    a2 = _wrap(2.0 * a)
    hist, edges = np.histogram(a2, bins=180, range=(-math.pi, math.pi), weights=w)
    hist = hist + np.roll(hist, 1) + np.roll(hist, -1)
    peak = 0.5 * (edges[np.argmax(hist)] + edges[np.argmax(hist) + 1])
    near = np.abs(_wrap(a2 - peak)) < 2.0 * half_width
    m2 = math.atan2(np.sum(w[near] * np.sin(a2[near])), np.sum(w[near] * np.cos(a2[near])))
    return 0.5 * m2


@dataclass(frozen=True)
class BodyFit:
    offset: float          # φ: rigid-body yaw minus heading [rad]
    lever: tuple[float, float] | None   # d in the robot frame [m]; None: no turn to see it
    lever_from: str        # 'turns in place' (both components) or 'arcs' (d_x only, d_y 0)
    straight: int          # fast straight chords behind φ
    turning: int           # turn-in-place windows (or turning chords) behind d
    reverse_share: float   # share of the straight distance driven backwards
    chord_i: np.ndarray
    chord_j: np.ndarray
    offset_from: str = 'fast straight chords'   # or 'arcs' (no straight segment)


class Unobservable(ValueError):
    """The recording has no fast straight motion: no heading is defined by the positions."""


def turn_windows(t, x, y, yaw, turn: float = 0.6, max_time: float = 6.0, max_rms: float = 0.003,
                 max_lever: float = 0.25):
    """The pivot in the rigid body's frame, ``d' = R(−φ) d``, from turns in place.

    For each stretch in which the body turns ``turn`` rad within ``max_time`` s, fit
    ``p_k = c + R(ψ_k) d'`` (linear in the centre c and d'); a stretch whose axle stood still
    fits to the noise (RMS ≤ ``max_rms``), one that also travelled does not and is left out.
    An arc of constant curvature fits too, about its centre: that d' is the arc's radius
    away, so fits with ``|d'| > max_lever`` (larger than a robot) are left out as well.
    Returns the accepted d' as an (n, 2) array."""
    psi = np.unwrap(yaw)
    out = []
    i, n = 0, len(t)
    while i < n - 1:
        # first sample at least `turn` away from psi[i] (either direction)
        far = np.nonzero(np.abs(psi[i:] - psi[i]) >= turn)[0]
        if far.size == 0:
            break
        j = i + int(far[0])
        if t[j] - t[i] <= max_time and j - i >= 8:
            k = np.linspace(i, j, min(j - i + 1, 60)).astype(int)
            c, s = np.cos(psi[k]), np.sin(psi[k])
            one, zero = np.ones(k.size), np.zeros(k.size)
            A = np.vstack([np.column_stack([one, zero, c, -s]), np.column_stack([zero, one, s, c])])
            b = np.concatenate([x[k], y[k]])
            keep = np.ones(b.size, dtype=bool)
            for _ in range(2):  # drop glitches: residuals far above the median
                sol, *_ = np.linalg.lstsq(A[keep], b[keep], rcond=None)
                res = np.abs(b - A @ sol)
                keep = res <= max(4.0 * np.median(res[keep]), 1e-3)
            rms = float(np.sqrt(np.mean(res[keep] ** 2)))
            if rms <= max_rms and keep.mean() > 0.8 and math.hypot(*sol[2:]) <= max_lever:
                out.append(sol[2:])
        i = j
    return np.array(out, dtype=float).reshape(-1, 2)


def fit_body(t, x, y, yaw, *, min_speed: float = 0.03, max_curvature: float = 1.5,
             min_straight: int = 8, iterations: int = 4) -> BodyFit:
    """Estimate ``φ`` and ``d`` (module docstring). Raises :class:`Unobservable` when fewer
    than ``min_straight`` chords are fast (``≥ min_speed``) and straight (curvature of the
    axle path ``≤ max_curvature``)."""
    t, x, y, yaw = (np.asarray(v, dtype=float) for v in (t, x, y, yaw))
    clean = ~glitches(x, y, yaw)
    t, x, y, yaw = t[clean], x[clean], y[clean], yaw[clean]
    ch = chords(x, y, yaw)
    i, j = ch.i, ch.j
    if i.size == 0:
        raise Unobservable('the tracked point never moves 2 cm nor the body turns 0.1 rad')
    dt = np.maximum(t[j] - t[i], 1e-6)
    dpsi = _wrap(yaw[j] - yaw[i])
    psi_m = yaw[i] + 0.5 * dpsi
    windows = turn_windows(t, x, y, yaw)
    d_body = densest(windows) if len(windows) else None   # d' in the rigid body's frame
    phi, d = 0.0, np.zeros(2)
    lever, lever_from, turning = None, '', len(windows)
    straight_n, rev, source = 0, 0.0, ''
    for it in range(iterations):
        th_i, th_j = yaw[i] - phi, yaw[j] - phi
        # axle-centre chord: x = p − R(θ) d
        ax = (x[j] - x[i]) - (np.cos(th_j) - np.cos(th_i)) * d[0] + (np.sin(th_j) - np.sin(th_i)) * d[1]
        ay = (y[j] - y[i]) - (np.sin(th_j) - np.sin(th_i)) * d[0] - (np.cos(th_j) - np.cos(th_i)) * d[1]
        length = np.hypot(ax, ay)
        # first pass (d unknown): only chords straight enough that d ≤ 0.17 m biases ≤ 0.1 rad;
        # once d is known the axle chords point along the midpoint heading on any arc
        d_known = it > 0 and lever is not None
        fast = (length / dt >= min_speed) & (length >= 0.01)
        straight = fast & (np.abs(dpsi) <= (max_curvature if d_known else 0.6) * length)
        source = 'fast straight chords'
        if straight.sum() < min_straight:
            # a circle-only run: arcs of radius ≥ 0.25 m (a pivot circling a turn in place
            # has a smaller one); without a turn in place, d_x and φ are one angle there
            straight = fast & (np.abs(dpsi) <= 4.0 * length)
            source = 'arcs' if d_known or d_body is not None else 'arcs, pivot assumed on the axle'
        if straight.sum() < min_straight:
            raise Unobservable(f'{int(straight.sum())} chords moving at ≥ {min_speed:g} m/s along a line or an arc '
                               f'of radius ≥ 0.25 m (need {min_straight}): no motion, or only turns')
        rel = psi_m[straight] - np.arctan2(ay[straight], ax[straight])
        w = length[straight]
        phi_ax = _axial_mode(rel, w)
        fwd = np.abs(_wrap(rel - phi_ax)) < 0.5 * math.pi
        share_fwd = float(np.sum(w[fwd]) / np.sum(w))
        phi = float(_wrap(phi_ax if share_fwd >= 0.5 else phi_ax + math.pi))
        rev = min(share_fwd, 1.0 - share_fwd)
        straight_n = int(straight.sum())
        if d_body is not None:
            c, s = math.cos(phi), math.sin(phi)
            d = np.array([c * d_body[0] - s * d_body[1], s * d_body[0] + c * d_body[1]])
            lever, lever_from = (float(d[0]), float(d[1])), 'turns in place'
            continue
        if source.endswith('axle'):
            continue
        # no turn in place: the no-slip constraint on turning chords sees d_x alone
        th_i, th_j = yaw[i] - phi, yaw[j] - phi
        th_m = th_i + 0.5 * _wrap(th_j - th_i)
        nx, ny = -np.sin(th_m), np.cos(th_m)
        a_col = nx * (np.cos(th_j) - np.cos(th_i)) + ny * (np.sin(th_j) - np.sin(th_i))
        b = nx * (x[j] - x[i]) + ny * (y[j] - y[i])
        tu = np.abs(dpsi) >= 0.02
        if tu.sum() < 10:
            continue
        keep = np.ones(b.size, dtype=bool)
        for _ in range(3):
            dx = float(np.sum(a_col[keep] * b[keep]) / max(np.sum(a_col[keep] ** 2), 1e-12))
            res = b - a_col * dx
            keep = np.abs(res) <= max(3.0 * 1.4826 * np.median(np.abs(res[keep])), 1e-3)
        d = np.array([dx, 0.0])
        lever, lever_from, turning = (dx, 0.0), 'arcs', int(tu.sum())
    back = np.nonzero(clean)[0]   # chord ends as indices of the samples given
    return BodyFit(phi, lever, lever_from, straight_n, turning, rev, back[i], back[j], source)


def densest(points, radius: float = 0.01):
    """Mean of the points within ``radius`` of the point with most such neighbours: turns in
    place agree on d', the odd arc or mixed stretch that passed the fit does not."""
    p = np.asarray(points, dtype=float)
    near = np.hypot(p[:, None, 0] - p[None, :, 0], p[:, None, 1] - p[None, :, 1]) <= radius
    return p[near[int(np.argmax(near.sum(axis=1)))]].mean(axis=0)


def integrated_rate(omega_t, omega, t, max_hold: float):
    """Mean ω over each pose interval ``[t[k−1], t[k]]`` (index k; 0 for k = 0), with ω held
    from each of its own stamps to the next, for at most ``max_hold`` s (then 0: a rate
    that stopped coming is not still valid). Returns (rates, seconds of pose time without ω)."""
    ot = np.asarray(omega_t, dtype=float)
    ov = np.asarray(omega, dtype=float)
    t = np.asarray(t, dtype=float)
    hold_end = np.minimum(np.append(ot[1:], np.inf), ot + max_hold)
    seg = np.clip(hold_end - ot, 0.0, None)

    def integral(values):
        """∫ of the held ``values`` from the first ω stamp to each pose time."""
        cum = np.concatenate([[0.0], np.cumsum(values * seg)])
        k = np.searchsorted(ot, t, side='right') - 1
        kk = np.clip(k, 0, ot.size - 1)
        inside = np.clip(t - ot[kk], 0.0, seg[kk])
        return np.where(k >= 0, cum[kk] + values[kk] * inside, 0.0)

    dt = np.diff(t)
    rates = np.zeros(t.size)
    ok = dt > 0
    rates[1:][ok] = np.diff(integral(ov))[ok] / dt[ok]
    uncovered = float(np.sum(np.clip(dt - np.diff(integral(np.ones_like(ov))), 0.0, None)))
    return rates, uncovered


def run_paper(t, x, y, rates, start: int, heading0: float, gains: Gains | None = None) -> np.ndarray:
    """The paper's velocity observer (28) and attitude observer (8), as a node runs them,
    from sample ``start`` with ``θ̂ = heading0``; ``rates[k]`` is ω over ``[t[k−1], t[k]]``.
    NaN before ``start``."""
    g = gains or Gains()
    vel = VelocityObserver(g.kappa, g.zeta, g.max_gap)
    att = AttitudeObserver(g.k_a, g.min_speed, heading0)
    out = np.full(len(t), math.nan)
    for k in range(start, len(t)):
        if vel.update(t[k], x[k], y[k]):
            vx, vy = vel.velocity
            att.update(t[k], float(rates[k]) if k > start else 0.0, vx, vy)
        out[k] = att.heading
    return out


def finite_difference(t, x, y, start: int, heading0: float, window: float = 0.2,
                      min_move: float = 0.005) -> np.ndarray:
    """Baseline: the direction of the tracked point over the last ``window`` seconds (forward
    motion assumed), held while it moved less than ``min_move``. NaN before ``start``."""
    out = np.full(len(t), math.nan)
    back = np.searchsorted(t, np.asarray(t) - window, side='right') - 1
    h = heading0
    for k in range(start, len(t)):
        b = max(back[k], 0)
        dx, dy = x[k] - x[b], y[k] - y[b]
        if math.hypot(dx, dy) >= min_move:
            h = math.atan2(dy, dx)
        out[k] = h
    return out


def first_reliable_chord(t, x, y, rates=None, max_curvature: float = 4.0, min_len: float = 0.03,
                         run: int = 3):
    """Where the estimators start: the end of the first ``run`` consecutive chords of
    ``min_len`` (positions alone, no recorded yaw) along which the path bends, and with a
    measured ω the robot turns, by at most ``max_curvature`` rad per metre: translation
    dominates (a pivot circling a turn in place, ‖d‖ ≤ 0.17 m, bends by ≥ 5.9 rad/m; the
    paper's circle by 3.3). Returns (sample
    index, direction of the last chord)."""
    ch = chords(x, y, np.zeros(len(x)), min_len=min_len)
    i, j = ch.i, ch.j
    ang = np.arctan2(y[j] - y[i], x[j] - x[i])
    length = np.hypot(x[j] - x[i], y[j] - y[i])
    for k in range(len(i) - run + 1):
        seq = range(k, k + run)
        if any(j[m] != i[m + 1] or abs(math.remainder(ang[m + 1] - ang[m], 2 * math.pi)) > max_curvature * length[m]
               for m in seq[:-1]):
            continue
        a, b = i[k], j[k + run - 1]
        turned = abs(float(np.sum(rates[a + 1:b + 1] * np.diff(t[a:b + 1])))) if rates is not None else 0.0
        if turned > max_curvature * float(np.sum(length[k:k + run])):
            continue
        return int(b), float(ang[k + run - 1])
    raise Unobservable(f'no {run} consecutive chords of {100 * min_len:g} cm bending less than '
                       f'{max_curvature:g} rad/m: the estimators cannot start')


def yaw_glitches(yaw, jump: float = 0.3) -> np.ndarray:
    """Single-sample jumps of the recorded yaw: a sample far from both neighbours that agree."""
    g = np.zeros(len(yaw), dtype=bool)
    if len(yaw) >= 3:
        a, b, c = yaw[:-2], yaw[1:-1], yaw[2:]
        g[1:-1] = (np.abs(_wrap(b - a)) > jump) & (np.abs(_wrap(b - c)) > jump) & (np.abs(_wrap(c - a)) < jump)
    return g


def glitches(x, y, yaw, jump: float = 0.02) -> np.ndarray:
    """Single-sample jumps of the yaw (:func:`yaw_glitches`) or of the position (a sample
    ``jump`` m from both neighbours, which are within ``jump / 2`` of each other)."""
    g = yaw_glitches(np.asarray(yaw))
    if len(x) >= 3:
        def dist(a, b):
            return np.hypot(x[a] - x[b], y[a] - y[b])
        k = np.arange(1, len(x) - 1)
        g[1:-1] |= (dist(k, k - 1) > jump) & (dist(k, k + 1) > jump) & (dist(k - 1, k + 1) < 0.5 * jump)
    return g


def weighted_rms(t, err, sel, cap: float = 0.5) -> float:
    """RMS of ``err`` over ``sel`` weighted by time: each sample counts for the time to the
    next one, at most ``cap`` s (a gap is not all error of the sample before it)."""
    w = np.append(np.clip(np.diff(t), 0.0, cap), 0.0)
    m = sel & np.isfinite(err)
    if not np.any(w[m] > 0):
        return math.nan
    return float(math.sqrt(np.sum(w[m] * err[m] ** 2) / np.sum(w[m])))


def heading_scores(t, yaw, offset: float, theta_hat, start: int, t_from: float):
    """(RMS from ``start``, RMS from ``t[start] + t_from``) of ``θ − θ̂``, θ = ψ − φ, glitches
    of the recorded yaw left out."""
    err = _wrap(np.asarray(yaw) - offset - np.asarray(theta_hat))
    ok = ~yaw_glitches(np.asarray(yaw))
    idx = np.arange(len(t))
    whole = weighted_rms(t, err, ok & (idx >= start))
    after = weighted_rms(t, err, ok & (idx >= start) & (t >= t[start] + t_from))
    return whole, after


def run_robust(t, x, y, start: int, heading0: float, omega_t=None, omega=None, nu=None,
               config=None, measured: bool = True):
    """The robust estimator (``core.heading``) fed as a node feeds it, from sample ``start``
    with ``θ̂ = heading0``: each measured ω (stamps on the poses' clock) and, when the
    recording has one, the measured ν with it (``command``: its sign tells reversing),
    before the positions that follow it. Returns (θ̂ per sample, NaN before ``start``;
    the estimator, for its own lever arm, scale and rejection counts)."""
    from formation_ros.core.heading import HeadingEstimator

    est = HeadingEstimator(heading0, config)
    out = np.full(len(t), math.nan)
    ot = np.asarray(omega_t, dtype=float) if omega_t is not None else np.zeros(0)
    k_w = int(np.searchsorted(ot, t[start] - est.config.omega_hold, side='left')) if ot.size else 0
    for k in range(start, len(t)):
        while k_w < ot.size and ot[k_w] <= t[k]:
            w = float(omega[k_w])
            if nu is not None:
                est.command(ot[k_w], float(nu[k_w]), w)
            if measured:
                est.omega(ot[k_w], w)
            k_w += 1
        est.position(t[k], x[k], y[k])
        out[k] = est.advance(t[k])
    return out, est
