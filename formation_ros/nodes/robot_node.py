"""``leader`` and ``follower``: one robot of the convoy (issue 3) and its safety (issue 5).

One class, :class:`RobotNode`, for both roles; they differ only where the paper does (the
core :class:`~formation_ros.core.agent.RobotAgent` runs the delay (19) for index ≥ 1):

- the leader (index 0) tracks ``x_d(t)`` and publishes an all-zero delay;
- follower j reads robot j−1's mocap pose, its delay (``/<pred>/delay``) and its status,
  tracks ``x_d(t − τ_j)`` and publishes its own delay for follower j+1.

Control is event driven: each accepted own mocap sample goes to the agent and, if a step is
due and every input is fresh, the command is computed and published in the same callback
(the lowest mocap-to-command latency). A timer at the control rate runs the watchdogs and
keeps publishing zero while the robot is waiting or in fault.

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

import dataclasses
import math
import sys
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped, Vector3Stamped
from rclpy.duration import Duration
from rclpy.node import Node
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import MultiDOFJointTrajectory

from ..core.agent import Gains, RobotAgent
from ..core.delay import DELAY_FORMS, DelayInfo
from ..core.errors import FormationError, NonFiniteError, ParameterError
from ..core.reference import ReferenceHistory
from ..core.robot import PRESETS, preset
from ..core.safety import (DUPLICATE, FAULT, REASONS, RUNNING, WAITING, PoseInput,
                           StarvationGuard, Supervisor, Watchdog)
from ..bag.topics import ESTOP_STATE_TOPIC, ESTOP_TOPIC
from .clock_offset import node_clock
from .common import (LATCHED_QOS, RELIABLE_QOS, REFERENCE_QOS, SENSOR_QOS, Param,
                     ParameterSet, any_number, index_from_args, int_at_least, name_list,
                     non_negative, one_of, positive, repeat_while_held, run,
                     stamp_to_sec)
from .source_watch import ABSENT, GONE, watch_source
from .estop import EstopRelay, status_values
from .turn_rate import TurnRateInput, agent_options, turn_rate_params

LEADER = "leader"
FOLLOWER = "follower"

#: Gains that can be changed at runtime (a valid update rebuilds the agent atomically).
GAIN_NAMES = ("k_a", "k_eta", "k_beta", "k_o", "lambda_c", "kappa", "zeta",
              "delay_a", "delay_b", "delay_gamma")
GAIN_HI = 1e4
GAIN_DOC = {
    "k_a": "attitude observer gain k_a of (8), > 0",
    "k_eta": "position loop K_eta = k_eta I of (21)/(22a), > 0",
    "k_beta": "auxiliary state K_beta = k_beta I of (21)/(22a), > 0",
    "k_o": "attitude loop gain k_o of (22b)/(24b), > 0 (not in the paper's Table 1)",
    "lambda_c": "dirty-derivative cutoff lambda of (23) [rad/s], > 0",
    "kappa": "velocity observer kappa of (28), > 0",
    "zeta": "velocity observer zeta of (28), > 0",
    "delay_a": "delay dynamics a of (19) (3 circle, 5 lemniscate), > 0",
    "delay_b": "delay dynamics b of (19) [m], > 0",
    "delay_gamma": "delay dynamics gamma of (19) [1/s], > 0",
}
SAFETY_MARGIN = 0.03     # default safety distance = body diameter + this [m]

#: wall seconds a ready node waits for the latched e-stop state of a publisher it sees
ESTOP_GRACE = 1.0

_LEVEL = {RUNNING: DiagnosticStatus.OK, WAITING: DiagnosticStatus.WARN,
          FAULT: DiagnosticStatus.ERROR}


def robot_params(role: str) -> list[Param]:
    """Parameters fixed for the node's life: who the robot is and what it is."""
    return [
        Param("robots", ["khepera0", "khepera1", "khepera2"],
              "mocap rigid-body names in convoy order; robots[0] leads", name_list,
              read_only=True),
        Param("index", 0 if role == LEADER else -1,
              "this robot's place in robots (0 = leader; a follower needs -p index:=j, j >= 1)",
              int_at_least(-2**31), read_only=True),
        Param("robot_model", "khepera3", "robot preset: wheel-speed limits and body size",
              one_of(*sorted(PRESETS)), read_only=True),
        Param("max_wheel_speed", 0.0, "top wheel rim speed [m/s]; 0 = the robot_model's",
              non_negative, lo=0.0, hi=100.0, read_only=True),
        Param("axle_length", 0.0, "wheel separation [m]; 0 = the robot_model's",
              non_negative, lo=0.0, hi=10.0, read_only=True),
        Param("body_diameter", 0.0, "robot body diameter [m]; 0 = the robot_model's",
              non_negative, lo=0.0, hi=10.0, read_only=True),
    ]


def control_params(body_diameter: float) -> list[Param]:
    """Gains, timing, safety and topic parameters."""
    g = Gains()
    gains = [Param(n, float(getattr(g, n)), GAIN_DOC[n], positive, lo=0.0, hi=GAIN_HI)
             for n in GAIN_NAMES]
    return gains + [
        Param("delay_s0", g.delay_s0, "initial delay state s_j(0) >= 0 [s]", non_negative,
              lo=0.0, hi=GAIN_HI, read_only=True),
        Param("delay_form", "chain", "chain: tau_j = tau_{j-1} + s_j; paper: tau_j = s_j + s_{j-1}",
              one_of(*DELAY_FORMS), read_only=True),
        Param("control_period", 0.02, "control period [s] (the paper's 20 ms)", positive,
              lo=0.001, hi=1.0, read_only=True),
        Param("init_heading", 0.0, "initial attitude estimate theta_hat(0) [rad]", any_number,
              read_only=True),
        Param("world_frame", "world", "frame_id every mocap pose must carry",
              read_only=True),
        Param("history_duration", 300.0,
              "seconds of reference kept (must exceed the largest delay tau)", positive,
              lo=1.0, hi=86400.0, read_only=True),
        # safety (issue 5)
        Param("pose_timeout", 0.2, "own mocap pose watchdog [s]", positive, lo=0.0, hi=60.0),
        Param("predecessor_timeout", 0.2, "predecessor's mocap pose watchdog [s]", positive,
              lo=0.0, hi=60.0),
        Param("reference_timeout", 0.25, "reference watchdog [s]", positive, lo=0.0, hi=60.0),
        Param("delay_timeout", 0.25, "delay-chain watchdog (predecessor's delay) [s]",
              positive, lo=0.0, hi=60.0),
        Param("max_speed", 1.0, "pose gate: fastest credible robot speed [m/s]", positive,
              lo=0.0, hi=100.0),
        Param("jump_margin", 0.05, "pose gate: jump allowance on top of max_speed*dt [m]",
              non_negative, lo=0.0, hi=100.0),
        Param("safety_distance", round(body_diameter + SAFETY_MARGIN, 6),
              "proximity guard: a follower closer than this to a robot ahead is held at "
              "zero [m]; 0 = off; default body diameter + 0.03", non_negative, lo=0.0,
              hi=100.0),
        Param("guard_clearance", 0.02,
              "proximity guard hysteresis: released beyond safety_distance + this [m]",
              non_negative, lo=0.0, hi=100.0),
        Param("shutdown", False, "set true at run time to stop the robot (zero command) and "
              "end the node, as SIGTERM does"),
        Param("guard_ahead", 3, "robots ahead the proximity guard watches (1 = predecessor)",
              int_at_least(1), lo=1, hi=1000, read_only=True),
        Param("telemetry_rate", 0.0, "rate of estimated_pose, desired_pose and "
              "tracking_error [Hz], each only while it has a subscriber; 0 = every control "
              "step (the command and the delay chain always go out every step)",
              non_negative, lo=0.0, hi=1000.0, read_only=True),
        # topics
        Param("cmd_vel_stamped", False, "publish geometry_msgs/TwistStamped, not Twist",
              read_only=True),
        Param("mocap_topic", "/vrpn_mocap/{name}/pose", "mocap pose topic; {name} = robot name",
              read_only=True),
        Param("cmd_vel_topic", "/{name}/cmd_vel", "velocity command topic", read_only=True),
        Param("reference_topic", "/formation/reference", "leader's desired trajectory",
              read_only=True),
        Param("estop_topic", ESTOP_TOPIC, "convoy e-stop command (std_msgs/Bool; "
              "subscribed reliable + volatile: any publisher matches)", read_only=True),
        Param("estop_state_topic", ESTOP_STATE_TOPIC, "e-stop state every node passes on "
              "(latched; docs/interfaces.md)", read_only=True),
        Param("estop_required", False, "never move before the e-stop state is known (a "
              "command or a passed-on state, e.g. a release): for a convoy whose e-stop "
              "publisher always runs", read_only=True),
    ] + turn_rate_params()


def _quat_z(msg_q, theta: float) -> None:
    msg_q.x = 0.0
    msg_q.y = 0.0
    msg_q.z = math.sin(0.5 * theta)
    msg_q.w = math.cos(0.5 * theta)


class RobotNode(Node):
    """One robot: ``role`` is :data:`LEADER` (index 0) or :data:`FOLLOWER` (index ≥ 1)."""

    def __init__(self, role: str, node_name: str | None = None, **kwargs):
        if role not in (LEADER, FOLLOWER):
            raise ValueError(f"role must be {LEADER!r} or {FOLLOWER!r}")
        super().__init__(node_name or role, **kwargs)
        self.role = role
        rp = ParameterSet(self, robot_params(role))
        robots, index = rp["robots"], rp["index"]
        if role == LEADER and index != 0:
            raise ParameterError(f"parameter 'index': the leader is robot 0, got {index} "
                                 "(run 'follower' for index >= 1)")
        if role == FOLLOWER and index == -1:
            raise ParameterError("parameter 'index': not given; run a follower with "
                                 f"-p index:=j, 1 <= j < {len(robots)} (robots={robots})")
        if role == FOLLOWER and not 1 <= index < len(robots):
            raise ParameterError(
                f"parameter 'index': a follower needs 1 <= index < {len(robots)} "
                f"(len(robots), robots={robots}), got {index}")
        self.index = index
        self.robots = robots
        self.name_ = robots[index]
        model = preset(rp["robot_model"])
        over = {k: rp[k] for k in ("max_wheel_speed", "axle_length", "body_diameter") if rp[k] > 0}
        self.model = dataclasses.replace(model, **over) if over else model

        self.params = cp = ParameterSet(self, control_params(self.model.body_diameter))
        self.control_period = cp["control_period"]
        rate = cp["telemetry_rate"]
        #: telemetry every k-th step (1 = every step)
        self._telemetry_every = (max(1, round(1.0 / (rate * self.control_period)))
                                 if rate > 0 else 1)
        self._telemetry_k = self._telemetry_every - 1     # the first step publishes
        self.world_frame = cp["world_frame"]
        self.agent = self._make_agent(cp.values, init_heading=cp["init_heading"],
                                      s0=cp["delay_s0"])
        self.history = ReferenceHistory(cp["history_duration"])

        # ---- inputs and their watchdogs
        # wall time: a node that was descheduled takes in its queue before judging its
        # inputs (it must not fault on the samples waiting there)
        self.starving = (None if self.get_parameter("use_sim_time").value
                         else StarvationGuard(2.0 * self.control_period))
        gate = dict(world_frame=self.world_frame, max_speed=cp["max_speed"],
                    margin=cp["jump_margin"], guard=self.starving)
        self.own = PoseInput("own pose", cp["pose_timeout"], **gate)
        self.ref_dog = Watchdog("reference", cp["reference_timeout"], self.starving)
        dogs = [self.own.watchdog, self.ref_dog]
        self.pred = None
        self.delay_dog = None
        self.others: list[PoseInput] = []
        self._others_xy: list[list[float]] = []     # received positions ahead, mutated in place
        self._other_slot: list[list[float] | None] = []
        if index > 0:
            self.pred_name = robots[index - 1]
            self.pred = PoseInput("predecessor pose", cp["predecessor_timeout"], **gate)
            self.delay_dog = Watchdog("delay chain", cp["delay_timeout"], self.starving)
            dogs += [self.pred.watchdog, self.delay_dog]
            for k in range(2, min(cp["guard_ahead"], index) + 1):
                self.others.append(PoseInput(f"pose of {robots[index - k]}",
                                             cp["predecessor_timeout"], **gate))
                self._other_slot.append(None)
        self.sup = Supervisor(dogs)
        self.state = self.sup.health.state
        self._pred_xy = [0.0, 0.0]
        self._upstream: DelayInfo | None = None
        self.counts = {"steps": 0, "zero_commands": 0, "reference_rejected": 0,
                       "reference_repeated": 0, "delay_rejected": 0, "control_errors": 0, "estops": 0,
                       "gain_updates": 0}
        self._logged_rejections: set[tuple[str, str]] = set()
        self._held = False
        self._control_error = False
        self._fault_since: float | None = None
        self._last_own_age = math.nan

        # ---- publishers (messages preallocated; the hot path only writes fields)
        name = self.name_
        self.stamped = cp["cmd_vel_stamped"]
        cmd_topic = cp["cmd_vel_topic"].format(name=name)
        if self.stamped:
            self._cmd = TwistStamped()
            self._cmd.header.frame_id = "base_link"
            self._twist = self._cmd.twist
            self.cmd_pub = self.create_publisher(TwistStamped, cmd_topic, RELIABLE_QOS)
        else:
            self._cmd = Twist()
            self._twist = self._cmd
            self.cmd_pub = self.create_publisher(Twist, cmd_topic, RELIABLE_QOS)
        self._delay_msg = JointState(name=["tau", "s"], position=[0.0, 0.0],
                                     velocity=[0.0, 0.0])
        self.delay_pub = self.create_publisher(JointState, f"/{name}/delay", RELIABLE_QOS)
        self._est = PoseStamped()
        self._est.header.frame_id = self.world_frame
        self._des = PoseStamped()
        self._des.header.frame_id = self.world_frame
        self._err = Vector3Stamped()
        self._err.header.frame_id = self.world_frame
        self.est_pub = self.create_publisher(PoseStamped, f"/{name}/estimated_pose", RELIABLE_QOS)
        self.des_pub = self.create_publisher(PoseStamped, f"/{name}/desired_pose", RELIABLE_QOS)
        self.err_pub = self.create_publisher(Vector3Stamped, f"/{name}/tracking_error",
                                             RELIABLE_QOS)
        # latched: a subscriber that comes later (a monitor, the e-stop service) gets it
        self.status_pub = self.create_publisher(DiagnosticStatus, f"/{name}/status", LATCHED_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", RELIABLE_QOS)

        # ---- subscriptions
        mocap = cp["mocap_topic"]
        self.create_subscription(PoseStamped, mocap.format(name=name), self._on_own_pose,
                                 SENSOR_QOS)
        self._ref_sub = self.create_subscription(MultiDOFJointTrajectory, cp["reference_topic"],
                                                 self._on_reference, REFERENCE_QOS)
        self.estop = EstopRelay(self, cp["estop_topic"], cp["estop_state_topic"],
                                self._on_estop)
        if self.pred is not None:
            self.create_subscription(PoseStamped, mocap.format(name=self.pred_name),
                                     self._on_pred_pose, SENSOR_QOS)
            self.create_subscription(JointState, f"/{self.pred_name}/delay", self._on_delay,
                                     RELIABLE_QOS)
            self.create_subscription(DiagnosticStatus, f"/{self.pred_name}/status",
                                     self._on_pred_status, RELIABLE_QOS)
            for k, inp in enumerate(self.others):
                self.create_subscription(
                    PoseStamped, mocap.format(name=robots[index - 2 - k]),
                    lambda msg, k=k: self._on_other_pose(k, msg), SENSOR_QOS)

        omega_topic = cp["omega_topic"].format(name=name)
        self.turn_rate = (TurnRateInput(self, omega_topic, cp["omega_type"],
                                        lambda t, w: self.agent.on_omega(t, w), self._now)
                          if omega_topic else None)

        # ---- runtime parameter updates
        cp.on_change(GAIN_NAMES + ("safety_distance", "guard_clearance"), self._rebuild_agent,
                     validate=self._check_gains)
        cp.on_change(("pose_timeout", "predecessor_timeout", "reference_timeout",
                      "delay_timeout"), self._apply_timeouts)
        cp.on_change(("max_speed", "jump_margin"), self._apply_gate)
        cp.on_change(("shutdown",), self._on_shutdown_param)
        self.shutdown_requested = False

        self._clock = node_clock(self)   # its own clock (offset only in multi-host tests)
        self._sim_time = bool(self.get_parameter("use_sim_time").value)
        self._own_stamp = None
        self._upstream_t = -math.inf        # stamp of the newest delay-chain message
        self._pred_running = False          # the predecessor's last status said running
        self._pred_heard = False            # ... and it has said anything yet
        self._pending: tuple | None = None  # a due step waiting for the predecessor
        self._estop_wait_since: float | None = None
        # simulated time held: the newest step's outputs again (delay chain and telemetry,
        # not the command), for a subscriber that matched after they went out: a follower,
        # or a lock-step clock and monitor that wait for this step before the next one
        repeat_while_held(self, self._repeat_step)
        self._estop_required = bool(cp["estop_required"])
        self.create_timer(self.control_period, self._tick)
        self.create_timer(1.0, self._publish_diagnostics)
        self._source_note: str | None = None    # the reference never had a publisher
        watch_source(self, self._ref_sub, self._on_source,
                     heard=lambda: self.ref_dog.last is not None)
        model_desc = self.model.name + (f" with {', '.join(over)} from parameters" if over else "")
        self.get_logger().info(
            f"{role} robot {index} '{name}' ({model_desc}, max wheel speed "
            f"{self.model.max_wheel_speed} m/s, safety distance {cp['safety_distance']} m): "
            f"mocap {mocap.format(name=name)} -> {cmd_topic}; heading: {cp['attitude_observer']}"
            f" observer, omega {omega_topic or 'commanded'}"
            + (f"; follows '{self.pred_name}'" if self.pred is not None else ""))
        self._publish_status()

    # ------------------------------------------------------------------ agent and gains

    def _gains(self, values: dict, s0: float) -> Gains:
        return Gains(**{n: values[n] for n in GAIN_NAMES}, delay_s0=s0)

    def _make_agent(self, values: dict, init_heading: float, s0: float) -> RobotAgent:
        return RobotAgent(self.index, self._gains(values, s0), robot=self.model,
                          delay_form=values["delay_form"],
                          control_period=values["control_period"],
                          init_heading=init_heading,
                          safety_distance=values["safety_distance"],
                          clearance=values["guard_clearance"],
                          **agent_options(values))

    def _check_gains(self, values: dict) -> None:
        self._gains(values, 0.0)     # raises ParameterError naming the gain

    def _rebuild_agent(self, values: dict) -> None:
        """A valid gain update: the running agent takes the new gains in place, keeping
        every observer, β and delay state, so the command neither jumps nor restarts."""
        agent = self.agent
        agent.set_gains(self._gains(values, agent.gains.delay_s0))
        agent.safety_distance = values["safety_distance"]
        agent.clearance = values["guard_clearance"]
        self.counts["gain_updates"] += 1
        self.get_logger().info("parameters updated: " + ", ".join(
            f"{n}={values[n]}" for n in GAIN_NAMES + ("safety_distance", "guard_clearance")))

    def _on_shutdown_param(self, values: dict) -> None:
        """``shutdown:=true`` at run time: stop the robot and end the node, as SIGTERM does
        (:func:`common.run` sees the request and runs :meth:`on_shutdown`)."""
        if values["shutdown"] and not self.shutdown_requested:
            self.shutdown_requested = True
            self.publish_zero()
            self.get_logger().warning("shutdown requested by parameter: zero command sent, exiting")

    def _apply_timeouts(self, values: dict) -> None:
        self.own.watchdog.timeout = values["pose_timeout"]
        self.ref_dog.timeout = values["reference_timeout"]
        if self.pred is not None:
            self.pred.watchdog.timeout = values["predecessor_timeout"]
            self.delay_dog.timeout = values["delay_timeout"]
            for o in self.others:
                o.watchdog.timeout = values["predecessor_timeout"]

    def _apply_gate(self, values: dict) -> None:
        for inp in self._pose_inputs():
            inp.gate.max_speed = values["max_speed"]
            inp.gate.margin = values["jump_margin"]

    def _pose_inputs(self) -> list[PoseInput]:
        return [self.own] + ([self.pred] if self.pred is not None else []) + self.others

    # ------------------------------------------------------------------ hot path

    def _now(self) -> float:
        return self._clock.now().nanoseconds * 1e-9

    def _gate(self, inp: PoseInput, now: float, msg: PoseStamped) -> bool:
        if self.state == RUNNING and not inp.watchdog.fresh(now):
            self._update_health(now)          # a late sample: the stale spell counts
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
                f"{inp.name}: rejected a sample ({inp.gate.last_detail}); further "
                f"'{reason}' rejections are only counted in /diagnostics")
        return False

    def _on_own_pose(self, msg: PoseStamped) -> None:
        now = self._now()
        if not self._gate(self.own, now, msg):
            return
        if self._pending is not None:
            # the predecessor did not report this instant in time: step with what we have
            self._run_pending()
        own = self.own
        agent = self.agent
        agent.on_position(own.t, own.x, own.y)
        if self.turn_rate is not None:
            self.turn_rate.on_pose(own.t, now)
        self._own_stamp = msg.header.stamp
        t, stamp = self._step_time(now)
        if agent.due(t):
            self._last_own_age = now - own.t
            if self._wait_for_predecessor(t):
                self._pending = (t, stamp)
                return
            self._control(t, stamp, now)

    def _step_time(self, now: float):
        """The time of a step: the node clock's ``now``; on simulated time the stamp of
        the newest own sample (which may be a clock tick behind or ahead of this node's
        clock), so that a step computes the same whatever the CPU load. On wall time a
        mocap clock that is off from ours must not move the reference lookup."""
        if self._sim_time and self.agent.has_position:
            return self.own.t, self._own_stamp
        return now, None

    def _wait_for_predecessor(self, t: float) -> bool:
        """Simulated time: a robot steps at ``t`` only once it has the reference of that
        instant, and a follower also its predecessor's position and delay of it, as the
        offline simulation does (on wall time it takes the newest it has: waiting would
        add the sources' latency to its own)."""
        if not self._sim_time:
            return False
        span = self.history.span
        if span is None or span[1] < t - 1e-4:
            return True
        if self.pred is None or (self._pred_heard and not self._pred_running):
            return False      # (a status not heard yet, across hosts, is no reason not to)
        return not self._pred_ready(t)

    def _pred_ready(self, t: float) -> bool:
        eps = 1e-4
        return self.pred.t >= t - eps and self._upstream_t >= t - eps

    def _repeat_step(self) -> None:
        if self.counts["steps"]:
            self.delay_pub.publish(self._delay_msg)
            self.est_pub.publish(self._est)
            self.des_pub.publish(self._des)
            self.err_pub.publish(self._err)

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

    def _run_pending(self) -> None:
        t, stamp = self._pending
        self._pending = None
        self._control(t, stamp)

    def _maybe_start(self, now: float) -> None:
        """The last missing input has arrived: step at once (at the newest own sample)
        rather than at the next sample, so every robot of a simulated convoy starts at
        the instant its inputs are there."""
        if self.state == RUNNING or not self.agent.has_position or not self.sup.ok(now):
            return
        self._update_health(now)
        if self.state != RUNNING:
            return
        t, stamp = self._step_time(now)
        if self.agent.due(t) and not self._wait_for_predecessor(t):
            self._control(t, stamp, now)

    def _control(self, now: float, stamp=None, clock_now: float | None = None) -> None:
        """One step at time ``now`` (see :meth:`_step_time`); ``stamp`` its message form,
        if at hand. The watchdogs are judged on the node clock, ``clock_now`` (read here
        if not given)."""
        if clock_now is None:
            clock_now = self._now()
        if self.state != RUNNING or not self.sup.ok(clock_now):
            self._update_health(clock_now)
            if self.state != RUNNING:
                return
        try:
            out = self.agent.step(now, self.history, self._pred_xy, self._upstream,
                                  self._others_xy)
        except (FormationError, LookupError) as e:
            self._on_control_error(now, e)
            return
        tw = self._twist
        tw.linear.x = out.nu
        tw.angular.z = out.omega
        if self.stamped:
            if stamp is None:
                stamp = self._clock.now().to_msg()
            self._cmd.header.stamp = stamp
        self.cmd_pub.publish(self._cmd)
        # --- after the command: the delay chain, then the visualisation topics, stamped
        # with the step's time
        if stamp is None:
            stamp = self._clock.now().to_msg()
        d = out.delay
        dm = self._delay_msg
        dm.header.stamp = stamp
        dm.position[0] = d.tau
        dm.position[1] = d.s
        dm.velocity[0] = d.tau_dot
        dm.velocity[1] = d.s_dot
        self.delay_pub.publish(dm)
        err = self._err
        err.header.stamp = stamp
        err.vector.x = out.err_x
        err.vector.y = out.err_y
        err.vector.z = math.hypot(out.err_x, out.err_y)
        self._telemetry_k += 1
        if self._telemetry_k >= self._telemetry_every:
            # at telemetry_rate, and only to a topic someone subscribes to (a count is
            # ~1 us, a publish ~9 us even to nobody)
            self._telemetry_k = 0
            est = self._est
            est.header.stamp = stamp
            est.pose.position.x = self.agent.px
            est.pose.position.y = self.agent.py
            _quat_z(est.pose.orientation, out.theta_hat)
            if self.est_pub.get_subscription_count():
                self.est_pub.publish(est)
            des = self._des
            des.header.stamp = stamp
            des.pose.position.x = out.ref_x
            des.pose.position.y = out.ref_y
            _quat_z(des.pose.orientation, out.theta_d)
            if self.des_pub.get_subscription_count():
                self.des_pub.publish(des)
            if self.err_pub.get_subscription_count():
                self.err_pub.publish(err)
        self.counts["steps"] += 1
        self._control_error = False
        held = bool(out.held)       # the core reports it as 0/1 (bool or float)
        if held != self._held:
            self._held = held
            if held:
                self.get_logger().warning(
                    f"proximity guard: closer than {self.params['safety_distance']} m to a "
                    "robot ahead, holding at zero")
            else:
                self.get_logger().info("proximity guard released")
            self._publish_status()

    def _on_control_error(self, now: float, e: Exception) -> None:
        self.counts["control_errors"] += 1
        self.publish_zero()
        self.agent.pause()
        if not self._control_error:
            self._control_error = True
            self.get_logger().error(f"control step failed ({e}); holding at zero")

    # ------------------------------------------------------------------ other inputs

    def _on_pred_pose(self, msg: PoseStamped) -> None:
        now = self._now()
        if self._gate(self.pred, now, msg):
            self._pred_xy[0] = self.pred.x
            self._pred_xy[1] = self.pred.y
            self._after_pred_input(now)

    def _after_pred_input(self, now: float) -> None:
        p = self._pending
        if p is not None:
            if not self._wait_for_predecessor(p[0]):
                self._run_pending()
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
        if self.state == RUNNING and not dog.fresh(now):
            self._update_health(now)
        pts = msg.points
        if not pts or not pts[0].transforms:
            self.counts["reference_rejected"] += 1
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
            self.counts["reference_repeated"] += 1
            return
        if dog.last is not None and not dog.fresh(now) and hist.span and t <= hist.span[1]:
            hist.clear()      # the reference restarted with older stamps (a sim-clock reset)
        try:
            ok = hist.add(t, tr.x, tr.y, vx, vy)
        except NonFiniteError:
            ok = False
        if not ok:
            self.counts["reference_rejected"] += 1
            return
        dog.feed(now)
        p = self._pending
        if p is not None and not self._wait_for_predecessor(p[0]):
            self._run_pending()
        if self.state != RUNNING:
            self._maybe_start(now)

    def _on_delay(self, msg: JointState) -> None:
        now = self._now()
        if self.state == RUNNING and not self.delay_dog.fresh(now):
            self._update_health(now)
        pos, vel = msg.position, msg.velocity
        if len(pos) < 2 or len(vel) < 2:
            self.counts["delay_rejected"] += 1
            return
        tau, s, tau_dot, s_dot = pos[0], pos[1], vel[0], vel[1]
        if not (math.isfinite(tau) and math.isfinite(s) and math.isfinite(tau_dot)
                and math.isfinite(s_dot)) or tau < 0.0:
            self.counts["delay_rejected"] += 1
            return
        self._upstream = DelayInfo(tau, tau_dot, s, s_dot)
        self._upstream_t = stamp_to_sec(msg.header.stamp)
        self.delay_dog.feed(now)
        self._after_pred_input(now)

    def _on_pred_status(self, msg: DiagnosticStatus) -> None:
        self._pred_heard = True
        self._pred_running = msg.message.startswith("running")
        if not self._pred_running and self._pending is not None:
            self._run_pending()
        if msg.level == DiagnosticStatus.ERROR:
            # a stable reason (not the predecessor's changing text): one warning per fault
            self.sup.raise_flag("upstream", f"{self.pred_name} in fault")
        else:
            self.sup.clear_flag("upstream")
        self._update_health(self._now())

    def _on_source(self, kind: str | None, text: str | None) -> None:
        """The reference's publisher went away (a fault: zero command, status ERROR, one
        log line) or never came (zero command, a note on the waiting status, one warning);
        see :mod:`.source_watch`. Called on wall time: simulated time may be held."""
        was_absent, self._source_note = self._source_note, (text if kind == ABSENT else None)
        if kind == GONE:
            self.sup.raise_flag("source", text)
        else:
            self.sup.clear_flag("source")
            if kind == ABSENT:
                self.get_logger().warning(f"{text}; robot held at zero")
            elif was_absent:
                self.get_logger().info("the reference has a publisher now")
        self._update_health(self._now())
        if self.state != RUNNING:
            self.publish_zero()
            self._publish_status()

    def _on_estop(self, engaged: bool) -> None:
        """The convoy e-stop state changed (:class:`~.estop.EstopRelay`): stop at once."""
        if engaged:
            if "estop" not in self.sup.flags:
                self.counts["estops"] += 1
            self.sup.raise_flag("estop", "e-stop engaged")
        else:
            self.sup.clear_flag("estop")
        self._update_health(self._now())
        self._publish_status()          # the acknowledgement, even if the state is unchanged

    # ------------------------------------------------------------------ watchdogs

    def _tick(self) -> None:
        now = self._now()
        self._update_health(now)
        if self.state != RUNNING:
            self.publish_zero()

    def _update_health(self, now: float) -> None:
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
            log.info("running" + (f" again after {now - since:.2f} s" if since is not None
                                  and was == FAULT else ""))

    def _stale_detail(self, now: float) -> str:
        ages = [f"{w.name} {w.age(now):.2f} s old" for w in self.sup.watchdogs
                if w.last is not None and not w.fresh(now)]
        return f" ({'; '.join(ages)})" if ages else ""

    def publish_zero(self) -> None:
        tw = self._twist
        tw.linear.x = 0.0
        tw.angular.z = 0.0
        if self.stamped:
            self._cmd.header.stamp = self._clock.now().to_msg()
        self.cmd_pub.publish(self._cmd)
        self.counts["zero_commands"] += 1

    # ------------------------------------------------------------------ status

    def _status(self) -> DiagnosticStatus:
        h = self.sup.health
        level = _LEVEL[h.state]
        msg = h.message
        if h.state == RUNNING and self._held:
            level = DiagnosticStatus.WARN
            msg = "running: held by the proximity guard"
        elif h.state == WAITING and self._source_note:
            msg = f"{msg}; {self._source_note}"
        return DiagnosticStatus(level=level, name=self.get_fully_qualified_name(),
                                message=msg, hardware_id=self.name_,
                                values=status_values(self.estop.latch))

    def _publish_status(self) -> None:
        self.status_pub.publish(self._status())

    def diagnostic_values(self) -> dict[str, str]:
        now = self._now()
        v = {"state": self.sup.health.state, "faults": str(self.sup.faults),
             "estop": str("estop" in self.sup.flags).lower(),
             "estop_generation": str(self.estop.latch.generation),
             "held": str(self._held).lower()}
        v.update({k: str(c) for k, c in self.counts.items()})
        for inp in self._pose_inputs():
            key = inp.name.replace(" ", "_")
            v[f"{key}.accepted"] = str(inp.gate.accepted)
            for r in REASONS:
                v[f"{key}.rejected_{r}"] = str(inp.gate.counts[r])
        v["reference_samples"] = str(len(self.history))
        v["reference_dropped"] = str(self.history.dropped)
        v["reference_trimmed"] = str(self.history.trimmed)
        for w in self.sup.watchdogs:
            key = w.name.replace(" ", "_")
            v[f"{key}.age"] = f"{w.age(now):.3f}"
            v[f"{key}.stale_count"] = str(w.stale_count)
        v["own_pose.stamp_age"] = f"{self._last_own_age:.4f}"
        if self.starving is not None:
            v["starvations"] = str(self.starving.starvations)
            v["starved_s"] = f"{self.starving.starved:.3f}"
        if self.turn_rate is not None:
            v.update(self.turn_rate.diagnostic_values())
        d = self.agent.delay
        v["tau"] = f"{d.tau:.4f}"
        v["s"] = f"{d.s:.4f}"
        return v

    def _publish_diagnostics(self) -> None:
        st = self._status()
        st.values = [KeyValue(key=k, value=val) for k, val in self.diagnostic_values().items()]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self._clock.now().to_msg()
        self.diag_pub.publish(arr)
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
        self.status_pub.publish(DiagnosticStatus(
            level=DiagnosticStatus.ERROR, name=self.get_fully_qualified_name(),
            message="fault: node shutting down", hardware_id=self.name_))

    def wait_shutdown_acked(self) -> None:
        self.cmd_pub.wait_for_all_acked(Duration(seconds=0.5))
        self.status_pub.wait_for_all_acked(Duration(seconds=0.2))
        self.get_logger().info("shut down: zero command sent")


def _follower_node_name(context=None, args=None) -> str:
    """``follower_<index>`` so that several followers get distinct node names (and
    parameter services). The index comes from ``-p index:=N`` on the command line
    (:func:`common.index_from_args`) or else is read by a short-lived hidden probe node,
    the same way the real node will read it; a bad value is reported by the real node."""
    given = index_from_args(args)
    if given is not None:
        return f"follower_{given}" if given >= 0 else FOLLOWER
    probe = rclpy.create_node("_formation_follower_probe", context=context,
                              start_parameter_services=False, enable_rosout=False)
    try:
        value = probe.declare_parameter("index", -1).value
    except Exception:     # noqa: BLE001 - the real node reports the bad parameter
        value = None
    finally:
        probe.destroy_node()
    return f"follower_{value}" if isinstance(value, int) and value >= 0 else FOLLOWER


def leader_main(args=None) -> int:
    return run(lambda: RobotNode(LEADER), args, prog=LEADER)


def follower_main(args=None) -> int:
    return run(lambda: RobotNode(FOLLOWER, _follower_node_name(args=args)), args,
               prog=FOLLOWER)


def main(argv=None) -> int:
    """``python -m formation_ros.nodes.robot_node [leader|follower] --ros-args ...``"""
    argv = list(sys.argv if argv is None else argv)
    if len(argv) > 1 and argv[1] in (LEADER, FOLLOWER):
        role = argv.pop(1)
    else:
        role = LEADER
    return (follower_main if role == FOLLOWER else leader_main)(argv)


if __name__ == "__main__":
    sys.exit(main())
