"""Scoring a recorded robot from its positions alone (someone else's experiment).

The observers run offline over the mocap samples exactly as a node would run them live;
the recorded orientation is used only to score ``θ̂``, after removing the constant offset
between the rigid body's yaw and the robot's direction of travel (real rigid bodies are
rarely aligned with the robot's forward axis).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from formation_ros.core.agent import Gains
from formation_ros.core.errors import FormationError
from formation_ros.core.observers import AttitudeObserver, VelocityObserver
from formation_ros.core.so2 import wrap


@dataclass
class HeadingEstimate:
    t: np.ndarray
    theta_hat: np.ndarray      # attitude observer (8) output at every sample
    vx: np.ndarray             # velocity observer (28)
    vy: np.ndarray
    skipped: int               # samples with a stamp not after the previous one


def observe_heading(t, x, y, omega_t=None, omega=None, gains: Gains | None = None,
                    init_heading: float = 0.0, max_gap: float = 2.0) -> HeadingEstimate:
    """Run (28) and (8) over position samples ``(t, x, y)``.

    ``omega_t, omega``: the robot's angular rate (a recorded command or odometry), held
    from each of its stamps to the next; without it the observer propagates with ω = 0
    and relies on its correction term alone.
    """
    g = gains or Gains()
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if not (t.shape == x.shape == y.shape) or t.ndim != 1 or t.size == 0:
        raise FormationError('observe_heading needs three equal, non-empty 1-D arrays t, x, y')
    vel = VelocityObserver(g.kappa, g.zeta, max_gap)
    att = AttitudeObserver(g.k_a, g.min_speed, init_heading)
    if omega_t is not None and len(omega_t):
        ot = np.asarray(omega_t, dtype=float)
        ov = np.asarray(omega, dtype=float)
        order = np.argsort(ot, kind='stable')
        ot, ov = ot[order], ov[order]
    else:
        ot = ov = None
    th = np.empty(t.size)
    vxs = np.empty(t.size)
    vys = np.empty(t.size)
    w_prev = 0.0
    for i in range(t.size):
        ti = t[i]
        if math.isfinite(x[i]) and math.isfinite(y[i]) and math.isfinite(ti):
            vel.update(ti, x[i], y[i])
            vx, vy = vel.velocity
            att.update(ti, w_prev, vx, vy)
        else:
            vx, vy = vel.velocity
        if ot is not None:
            k = int(np.searchsorted(ot, ti, side='right')) - 1
            w_prev = float(ov[k]) if k >= 0 and math.isfinite(ov[k]) else 0.0
        th[i], vxs[i], vys[i] = att.heading, vx, vy
    return HeadingEstimate(t, th, vxs, vys, vel.skipped + att.skipped)


def yaw_offset(yaw, vx, vy, min_speed: float = 0.01) -> float:
    """The constant angle from the direction of travel to the rigid body's yaw.

    Circular mean of ``wrap(yaw − atan2(v))`` over the samples moving faster than
    ``min_speed`` (forward motion assumed, as in the paper).
    """
    yaw = np.asarray(yaw, dtype=float)
    vx = np.asarray(vx, dtype=float)
    vy = np.asarray(vy, dtype=float)
    moving = (np.hypot(vx, vy) > min_speed) & np.isfinite(yaw)
    if not np.any(moving):
        raise FormationError('cannot estimate the yaw offset: the robot never moves faster than '
                             f'{min_speed} m/s in this recording')
    d = yaw[moving] - np.arctan2(vy[moving], vx[moving])
    return float(math.atan2(np.mean(np.sin(d)), np.mean(np.cos(d))))


def score_heading(est: HeadingEstimate, yaw, offset: float | None = None,
                  t_from: float | None = None) -> tuple[float, float]:
    """RMS of ``θ − θ̂`` (the paper's observation error) after removing the yaw offset
    (estimated from the velocity if not given); returns ``(rms, offset)``."""
    yaw = np.asarray(yaw, dtype=float)
    off = yaw_offset(yaw, est.vx, est.vy) if offset is None else float(offset)
    err = np.arctan2(np.sin(yaw - off - est.theta_hat), np.cos(yaw - off - est.theta_hat))
    sel = np.isfinite(err) & (est.t >= (t_from if t_from is not None else -np.inf))
    if not np.any(sel):
        raise FormationError('no finite orientation samples to score against')
    return float(np.sqrt(np.mean(err[sel] ** 2))), wrap(off)
