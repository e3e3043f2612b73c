"""``sim_clock``: publishes ``/clock`` so that nodes run with ``use_sim_time:=true`` at
``speed`` × real time (faster than real time for ``speed > 1``).

Run it as its own process (``sim_clock --ros-args -p
speed:=4.0``; the ``convoy`` runner does). Simulated time follows the wall clock:
``t_sim = start + speed × (wall time since start, less paused time)``, published in steps
of ``step`` seconds of simulated time (1 ms by default), but never more than
``max_rate`` messages per wall second — above that the step grows to
``speed / max_rate``, because every node pays a callback per ``/clock`` message. If the
publisher wakes up late (a loaded machine), simulated time slips by one step instead of
jumping (:class:`ClockSchedule`): it never runs faster than asked and never jumps, at the
price of a slightly longer run; ``lock_to_wall`` keeps it exactly on wall time instead.

``paused`` holds the clock (it keeps publishing the held time at ``hold_rate``, so nodes
that start late learn it); it can be set at run time (``ros2 param set``, or the convoy
runner's parameter client). ``min_subscribers`` additionally holds the clock at its start
until that many ``/clock`` subscriptions have matched this publisher, so no node misses
the beginning of the run.

The publishing loop runs in its own thread with ``time.sleep``; the executor of
:func:`~formation_ros.nodes.runtime.run` only serves the parameter services, so the clock's
pace does not depend on callbacks. SIGINT/SIGTERM end it cleanly (exit 0).
"""
from __future__ import annotations

import importlib
import math
import sys
import threading
import time

from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from formation_ros import contract
from formation_ros.convert import NS
from formation_ros.core.errors import ParameterError
from formation_ros.nodes.pace import (PaceStream, behind, let_go, pace_item,  # noqa: F401
                                      pace_list, starts_with_header)
from formation_ros.nodes.params import (Param, ParameterSet, int_at_least, non_negative,
                                        positive_number)
from formation_ros.nodes.runtime import run

#: while the pace streams hold the clock, the held time again every 10 ms of wall time (a
#: node that lost the last tick costs this much)
HELD_REPEAT_NS = 10_000_000


class ClockSchedule:
    """The pure part of the clock: simulated time as a function of wall time.

    ``sim_ns(wall_ns)`` is ``sim_ref + speed × (wall − wall_ref)``, quantised down to whole
    steps; pause and speed changes rebase, so simulated time is continuous across them.

    :meth:`tick` is what the publisher sends. When it wakes up late by more than a step (a
    loaded machine), simulated time *slips*: it advances by one step only and the schedule
    restarts from there, so it never jumps — a jump of, say, 200 ms would look like a
    mocap outage to every watchdog of the convoy. The run then takes a little longer in
    wall time; ``slips`` and ``slipped_ns`` say how much. ``lock_to_wall`` instead keeps
    simulated time exactly at ``speed`` × wall time and jumps.
    """

    def __init__(self, speed: float, step: float, max_rate: float, start: float = 0.0,
                 lock_to_wall: bool = False):
        self.speed = speed
        self.base_step = step
        self.max_rate = max_rate
        self.lock_to_wall = lock_to_wall
        self.sim_ref = int(round(start * NS))
        self.sim_ref_start = self.sim_ref    # the start: the pace streams hold after it
        self.wall_ref: int | None = None
        self.paused = True
        self.step_ns = self._step_ns()
        self.last: int | None = None
        self.last_wall: int | None = None   # wall time ``last`` was first returned
        self.slips = 0
        self.slipped_ns = 0

    def _step_ns(self) -> int:
        return max(1, int(round(max(self.base_step, self.speed / self.max_rate) * NS)))

    def raw_ns(self, wall_ns: int) -> int:
        if self.paused or self.wall_ref is None:
            return self.sim_ref
        return self.sim_ref + int((wall_ns - self.wall_ref) * self.speed)

    def sim_ns(self, wall_ns: int) -> int:
        """Simulated time at ``wall_ns``, on the step grid (never before the last rebase)."""
        raw = self.raw_ns(wall_ns)
        if raw <= self.sim_ref:
            return self.sim_ref
        return raw - (raw - self.sim_ref) % self.step_ns

    def tick(self, wall_ns: int) -> int:
        """The simulated time to publish at ``wall_ns`` (see the class docstring)."""
        t = self.sim_ns(wall_ns)
        last = self.last
        if (not self.lock_to_wall and not self.paused and last is not None
                and t > last + self.step_ns):
            self.slips += 1
            self.slipped_ns += t - (last + self.step_ns)
            t = last + self.step_ns
            self.sim_ref = t
            self.wall_ref = wall_ns
        if last is None or t > last:
            self.last = t
            self.last_wall = wall_ns
        return t

    def next_wall_ns(self, sim_ns: int) -> int:
        """Wall time at which the step after ``sim_ns`` is reached."""
        target = sim_ns + self.step_ns
        return self.wall_ref + int(math.ceil((target - self.sim_ref) / self.speed))

    def rebase(self, wall_ns: int) -> None:
        self.sim_ref = self.sim_ns(wall_ns)
        self.wall_ref = wall_ns

    def set_paused(self, paused: bool, wall_ns: int) -> None:
        """Pausing freezes simulated time at the last value :meth:`tick` returned (what
        the nodes saw), not at where the schedule has got to meanwhile."""
        if paused != self.paused:
            if paused and self.last is not None:
                self.sim_ref = self.last
                self.wall_ref = wall_ns
            else:
                self.rebase(wall_ns)
            self.paused = paused

    def resume(self, wall_ns: int) -> None:
        """Run again after a hold of the pace streams: the next step is due one step's
        wall time after the last one was published, or now if that has passed. A hold
        that ends within the step's wall time costs nothing, and in lock step the run
        goes at the slower of ``speed`` and the convoy's round trip (a plain unpause
        would wait a whole step's wall time after the release, every step)."""
        if not self.paused:
            return
        self.paused = False
        if self.last is None or self.last_wall is None:
            self.rebase(wall_ns)
            return
        per_step = int(self.step_ns / self.speed)
        self.sim_ref = self.last
        self.wall_ref = max(wall_ns - per_step, self.last_wall)

    def set_speed(self, speed: float, wall_ns: int) -> None:
        self.rebase(wall_ns)
        self.speed = speed
        self.step_ns = self._step_ns()


def clock_params() -> list[Param]:
    return [
        Param('speed', 1.0, 'simulated seconds per wall second', positive_number, lo=1e-3, hi=1000.0),
        Param('step', 0.001, 'simulated seconds per /clock message, at most', positive_number,
              lo=1e-6, hi=1.0),
        Param('max_rate', 1000.0, 'most /clock messages per wall second', positive_number,
              lo=1.0, hi=100000.0),
        Param('start', 0.0, 'simulated time at the start [s]', non_negative, lo=0.0, hi=1e9,
              read_only=True),
        Param('paused', False, 'hold the clock (settable at run time)'),
        Param('lock_to_wall', False, 'keep exactly speed x wall time, jumping when late '
              '(default: slip one step at a time, never jump)', read_only=True),
        Param('hold_rate', 20.0, 'messages per wall second while paused', positive_number,
              lo=0.1, hi=1000.0),
        Param('min_subscribers', 0, 'hold at the start until this many /clock '
              'subscriptions match', int_at_least(0), lo=0, hi=100000, read_only=True),
        Param('pace_topics', [''], "'pkg/msg/Type:/topic' streams with a std_msgs/Header "
              'first; the clock does not run more than max_lag ahead of any of them '
              "('pkg/msg/Type:/topic:LAG': LAG simulated seconds for this one; "
              "'pkg/msg/Type:/topic:/other': not behind pace topic /other's newest stamp)",
              pace_list, read_only=True),
        Param('max_lag', 0.06, 'simulated seconds the clock may run ahead of a pace stream',
              positive_number, lo=1e-3, hi=60.0),
        Param('wait_for_first', False, 'hold at the first step until every pace stream '
              'has published once (a convoy that starts at one instant)', read_only=True),
        Param('first_timeout', 15.0, 'wall seconds wait_for_first waits at most (DDS '
              'discovery between two processes can take a few seconds)', positive_number,
              lo=1e-3, hi=600.0, read_only=True),
        # above Fast DDS's 3 s heartbeat period: a lost reliable message that is the last
        # of its stream (as every lock-step reply is) is sent again only at the next heartbeat
        Param('silent_after', 10.0, 'wall seconds after which a quiet pace stream is not '
              'waited for (until it publishes again)', positive_number, lo=1e-3, hi=60.0),
    ]


class SimClock(Node):
    """The clock node; the publishing loop runs in its own thread from construction until
    :meth:`on_shutdown` (called by :func:`~formation_ros.nodes.runtime.run`)."""

    def __init__(self, node_name: str = 'sim_clock', start_thread: bool = True, **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        if self.get_parameter('use_sim_time').value:
            raise ParameterError("parameter 'use_sim_time': must be false for the clock source")
        self.params = v = ParameterSet(self, clock_params())
        self.sched = ClockSchedule(v['speed'], v['step'], v['max_rate'], v['start'],
                                   v['lock_to_wall'])
        self.want_paused = bool(v['paused'])
        self.hold_rate = v['hold_rate']
        self.min_subscribers = v['min_subscribers']
        self.started = False
        self.lock = threading.Lock()
        self.wake = threading.Event()
        self.stop = threading.Event()
        self.pub = self.create_publisher(Clock, contract.CLOCK_TOPIC, contract.CLOCK_QOS)
        v.on_change(('paused', 'speed', 'step', 'max_rate', 'hold_rate', 'max_lag',
                     'silent_after'), self._apply)
        self.max_lag_ns = int(v['max_lag'] * NS)
        self.silent_ns = int(v['silent_after'] * NS)
        self.streams: list[PaceStream] = []
        for item in v['pace_topics']:
            typ, topic, lag = pace_item(item)
            pkg, _, name = typ.split('/')
            try:
                cls = getattr(importlib.import_module(f'{pkg}.msg'), name)
            except (ImportError, AttributeError):
                raise ParameterError(f"parameter 'pace_topics': no message type {typ!r}") from None
            if not starts_with_header(typ, cls):
                raise ParameterError(f"parameter 'pace_topics': {typ} does not start with a "
                                     'std_msgs/Header')
            st = PaceStream(topic, self.wake,
                            int(round(lag * NS)) if isinstance(lag, float) else None)
            st.follows = lag        # (a topic for now: resolved below)
            self.streams.append(st)
            # reliable (the publishers are), raw: only the stamp is read
            st.sub = self.create_subscription(cls, topic, st.on_raw, contract.RELIABLE_QOS,
                                              raw=True)
        by_topic = {st.topic: st for st in self.streams}
        for st in self.streams:
            st.follows = by_topic[st.follows] if isinstance(st.follows, str) else None
        self.wait_for_first = bool(v['wait_for_first'])
        self.first_wait_ns = int(v['first_timeout'] * NS)
        self.started_wall: int | None = None   # wall time the clock first ran
        self.held_wall_ns = 0  # wall time the pace streams held the clock
        self.holds = 0
        # the longest hold [ns wall]: about 3 s is Fast DDS's heartbeat resending a lost message
        self.longest_hold_ns = 0
        self.held_by: dict[str, int] = {}    # pace topic -> holds it was behind at
        self.let_go_topics: set[str] = set()       # pace topics lock step runs on without now
        self.let_go_count = 0
        self.published = 0
        self.late_max_ns = 0
        self.run_wall_ns = 0   # wall time spent running (not paused)
        self.thread = None
        if start_thread:
            self.thread = threading.Thread(target=self.publish_loop, args=(lambda: not self.stop.is_set(),),
                                           name='clock', daemon=True)
            self.thread.start()

    def _apply(self, v: dict) -> None:
        with self.lock:
            now = time.monotonic_ns()
            self.want_paused = bool(v['paused'])
            self.hold_rate = v['hold_rate']
            self.max_lag_ns = int(v['max_lag'] * NS)
            self.silent_ns = int(v['silent_after'] * NS)
            self.sched.base_step = v['step']
            self.sched.max_rate = v['max_rate']
            self.sched.set_speed(v['speed'], now)
        self.wake.set()

    def on_shutdown(self) -> None:
        self.stop.set()
        self.wake.set()
        if self.thread is not None:
            self.thread.join(timeout=2.0)
        sc = self.sched
        sim = (sc.last or 0) - int(round(self.params['start'] * NS))
        wall = self.run_wall_ns + self.held_wall_ns
        real = sim / wall if wall else math.nan
        self.get_logger().info(
            f'stopped at {(sc.last or 0) / NS:.3f} s simulated: {self.published} messages, '
            f'{real:.3f}x real time achieved ({sc.speed:g}x asked), {sc.slips} slip(s) '
            f'losing {sc.slipped_ns / NS:.3f} s simulated, latest wake-up '
            f'{self.late_max_ns / 1e6:.2f} ms late'
            + (f'; held {self.holds} time(s), {self.held_wall_ns / NS:.3f} s wall in all '
               f'(longest {self.longest_hold_ns / NS:.3f} s), '
               f'waiting for {len(self.streams)} pace stream(s)' if self.streams else '')
            + (f'; lock step let go {self.let_go_count} time(s)' if self.let_go_count else '')
            + (' (behind at a hold: ' + ', '.join(
                f'{t} {n}' for t, n in sorted(self.held_by.items(), key=lambda kv: -kv[1]))
               + ')' if self.held_by else ''))

    def _note_let_go(self, streams, sim_ns: int) -> None:
        """One warning each time lock step lets go of a stream (the convoy runner reports
        these lines: the run is then not the offline one)."""
        topics = {s.topic for s in streams}
        for s in streams:
            if s.topic not in self.let_go_topics:
                self.let_go_count += 1
                why = ('never heard' if s.stamp_ns is None else
                       f'quiet for {self.silent_ns / NS:g} s wall, '
                       f'{(sim_ns - s.stamp_ns) / NS:.3f} s simulated behind')
                self.get_logger().warning(
                    f'lock step let go of {s.topic} at {sim_ns / NS:.3f} s simulated: {why}')
        self.let_go_topics = topics

    def _pace_matched(self) -> bool:
        """With ``wait_for_first``: every pace subscription has matched its publisher
        (DDS can take seconds to match two endpoints after both are in the graph, and a
        stream this clock never hears would hold the first step until first_timeout)."""
        if not self.wait_for_first:
            return True
        return all(st.sub is None or st.sub.get_publisher_count() > 0 for st in self.streams)

    def _publish(self, sim_ns: int) -> None:
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(sim_ns, NS)
        self.pub.publish(msg)
        self.published += 1

    def publish_loop(self, ok) -> None:
        """Publish until ``ok()`` is false."""
        sched = self.sched
        last = None
        last_pub = 0
        prev_wall = None
        was_held = False
        hold_since = 0
        while ok():
            hold = int(NS / self.hold_rate)
            now = time.monotonic_ns()
            with self.lock:
                running = (not self.want_paused
                           and (self.started
                                or (self.pub.get_subscription_count() >= self.min_subscribers
                                    and self._pace_matched())))
                if running and not self.started:
                    self.started = True
                    self.started_wall = now
                    self.get_logger().info(
                        f'running at {sched.speed:g}x real time, steps of '
                        f'{sched.step_ns / 1e6:g} ms, {self.pub.get_subscription_count()} '
                        f'subscriber(s)')
                held = False
                first = self.started_wall if self.wait_for_first else None
                if running and self.streams and sched.last is not None \
                        and sched.last > sched.sim_ref_start:
                    waiting = behind(self.streams, sched.last, self.max_lag_ns,
                                     self.silent_ns, now, first, self.first_wait_ns)
                    held = bool(waiting)
                    self._note_let_go(let_go(self.streams, sched.last, self.max_lag_ns,
                                             self.silent_ns, now, first, self.first_wait_ns),
                                      sched.last)
                if running and prev_wall is not None:
                    if sched.paused and was_held:
                        self.held_wall_ns += now - prev_wall
                    elif not sched.paused:
                        self.run_wall_ns += now - prev_wall
                prev_wall = now
                if held and not was_held:
                    self.holds += 1
                    hold_since = now
                    for st in waiting:
                        self.held_by[st.topic] = self.held_by.get(st.topic, 0) + 1
                if held:
                    self.longest_hold_ns = max(self.longest_hold_ns, now - hold_since)
                if running and not held and was_held and sched.paused:
                    sched.resume(now)
                was_held = held
                sched.set_paused(not running or held, now)
                t = sched.tick(now)
                if held:
                    nxt = now + 5_000_000        # look again on the next pace message
                elif sched.paused:
                    nxt = now + hold
                else:
                    nxt = sched.next_wall_ns(t)
            # while held, the held time again (HELD_REPEAT_NS): rclpy's clock subscription
            # is best effort, and a node that lost the last tick would otherwise wait on a
            # clock that waits on it
            if t != last or (sched.paused and (not held or now - last_pub >= HELD_REPEAT_NS)):
                self._publish(t)
                last = t
                last_pub = now
            now2 = time.monotonic_ns()
            if not sched.paused and now2 > nxt:
                self.late_max_ns = max(self.late_max_ns, now2 - nxt)
            wait = (nxt - now2) / NS
            if wait > 0:
                if sched.paused:
                    self.wake.clear()
                    if held and not behind(self.streams, sched.last, self.max_lag_ns,
                                           self.silent_ns, time.monotonic_ns(), first,
                                           self.first_wait_ns):
                        continue      # caught up between the check and here
                    self.wake.wait(wait)
                else:
                    time.sleep(wait)


def main(args: list[str] | None = None) -> int:
    """``sim_clock --ros-args -p speed:=4.0``."""
    return run(SimClock, args, prog='sim_clock')


if __name__ == '__main__':
    sys.exit(main())
