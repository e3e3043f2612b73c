"""How a robot node is built and reconfigured: its inputs and watchdogs, publishers and
subscriptions, the core agent, and the runtime parameter updates (a mixin of
:class:`~.node.RobotNode`)."""
from __future__ import annotations

import math

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import MultiDOFJointTrajectory

from ... import contract
from ...core.agent import Gains, RobotAgent
from ...core.delay import DelayInfo
from ...core.safety import PoseInput, StarvationGuard, Supervisor, Watchdog
from .. import cdr
from ..estop import EstopRelay
from ..params import ParameterSet
from .config import AGENT_NAMES, GAIN_NAMES
from .telemetry import StepOutputs
from .turn_rate import TurnRateInput, agent_options


class Wiring:
    """The construction half of :class:`~.node.RobotNode`."""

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
        self._waiting = False     # the reference history does not reach t − τ yet
        self._rechecks = 0        # held steps run by RobotNode._recheck_held
        self._history_done = False    # the reference history's fill-in reached the stream
        self._history_raw = None      # one that came before the stream's first sample
        self._control_error = False
        self._fault_since: float | None = None
        self._last_own_age = math.nan

    def _make_publishers(self, cp: ParameterSet, name: str) -> None:
        """The command, the per-step outputs, the status and diagnostics; the command and
        delay chain are serialized directly, the other messages preallocated."""
        self.stamped = cp['cmd_vel_stamped']
        cmd_topic = contract.robot_topic(cp['cmd_vel_topic'], name)
        # the command goes out serialized (nodes.cdr): no message object per step
        self._encode_cmd = cdr.TwistWriter(self.stamped, 'base_link').encode
        self.cmd_pub = self.create_publisher(TwistStamped if self.stamped else Twist, cmd_topic,
                                             contract.RELIABLE_QOS)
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
        # mocap poses serialized: nodes.cdr reads the fields a step needs, no message built
        self.create_subscription(PoseStamped, contract.robot_topic(mocap, name),
                                 self._on_own_pose, sensor, raw=True)
        self._ref_sub = self.create_subscription(MultiDOFJointTrajectory, cp['reference_topic'],
                                                 self._on_reference, contract.REFERENCE_QOS,
                                                 raw=True)
        self.estop = EstopRelay(self, cp['estop_topic'], cp['estop_state_topic'],
                                self._on_estop)
        if self.pred is not None:
            pred = self.pred_name
            self.create_subscription(MultiDOFJointTrajectory, cp['history_topic'],
                                     self._on_history, contract.LATCHED_QOS, raw=True)
            self.create_subscription(PoseStamped, contract.robot_topic(mocap, pred),
                                     self._on_pred_pose, sensor, raw=True)
            self.create_subscription(JointState, contract.robot_topic(contract.DELAY_TOPIC, pred),
                                     self._on_delay, contract.RELIABLE_QOS, raw=True)
            self.create_subscription(DiagnosticStatus,
                                     contract.robot_topic(contract.STATUS_TOPIC, pred),
                                     self._on_pred_status, contract.RELIABLE_QOS)
            for k, inp in enumerate(self.others):
                self.create_subscription(
                    PoseStamped, contract.robot_topic(mocap, robots[index - 2 - k]),
                    lambda raw, k=k: self._on_other_pose(k, raw), sensor, raw=True)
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
            wake = getattr(self, 'wake_spin', None)     # run_nodes: end its spin slice now
            if wake is not None:
                wake()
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
