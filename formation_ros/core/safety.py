"""Node-side safety logic, free of ROS: input gates, watchdogs and the health supervisor.

The robot nodes feed every input through these objects; the objects decide, the node only
turns decisions into messages. Times are float seconds. Watchdogs run on the *receive*
clock (the node clock when a message arrived), so a silent sender is noticed whatever
stamps it used; the pose gate works on the *header stamps* (the time the position was
measured), which is what a speed limit and a stamp order are about.

- :class:`PoseGate`: one pose stream's checks: frame, NaN/Inf, stamps going backwards,
  duplicate stamps, and jumps no robot can make (``> max_speed·Δt + margin`` from the last
  accepted sample, Δt from the stamps). Every rejection is counted by reason.
- :class:`Watchdog`: waiting (never fed) → ok → stale (``now − last > timeout``).
- :class:`StarvationGuard`: given to the watchdogs (wall time), a node that was itself not
  running (descheduled, SIGSTOP) gives each input a grace to deliver its queue before it
  may go newly stale, so it does not fault on samples that wait there, while a silent
  source is still caught at its timeout.
- :class:`PoseInput`: a gate and a watchdog together. A stream that went stale is
  re-anchored: the next valid sample is taken as a fresh start, so a robot moved by hand, a
  mocap restart or a clock reset ends in a (stopped) restart rather than in rejections for
  ever.
- :class:`Supervisor`: the watchdogs and fault flags (e-stop, upstream fault, …) of one
  robot combined into one :class:`Health`: running, waiting (some input never came) or
  fault (an input went stale, or a flag is raised). It reports each change once, so the
  node logs one line per fault, not one per tick.
"""
from __future__ import annotations

import math
from typing import NamedTuple, Sequence

from .errors import ParameterError, non_negative, positive

RUNNING = 'running'
WAITING = 'waiting'
FAULT = 'fault'

# Rejection reasons of PoseGate, in the order they are checked.
FRAME = 'frame'
NONFINITE = 'nonfinite'
BACKWARD = 'backward'
DUPLICATE = 'duplicate'
JUMP = 'jump'
REASONS = (FRAME, NONFINITE, BACKWARD, DUPLICATE, JUMP)


class PoseGate:
    """Input checks of one pose stream: its frame, finite values, stamp order and speed.

    :meth:`check` returns None for an accepted sample, else the reason (one of
    :data:`REASONS`), and counts it in :attr:`counts`. Rejected samples do not move the
    reference point of the stamp and jump checks.
    """

    __slots__ = ('world_frame', 'max_speed', 'margin', 't', 'x', 'y', 'has_last',
                 'accepted', 'counts', 'last_reason', 'last_detail')

    def __init__(self, world_frame: str = 'world', max_speed: float = 1.0,
                 margin: float = 0.05):
        self.world_frame = str(world_frame)
        self.max_speed = positive('max_speed', max_speed)
        self.margin = non_negative('jump_margin', margin)
        self.accepted = 0
        self.counts = {r: 0 for r in REASONS}
        self.last_reason: str | None = None
        self.last_detail = ''
        self.reset()

    def reset(self) -> None:
        """Forget the last accepted sample: the next valid one starts afresh."""
        self.has_last = False
        self.t = self.x = self.y = 0.0

    @property
    def rejected(self) -> int:
        return sum(self.counts.values())

    def _reject(self, reason: str, detail: str) -> str:
        self.counts[reason] += 1
        self.last_reason = reason
        self.last_detail = detail
        return reason

    def check(self, t: float, x: float, y: float, frame_id: str) -> str | None:
        if frame_id != self.world_frame:
            return self._reject(FRAME, f'frame_id {frame_id!r} is not world_frame '
                                       f'{self.world_frame!r}')
        if not (math.isfinite(t) and math.isfinite(x) and math.isfinite(y)):
            return self._reject(NONFINITE, f'non-finite sample t={t!r} x={x!r} y={y!r}')
        if self.has_last:
            dt = t - self.t
            if dt < 0.0:
                return self._reject(BACKWARD, f'stamp {t:.6f} before last {self.t:.6f}')
            if dt == 0.0:
                return self._reject(DUPLICATE, f'duplicate stamp {t:.6f}')
            dx = x - self.x
            dy = y - self.y
            lim = self.max_speed * dt + self.margin
            if dx * dx + dy * dy > lim * lim:
                return self._reject(JUMP, f'jump of {math.hypot(dx, dy):.3f} m in {dt:.3f} s '
                                          f'(limit {lim:.3f} m)')
        self.t, self.x, self.y = t, x, y
        self.has_last = True
        self.accepted += 1
        return None


class StarvationGuard:
    """Notices that the node itself was not running, for its watchdogs (wall time).

    A running node observes its clock at least every control period (its timer), so a gap
    longer than ``max_gap`` between two observations (:meth:`observe`, called by every
    watchdog query) means the node was descheduled (a CPU hog, SIGSTOP) and the samples
    sent meanwhile wait in its queue. The guard records the gap (:attr:`gap`, the node
    time it ended, :attr:`resumed`); each :class:`Watchdog` then gives its input a grace
    to deliver that backlog (see there). A clock that goes backwards is no gap.
    """

    __slots__ = ('max_gap', 'seen', 'resumed', 'gap', 'starved', 'starvations')

    def __init__(self, max_gap: float):
        self.max_gap = positive('max_gap', max_gap)
        self.seen: float | None = None   # node time of the newest observation
        self.resumed = -math.inf         # node time the last gap ended
        self.gap = 0.0                   # its length [s]
        self.starved = 0.0               # seconds not running beyond ``max_gap``, in all
        self.starvations = 0

    def observe(self, now: float) -> None:
        seen = self.seen
        self.seen = now
        if seen is not None and now - seen > self.max_gap:
            self.resumed = now
            self.gap = now - seen
            self.starved += self.gap - self.max_gap
            self.starvations += 1


class Watchdog:
    """Freshness of one input on the receive clock.

    ``state(now)``: :data:`WAITING` before the first :meth:`feed`, :data:`FAULT` once
    ``now − last > timeout``, else :data:`RUNNING`. If the clock goes backwards (a sim
    clock reset, an NTP step) the last feed is moved to ``now``, so the watchdog can never
    be blinded by a backward jump: it goes stale ``timeout`` after the jump unless fed.

    With a :class:`StarvationGuard`, a node that was not running for ``d`` s takes in its
    queue before judging: until the input's next sample, for ``min(d, timeout)`` after the
    node resumed, the verdict stays the one from before the stop (further stops extend
    it, up to ``timeout`` after the first). So a starved node does not fault on samples
    that wait in its queue, and an input that sent nothing across the stop is caught at
    the latest ``timeout`` after the node resumed; one that goes silent later, at its
    timeout as without the guard.
    """

    __slots__ = ('name', 'timeout', 'last', 'stale_count', 'guard', '_gaps', '_grace_from',
                 '_grace_until', '_verdict')

    def __init__(self, name: str, timeout: float, guard: StarvationGuard | None = None):
        self.name = name
        self.timeout = positive(f'{name} timeout', timeout)
        self.last: float | None = None
        self.stale_count = 0
        self.guard = guard
        self._gaps = 0
        self._grace_from = self._grace_until = -math.inf
        self._verdict = True          # the last verdict before a stop

    def feed(self, now: float) -> None:
        if self.guard is not None:
            self.guard.observe(now)
        self.last = now
        self._verdict = True

    def _in_grace(self, now: float) -> bool:
        g = self.guard
        g.observe(now)
        if g.starvations != self._gaps:
            self._gaps = g.starvations
            grace = g.resumed + min(g.gap, self.timeout)
            if self._grace_from <= self.last:       # the first stop since the last sample
                self._grace_from, self._grace_until = g.resumed, grace
            else:
                self._grace_until = min(max(self._grace_until, grace),
                                        self._grace_from + self.timeout)
        return self.last < self._grace_from and now < self._grace_until

    def fresh(self, now: float) -> bool:
        last = self.last
        if last is None:
            return False
        if self.guard is not None and self._in_grace(now):
            return self._verdict
        if now < last:
            self.last = now
            ok = True
        else:
            ok = now - last <= self.timeout
        self._verdict = ok
        return ok

    def age(self, now: float) -> float:
        return math.inf if self.last is None else max(0.0, now - self.last)

    def state(self, now: float) -> str:
        if self.last is None:
            return WAITING
        return RUNNING if self.fresh(now) else FAULT


class PoseInput:
    """A pose stream: :class:`PoseGate` plus :class:`Watchdog`, re-anchored when stale."""

    __slots__ = ('gate', 'watchdog', 'x', 'y', 't')

    def __init__(self, name: str, timeout: float, world_frame: str = 'world',
                 max_speed: float = 1.0, margin: float = 0.05,
                 guard: StarvationGuard | None = None):
        self.gate = PoseGate(world_frame, max_speed, margin)
        self.watchdog = Watchdog(name, timeout, guard)
        self.x = self.y = self.t = math.nan

    @property
    def name(self) -> str:
        return self.watchdog.name

    def offer(self, now: float, t: float, x: float, y: float, frame_id: str) -> bool:
        """One sample (``t`` its stamp, ``now`` the receive time). True if accepted."""
        wd = self.watchdog
        if wd.last is not None and not wd.fresh(now):
            self.gate.reset()
        if self.gate.check(t, x, y, frame_id) is not None:
            return False
        wd.feed(now)
        self.x, self.y, self.t = x, y, t
        return True

    @property
    def received(self) -> bool:
        return self.watchdog.last is not None


class Health(NamedTuple):
    """One robot's state: :data:`RUNNING`, :data:`WAITING` or :data:`FAULT`, and why."""

    state: str
    reasons: tuple[str, ...] = ()

    @property
    def message(self) -> str:
        if not self.reasons:
            return self.state
        return f"{self.state}: {', '.join(self.reasons)}"


class Change(NamedTuple):
    """What :meth:`Supervisor.update` found different from the last call."""

    health: Health
    previous: Health
    new_reasons: tuple[str, ...]      # reasons that were not there before (log each once)
    cleared: tuple[str, ...]


class Supervisor:
    """The watchdogs and fault flags of one robot, combined.

    Faults: a watchdog that went stale, and raised flags (:meth:`raise_flag`, e.g. the
    e-stop or an upstream fault). Waiting: a watchdog never fed. A robot only steps while
    :meth:`ok` (nothing waiting, nothing stale, no flag).
    """

    def __init__(self, watchdogs: Sequence[Watchdog]):
        names = [w.name for w in watchdogs]
        if len(set(names)) != len(names):
            raise ParameterError(f'watchdog names must be distinct, got {names}')
        self.watchdogs = tuple(watchdogs)
        self.flags: dict[str, str] = {}
        self.health = Health(WAITING, tuple(f'no {w.name} yet' for w in self.watchdogs))
        self.faults = 0

    def raise_flag(self, key: str, reason: str) -> None:
        self.flags[key] = reason

    def clear_flag(self, key: str) -> None:
        self.flags.pop(key, None)

    def ok(self, now: float) -> bool:
        """Fast check for the hot path: every input fresh and no flag raised."""
        if self.flags:
            return False
        for w in self.watchdogs:
            if not w.fresh(now):
                return False
        return True

    def evaluate(self, now: float) -> Health:
        faults: list[str] = list(self.flags.values())
        waiting: list[str] = []
        for w in self.watchdogs:
            st = w.state(now)
            if st == FAULT:
                faults.append(f'{w.name} stale')
            elif st == WAITING:
                waiting.append(f'no {w.name} yet')
        if faults:
            return Health(FAULT, tuple(faults + waiting))
        if waiting:
            return Health(WAITING, tuple(waiting))
        return Health(RUNNING)

    def update(self, now: float) -> Change | None:
        """Evaluate; return a :class:`Change` if the state or its reasons changed."""
        prev = self.health
        if prev.state == RUNNING and self.ok(now):
            return None     # still running: what evaluate() would find, without building it
        h = self.evaluate(now)
        if h == prev:
            return None
        self.health = h
        if h.state == FAULT and prev.state != FAULT:
            self.faults += 1
        old = set(prev.reasons)
        new = set(h.reasons)
        appeared = tuple(r for r in h.reasons if r not in old)
        for w in self.watchdogs:
            if f'{w.name} stale' in appeared:
                w.stale_count += 1
        return Change(h, prev, appeared, tuple(r for r in prev.reasons if r not in new))
