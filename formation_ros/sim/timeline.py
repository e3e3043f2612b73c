"""The event loop of an offline run, written once for a single run and the numpy batch.

An offline run steps through mocap instants ``t_k = k h``. At each instant the trajectory is
published into the reference history every control period (as the trajectory node does),
each robot's delivered samples reach its agent, an agent steps when due (the same rule the
nodes run), and its command reaches the robot ``latency`` s after the sample was received;
between instants the robots move under their commands. :meth:`Timeline.run` is that loop;
the callers give what differs: what a "robot" is (one ``SimRobot`` or arrays of runs), how
its samples are made, and what they record.
"""
from __future__ import annotations

from typing import Callable, Iterable, NamedTuple, Sequence

from formation_ros.core.agent import ControlOutput, RobotAgent


class Delivery(NamedTuple):
    """One position sample as an agent receives it (``core.streams.Sample`` has these too)."""

    stamp: float     # the sample's time on the agent's clock
    t_recv: float    # when it arrived: its command reaches the robot ``latency`` s later
    x: float
    y: float


class Timeline:
    """Mocap instants, reference publication, the per-robot command queues and the loop."""

    __slots__ = ('h', 'steps', 'period', 'latency', 'ref_k', 'pending')

    def __init__(self, duration: float, rate: float, control_period: float, latency: float,
                 robots: int):
        self.h = 1.0 / rate
        self.steps = int(round(duration / self.h))
        self.period = control_period
        self.latency = latency
        self.ref_k = 0
        self.pending: list[list[tuple[float, object, object]]] = [[] for _ in range(robots)]

    def instants(self):
        """``(k, t_k)`` for every mocap instant of the run, ``t_k = k h`` (no accumulated rounding)."""
        h = self.h
        for k in range(self.steps + 1):
            yield k, k * h

    def publish(self, history, ref, t: float) -> None:
        """Publish the reference at every control instant up to ``t``."""
        p = self.period
        while self.ref_k * p <= t + 1e-9:
            history.add(self.ref_k * p, *ref.sample(self.ref_k * p))
            self.ref_k += 1

    def queue(self, j: int, t_apply: float, nu, omega) -> None:
        """A command that reaches robot ``j`` at ``t_apply``."""
        self.pending[j].append((t_apply, nu, omega))

    def advance(self, j: int, t: float, t_end: float, apply: Callable, move: Callable) -> None:
        """Move robot ``j`` from ``t`` to ``t_end``, applying its queued commands on time."""
        q = self.pending[j]
        tc = t
        while q and q[0][0] < t_end:
            ta, nu, om = q.pop(0)
            if ta > tc:
                move(j, ta - tc)
                tc = ta
            apply(j, nu, om)
        move(j, t_end - tc)

    def run(self, agents: Sequence[RobotAgent], history, guard_ahead: int,
            sense: Callable[[int, float], Iterable[Delivery]],
            record: Callable[[int, ControlOutput], None],
            apply: Callable, move: Callable, ref=None,
            after: Callable[[float], None] | None = None) -> None:
        """Run every instant: publish ``ref`` (if given) into ``history``, deliver each robot's
        samples (``sense(j, t)``) to its agent, queue and ``record`` each step's command, call
        ``after(t)``, then move every robot to the next instant (``apply(j, ν, ω)`` a command,
        ``move(j, dt)`` the robot under it)."""
        n = len(agents)
        meas: list = [None] * n
        delays: list = [None] * n
        h = self.h
        latency = self.latency
        for _, t in self.instants():
            if ref is not None:
                self.publish(history, ref, t)
            for j in range(n):
                ag = agents[j]
                for smp in sense(j, t):
                    meas[j] = (smp.x, smp.y)
                    ag.on_position(smp.stamp, smp.x, smp.y)
                    out = step_agent(ag, j, smp.stamp, history, meas, delays, guard_ahead)
                    if out is not None:
                        self.queue(j, smp.t_recv + latency, out.nu, out.omega)
                        record(j, out)
            if after is not None:
                after(t)
            for j in range(n):
                self.advance(j, t, t + h, apply, move)


def step_agent(ag: RobotAgent, j: int, t: float, history, meas: list, delays: list,
               guard_ahead: int) -> ControlOutput | None:
    """Step agent ``j`` at ``t`` if due and it has what a follower needs; else None.

    ``meas`` holds every robot's last measured position (None until one arrives) and
    ``delays`` every robot's last :class:`DelayInfo` (the delay-chain topic).
    """
    if j > 0 and (meas[j - 1] is None or delays[j - 1] is None):
        return None
    if not ag.due(t):
        return None
    if j:
        ahead = [m for m in meas[max(0, j - guard_ahead):j - 1] if m is not None]
        out = ag.step(t, history, meas[j - 1], delays[j - 1], ahead)
    else:
        out = ag.step(t, history)
    delays[j] = out.delay
    return out
