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

Safety (the decisions live in :mod:`formation_ros.core.safety`): every pose is gated (frame,
NaN/Inf, backward/duplicate stamps, impossible jumps) and counted; watchdogs on the own
pose, the predecessor's pose, the reference and the delay chain; the convoy e-stop
(latched); an upstream fault (the predecessor's status is ERROR) stops a follower at once,
so a fault travels down the convoy in one message hop per robot; the proximity guard and
saturation are the agent's. A fault sends zero at once, keeps sending zero every control
period, logs one warning, and pauses the agent (observers and β restart, θ̂ and s kept),
so the robot resumes without a jump when the inputs come back.

Time: the node clock (``use_sim_time`` works) for watchdogs, control steps and the
reference lookup; the mocap header stamps for the velocity observer and the pose gate.
"""
from __future__ import annotations

import math
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from rclpy.duration import Duration
from rclpy.node import Node
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import MultiDOFJointTrajectory

from ... import contract
from ...convert import stamp_to_sec
from ...core.agent import Gains, RobotAgent
from ...core.delay import DelayInfo
from ...core.errors import FormationError, NonFiniteError, ParameterError
from ...core.reference import ReferenceHistory
from ...core.safety import DUPLICATE, FAULT, RUNNING, WAITING, PoseInput, StarvationGuard, Supervisor, Watchdog
from ..estop import EstopRelay
from ..params import ParameterSet, robot_model
from ..runtime import indexed_node_name, repeat_last_while_held, run
from . import status
from .clock_offset import node_clock
from .config import (AGENT_NAMES, FOLLOWER, GAIN_NAMES, LEADER, TIMEOUT_NAMES,  # noqa: F401
                     control_params, robot_params)
from .lockstep import LockStep
from .source_watch import ABSENT, GONE, watch_source
from .telemetry import StepOutputs
from .turn_rate import TurnRateInput, agent_options

#: wall seconds a ready node waits for the latched e-stop state of a publisher it sees
ESTOP_GRACE = 1.0


class RobotNode(Node):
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
            raise ParameterError(
                f"parameter 'index': a follower needs 1 <= index < {len(robots)} "
                f'(len(robots), robots={robots}), got {index}')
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
        self._sim_time = bool(self.get_parameter('use_sim_time').value)
        self._make_inputs(cp, robots, index)
        self.lock = LockStep(self._sim_time, self.history, self.pred,
                             lambda t, stamp, clock_t: self._step(t, stamp, clock_t), self._now)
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
        self.create_timer(self.control_period, self._tick)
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

    # ------------------------------------------------------------------ construction

    def _make_inputs(self, cp: ParameterSet, robots: list[str], index: int) -> None:
        """The pose inputs and watchdogs, and the supervisor that judges them."""
        # wall time: a node that was descheduled takes in its queue before judging its
        # inputs (it must not fault on the samples waiting there)
        self.starving = None if self._sim_time else StarvationGuard(2.0 * self.control_period)
        gate = dict(world_frame=self.world_frame, max_speed=cp['max_speed'],
                    margin=cp['jump_margin'], guard=self.starving)
        self.own = PoseInput('own pose', cp['pose_timeout'], **gate)
        self.ref_dog = Watchdog('reference', cp['reference_timeout'], self.starving)
        dogs = [self.own.watchdog, self.ref_dog]
        self.pred = None
        self.delay_dog = None
        self.others: list[PoseInput] = []
        self._others_xy: list[list[float]] = []     # received positions ahead, mutated in place
        self._other_slot: list[list[float] | None] = []
        if index > 0:
            self.pred_name = robots[index - 1]
            self.pred = PoseInput('predecessor pose', cp['predecessor_timeout'], **gate)
            self.delay_dog = Watchdog('delay chain', cp['delay_timeout'], self.starving)
            dogs += [self.pred.watchdog, self.delay_dog]
            for k in range(2, min(cp['guard_ahead'], index) + 1):
                self.others.append(PoseInput(f'pose of {robots[index - k]}',
                                             cp['predecessor_timeout'], **gate))
                self._other_slot.append(None)
        self.sup = Supervisor(dogs)
        self.state = self.sup.health.state
        self._pred_xy = [0.0, 0.0]
        self._upstream: DelayInfo | None = None
        self.counts = {'steps': 0, 'zero_commands': 0, 'reference_rejected': 0,
                       'reference_repeated': 0, 'delay_rejected': 0, 'control_errors': 0,
                       'estops': 0, 'gain_updates': 0}
        self._logged_rejections: set[tuple[str, str]] = set()
        self._held = False
        self._control_error = False
        self._fault_since: float | None = None
        self._last_own_age = math.nan

    def _make_publishers(self, cp: ParameterSet, name: str) -> None:
        """The command, the per-step outputs, the status and diagnostics; messages are
        preallocated, the hot path only writes their fields."""
        self.stamped = cp['cmd_vel_stamped']
        cmd_topic = contract.robot_topic(cp['cmd_vel_topic'], name)
        if self.stamped:
            self._cmd = TwistStamped()
            self._cmd.header.frame_id = 'base_link'
            self._twist = self._cmd.twist
        else:
            self._cmd = Twist()
            self._twist = self._cmd
        self.cmd_pub = self.create_publisher(type(self._cmd), cmd_topic, contract.RELIABLE_QOS)
        self.outputs = out = StepOutputs(self, name, self.world_frame, cp['telemetry_rate'],
                                         self.control_period)
        # the names outside code reads (the bench harness, tests)
        self.delay_pub, self.est_pub, self.des_pub, self.err_pub = (
            out.delay_pub, out.est_pub, out.des_pub, out.err_pub)
        self._err = out.err
        # latched: a subscriber that comes later (a monitor, the e-stop service) gets it
        self.status_pub = self.create_publisher(
            DiagnosticStatus, contract.robot_topic(contract.STATUS_TOPIC, name), contract.LATCHED_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, contract.DIAGNOSTICS_TOPIC,
                                              contract.RELIABLE_QOS)

    def _make_subscriptions(self, cp: ParameterSet, robots: list[str], index: int,
                            name: str) -> None:
        mocap = cp['mocap_topic']
        sensor = contract.SENSOR_QOS
        self.create_subscription(PoseStamped, contract.robot_topic(mocap, name),
                                 self._on_own_pose, sensor)
        self._ref_sub = self.create_subscription(MultiDOFJointTrajectory, cp['reference_topic'],
                                                 self._on_reference, contract.REFERENCE_QOS)
        self.estop = EstopRelay(self, cp['estop_topic'], cp['estop_state_topic'],
                                self._on_estop)
        if self.pred is not None:
            pred = self.pred_name
            self.create_subscription(PoseStamped, contract.robot_topic(mocap, pred),
                                     self._on_pred_pose, sensor)
            self.create_subscription(JointState, contract.robot_topic(contract.DELAY_TOPIC, pred),
                                     self._on_delay, contract.RELIABLE_QOS)
            self.create_subscription(DiagnosticStatus,
                                     contract.robot_topic(contract.STATUS_TOPIC, pred),
                                     self._on_pred_status, contract.RELIABLE_QOS)
            for k, inp in enumerate(self.others):
                self.create_subscription(
                    PoseStamped, contract.robot_topic(mocap, robots[index - 2 - k]),
                    lambda msg, k=k: self._on_other_pose(k, msg), sensor)
        self._omega_topic = contract.robot_topic(cp['omega_topic'], name)
        self.turn_rate = (TurnRateInput(self, self._omega_topic, cp['omega_type'],
                                        lambda t, w: self.agent.on_omega(t, w), self._now)
                          if self._omega_topic else None)

    # ------------------------------------------------------------------ agent and gains

    def _gains(self, values: dict, s0: float) -> Gains:
        return Gains(**{n: values[n] for n in GAIN_NAMES}, delay_s0=s0)

    def _make_agent(self, values: dict, init_heading: float, s0: float) -> RobotAgent:
        return RobotAgent(self.index, self._gains(values, s0), robot=self.model,
                          delay_form=values['delay_form'],
                          control_period=values['control_period'],
                          init_heading=init_heading,
                          safety_distance=values['safety_distance'],
                          clearance=values['guard_clearance'],
                          **agent_options(values))

    def _check_gains(self, values: dict) -> None:
        self._gains(values, 0.0)     # raises ParameterError naming the gain

    def _rebuild_agent(self, values: dict) -> None:
        """A valid gain update: the running agent takes the new gains in place, keeping
        every observer, β and delay state, so the command neither jumps nor restarts."""
        agent = self.agent
        agent.set_gains(self._gains(values, agent.gains.delay_s0))
        agent.safety_distance = values['safety_distance']
        agent.clearance = values['guard_clearance']
        self.counts['gain_updates'] += 1
        self.get_logger().info('parameters updated: ' + ', '.join(
            f'{n}={values[n]}' for n in AGENT_NAMES))

    def _on_shutdown_param(self, values: dict) -> None:
        """``shutdown:=true`` at run time: stop the robot and end the node, as SIGTERM does
        (:func:`~formation_ros.nodes.runtime.run` sees the request and runs :meth:`on_shutdown`)."""
        if values['shutdown'] and not self.shutdown_requested:
            self.shutdown_requested = True
            self.publish_zero()
            self.get_logger().warning('shutdown requested by parameter: zero command sent, exiting')

    def _apply_timeouts(self, values: dict) -> None:
        self.own.watchdog.timeout = values['pose_timeout']
        self.ref_dog.timeout = values['reference_timeout']
        if self.pred is not None:
            self.pred.watchdog.timeout = values['predecessor_timeout']
            self.delay_dog.timeout = values['delay_timeout']
            for o in self.others:
                o.watchdog.timeout = values['predecessor_timeout']

    def _apply_gate(self, values: dict) -> None:
        for inp in self._pose_inputs():
            inp.gate.max_speed = values['max_speed']
            inp.gate.margin = values['jump_margin']

    def _pose_inputs(self) -> list[PoseInput]:
        return [self.own] + ([self.pred] if self.pred is not None else []) + self.others

    # ------------------------------------------------------------------ hot path

    def _now(self) -> float:
        return self._clock.now().nanoseconds * 1e-9

    def _gate(self, inp: PoseInput, now: float, msg: PoseStamped) -> bool:
        """Offer a pose sample to ``inp``; a rejection is logged once per input and reason."""
        st = msg.header.stamp
        p = msg.pose.position
        if inp.offer(now, st.sec + st.nanosec * 1e-9, p.x, p.y, msg.header.frame_id):
            return True
        reason = inp.gate.last_reason
        if reason == DUPLICATE:
            # a sample again with the same stamp (a held simulator, some mocap drivers):
            # harmless, counted in /diagnostics only
            return False
        if (inp.name, reason) not in self._logged_rejections:
            self._logged_rejections.add((inp.name, reason))
            self.get_logger().warning(
                f'{inp.name}: rejected a sample ({inp.gate.last_detail}); further '
                f"'{reason}' rejections are only counted in /diagnostics")
        return False

    def _on_own_pose(self, msg: PoseStamped) -> None:
        now = self._now()
        own = self.own
        self._late(own.watchdog, now)
        if not self._gate(own, now, msg):
            return
        # the predecessor did not report the held instant in time: step with what we have
        self.lock.flush()
        agent = self.agent
        agent.on_position(own.t, own.x, own.y)
        if self.turn_rate is not None:
            self.turn_rate.on_pose(own.t, now)
        self._own_stamp = msg.header.stamp
        t, stamp = self._step_time(now)
        if agent.due(t):
            self._last_own_age = now - own.t
            self.lock.offer(t, stamp, now)

    def _step_time(self, now: float):
        """The time of a step: the node clock's ``now``; on simulated time the stamp of
        the newest own sample (which may be a clock tick behind or ahead of this node's
        clock), so that a step computes the same whatever the CPU load. On wall time a
        mocap clock that is off from ours must not move the reference lookup."""
        if self._sim_time and self.agent.has_position:
            return self.own.t, self._own_stamp
        return now, None

    def _maybe_start(self, now: float) -> None:
        """The last missing input has arrived: step at once (at the newest own sample)
        rather than at the next sample, so every robot of a simulated convoy starts at
        the instant its inputs are there."""
        if self.state == RUNNING or not self.agent.has_position or not self.sup.ok(now):
            return
        self._judge(now)
        if self.state != RUNNING:
            return
        t, stamp = self._step_time(now)
        if self.agent.due(t) and not self.lock.waits(t):
            self._step(t, stamp, now)

    def _step(self, t: float, stamp, clock_t: float) -> None:
        """The one control step: at step time ``t`` (:meth:`_step_time`; ``stamp`` its
        message form, or None), the inputs judged on the node clock's ``clock_t``."""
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
        tw = self._twist
        tw.linear.x = out.nu
        tw.angular.z = out.omega
        if self.stamped:
            if stamp is None:
                stamp = self._clock.now().to_msg()
            self._cmd.header.stamp = stamp
        self.cmd_pub.publish(self._cmd)
        if stamp is None:
            stamp = self._clock.now().to_msg()
        # after the command: the delay chain, then telemetry, stamped with the step's time
        self.outputs.publish(stamp, out, self.agent.px, self.agent.py)
        self.counts['steps'] += 1
        self._control_error = False
        held = bool(out.held)       # the core reports it as 0/1 (bool or float)
        if held != self._held:
            self._held = held
            if held:
                self.get_logger().warning(
                    f"proximity guard: closer than {self.params['safety_distance']} m to a "
                    'robot ahead, holding at zero')
            else:
                self.get_logger().info('proximity guard released')
            self._publish_status()

    def _on_control_error(self, e: Exception) -> None:
        self.counts['control_errors'] += 1
        self.publish_zero()
        self.agent.pause()
        if not self._control_error:
            self._control_error = True
            self.get_logger().error(f'control step failed ({e}); holding at zero')

    # ------------------------------------------------------------------ other inputs

    def _on_pred_pose(self, msg: PoseStamped) -> None:
        now = self._now()
        pred = self.pred
        self._late(pred.watchdog, now)
        if self._gate(pred, now, msg):
            self._pred_xy[0] = pred.x
            self._pred_xy[1] = pred.y
            self._after_pred_input(now)

    def _after_pred_input(self, now: float) -> None:
        if self.lock.pending is not None:
            self.lock.retry()
        elif self.state != RUNNING:
            self._maybe_start(now)

    def _on_other_pose(self, k: int, msg: PoseStamped) -> None:
        inp = self.others[k]
        if inp.offer(self._now(), stamp_to_sec(msg.header.stamp), msg.pose.position.x,
                     msg.pose.position.y, msg.header.frame_id):
            slot = self._other_slot[k]
            if slot is None:
                slot = self._other_slot[k] = [inp.x, inp.y]
                self._others_xy.append(slot)
            else:
                slot[0] = inp.x
                slot[1] = inp.y

    def _on_reference(self, msg: MultiDOFJointTrajectory) -> None:
        now = self._now()
        dog = self.ref_dog
        self._late(dog, now)
        pts = msg.points
        if not pts or not pts[0].transforms:
            self.counts['reference_rejected'] += 1
            return
        p = pts[0]
        tr = p.transforms[0].translation
        if p.velocities:
            v = p.velocities[0].linear
            vx, vy = v.x, v.y
        else:
            vx = vy = 0.0
        t = stamp_to_sec(msg.header.stamp)
        hist = self.history
        if hist.span and t == hist.span[1]:
            # the newest sample again: the trajectory repeats it while simulated time is
            # held, for a robot whose subscription matched after it went out
            self.counts['reference_repeated'] += 1
            return
        if dog.last is not None and not dog.fresh(now) and hist.span and t <= hist.span[1]:
            hist.clear()      # the reference restarted with older stamps (a sim-clock reset)
        try:
            ok = hist.add(t, tr.x, tr.y, vx, vy)
        except NonFiniteError:
            ok = False
        if not ok:
            self.counts['reference_rejected'] += 1
            return
        dog.feed(now)
        self.lock.retry()
        if self.state != RUNNING:
            self._maybe_start(now)

    def _on_delay(self, msg: JointState) -> None:
        now = self._now()
        self._late(self.delay_dog, now)
        pos, vel = msg.position, msg.velocity
        if len(pos) < 2 or len(vel) < 2:
            self.counts['delay_rejected'] += 1
            return
        tau, s, tau_dot, s_dot = pos[0], pos[1], vel[0], vel[1]
        if not (math.isfinite(tau) and math.isfinite(s) and math.isfinite(tau_dot)
                and math.isfinite(s_dot)) or tau < 0.0:
            self.counts['delay_rejected'] += 1
            return
        self._upstream = DelayInfo(tau, tau_dot, s, s_dot)
        self.lock.on_delay(stamp_to_sec(msg.header.stamp))
        self.delay_dog.feed(now)
        self._after_pred_input(now)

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

    # ------------------------------------------------------------------ health

    def _tick(self) -> None:
        now = self._now()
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

    def publish_zero(self) -> None:
        tw = self._twist
        tw.linear.x = 0.0
        tw.angular.z = 0.0
        if self.stamped:
            self._cmd.header.stamp = self._clock.now().to_msg()
        self.cmd_pub.publish(self._cmd)
        self.counts['zero_commands'] += 1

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
