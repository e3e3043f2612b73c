"""Build a :class:`~formation_ros.analysis.metrics.RobotSeries` from one robot's topics.

The same function serves the live ``convoy`` runner and the bag report: both hand it plain
arrays (stamps in seconds) taken from

* ``/N/desired_pose`` — ``t``, ``x_d(t − τ)``, ``θ_d``: the time base. One row per control
  step, as the robot node published it;
* ``/vrpn_mocap/N/pose`` — the TRUE position and heading (the cameras'), used only to
  score, interpolated to each desired-pose stamp;
* ``/N/estimated_pose`` — ``θ̂``; ``/N/cmd_vel`` — ``ν, ω``; ``/N/delay`` — ``τ``.

Alignment rules (documented, because they decide the scores):

* positions: linear interpolation between the two mocap samples around ``t``; headings
  likewise on the unwrapped angle. No value (NaN) before the first or after the last
  sample, or where the samples around ``t`` are more than ``max_gap`` apart (a dropout
  is not papered over);
* ``θ̂`` and ``τ`` are published with the desired pose at each step: interpolated the same
  way (exact when the stamps coincide);
* ``ν, ω``: a plain ``Twist`` has no stamp; pass its receive times (on the same clock
  as the stamps). Each desired-pose stamp takes the command nearest in time, within
  ``max_gap``, else NaN. (Not "the first after": under simulated time a busy receiver's
  clock can lag the stamps by a step or two, so the command of a step can look received
  before it.)

``scoring_window`` picks the rows to score: the run's ``[t_start, t_start + duration]``.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

# the old tools.series offered these two; its importers move with the redesign's last step
from formation_ros.contract import robot_label  # noqa: F401
from formation_ros.convert import quaternion_yaw as yaw_from_quaternion  # noqa: F401
from .metrics import RobotSeries

Array = Sequence[float] | np.ndarray


def _sorted(t: Array, *cols: Array) -> tuple[np.ndarray, ...]:
    t = np.asarray(t, dtype=float)
    cols = tuple(np.asarray(c, dtype=float) for c in cols)
    for c in cols:
        if c.shape != t.shape:
            raise ValueError(f'column of {c.shape[0] if c.ndim else 0} values for '
                             f'{t.shape[0]} stamps')
    if t.size == 0:
        return (t, *cols)
    order = np.argsort(t, kind='stable')
    t = t[order]
    cols = tuple(c[order] for c in cols)
    keep = np.ones(t.shape, dtype=bool)
    keep[1:] = np.diff(t) > 0.0          # a repeated stamp keeps its first sample
    return (t[keep], *(c[keep] for c in cols))


def interpolate(tq: np.ndarray, t: Array, v: Array, max_gap: float = np.inf,
                angle: bool = False) -> np.ndarray:
    """``v`` at the times ``tq``: linear between the samples around each time, NaN outside
    ``[t[0], t[-1]]`` or across a gap longer than ``max_gap``. ``angle``: interpolate the
    unwrapped angle and wrap the result to (−π, π]."""
    t, v = _sorted(t, v)
    out = np.full(tq.shape, np.nan)
    if t.size == 0:
        return out
    ok = np.isfinite(v)
    t, v = t[ok], v[ok]
    if t.size == 0:
        return out
    if angle:
        v = np.unwrap(v)
    if t.size == 1:
        hit = tq == t[0]
        out[hit] = v[0]
    else:
        inside = (tq >= t[0]) & (tq <= t[-1])
        tqi = tq[inside]
        res = np.interp(tqi, t, v)
        hi = np.clip(np.searchsorted(t, tqi, side='left'), 1, t.size - 1)
        gap = t[hi] - t[hi - 1]
        exact = t[hi] == tqi
        exact |= t[hi - 1] == tqi
        res[(gap > max_gap) & ~exact] = np.nan
        out[inside] = res
    if angle:
        out = np.arctan2(np.sin(out), np.cos(out))
    return out


def nearest(tq: np.ndarray, t: Array, v: Array, max_gap: float) -> np.ndarray:
    """For each time in ``tq``, the ``v`` whose time is nearest (the later one on a tie),
    if within ``max_gap``; NaN if none."""
    t, v = _sorted(t, v)
    out = np.full(tq.shape, np.nan)
    if t.size == 0:
        return out
    hi = np.clip(np.searchsorted(t, tq, side='left'), 0, t.size - 1)
    lo = np.clip(hi - 1, 0, t.size - 1)
    pick = np.where(np.abs(t[lo] - tq) < np.abs(t[hi] - tq), lo, hi)
    close = np.abs(t[pick] - tq) <= max_gap
    out[close] = v[pick][close]
    return out


def build_series(name: str,
                 desired: tuple[Array, Array, Array, Array],
                 mocap: tuple[Array, Array, Array, Array],
                 estimated: tuple[Array, Array] | None = None,
                 cmd: tuple[Array, Array, Array] | None = None,
                 delay: tuple[Array, Array] | None = None,
                 *, t0: float = 0.0, t_range: tuple[float, float] | None = None,
                 max_gap: float = 0.1) -> RobotSeries:
    """One robot's :class:`RobotSeries`, on its desired-pose stamps.

    ``desired = (t, x_d, y_d, θ_d)``, ``mocap = (t, x, y, θ)`` (true heading; use
    :func:`formation_ros.convert.quaternion_yaw`), ``estimated = (t, θ̂)``, ``cmd = (t_received, ν, ω)``,
    ``delay = (t, τ)``; stamps in seconds. The result's time is ``t − t0``; with
    ``t_range = (lo, hi)`` only desired stamps in ``[lo, hi]`` (before subtracting t0)
    are kept. Missing streams give NaN columns.
    """
    td, xd, yd, thd = _sorted(*desired)
    if t_range is not None:
        keep = (td >= t_range[0]) & (td <= t_range[1])
        td, xd, yd, thd = td[keep], xd[keep], yd[keep], thd[keep]
    tm, xm, ym, thm = _sorted(*mocap)
    x = interpolate(td, tm, xm, max_gap)
    y = interpolate(td, tm, ym, max_gap)
    th = interpolate(td, tm, thm, max_gap, angle=True)
    nan = np.full(td.shape, np.nan)
    th_hat = interpolate(td, *estimated, max_gap, angle=True) if estimated is not None else nan
    if cmd is not None:
        nu = nearest(td, cmd[0], cmd[1], max_gap)
        om = nearest(td, cmd[0], cmd[2], max_gap)
    else:
        nu = om = nan
    tau = interpolate(td, *delay, max_gap) if delay is not None else nan
    return RobotSeries(name, td - t0, x, y, th, xd, yd, np.arctan2(np.sin(thd), np.cos(thd)),
                       th_hat, nu, om, tau)
