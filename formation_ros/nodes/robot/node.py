"""``leader`` and ``follower``: one robot of the convoy and its safety.

One class, :class:`RobotNode`, for both roles; they differ only where the paper does (the
core :class:`~formation_ros.core.agent.RobotAgent` runs the delay (19) for index ≥ 1):

- the leader (index 0) tracks ``x_d(t)`` and publishes an all-zero delay;
- follower j reads robot j−1's mocap pose, its delay (``/<pred>/delay``) and its status,
  tracks ``x_d(t − τ_j)`` and publishes its own delay for follower j+1.

Control is event driven: each accepted own mocap sample goes to the agent and, if a step is
due and every input is fresh, the command is computed and published in the same callback
(the lowest mocap-to-command latency); on simulated time :mod:`.lockstep` holds a step
until its inputs are there. A timer at the control rate runs the watchdogs and keeps
publishing zero while the robot is waiting or in fault.

Safety (:mod:`formation_ros.core.safety`; docs/nodes.md): gated poses, watchdogs on every
input, the latched e-stop, an upstream fault stops a follower at once. A fault sends zero at
once and every period after, logs one warning and pauses the agent (no jump on resuming).

Time: the node clock (``use_sim_time`` works) for watchdogs, control steps and the
reference lookup; the mocap header stamps for the velocity observer and the pose gate.
"""
from __future__ import annotations

import math
import sys

from rclpy.duration import Duration
from rclpy.node import Node

from ... import contract
from ...convert import NS
from ...core.delay import DelayInfo
from ...core.errors import FormationError, NonFiniteError, ParameterError
from ...core.reference import ReferenceHistory
from ...core.safety import DUPLICATE, RUNNING, PoseInput
from ..params import ParameterSet, robot_model
from ..runtime import (indexed_node_name, on_clock_advance, repeat_last_while_held,
                       repeat_while_held, run)
from .. import cdr
from . import status
from .clock_offset import node_clock, now_ns_reader
from .config import (AGENT_NAMES, FOLLOWER, LEADER, TIMEOUT_NAMES,  # noqa: F401 - re-exported
                     control_params, robot_params)
from .fill_in import fill_in
from .health import Health
from .lockstep import LockStep
from .source_watch import watch_source
from .wiring import Wiring


class RobotNode(Wiring, Health, Node):
    """One robot: ``role`` is :data:`LEADER` (index 0) or :data:`FOLLOWER` (index ≥ 1)."""

    def __init__(self, role: str, node_name: str | None = None, **kwargs):
        if role not in (LEADER, FOLLOWER):
            raise ValueError(f'role must be {LEADER!r} or {FOLLOWER!r}')
        super().__init__(node_name or role, **kwargs)
        self.role = role
        rp = ParameterSet(self, robot_params(role))
        robots, index = rp['robots'], rp['index']
        if role == LEADER and index != 0:
            raise ParameterError(f"parameter 'index': the leader is robot 0, got {index} "
                                 "(run 'follower' for index >= 1)")
        if role == FOLLOWER and index == -1:
            raise ParameterError("parameter 'index': not given; run a follower with "
                                 f'-p index:=j, 1 <= j < {len(robots)} (robots={robots})')
        if role == FOLLOWER and not 1 <= index < len(robots):
            raise ParameterError(f"parameter 'index': a follower needs 1 <= index < "
                                 f'{len(robots)} (len(robots), robots={robots}), got {index}')
        self.index = index
        self.robots = robots
        self.name_ = name = robots[index]
        self.model, over = robot_model(rp.values)

        self.params = cp = ParameterSet(self, control_params(self.model))
        self.control_period = cp['control_period']
        self.world_frame = cp['world_frame']
        self.agent = self._make_agent(cp.values, init_heading=cp['init_heading'],
                                      s0=cp['delay_s0'])
        self.history = ReferenceHistory(cp['history_duration'])
        self._clock = node_clock(self)   # its own clock (offset only in multi-host tests)
        self._now_ns = now_ns_reader(self._clock)
        self._sim_time = bool(self.get_parameter('use_sim_time').value)
        self._make_inputs(cp, robots, index)
        self.lock = LockStep(self._sim_time, self.history, self.pred,
                             lambda t, stamp, clock_t: self._step(t, stamp, clock_t), self._now,
                             self.others)
        self._make_publishers(cp, name)
        self._make_subscriptions(cp, robots, index, name)

        cp.on_change(AGENT_NAMES, self._rebuild_agent, validate=self._check_gains)
        cp.on_change(TIMEOUT_NAMES, self._apply_timeouts)
        cp.on_change(('max_speed', 'jump_margin'), self._apply_gate)
        cp.on_change(('shutdown',), self._on_shutdown_param)
        self.shutdown_requested = False
        self._own_stamp = None
        self._estop_wait_since: float | None = None
        self._estop_required = bool(cp['estop_required'])
        repeat_last_while_held(self, self.outputs.newest)
        repeat_while_held(self, self._recheck_held)
        self.create_timer(self.control_period, self._tick)
        self._tick_k: int | None = None      # the control period of the newest tick
        # simulated time: the tick also from the /clock message (a ROS-time timer under the
        # EventsExecutor can miss a held tick, and a stopped robot then sends no zero)
        on_clock_advance(self, self._tick)
        self.create_timer(1.0, self._publish_diagnostics)
        self._source_note: str | None = None    # the reference never had a publisher
        watch_source(self, self._ref_sub, self._on_source,
                     heard=lambda: self.ref_dog.last is not None)
        model_desc = self.model.name + (f" with {', '.join(over)} from parameters" if over else '')
        self.get_logger().info(
            f"{role} robot {index} '{name}' ({model_desc}, max wheel speed "
            f"{self.model.max_wheel_speed} m/s, safety distance {cp['safety_distance']} m): "
            f"mocap {contract.robot_topic(cp['mocap_topic'], name)} -> {self.cmd_pub.topic_name}; "
            f"heading: {cp['attitude_observer']} observer, omega {self._omega_topic or 'commanded'}"
            + (f"; follows '{self.pred_name}'" if self.pred is not None else ''))
        self._publish_status()

    # ------------------------------------------------------------------ hot path

    def _now(self) -> float:
        return self._now_ns() * 1e-9

    def _pose(self, inp: PoseInput, raw: bytes):
        """A serialized mocap pose: (sec, nanosec, frame, pose), or None if malformed."""
        try:
            return cdr.pose_stamped(raw)
        except ValueError as e:
            if (inp.name, 'malformed') not in self._logged_rejections:
                self._logged_rejections.add((inp.name, 'malformed'))
                self.get_logger().warning(f'{inp.name}: {e}; further ones are dropped quietly')
            return None

    def _gate(self, inp: PoseInput, now: float, raw: bytes):
        """Offer a serialized pose sample to ``inp`` (a late one is judged first): the
        sample (:meth:`_pose`) if accepted, else None; a rejection is logged once per
        input and reason."""
        sample = self._pose(inp, raw)
        if sample is None:
            return None
        self._late(inp.watchdog, now)
        sec, nanosec, frame, p = sample
        if inp.offer(now, sec + nanosec * 1e-9, p[0], p[1], frame):
            return sample
        reason = inp.gate.last_reason
        if reason == DUPLICATE:
            # the same stamp again (a held simulator, some mocap drivers): counted only
            return None
        if (inp.name, reason) not in self._logged_rejections:
            self._logged_rejections.add((inp.name, reason))
            self.get_logger().warning(
                f'{inp.name}: rejected a sample ({inp.gate.last_detail}); further '
                f"'{reason}' rejections are only counted in /diagnostics")
        return None

    def _on_own_pose(self, raw: bytes) -> None:
        now = self._now()
        own = self.own
        sample = self._gate(own, now, raw)
        if sample is None:
            return
        # the predecessor did not report the held instant in time: step with what we have
        self.lock.flush()
        agent = self.agent
        agent.on_position(own.t, own.x, own.y)
        if self.turn_rate is not None:
            self.turn_rate.on_pose(own.t, now)
        self._own_stamp = sample
        t = self._step_time(now)
        if agent.due(t):
            self._last_own_age = now - own.t
            self.lock.offer(t, self._step_stamp(), now)

    def _step_time(self, now: float) -> float:
        """The time of a step: the node clock's ``now``; on simulated time the stamp of
        the newest own sample (which may be a clock tick behind or ahead of this node's
        clock), so that a step computes the same whatever the CPU load. On wall time a
        mocap clock that is off from ours must not move the reference lookup."""
        if self._sim_time and self.agent.has_position:
            return self.own.t
        return now

    def _step_stamp(self) -> tuple[int, int] | None:
        """The stamp form ``(sec, nanosec)`` of :meth:`_step_time`: the own sample's stamp
        on simulated time, None on wall time (the step then stamps the node clock)."""
        if self._sim_time and self.agent.has_position:
            return self._own_stamp[0], self._own_stamp[1]
        return None

    def _maybe_start(self, now: float) -> None:
        """The last missing input has arrived: step at once (at the newest own sample)
        rather than at the next sample, so every robot of a simulated convoy starts at
        the instant its inputs are there."""
        if self.state == RUNNING or not self.agent.has_position or not self.sup.ok(now):
            return
        self._judge(now)
        if self.state != RUNNING:
            return
        t = self._step_time(now)
        if self.agent.due(t):
            # held (not dropped) if an input of t is still missing: the own sample of t
            # will not come again while time is held, so nothing else would run it
            self.lock.offer(t, self._step_stamp(), now)

    def _recheck_held(self) -> None:
        """Time held: the held instant's step, if due and not run (e.g. at an e-stop's end)."""
        now = self._now()
        t = self._step_time(now)
        if self.state == RUNNING and self.lock.pending is None and self.agent.due(t):
            self._rechecks += 1
            self.lock.offer(t, self._step_stamp(), now)

    def _step(self, t: float, stamp, clock_t: float) -> None:
        """The one control step: at step time ``t`` (:meth:`_step_time`; ``stamp`` its
        ``(sec, nanosec)``, or None), the inputs judged on the node clock's ``clock_t``."""
        if self.state != RUNNING or not self.sup.ok(clock_t):
            self._judge(clock_t)
            if self.state != RUNNING:
                return
        try:
            out = self.agent.step(t, self.history, self._pred_xy, self._upstream,
                                  self._others_xy)
        except (FormationError, LookupError) as e:
            self._on_control_error(e)
            return
        if self.stamped:
            if stamp is None:
                stamp = divmod(self._now_ns(), NS)
            self.cmd_pub.publish(self._encode_cmd(stamp[0], stamp[1], out.nu, out.omega))
        else:
            self.cmd_pub.publish(self._encode_cmd(0, 0, out.nu, out.omega))
        if stamp is None:
            stamp = divmod(self._now_ns(), NS)
        # after the command: the delay chain, then telemetry, stamped with the step's time
        self.outputs.publish(stamp, out, self.agent.px, self.agent.py)
        self.counts['steps'] += 1
        self._control_error = False
        if out.waiting != self._waiting or bool(out.held) != self._held:
            self._note_hold(t, out)

    def _on_control_error(self, e: Exception) -> None:
        self.counts['control_errors'] += 1
        self.publish_zero()
        self.agent.pause()
        if not self._control_error:
            self._control_error = True
            self.get_logger().error(f'control step failed ({e}); holding at zero')

    # ------------------------------------------------------------------ other inputs

    def _on_pred_pose(self, raw: bytes) -> None:
        now = self._now()
        pred = self.pred
        if self._gate(pred, now, raw) is not None:
            self._pred_xy[0] = pred.x
            self._pred_xy[1] = pred.y
            self._after_pred_input(now)

    def _after_pred_input(self, now: float) -> None:
        if self.lock.pending is not None:
            self.lock.retry()
        elif self.state != RUNNING:
            self._maybe_start(now)

    def _on_other_pose(self, k: int, raw: bytes) -> None:
        inp = self.others[k]
        sample = self._pose(inp, raw)
        if sample is None:
            return
        sec, nanosec, frame, p = sample
        if inp.offer(self._now(), (sec * NS + nanosec) * 1e-9, p[0], p[1], frame):
            slot = self._other_slot[k]
            if slot is None:
                slot = self._other_slot[k] = [inp.x, inp.y]
                self._others_xy.append(slot)
            else:
                slot[0] = inp.x
                slot[1] = inp.y
            self.lock.retry()

    def _on_reference(self, raw: bytes) -> None:
        """A serialized reference (nodes.cdr reads its first point; no message built)."""
        now = self._now()
        dog = self.ref_dog
        self._late(dog, now)
        try:
            sec, nanosec, xy, vxy, since = cdr.reference_point(raw)
        except ValueError:
            xy = None
        if xy is None:          # malformed, or no point with a transform
            self.counts['reference_rejected'] += 1
            return
        vx, vy = vxy if vxy is not None else (0.0, 0.0)
        t = (sec * NS + nanosec) * 1e-9
        hist = self.history
        if hist.span and t == hist.span[1]:
            # the newest sample again (repeated while simulated time is held, for late readers)
            self.counts['reference_repeated'] += 1
            return
        if dog.last is not None and not dog.fresh(now) and hist.span and t <= hist.span[1]:
            hist.clear()      # the reference restarted with older stamps (a sim-clock reset)
        try:
            ok = hist.add(t, xy[0], xy[1], vx, vy, since)
        except NonFiniteError:
            ok = False
        if not ok:
            self.counts['reference_rejected'] += 1
            return
        dog.feed(now)
        if self._history_raw is not None:
            fill_in(self, self._history_raw)        # came before the stream's first
        self.lock.retry()
        if self.state != RUNNING:
            self._maybe_start(now)

    def _on_history(self, raw: bytes) -> None:
        fill_in(self, raw)

    def _on_delay(self, raw: bytes) -> None:
        """The predecessor's serialized delay chain ``JointState`` (read by nodes.cdr)."""
        now = self._now()
        self._late(self.delay_dog, now)
        try:
            sec, nanosec, pos, vel = cdr.joint_state(raw)
        except ValueError:
            pos = vel = ()            # malformed: rejected as a short one is
        if len(pos) < 2 or len(vel) < 2:
            self.counts['delay_rejected'] += 1
            return
        tau, s, tau_dot, s_dot = pos[0], pos[1], vel[0], vel[1]
        if not (math.isfinite(tau) and math.isfinite(s) and math.isfinite(tau_dot)
                and math.isfinite(s_dot)) or tau < 0.0:
            self.counts['delay_rejected'] += 1
            return
        self._upstream = DelayInfo(tau, tau_dot, s, s_dot)
        self.lock.on_delay((sec * NS + nanosec) * 1e-9)
        self.delay_dog.feed(now)
        self._after_pred_input(now)

    def publish_zero(self) -> None:
        sec, nanosec = divmod(self._now_ns(), NS) if self.stamped else (0, 0)
        self.cmd_pub.publish(self._encode_cmd(sec, nanosec, 0.0, 0.0))
        self.counts['zero_commands'] += 1

    # ------------------------------------------------------------------ shutdown

    def on_shutdown(self) -> None:
        """Zero command first, then tell the robot behind (status ERROR) so it stops at once
        instead of after its delay timeout; wait (bounded) until both are acknowledged."""
        self.send_shutdown()
        self.wait_shutdown_acked()

    def send_shutdown(self) -> None:
        """The zero command and the ERROR status of :meth:`on_shutdown`, without the wait
        (a host stops all its robots first, then waits for them together)."""
        self.publish_zero()
        self.status_pub.publish(status.shutdown_status(self))

    def wait_shutdown_acked(self) -> None:
        self.cmd_pub.wait_for_all_acked(Duration(seconds=0.5))
        self.status_pub.wait_for_all_acked(Duration(seconds=0.2))
        self.get_logger().info('shut down: zero command sent')


def _follower_node_name(args=None) -> str:
    """``follower_<index>``: several followers get distinct node names."""
    return indexed_node_name(lambda i: contract.robot_node_name(i) if i else FOLLOWER,
                             FOLLOWER, -1, args)


def leader_main(args=None) -> int:
    return run(lambda: RobotNode(LEADER), args, prog=LEADER)


def follower_main(args=None) -> int:
    return run(lambda: RobotNode(FOLLOWER, _follower_node_name(args=args)), args,
               prog=FOLLOWER)


def main(argv=None) -> int:
    """``python -m formation_ros.nodes.robot.node [leader|follower] --ros-args ...``"""
    argv = list(sys.argv if argv is None else argv)
    if len(argv) > 1 and argv[1] in (LEADER, FOLLOWER):
        role = argv.pop(1)
    else:
        role = LEADER
    return (follower_main if role == FOLLOWER else leader_main)(argv)


if __name__ == '__main__':
    sys.exit(main())
