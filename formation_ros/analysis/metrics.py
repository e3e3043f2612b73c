"""The paper's scores: RMS tables (Tables 2, 3), spacing and convergence time.

Everything takes :class:`RobotSeries` — time series of one robot — whether they come from
the offline simulation, a live DDS run or a recorded bag, so all three are scored by the
same code.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

# RMS over the whole run, Khepera III + OptiTrack (distance [m], orientation, observation [rad]).
PAPER_TABLE2 = {'circle': [('leader', 0.0330, 0.1533, 0.2115),
                           ('follower 1', 0.0336, 0.0806, 0.1217),
                           ('follower 2', 0.0367, 0.1416, 0.1949)]}
PAPER_TABLE3 = {'lemniscate': [('leader', 0.0360, 0.1221, 0.1814),
                               ('follower 1', 0.0365, 0.0654, 0.1862),
                               ('follower 2', 0.0397, 0.0775, 0.2060)]}
PAPER_TABLES = {**PAPER_TABLE2, **PAPER_TABLE3}


def wrap_array(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to (−π, π]."""
    return np.arctan2(np.sin(a), np.cos(a))


@dataclass
class RobotSeries:
    """One robot's time series. Angles in radians; NaN where a quantity was not recorded."""

    name: str
    t: np.ndarray
    x: np.ndarray              # true (mocap) position
    y: np.ndarray
    theta: np.ndarray          # true (mocap) heading, used only to score
    ref_x: np.ndarray          # x_d(t − τ)
    ref_y: np.ndarray
    theta_d: np.ndarray
    theta_hat: np.ndarray
    nu: np.ndarray
    omega: np.ndarray
    tau: np.ndarray

    @property
    def distance_error(self) -> np.ndarray:
        """‖x̃‖ = ‖x_d(t − τ) − x‖."""
        return np.hypot(self.ref_x - self.x, self.ref_y - self.y)

    @property
    def orientation_error(self) -> np.ndarray:
        """θ̃ = θ_d − θ."""
        return wrap_array(self.theta_d - self.theta)

    @property
    def observation_error(self) -> np.ndarray:
        """θ̄ = θ − θ̂."""
        return wrap_array(self.theta - self.theta_hat)


@dataclass
class RobotMetrics:
    name: str
    rms_distance: float
    rms_orientation: float
    rms_observation: float
    converge_time: float       # first time after which ‖x̃‖ stays below the threshold; inf if never
    final_distance: float      # RMS of ‖x̃‖ over the last 10 % of the run


@dataclass
class ConvoyMetrics:
    robots: list[RobotMetrics]
    min_spacing: float                 # over the whole run, any two robots
    min_spacing_formed: float          # after every robot converged (nan if never)
    formed_time: float
    threshold: float
    extra: dict = field(default_factory=dict)


def rms(a: np.ndarray) -> float:
    a = np.asarray(a, dtype=float)
    a = a[np.isfinite(a)]
    return float(np.sqrt(np.mean(a * a))) if a.size else math.nan


def converge_time(t: np.ndarray, err: np.ndarray, threshold: float) -> float:
    """The first time after which ``err`` stays below ``threshold`` to the end. A NaN
    (no measurement at that step, e.g. the last steps of a run past its last mocap
    sample) says nothing either way."""
    ok = np.isfinite(err)
    t, err = t[ok], err[ok]
    above = np.nonzero(~(err < threshold))[0]
    if above.size == 0:
        return float(t[0]) if t.size else math.nan
    last = above[-1]
    if last + 1 >= t.size:
        return math.inf
    return float(t[last + 1])


def spacing(robots: list[RobotSeries], t_from: float = -math.inf) -> tuple[np.ndarray, np.ndarray]:
    """Smallest distance between any two robots over time, on the first robot's time base."""
    base = robots[0].t
    keep = base >= t_from
    tt = base[keep]
    if tt.size == 0 or len(robots) < 2:
        return tt, np.full(tt.shape, math.inf)
    xs = []
    for r in robots:
        ok = np.isfinite(r.x) & np.isfinite(r.y)
        xs.append((np.interp(tt, r.t[ok], r.x[ok]), np.interp(tt, r.t[ok], r.y[ok])))
    d = np.full(tt.shape, math.inf)
    for i in range(len(xs)):
        for j in range(i + 1, len(xs)):
            d = np.minimum(d, np.hypot(xs[i][0] - xs[j][0], xs[i][1] - xs[j][1]))
    return tt, d


def score(robots: list[RobotSeries], threshold: float = 0.01, t_from: float | None = None) -> ConvoyMetrics:
    """The paper's RMS table per robot (over the whole run, or from ``t_from``), the minimum
    inter-robot distance, and the time to converge to ``‖x̃‖ < threshold``."""
    rows = []
    for r in robots:
        sel = slice(None) if t_from is None else (r.t >= t_from)
        e = r.distance_error
        tail = e[int(0.9 * e.size):]
        rows.append(RobotMetrics(r.name, rms(e[sel]), rms(r.orientation_error[sel]),
                                 rms(r.observation_error[sel]),
                                 converge_time(r.t, e, threshold), rms(tail)))
    formed = max((m.converge_time for m in rows), default=math.nan)
    _, d_all = spacing(robots)
    min_all = float(np.min(d_all)) if d_all.size else math.nan
    if math.isfinite(formed):
        _, d_f = spacing(robots, formed)
        min_formed = float(np.min(d_f)) if d_f.size else math.nan
    else:
        min_formed = math.nan
    return ConvoyMetrics(rows, min_all, min_formed, formed, threshold)


def format_table(m: ConvoyMetrics, paper: str | None = None) -> str:
    """A text table of :func:`score`'s result, with the paper's figures beside it if asked."""
    ref = PAPER_TABLES.get(paper or '', None)
    head = f"{'robot':<12} {'distance[m]':>11} {'orient[rad]':>11} {'observ[rad]':>11} {'conv[s]':>8}"
    if ref:
        head += f" | {'paper dist':>10} {'orient':>7} {'observ':>7}"
    lines = [head, '-' * len(head)]
    for i, r in enumerate(m.robots):
        conv = f'{r.converge_time:8.2f}' if math.isfinite(r.converge_time) else f"{'never':>8}"
        line = f'{r.name:<12} {r.rms_distance:11.4f} {r.rms_orientation:11.4f} {r.rms_observation:11.4f} {conv}'
        if ref and i < len(ref):
            _, pd, po, pb = ref[i]
            line += f' | {pd:10.4f} {po:7.4f} {pb:7.4f}'
        lines.append(line)
    lines.append(f'min inter-robot distance: {m.min_spacing:.4f} m over the run, '
                 + (f'{m.min_spacing_formed:.4f} m after formation (t >= {m.formed_time:.2f} s)'
                    if math.isfinite(m.min_spacing_formed) else 'formation not reached'))
    return '\n'.join(lines)
