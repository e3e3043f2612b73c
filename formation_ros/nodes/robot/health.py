"""A robot node's health: the supervisor's verdict on each event that can change it, and
what a change does (zero command, status, one log line); a mixin of :class:`~.node.RobotNode`.

The events: an input that comes late (:meth:`Health._late`), a flag raised or cleared
(upstream fault, reference source, e-stop: :meth:`Health._flag`), the control-rate tick,
and the start or the step of the robot itself.
"""
from __future__ import annotations

import math
import time

from diagnostic_msgs.msg import DiagnosticStatus

from ...core.safety import FAULT, RUNNING, WAITING, Watchdog
from ..fastlog import FastLogger
from . import status
from .source_watch import ABSENT, GONE

#: wall seconds a ready node waits for the latched e-stop state of a publisher it sees
ESTOP_GRACE = 1.0


class Health:
    """The health half of :class:`~.node.RobotNode`."""

    def get_logger(self):
        """The node's logger without rclpy's per-call caller search (:mod:`..fastlog`);
        a logger put in its place (a test's recorder) as it is."""
        base = super().get_logger()
        fast = self.__dict__.get('_fast_logger')
        if fast is None or fast.base is not base:
            if not FastLogger.applies(base):
                return base
            fast = self._fast_logger = FastLogger(base)
        return fast

    def _note_hold(self, t: float, out) -> None:
        """A step began or ended a hold at zero while running (the reference history not
        reaching ``t − τ``, the proximity guard): one log line and the status."""
        log = self.get_logger()
        if out.waiting != self._waiting:
            self._waiting = out.waiting
            if out.waiting:
                log.warning(f'holding at zero: the reference is known from t='
                            f'{self.history.span[0]:.3f} s, not yet at t - tau = '
                            f'{t - out.delay.tau:.3f} s')
            else:
                log.info('the reference history reaches t - tau: tracking')
        held = bool(out.held)       # the core reports it as 0/1 (bool or float)
        if held != self._held:
            self._held = held
            if held:
                log.warning(f"proximity guard: closer than {self.params['safety_distance']} m "
                            'to a robot ahead, holding at zero')
            else:
                log.info('proximity guard released')
        self._publish_status()

    def _on_pred_status(self, msg: DiagnosticStatus) -> None:
        self.lock.on_pred_status(msg.message.startswith('running'))
        # a stable reason (not the predecessor's changing text): one warning per fault
        self._flag('upstream', f'{self.pred_name} in fault'
                   if msg.level == DiagnosticStatus.ERROR else None)

    def _on_source(self, kind: str | None, text: str | None) -> None:
        """The reference's publisher went away (a fault: zero command, status ERROR, one
        log line) or never came (zero command, a note on the waiting status, one warning);
        see :mod:`.source_watch`. Called on wall time: simulated time may be held."""
        was_absent, self._source_note = self._source_note, (text if kind == ABSENT else None)
        if kind == ABSENT:
            self.get_logger().warning(f'{text}; robot held at zero')
        elif kind != GONE and was_absent:
            self.get_logger().info('the reference has a publisher now')
        self._flag('source', text if kind == GONE else None)
        if self.state != RUNNING:
            self.publish_zero()
            self._publish_status()

    def _on_estop(self, engaged: bool) -> None:
        """The convoy e-stop state changed (:class:`~..estop.EstopRelay`): stop at once."""
        if engaged and 'estop' not in self.sup.flags:
            self.counts['estops'] += 1
        self._flag('estop', 'e-stop engaged' if engaged else None)
        self._publish_status()          # the acknowledgement, even if the state is unchanged

    def _tick(self) -> None:
        """The control-rate tick; on simulated time once per control period, whether the
        timer or the clock's advance calls it."""
        now = self._now()
        if self._sim_time:
            if self._tick_k is None and now > 0.0:
                # the clock's first time: what was heard while it read 0 (a node started
                # while a lock-stepped convoy holds time) is as fresh as this instant, not
                # as old as the run (every input stale at once, and the held clock then
                # waited for this node for good)
                for w in self.sup.watchdogs:
                    if w.last == 0.0:
                        w.feed(now)
            k = math.floor(now / self.control_period + 1e-6)
            if k == self._tick_k:
                return
            self._tick_k = k
        self._judge(now)
        if self.state != RUNNING:
            self.publish_zero()

    def _late(self, dog: Watchdog, now: float) -> None:
        """A sample for ``dog`` came: if it is late, the stale spell is judged (and counted)
        before the sample is taken in."""
        if self.state == RUNNING and not dog.fresh(now):
            self._judge(now)

    def _flag(self, name: str, text: str | None) -> None:
        """Raise flag ``name`` with ``text`` (None: clear it), then judge the health."""
        if text is None:
            self.sup.clear_flag(name)
        else:
            self.sup.raise_flag(name, text)
        self._judge(self._now())

    def _judge(self, now: float) -> None:
        """The supervisor's verdict at ``now``; a change is acted on: stopping sends zero
        and the status at once, pauses the agent and logs one warning per fault."""
        if self.state != RUNNING and self.sup.ok(now) and self._estop_unheard():
            return          # ready, but not before the e-stop's latched state is known
        ch = self.sup.update(now)
        if ch is None:
            return
        h = ch.health
        was = ch.previous.state
        self.state = h.state
        log = self.get_logger()
        if h.state != RUNNING:
            if was == RUNNING:
                self.publish_zero()
                self._publish_status()     # before anything slower: the robot behind stops
                self.agent.pause()
                self._fault_since = now
            else:
                self._publish_status()
            if h.state == FAULT and ch.previous.state != FAULT:
                log.warning(f"fault: {', '.join(ch.new_reasons)}; robot stopped"
                            + self._stale_detail(now))
            elif h.state == FAULT and ch.new_reasons:     # one warning per fault
                log.info(f"still stopped, now also: {', '.join(ch.new_reasons)}")
            elif h.state == WAITING:
                log.info(h.message)
        else:
            self._publish_status()
            since = self._fault_since
            log.info('running' + (f' again after {now - since:.2f} s' if since is not None
                                  and was == FAULT else ''))

    def _stale_detail(self, now: float) -> str:
        ages = [f'{w.name} {w.age(now):.2f} s old' for w in self.sup.watchdogs
                if w.last is not None and not w.fresh(now)]
        return f" ({'; '.join(ages)})" if ages else ''

    def _estop_unheard(self) -> bool:
        """Another node holds an e-stop state (it has a state publisher), or an e-stop
        command publisher is in the graph, but no state has come yet: a latched state can
        reach a node after the poses and the reference, so a node started after the
        e-stop waits for it, up to ESTOP_GRACE s of wall time. With ``estop_required`` it
        waits, without a time limit, until it knows a state. Asked only while not
        running, never on the hot path."""
        if self.estop.latch.known:
            return False
        if self._estop_required:
            return True               # no grace: until a state has arrived
        if not self.estop.others_hold_state() and self.estop.command_publishers() == 0:
            return False
        t = time.monotonic()
        if self._estop_wait_since is None:
            self._estop_wait_since = t
        return t - self._estop_wait_since < ESTOP_GRACE

    # ------------------------------------------------------------------ status

    def _status(self) -> DiagnosticStatus:
        return status.status(self)

    def _publish_status(self) -> None:
        self.status_pub.publish(self._status())

    def diagnostic_values(self) -> dict[str, str]:
        return status.diagnostic_values(self, self._now())

    def _publish_diagnostics(self) -> None:
        self.diag_pub.publish(status.diagnostics(self, self._clock.now().to_msg()))
        self._publish_status()
