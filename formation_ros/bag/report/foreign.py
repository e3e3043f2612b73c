"""``report`` on a foreign bag: someone else's mocap recording, scored from positions alone.

Per pose topic (PoseStamped, Pose2D or Odometry) and an optional turn-rate topic (Odometry,
Imu, TwistStamped, Twist):

1. one clock: the bag's receive times. A topic with header stamps is put on it by the
   constant offset ``receive − stamp`` measured over the topic (``core.clocks``) and printed;
   one that cannot be aligned, or a turn rate that does not overlap the poses, is an error;
2. the rigid body's yaw offset and the pivot's lever arm, from the recorded yaw, by
   ``analysis.recorded.fit_body``; no fast straight motion: unobservable, not scored;
3. the estimators, started at the first reliable chord, each scored against ``ψ − φ``,
   weighted by time, over the whole run and from ``t0 + t_from``.

No equation is here: this module reads, aligns and prints; the math is the core's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from formation_ros import contract
from formation_ros.contract import IMU, MEASURED_RATE_TYPES, ODOMETRY, POSE_TYPES, RATE_TYPES
from formation_ros.analysis import recorded
from formation_ros.core.clocks import ClockError, ClockFit, fit_offset

from ..decode import Timed, read_topic
from ..errors import BagError
from ..open import Bag

MIN_OVERLAP = 0.5
"""Share of the poses' time span a turn-rate topic must cover once on the same clock."""


@dataclass
class ForeignScore:
    topic: str
    msgtype: str
    samples: int
    rejected: int
    clock: ClockFit | None          # None: receive times (no header)
    burst_fraction: float           # share of steps < 1 ms
    max_gap: float
    omega_topic: str | None = None
    omega_type: str = ''
    omega_samples: int = 0
    omega_rejected: int = 0
    omega_clock: ClockFit | None = None
    omega_overlap: float = 0.0
    omega_uncovered: float = 0.0
    unobservable: str = ''
    fit: recorded.BodyFit | None = None
    t_start: float = math.nan
    t_from: float = 5.0
    scores: dict[str, tuple[float, float]] = field(default_factory=dict)
    t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    x: np.ndarray = field(default_factory=lambda: np.zeros(0))
    y: np.ndarray = field(default_factory=lambda: np.zeros(0))
    yaw: np.ndarray = field(default_factory=lambda: np.zeros(0))
    headings: dict[str, np.ndarray] = field(default_factory=dict)
    robust_lever: tuple[float, float] = (math.nan, math.nan)
    robust_scale: float = math.nan
    robust_rejected: dict[str, int] = field(default_factory=dict)
    has_nu: bool = False

    @property
    def offset(self) -> float:
        return self.fit.offset if self.fit else math.nan


def pick_omega_topic(bag: Bag, pose_topic: str) -> str | None:
    """A turn-rate topic for ``pose_topic``'s robot, if the bag makes it unambiguous: a
    measured one (odometry, IMU) before a command."""
    cands = [n for n, t in bag.topics.items() if t in RATE_TYPES and n != pose_topic]
    ns = pose_topic.strip('/').split('/')[0]
    for pool in ([n for n in cands if n.strip('/').split('/')[0] == ns], cands):
        for kinds in (RATE_TYPES[:2], RATE_TYPES):
            sel = [n for n in pool if bag.topics[n] in kinds]
            if len(sel) == 1:
                return sel[0]
    return None


def _on_receive_clock(data: Timed) -> tuple[np.ndarray, ClockFit | None]:
    """Times on the receive clock: header stamps plus their measured offset, else receive times."""
    if data.stamp_ns is None:
        return data.recv_ns.copy(), None
    try:
        fit = fit_offset(data.topic, data.recv_ns, data.stamp_ns)
    except ClockError as err:
        raise BagError(str(err)) from None
    return data.stamp_ns + fit.offset_ns, fit


def _short(msgtype: str) -> str:
    return msgtype.rsplit('/', 1)[-1]


def estimators(t, x, y, rates, start: int, heading0: float, omega=None) -> tuple[dict[str, np.ndarray], object]:
    """θ̂ of each estimator scored side by side, from sample ``start`` with ``θ̂ = heading0``;
    ``omega``: (stamps, ω, ν or None, measured?) of the turn-rate topic on the poses' clock.
    Returns the headings and the robust estimator (for its own estimates)."""
    o_t, o_w, o_nu, measured = omega if omega is not None else (None, None, None, False)
    robust, est = recorded.run_robust(t, x, y, start, heading0, o_t, o_w, o_nu, measured=measured)
    return {
        'paper (28)+(8)': recorded.run_paper(t, x, y, rates, start, heading0),
        'robust (core.heading)': robust,
        'finite differences 0.2 s': recorded.finite_difference(t, x, y, start, heading0),
    }, est


def score_foreign(bag: Bag, topic: str, omega_topic: str | None = None, *, t_from: float = 5.0,
                  frame: str = 'world') -> ForeignScore:
    """Align, fit and score one recorded robot (module docstring)."""
    poses = read_topic(bag, topic, POSE_TYPES, ('x', 'y', 'yaw'), frame=frame, finite=True)
    if len(poses) < 3:
        raise BagError(f'{topic} has {len(poses)} finite samples ({poses.rejected} rejected as NaN/inf): too few to score')
    t_ns, clock = _on_receive_clock(poses)
    order = np.argsort(t_ns, kind='stable')
    t_ns = t_ns[order]
    x, y, yaw = (poses[k][order] for k in ('x', 'y', 'yaw'))
    base = int(t_ns[0])
    t = (t_ns - base) / 1e9
    dt = np.diff(t)
    sc = ForeignScore(topic, poses.msgtype, len(t), poses.rejected, clock, float(np.mean(dt < 1e-3)),
                      float(dt.max()), t_from=t_from, t=t, x=x, y=y, yaw=yaw)
    rates = np.zeros(t.size)
    nu_at = None
    if omega_topic:
        om = read_topic(bag, omega_topic, RATE_TYPES, ('omega', 'nu'), finite=True)
        if len(om) == 0:
            raise BagError(f'{omega_topic} has no finite turn rate ({om.rejected} rejected as NaN/inf)')
        o_ns, o_clock = _on_receive_clock(om)
        o_order = np.argsort(o_ns, kind='stable')
        o_ns = o_ns[o_order]
        lo, hi = max(int(o_ns[0]), base), min(int(o_ns[-1]), int(t_ns[-1]))
        overlap = max(hi - lo, 0) / max(int(t_ns[-1]) - base, 1)
        if overlap < MIN_OVERLAP:
            how = (f'its header stamps shifted by the measured receive − stamp, {o_clock.offset:+.4f} s' if o_clock
                   else 'its receive times')
            raise BagError(
                f'turn rate {omega_topic} does not overlap the poses of {topic} in time: on the receive clock '
                f'({how}) it spans {(int(o_ns[0]) - base) / 1e9:.3f} .. {(int(o_ns[-1]) - base) / 1e9:.3f} s, '
                f'the poses 0 .. {t[-1]:.3f} s ({100 * overlap:.0f} % overlap, need {100 * MIN_OVERLAP:.0f} %)')
        o_t = (o_ns - base) / 1e9
        period = float(np.median(np.diff(o_t))) if o_t.size > 1 else 0.1
        rates, uncovered = recorded.integrated_rate(o_t, om['omega'][o_order], t, max_hold=max(3.0 * period, 0.05))
        o_w = om['omega'][o_order]
        nu_at = om['nu'][o_order] if om.msgtype != IMU else None
        sc.omega_topic, sc.omega_type, sc.omega_samples, sc.omega_rejected = omega_topic, om.msgtype, len(om), om.rejected
        sc.omega_clock, sc.omega_overlap, sc.omega_uncovered = o_clock, overlap, uncovered
    try:
        sc.fit = recorded.fit_body(t, x, y, yaw)
        start, h0 = recorded.first_reliable_chord(t, x, y, rates if omega_topic else None)
    except recorded.Unobservable as err:
        sc.unobservable = str(err)
        return sc
    if nu_at is not None:  # the odometry's sign of ν says whether that chord was driven backwards
        k = int(np.searchsorted(o_t, t[start], side='right')) - 1
        if k >= 0 and nu_at[k] < 0.0:
            h0 = float(math.remainder(h0 + math.pi, 2 * math.pi))
    sc.t_start = float(t[start])
    sc.has_nu = nu_at is not None
    sc.headings, est = estimators(t, x, y, rates, start, h0, (o_t, o_w, nu_at, om.msgtype in MEASURED_RATE_TYPES) if omega_topic else None)
    sc.robust_lever, sc.robust_scale, sc.robust_rejected = est.lever_arm, est.scale, dict(est.rejected)
    for name, th in sc.headings.items():
        sc.scores[name] = recorded.heading_scores(t, yaw, sc.fit.offset, th, start, t_from)
    return sc


def format_foreign(scores: Sequence[ForeignScore]) -> str:
    lines = []
    for s in scores:
        clock = s.clock.describe() if s.clock else 'receive times (no header)'
        lines.append(f'{s.topic} ({_short(s.msgtype)}, {s.samples} samples, {s.rejected} rejected NaN/inf): '
                     f'{clock}; {100 * s.burst_fraction:.0f} % of steps < 1 ms, longest gap {s.max_gap:.3f} s')
        if s.omega_topic:
            oc = s.omega_clock.describe() if s.omega_clock else 'receive times (no header)'
            lines.append(f'  omega {s.omega_topic} ({_short(s.omega_type)}, {s.omega_samples} samples, '
                         f'{s.omega_rejected} rejected NaN/inf): {oc}; covers {100 * s.omega_overlap:.0f} % '
                         f'of the poses, {s.omega_uncovered:.2f} s without a valid omega')
        else:
            lines.append('  omega: none (the estimators propagate with omega = 0)')
        if s.fit is not None:
            if s.fit.lever is None:
                lever = ('lever arm unobservable (no turn in place, no straight segment)' if s.fit.offset_from.endswith('axle')
                         else 'lever arm unobservable (no turn)')
            elif s.fit.lever_from == 'arcs':
                lever = (f'lever arm [{s.fit.lever[0]:.4f}, ?] m (d_x from {s.fit.turning} turning chords; '
                         f'd_y needs a turn in place)')
            else:
                lever = (f'lever arm [{s.fit.lever[0]:.4f}, {s.fit.lever[1]:.4f}] m (|d| {math.hypot(*s.fit.lever):.4f} m, '
                         f'from {s.fit.turning} turns in place)')
            lines.append(f'  yaw offset {s.fit.offset:.4f} rad ({s.fit.straight} {s.fit.offset_from}, '
                         f'{100 * s.fit.reverse_share:.0f} % of that distance backwards); {lever}')
        if s.unobservable:
            lines.append(f'  heading unobservable, not scored: {s.unobservable}')
            continue
        lines.append(f'  theta_hat from t0 = {s.t_start:.3f} s (first reliable chord); heading RMS [rad], '
                     f'time-weighted, of (yaw - offset) - theta_hat:')
        lines.append(f"  {'estimator':<28} {'whole run':>10} {'from t0+' + format(s.t_from, 'g') + ' s':>12}")
        for name, (whole, after) in s.scores.items():
            lines.append(f'  {name:<28} {whole:10.4f} {after:12.4f}')
        rej = ', '.join(f'{v} {k}' for k, v in s.robust_rejected.items() if v) or 'none'
        lines.append(f'  robust estimator\'s own: lever arm [{s.robust_lever[0]:.4f}, {s.robust_lever[1]:.4f}] m, '
                     f'omega scale {s.robust_scale:.3f}, samples rejected: {rej}')
        if not s.has_nu:
            lines.append('  note: no nu in the bag (no turn-rate topic, or an IMU): the robust estimator takes '
                         'translation chords only with the sign of nu, so it ran on omega and rotation chords')
    return '\n'.join(lines)


def write_heading_csv(scores: Sequence[ForeignScore], out: Path) -> Path:
    """heading.csv: each topic's samples, the recorded yaw less its offset and every estimate."""
    import csv

    p = out / 'heading.csv'
    with p.open('w', newline='') as fh:
        w = csv.writer(fh)
        names = sorted({n for s in scores for n in s.headings})
        w.writerow(['topic', 't', 'x', 'y', 'yaw', 'yaw_minus_offset', *names])
        for s in scores:
            truth = np.arctan2(np.sin(s.yaw - s.offset), np.cos(s.yaw - s.offset))
            cols = [s.headings.get(n, np.full(s.t.size, math.nan)) for n in names]
            for row in zip(s.t, s.x, s.y, s.yaw, truth, *cols):
                w.writerow([s.topic, *(f'{v:.9g}' for v in row)])
    return p


def _ours(topic: str) -> bool:
    """A robot node's own pose output (estimate, desired pose), not a recorded pose."""
    return topic.endswith(tuple(t.partition('{name}')[2] for t in
                                (contract.ESTIMATED_POSE_TOPIC, contract.DESIRED_POSE_TOPIC)))


def foreign_report(bag: Bag, poses: Sequence[str], omega_topic: str, *, t_from: float, frame: str,
                   out: Path | None) -> str:
    """The text ``report`` prints for a foreign bag; figures and heading.csv into ``out``.

    ``poses``: the topics to score, by default the bag's mocap poses (an Odometry topic is a
    turn rate unless it is the only pose there is).
    """
    from .figures import write_foreign_figures

    found = [n for n, t in sorted(bag.topics.items()) if t in POSE_TYPES and not _ours(n)]
    topics = list(poses) or [n for n in found if bag.topics[n] != ODOMETRY] or found
    if not topics:
        raise BagError(f'{bag.path} has no pose topic to score; it has: {bag.describe_topics()}')
    scores = []
    for topic in topics:
        om = omega_topic or pick_omega_topic(bag, topic)
        if omega_topic:
            bag.require(omega_topic, RATE_TYPES)
        scores.append(score_foreign(bag, topic, om, t_from=t_from, frame=frame))
    text = '\n'.join([f'foreign bag {bag.path}:', format_foreign(scores)])
    if out is not None:
        files = [*write_foreign_figures(scores, out), write_heading_csv(scores, out)]
        text += '\nwrote ' + ', '.join(str(f) for f in files)
    return text
