"""``khepera_sim``: one simulated robot that stands in for a Khepera and its OptiTrack body.

It listens to ``/<name>/cmd_vel`` and publishes ``/vrpn_mocap/<name>/pose`` at ``mocap_rate``
with the TRUE orientation, as OptiTrack does (the robot nodes never read it; the
``random_orientation`` option publishes a random one instead, to prove that). The motion is
the core model: :class:`~formation_ros.core.robot.SimRobot` of ``preset(model)``, integrated
exactly by ``unicycle_step`` under piecewise-constant commands — no math of its own here.

Timing (all from the node clock, so ``use_sim_time`` works):

* Mocap samples are taken at the exact instants ``k / mocap_rate`` of the node clock and
  stamped with that instant. A timer wakes the node, but the samples do not depend on the
  timer firing on time: each wake-up emits every sample that fell due since the last one,
  the robot integrated exactly to each sample instant. Under a coarse or jumpy ``/clock``
  (faster-than-real-time runs), the stamps stay exact and no sample is lost.
* A command takes effect at the node-clock time it arrives; pending samples before that
  instant are emitted first, so they see the old command.
* ``latency``: a sample taken at ``t`` is published at ``t + latency`` (the stamp stays the
  capture time ``t``, like a mocap system with its own time stamps).
* Commands older than ``cmd_timeout`` stop the robot from exactly ``t_cmd + cmd_timeout``,
  as the real robot drivers do.
"""
from __future__ import annotations

import math
import random
import sys
from collections import deque

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, HistoryPolicy, DurabilityPolicy
from rclpy.time import Time

from formation_ros.core.errors import FormationError, ParameterError
from formation_ros.core.robot import PRESETS, SimRobot, preset

NS = 1_000_000_000
DEFAULT_ROBOTS = ["khepera0", "khepera1", "khepera2"]

#: Publisher side of the mocap topic: reliable, so both best-effort (sensor data) and
#: reliable subscribers match; keep-last, so a slow reader never blocks the simulator.
MOCAP_PUB_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                           history=HistoryPolicy.KEEP_LAST, durability=DurabilityPolicy.VOLATILE)
CMD_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                     history=HistoryPolicy.KEEP_LAST)
DIAG_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


def yaw_quaternion(theta: float) -> tuple[float, float, float, float]:
    """``(x, y, z, w)`` of a rotation by ``theta`` about z."""
    return 0.0, 0.0, math.sin(0.5 * theta), math.cos(0.5 * theta)


def random_quaternion(rng: random.Random) -> tuple[float, float, float, float]:
    """A uniformly random unit quaternion (Shoemake's method): any 3-D orientation."""
    u1, u2, u3 = rng.random(), rng.random(), rng.random()
    a, b = math.sqrt(1.0 - u1), math.sqrt(u1)
    return (a * math.sin(2 * math.pi * u2), a * math.cos(2 * math.pi * u2),
            b * math.sin(2 * math.pi * u3), b * math.cos(2 * math.pi * u3))


def _desc(text: str, *, read_only: bool = False, fmin: float | None = None,
          fmax: float | None = None, imin: int | None = None, imax: int | None = None
          ) -> ParameterDescriptor:
    d = ParameterDescriptor(description=text, read_only=read_only)
    if fmin is not None:
        d.floating_point_range = [FloatingPointRange(from_value=fmin, to_value=fmax, step=0.0)]
    if imin is not None:
        d.integer_range = [IntegerRange(from_value=imin, to_value=imax, step=1)]
    return d


class KheperaSim(Node):
    """The simulated robot node. Raises :class:`ParameterError` on a bad parameter."""

    def __init__(self, **kwargs) -> None:
        super().__init__("khepera_sim", **kwargs)
        p = self._declare()
        self.index: int = p["index"]
        self.robot_name: str = p["robots"][self.index]
        self.model = preset(p["model"])
        self.frame = p["world_frame"]
        self.rate = p["mocap_rate"]
        self.period_ns = max(1, int(round(NS / self.rate)))
        self.noise = p["mocap_noise"]
        self.latency_ns = int(round(p["latency"] * NS))
        self.dropout = p["dropout"]
        self.random_orientation = p["random_orientation"]
        self.cmd_timeout_ns = int(round(p["cmd_timeout"] * NS))
        self.stamped = p["cmd_vel_stamped"]
        # one stream of random numbers per robot, reproducible from (seed, index)
        self.rng = random.Random(p["seed"] * 1_000_003 + self.index)
        self.robot = SimRobot(self.model, p["x"], p["y"], p["theta"])

        self.t_state: int | None = None     # ns: the time self.robot's pose is at
        self.next_sample: int | None = None  # ns: the next mocap instant k * period
        self.stale_at: int | None = None     # ns: when the current command goes stale
        self.outbox: deque[tuple[int, PoseStamped]] = deque()
        self.counters = {"samples": 0, "dropped": 0, "published": 0, "commands": 0,
                         "ignored_commands": 0, "stale_stops": 0, "clock_jumps_back": 0}
        self.stopped_stale = False

        name = self.robot_name
        self.pose_topic = p["mocap_topic"].format(name=name)
        self.cmd_topic = p["cmd_vel_topic"].format(name=name)
        self.pub = self.create_publisher(PoseStamped, self.pose_topic, MOCAP_PUB_QOS)
        self.sub = self.create_subscription(TwistStamped if self.stamped else Twist,
                                            self.cmd_topic, self._on_cmd, CMD_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", DIAG_QOS)
        self.timer = self.create_timer(self.period_ns / NS, self._on_timer)
        self.diag_timer = self.create_timer(1.0, self._publish_diagnostics)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.get_logger().info(
            f"{name}: {self.model.name} at ({p['x']:.3f}, {p['y']:.3f}, {p['theta']:.3f}), "
            f"{self.cmd_topic} -> {self.pose_topic} at {self.rate:g} Hz"
            + (", random orientation" if self.random_orientation else ""))

    # ------------------------------------------------------------------ parameters
    def _declare(self) -> dict:
        spec = [
            ("index", 0, _desc("robot index j into robots (0 = leader)", read_only=True)),
            ("robots", list(DEFAULT_ROBOTS), _desc("rigid-body names in convoy order",
                                                   read_only=True)),
            ("model", "khepera3", _desc(f"robot model preset: {sorted(PRESETS)}", read_only=True)),
            ("world_frame", "world", _desc("frame_id of the published poses", read_only=True)),
            ("mocap_rate", 100.0, _desc("mocap sample rate [Hz]", read_only=True,
                                        fmin=0.1, fmax=10000.0)),
            ("mocap_noise", 0.0, _desc("std of the position noise on each axis [m]",
                                       fmin=0.0, fmax=1.0)),
            ("latency", 0.0, _desc("delay from a sample to its publication [s]",
                                   read_only=True, fmin=0.0, fmax=10.0)),
            ("dropout", 0.0, _desc("probability that a sample is lost", fmin=0.0, fmax=0.99)),
            ("random_orientation", False, _desc("publish a random orientation instead of "
                                                "the true one")),
            ("x", 0.0, _desc("initial x [m]", read_only=True)),
            ("y", 0.0, _desc("initial y [m]", read_only=True)),
            ("theta", 0.0, _desc("initial heading [rad]", read_only=True)),
            ("seed", 0, _desc("seed of the noise, dropouts and random orientations",
                              read_only=True)),
            ("cmd_timeout", 0.5, _desc("stop the robot when the last command is older [s]",
                                       fmin=0.001, fmax=3600.0)),
            ("cmd_vel_stamped", False, _desc("listen to TwistStamped instead of Twist",
                                             read_only=True)),
            ("mocap_topic", "/vrpn_mocap/{name}/pose", _desc("pose topic; {name} = robots[index]",
                                                            read_only=True)),
            ("cmd_vel_topic", "/{name}/cmd_vel", _desc("command topic; {name} = robots[index]",
                                                      read_only=True)),
        ]
        out = {}
        for name, default, desc in spec:
            try:
                value = self.declare_parameter(name, default, desc).value
            except Exception as e:  # wrong type or out of the descriptor's range
                raise ParameterError(f"parameter {name}: {e}") from None
            out[name] = value
        robots = list(out["robots"])
        if not robots or any(not isinstance(r, str) or not r for r in robots):
            raise ParameterError(f"parameter robots must be a non-empty list of names, got {robots!r}")
        if not 0 <= out["index"] < len(robots):
            raise ParameterError(f"parameter index must be in 0..{len(robots) - 1} "
                                 f"(robots has {len(robots)} names), got {out['index']}")
        if out["model"] not in PRESETS:
            raise ParameterError(f"parameter model must be one of {sorted(PRESETS)}, "
                                 f"got {out['model']!r}")
        for name in ("x", "y", "theta"):
            if not math.isfinite(float(out[name])):
                raise ParameterError(f"parameter {name} must be finite, got {out[name]!r}")
            out[name] = float(out[name])
        for name in ("mocap_topic", "cmd_vel_topic"):
            if "{name}" not in out[name] and len(robots) > 1:
                raise ParameterError(f"parameter {name} must contain {{name}}, got {out[name]!r}")
        return out

    def _on_set_parameters(self, params) -> SetParametersResult:
        for p in params:
            if p.name == "mocap_noise":
                self.noise = float(p.value)
            elif p.name == "dropout":
                self.dropout = float(p.value)
            elif p.name == "random_orientation":
                self.random_orientation = bool(p.value)
            elif p.name == "cmd_timeout":
                self.cmd_timeout_ns = int(round(float(p.value) * NS))
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------------ time
    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _integrate(self, t: int) -> None:
        """Integrate the robot to time ``t`` [ns], stopping it where its command goes stale."""
        rb = self.robot
        if self.stale_at is not None and self.stale_at <= t:
            if self.stale_at > self.t_state:
                rb.advance((self.stale_at - self.t_state) / NS)
                self.t_state = self.stale_at
            rb.command(0.0, 0.0)
            self.stale_at = None
            self.stopped_stale = True
            self.counters["stale_stops"] += 1
        if t > self.t_state:
            rb.advance((t - self.t_state) / NS)
            self.t_state = t

    def advance_to(self, now: int) -> None:
        """Emit every mocap sample due up to ``now`` (robot integrated exactly to each
        instant), then bring the robot to ``now`` and publish what latency lets out."""
        if now <= 0:  # use_sim_time and no /clock received yet: time has not started
            return
        if self.t_state is None:
            self.t_state = now
            self.next_sample = -(-now // self.period_ns) * self.period_ns
        elif now < self.t_state:
            # the clock went backwards (a replay or simulator restarted): restart from here
            self.counters["clock_jumps_back"] += 1
            self.get_logger().warning("clock jumped back by %.3f s: restarting the sample clock"
                                      % ((self.t_state - now) / NS))
            self.t_state = now
            self.next_sample = -(-now // self.period_ns) * self.period_ns
            self.stale_at = None if self.stale_at is None else now + self.cmd_timeout_ns
            self.outbox.clear()
        while self.next_sample <= now:
            t = self.next_sample
            self._integrate(t)
            self._sample(t)
            self.next_sample = t + self.period_ns
        self._integrate(now)
        ob = self.outbox
        while ob and ob[0][0] <= now:
            self.pub.publish(ob.popleft()[1])
            self.counters["published"] += 1

    def _sample(self, t: int) -> None:
        self.counters["samples"] += 1
        rng = self.rng
        if self.dropout and rng.random() < self.dropout:
            self.counters["dropped"] += 1
            return
        rb = self.robot
        msg = PoseStamped()
        msg.header.stamp = Time(nanoseconds=t).to_msg()
        msg.header.frame_id = self.frame
        pos = msg.pose.position
        if self.noise:
            pos.x, pos.y = rb.x + rng.gauss(0.0, self.noise), rb.y + rng.gauss(0.0, self.noise)
        else:
            pos.x, pos.y = rb.x, rb.y
        q = random_quaternion(rng) if self.random_orientation else yaw_quaternion(rb.theta)
        o = msg.pose.orientation
        o.x, o.y, o.z, o.w = q
        if self.latency_ns:
            self.outbox.append((t + self.latency_ns, msg))
        else:
            self.pub.publish(msg)
            self.counters["published"] += 1

    # ------------------------------------------------------------------ callbacks
    def _on_timer(self) -> None:
        self.advance_to(self._now_ns())

    def _on_cmd(self, msg) -> None:
        now = self._now_ns()
        self.advance_to(now)
        if self.t_state is None:      # no time yet: nothing moves before the clock starts
            self.counters["ignored_commands"] += 1
            return
        tw = msg.twist if self.stamped else msg
        nu, omega = tw.linear.x, tw.angular.z
        if not (math.isfinite(nu) and math.isfinite(omega)):
            self.counters["ignored_commands"] += 1
            self.get_logger().warning(f"ignoring a non-finite command ({nu}, {omega})",
                                      throttle_duration_sec=1.0)
            return
        self.robot.command(nu, omega)
        self.counters["commands"] += 1
        self.stale_at = now + self.cmd_timeout_ns
        if self.stopped_stale:
            self.stopped_stale = False
            self.get_logger().info("commands resumed")

    def _publish_diagnostics(self) -> None:
        st = DiagnosticStatus()
        st.name = f"{self.get_name()}: {self.robot_name}"
        st.hardware_id = self.robot_name
        if self.stopped_stale:
            st.level, st.message = DiagnosticStatus.WARN, "stopped: commands stale"
        elif self.counters["commands"] == 0:
            st.level, st.message = DiagnosticStatus.OK, "waiting: no command yet"
        else:
            st.level, st.message = DiagnosticStatus.OK, "running"
        rb = self.robot
        st.values = [KeyValue(key=k, value=str(v)) for k, v in self.counters.items()]
        st.values += [KeyValue(key="x", value=f"{rb.x:.4f}"), KeyValue(key="y", value=f"{rb.y:.4f}"),
                      KeyValue(key="theta", value=f"{rb.theta:.4f}"),
                      KeyValue(key="nu", value=f"{rb.nu:.4f}"),
                      KeyValue(key="omega", value=f"{rb.omega:.4f}")]
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [st]
        self.diag_pub.publish(arr)


def main(args: list[str] | None = None) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException

    rclpy.init(args=args)
    node = None
    code = 0
    try:
        node = KheperaSim()
        rclpy.spin(node)
    except (FormationError, ParameterError) as e:
        print(f"khepera_sim: {e}", file=sys.stderr)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
