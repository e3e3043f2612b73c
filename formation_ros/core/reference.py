"""Reference trajectories (27), a lab's own waypoint paths, and the reference history.

Every reference answers ``sample(t) -> (x, y, ẋ, ẏ)``, with ``t`` in seconds since the
trajectory started.
"""
from __future__ import annotations

import bisect
import csv
import math
from pathlib import Path
from typing import Protocol, Sequence

from .errors import FormationError, NonFiniteError, finite, positive

Sample = tuple[float, float, float, float]
Sample5 = tuple[float, float, float, float, float]     # (t, x, y, ẋ, ẏ)


class Reference(Protocol):
    def sample(self, t: float) -> Sample: ...


class _Periodic:
    """A closed path of period ``T`` about a centre: ``w = 2π/T`` and ``(cx, cy)``."""

    def __init__(self, period: float, center: tuple[float, float]):
        self.period = positive('period', period)
        self.cx, self.cy = finite('center x', center[0]), finite('center y', center[1])
        self.w = 2.0 * math.pi / self.period


class Circle(_Periodic):
    """The paper's circle (27): ``x_d = (r cos(2πt/T), r sin(2πt/T))``, r = 0.3 m, T = 30 s."""

    def __init__(self, radius: float = 0.3, period: float = 30.0,
                 center: tuple[float, float] = (0.0, 0.0)):
        self.radius = positive('radius', radius)
        super().__init__(period, center)

    def sample(self, t: float) -> Sample:
        a = self.w * t
        c, s = math.cos(a), math.sin(a)
        r, w = self.radius, self.w
        return self.cx + r * c, self.cy + r * s, -r * w * s, r * w * c

    def acceleration(self, t: float) -> tuple[float, float]:
        a = self.w * t
        k = -self.radius * self.w * self.w
        return k * math.cos(a), k * math.sin(a)


class Lemniscate(_Periodic):
    """The paper's lemniscate (27): ``x_d = (A sin(2πt/T), A sin(4πt/T))``, A = 0.35 m, T = 45 s."""

    def __init__(self, amplitude: float = 0.35, period: float = 45.0,
                 center: tuple[float, float] = (0.0, 0.0)):
        self.amplitude = positive('amplitude', amplitude)
        super().__init__(period, center)

    def sample(self, t: float) -> Sample:
        A, w = self.amplitude, self.w
        return (self.cx + A * math.sin(w * t), self.cy + A * math.sin(2.0 * w * t),
                A * w * math.cos(w * t), 2.0 * A * w * math.cos(2.0 * w * t))

    def acceleration(self, t: float) -> tuple[float, float]:
        A, w = self.amplitude, self.w
        return -A * w * w * math.sin(w * t), -4.0 * A * w * w * math.sin(2.0 * w * t)


class Waypoints:
    """A lab's own path: waypoints joined by a centripetal Catmull–Rom spline, timed at a
    constant ``speed`` along its arc length.

    The path is closed (``loop=True``, it repeats) or open (the robot stops at the last
    point and stays there at rest).
    """

    def __init__(self, points: Sequence[Sequence[float]], speed: float, loop: bool = False,
                 samples_per_segment: int = 50):
        self.speed = positive('speed', speed)
        pts: list[tuple[float, float]] = []
        for i, p in enumerate(points):
            if len(p) < 2:
                raise FormationError(f'waypoint {i} needs x and y, got {p!r}')
            q = (finite(f'waypoint {i} x', p[0]), finite(f'waypoint {i} y', p[1]))
            if not pts or math.dist(q, pts[-1]) > 1e-9:
                pts.append(q)
        if loop and len(pts) > 2 and math.dist(pts[0], pts[-1]) < 1e-9:
            pts.pop()
        if len(pts) < 2:
            raise FormationError(f'a waypoint path needs at least 2 distinct points, got {len(pts)}')
        self.points = pts
        self.loop = bool(loop)
        dense = _catmull_rom(pts, self.loop, samples_per_segment)
        self._xs = [p[0] for p in dense]
        self._ys = [p[1] for p in dense]
        arc = [0.0]
        for i in range(1, len(dense)):
            arc.append(arc[-1] + math.dist(dense[i - 1], dense[i]))
        self._arc = arc
        self.length = arc[-1]
        self.duration = self.length / self.speed

    def sample(self, t: float) -> Sample:
        d = self.speed * t
        if self.loop:
            d = math.fmod(d, self.length)
            if d < 0.0:
                d += self.length
        elif d <= 0.0:
            return self._xs[0], self._ys[0], 0.0, 0.0
        elif d >= self.length:
            return self._xs[-1], self._ys[-1], 0.0, 0.0
        arc = self._arc
        i = min(max(bisect.bisect_right(arc, d) - 1, 0), len(arc) - 2)
        seg = arc[i + 1] - arc[i]
        f = (d - arc[i]) / seg
        dx = self._xs[i + 1] - self._xs[i]
        dy = self._ys[i + 1] - self._ys[i]
        k = self.speed / seg
        return self._xs[i] + f * dx, self._ys[i] + f * dy, k * dx, k * dy

    @classmethod
    def from_file(cls, path: str | Path, speed: float | None = None,
                  loop: bool | None = None) -> 'Waypoints':
        """Read a YAML (``waypoints: [[x, y], …]``, optional ``speed``, ``loop``) or CSV
        (``x,y`` rows, a header line allowed) file."""
        p = Path(path)
        if not p.is_file():
            raise FormationError(f'waypoint file {str(p)!r} does not exist')
        text = p.read_text()
        file_speed = None
        file_loop = None
        if p.suffix.lower() in ('.yaml', '.yml'):
            import yaml

            data = yaml.safe_load(text) or {}
            if isinstance(data, list):
                pts = data
            elif isinstance(data, dict):
                pts = data.get('waypoints') or []
                file_speed = data.get('speed')
                file_loop = data.get('loop')
            else:
                raise FormationError(f'waypoint file {str(p)!r}: expected a mapping or a list')
        else:
            pts = []
            for row in csv.reader(text.splitlines()):
                if not row or row[0].strip().startswith('#'):
                    continue
                try:
                    pts.append((float(row[0]), float(row[1])))
                except (ValueError, IndexError):
                    if pts:
                        raise FormationError(f'waypoint file {str(p)!r}: bad row {row!r}') from None
        if not pts:
            raise FormationError(f'waypoint file {str(p)!r} holds no waypoints')
        sp = speed if speed is not None else file_speed
        if sp is None:
            raise FormationError(f'waypoint file {str(p)!r}: no speed given')
        lp = loop if loop is not None else bool(file_loop)
        return cls(pts, float(sp), lp)


def _catmull_rom(pts: list[tuple[float, float]], loop: bool, n: int) -> list[tuple[float, float]]:
    """Dense points of a centripetal Catmull–Rom spline through ``pts`` (no cusps or loops)."""
    m = len(pts)
    if loop:
        ext = [pts[-1]] + pts + [pts[0], pts[1 % m]]
        segments = m
    else:
        first = (2 * pts[0][0] - pts[1][0], 2 * pts[0][1] - pts[1][1])
        last = (2 * pts[-1][0] - pts[-2][0], 2 * pts[-1][1] - pts[-2][1])
        ext = [first] + pts + [last]
        segments = m - 1
    out: list[tuple[float, float]] = [ext[1]]
    for k in range(segments):
        p0, p1, p2, p3 = ext[k], ext[k + 1], ext[k + 2], ext[k + 3]
        t0 = 0.0
        t1 = t0 + max(math.dist(p0, p1), 1e-9) ** 0.5
        t2 = t1 + max(math.dist(p1, p2), 1e-9) ** 0.5
        t3 = t2 + max(math.dist(p2, p3), 1e-9) ** 0.5
        for i in range(1, n + 1):
            t = t1 + (t2 - t1) * i / n
            pt = []
            for d in range(2):
                a1 = ((t1 - t) * p0[d] + (t - t0) * p1[d]) / (t1 - t0)
                a2 = ((t2 - t) * p1[d] + (t - t1) * p2[d]) / (t2 - t1)
                a3 = ((t3 - t) * p2[d] + (t - t2) * p3[d]) / (t3 - t2)
                b1 = ((t2 - t) * a1 + (t - t0) * a2) / (t2 - t0)
                b2 = ((t3 - t) * a2 + (t - t1) * a3) / (t3 - t1)
                pt.append(((t2 - t) * b1 + (t - t1) * b2) / (t2 - t1))
            out.append((pt[0], pt[1]))
    return out


class ReferenceHistory:
    """The leader's desired trajectory as received: answers ``x_d(t − τ)`` and ``ẋ_d(t − τ)``.

    Samples ``(t, x, y, ẋ, ẏ)`` come in time order (a sample not after the last is dropped
    and counted). Between samples the answer is the cubic Hermite interpolant (exact for a
    cubic, so position and velocity stay consistent). Before the first sample the answer is
    the first point at rest; after the last, the last point extrapolated with its velocity
    (the reference watchdog bounds how long). Samples older than ``max_duration`` behind
    the newest are dropped, so memory is bounded for any run length.

    "The first point at rest" is the reference only if the trajectory had not yet started
    at the first sample (``since_start`` 0, the trajectory node's ``time_from_start``). A
    node that came up with the trajectory in motion holds samples from its own start only:
    :meth:`covers` is then false before the first, until :meth:`prepend` fills in the past
    (the trajectory's latched ``reference_history``) or time catches up.
    """

    __slots__ = ('max_duration', '_t', '_x', '_y', '_vx', '_vy', 'dropped', 'trimmed',
                 'rest_before', 'joined_in_motion', 'stream_first', 'joined_after')

    def __init__(self, max_duration: float = 300.0):
        self.max_duration = positive('max_duration', max_duration)
        self.dropped = 0
        self.trimmed = 0
        self.clear()

    def clear(self) -> None:
        self._t: list[float] = []
        self._x: list[float] = []
        self._y: list[float] = []
        self._vx: list[float] = []
        self._vy: list[float] = []
        self.rest_before = True     # before the first sample the reference was at rest there
        self.joined_in_motion, self.joined_after = False, 0.0   # the first sample: since_start
        self.stream_first = math.inf    # the first sample added (the fill-ins go before it)

    def __len__(self) -> int:
        return len(self._t)

    @property
    def span(self) -> tuple[float, float] | None:
        return (self._t[0], self._t[-1]) if self._t else None

    def covers(self, t: float) -> bool:
        """True if :meth:`sample` at ``t`` is the reference: ``t`` is not before the first
        sample, or the trajectory was at rest before it."""
        ts = self._t
        return bool(ts) and (t >= ts[0] or self.rest_before)

    def add(self, t: float, x: float, y: float, vx: float, vy: float,
            since_start: float = 0.0) -> bool:
        """Append one sample; returns False if it was dropped (not after the newest).

        ``since_start``: how long the trajectory had been in motion at ``t`` (0 while it
        waits to start); the first sample's sets :attr:`rest_before` and
        :attr:`joined_in_motion` and :attr:`joined_after`."""
        if not (math.isfinite(t) and math.isfinite(x) and math.isfinite(y)
                and math.isfinite(vx) and math.isfinite(vy)):
            for name, v in (('t', t), ('x', x), ('y', y), ('vx', vx), ('vy', vy)):
                finite(f'reference {name}', v)
        ts = self._t
        if ts and t <= ts[-1]:
            self.dropped += 1
            return False
        if self.stream_first == math.inf:          # the first sample of the stream
            self.stream_first = t
            self.joined_in_motion, self.joined_after = since_start > 0.0, max(0.0, since_start)
            if not ts:                              # (a fill-in before it says for itself)
                self.rest_before = not self.joined_in_motion
        ts.append(t)
        self._x.append(x)
        self._y.append(y)
        self._vx.append(vx)
        self._vy.append(vy)
        horizon = t - self.max_duration
        if ts[0] < horizon - 0.1 * self.max_duration:
            k = bisect.bisect_left(ts, horizon)
            for lst in (ts, self._x, self._y, self._vx, self._vy):
                del lst[:k]
            self.trimmed += k
            self.rest_before = False
        return True

    def prepend(self, samples: Sequence[Sample5], rest_before: bool) -> int:
        """Fill in the past: of the samples ``(t, x, y, ẋ, ẏ)`` (in time order), those before
        the first one :meth:`add` kept and within ``max_duration`` of the newest join the
        history (none if that one was at rest); returns how many were new. ``rest_before``:
        the trajectory was at rest before the first of ``samples`` (they reach back to its
        start). Fill-ins may come in any order (a newer one fills an older one's gap)."""
        ts = self._t
        first = self.stream_first
        if first < math.inf and not self.joined_in_motion:
            return 0
        newest = ts[-1] if ts else (samples[-1][0] if samples else 0.0)
        horizon = newest - self.max_duration
        k = bisect.bisect_left(ts, first)           # the filled-in part: ts[:k]
        have = set(ts[:k])
        new = []
        for smp in samples:
            t = smp[0]
            if not all(math.isfinite(v) for v in smp):
                raise NonFiniteError(f'reference history sample {smp!r} is not finite')
            if horizon <= t < first and t not in have:
                new.append(smp)
                have.add(t)
        if not new:
            return 0
        cols = (ts, self._x, self._y, self._vx, self._vy)
        earliest = ts[0] if ts else math.inf
        rows = sorted(list(zip(*(c[:k] for c in cols))) + new)
        for c, col in zip(cols, zip(*rows)):
            c[:k] = col
        if new[0][0] < earliest:        # these reach further back than anything held
            self.rest_before = bool(rest_before) and new[0][0] == samples[0][0]
        return len(new)

    def sample(self, t: float) -> Sample:
        ts = self._t
        if not ts:
            raise LookupError('the reference history is empty')
        if t <= ts[0]:
            return self._x[0], self._y[0], 0.0, 0.0
        n = len(ts)
        if t >= ts[-1]:
            dt = t - ts[-1]
            return (self._x[-1] + self._vx[-1] * dt, self._y[-1] + self._vy[-1] * dt,
                    self._vx[-1], self._vy[-1])
        i = bisect.bisect_right(ts, t, 0, n) - 1
        t0 = ts[i]
        return _hermite((t - t0) / (ts[i + 1] - t0), ts[i + 1] - t0,
                        self._x[i], self._x[i + 1], self._y[i], self._y[i + 1],
                        self._vx[i], self._vx[i + 1], self._vy[i], self._vy[i + 1])

    def arrays(self):
        """The samples as numpy arrays ``(t, x, y, vx, vy)`` (a copy)."""
        import numpy as np

        return tuple(np.array(a) for a in (self._t, self._x, self._y, self._vx, self._vy))


class FrozenHistory:
    """A filled :class:`ReferenceHistory` answering many times at once (numpy arrays).

    Same answers as :meth:`ReferenceHistory.sample`, element by element: for the batch of
    runs, whose followers all ask at their own ``t − τ``.
    """

    def __init__(self, history: ReferenceHistory):
        self.t, self.x, self.y, self.vx, self.vy = history.arrays()
        if self.t.size < 2:
            raise LookupError('a frozen history needs at least two samples')

    def sample(self, t):
        import numpy as np

        ts = self.t
        t = np.asarray(t, dtype=float)
        i = np.clip(np.searchsorted(ts, t, side='right') - 1, 0, ts.size - 2)
        t0 = ts[i]
        h = ts[i + 1] - t0
        x, y, vx, vy = _hermite((t - t0) / h, h, self.x[i], self.x[i + 1], self.y[i],
                                self.y[i + 1], self.vx[i], self.vx[i + 1], self.vy[i],
                                self.vy[i + 1])
        before = t <= ts[0]
        after = t >= ts[-1]
        dt = t - ts[-1]
        x = np.where(before, self.x[0], np.where(after, self.x[-1] + self.vx[-1] * dt, x))
        y = np.where(before, self.y[0], np.where(after, self.y[-1] + self.vy[-1] * dt, y))
        vx = np.where(before, 0.0, np.where(after, self.vx[-1], vx))
        vy = np.where(before, 0.0, np.where(after, self.vy[-1], vy))
        return x, y, vx, vy


def _hermite(s, h, x0, x1, y0, y1, vx0, vx1, vy0, vy1):
    """Cubic Hermite interpolation at ``s ∈ [0, 1]`` of a step of length ``h``: position and
    its time derivative. Floats or numpy arrays."""
    s2 = s * s
    s3 = s2 * s
    h00 = 2.0 * s3 - 3.0 * s2 + 1.0
    h10 = (s3 - 2.0 * s2 + s) * h
    h01 = 1.0 - h00
    h11 = (s3 - s2) * h
    d00 = (6.0 * s2 - 6.0 * s) / h
    d10 = 3.0 * s2 - 4.0 * s + 1.0
    d11 = 3.0 * s2 - 2.0 * s
    return (h00 * x0 + h10 * vx0 + h01 * x1 + h11 * vx1,
            h00 * y0 + h10 * vy0 + h01 * y1 + h11 * vy1,
            d00 * (x0 - x1) + d10 * vx0 + d11 * vx1,
            d00 * (y0 - y1) + d10 * vy0 + d11 * vy1)


def make_trajectory(name: str, waypoints_file: str = '', speed: float | None = None,
                    loop: bool | None = None) -> Reference:
    """A trajectory by name: ``circle``, ``lemniscate`` or ``waypoints`` (from a file)."""
    if name == 'circle':
        return Circle()
    if name == 'lemniscate':
        return Lemniscate()
    if name == 'waypoints':
        if not waypoints_file:
            raise FormationError("trajectory 'waypoints' needs a waypoints_file")
        return Waypoints.from_file(waypoints_file, speed=speed, loop=loop)
    raise FormationError(f'unknown trajectory {name!r}: use circle, lemniscate or waypoints')
