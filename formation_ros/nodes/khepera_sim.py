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
* ``lock_step_period`` (a convoy in lock step): after a command the robot is integrated at
  most one control period on; the next command takes effect at that instant, the robot's
  next step, even if the clock has moved on before it arrived (DDS does not order the
  command against the next /clock tick). Released once the clock is two periods past.
  ``cmd_taken_topic`` acknowledges each command with the instant it acts from: the clock
  paces on it, so no tick reaches the simulator before the command of the step before it.

``stream``: ``ideal`` (default) is all of the above. ``lab`` (or another preset of
``core.streams``) runs the robot, its mocap channel and its odometry on that stream model,
as ``formation_sim`` / ``sim.single`` do offline (:mod:`.sim_stream`): captures at the model's
rate, the rigid body's pivot (lever arm) with its noise and single-sample glitches, published
in the model's bursts and gaps, stamped with the capture time or (unstamped model, as
mocap_optitrack) the receive time; and ``nav_msgs/Odometry`` on ``odom_topic`` at the model's
rate, stamped by the robot's own clock (the model's offset and jitter), its ω under-read
and quantised. ``mocap_rate``, ``mocap_noise`` and ``dropout`` are then the model's.
"""
from __future__ import annotations

import math
import random
import sys
from collections import deque

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from std_msgs.msg import Header
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.time import Time

from formation_ros import contract
from formation_ros.convert import NS, yaw_quaternion
from formation_ros.core.errors import ParameterError
from formation_ros.core.robot import SimRobot
from formation_ros.core.streams import PRESETS as STREAMS, stream_preset
from formation_ros.nodes.params import (Param, ParameterSet, any_number, int_at_least,
                                        name_list, non_negative, one_of, positive_number,
                                        robot_model, robot_model_params)
from formation_ros.nodes.runtime import (indexed_node_name, on_clock_advance,
                                         repeat_last_while_held, run)
from formation_ros.nodes.sim_stream import SimStream


def random_quaternion(rng: random.Random) -> tuple[float, float, float, float]:
    """A uniformly random unit quaternion (Shoemake's method): any 3-D orientation."""
    u1, u2, u3 = rng.random(), rng.random(), rng.random()
    a, b = math.sqrt(1.0 - u1), math.sqrt(u1)
    return (a * math.sin(2 * math.pi * u2), a * math.cos(2 * math.pi * u2),
            b * math.sin(2 * math.pi * u3), b * math.cos(2 * math.pi * u3))


def sim_params() -> list[Param]:
    """Parameter names shared with the robot nodes (robots, index, robot_model and its
    overrides, world_frame, the topic patterns, cmd_vel_stamped) mean the same here, so
    one ``--params-file`` configures the whole convoy."""
    return [
        Param('robots', list(contract.DEFAULT_ROBOTS), 'mocap rigid-body names in convoy order',
              name_list, read_only=True),
        Param('index', 0, "this robot's place in robots (0 = leader)", int_at_least(0),
              read_only=True),
    ] + robot_model_params() + [
        Param('world_frame', 'world', 'frame_id of the published poses', read_only=True),
        Param('mocap_rate', 100.0, 'mocap sample rate [Hz]', positive_number, lo=0.1, hi=10000.0,
              read_only=True),
        Param('mocap_noise', 0.0, 'std of the position noise on each axis [m]', non_negative,
              lo=0.0, hi=1.0),
        Param('latency', 0.0, 'delay from a sample to its publication [s]; the stamp stays '
              'the capture time', non_negative, lo=0.0, hi=10.0, read_only=True),
        Param('dropout', 0.0, 'probability that a sample is lost', non_negative,
              lo=0.0, hi=0.99),
        Param('random_orientation', False,
              'publish a random orientation instead of the true one'),
        Param('x', 0.0, 'initial x [m]', any_number, read_only=True),
        Param('y', 0.0, 'initial y [m]', any_number, read_only=True),
        Param('theta', 0.0, 'initial heading [rad]', any_number, read_only=True),
        Param('seed', 0, 'seed of the noise, dropouts and random orientations',
              int_at_least(0), read_only=True),
        Param('cmd_timeout', 0.5, 'stop the robot when the last command is older [s]',
              positive_number, lo=0.001, hi=3600.0),
        Param('cmd_vel_stamped', False, 'listen to geometry_msgs/TwistStamped, not Twist',
              read_only=True),
        Param('lock_step_period', 0.0, 'lock step: wait at most this long [s] of simulated '
              'time after a command for the next, which takes effect then; 0 = off',
              non_negative, lo=0.0, hi=10.0, read_only=True),
        Param('mocap_topic', contract.MOCAP_TOPIC, 'pose topic; {name} = robots[index]',
              read_only=True),
        Param('cmd_vel_topic', contract.CMD_VEL_TOPIC, 'command topic; {name} = robots[index]',
              read_only=True),
        Param('stream', 'ideal', 'mocap stream model (core.streams): ideal = exact samples '
              "as above; lab = a real OptiTrack lab's bursts, gaps, pivot lever arm, noise, "
              "glitches, motor lag, and odometry on the robot's own clock",
              one_of(*sorted(STREAMS)), read_only=True),
        Param('odom_topic', contract.ODOM_TOPIC, 'odometry topic under a stream model (ideal: none); '
              '{name} = robots[index]', read_only=True),
        Param('cmd_taken_topic', contract.CMD_TAKEN_TOPIC, 'lock step: each command '
              'acknowledged with the instant it acts from; {name} = robots[index]',
              read_only=True),
    ]


class KheperaSim(Node):
    """The simulated robot node. Raises :class:`ParameterError` on a bad parameter."""

    def __init__(self, node_name: str = 'khepera_sim', **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        self.params = p = ParameterSet(self, sim_params())
        robots = p['robots']
        if not p['index'] < len(robots):
            raise ParameterError(f"parameter 'index': must be < len(robots) = {len(robots)} "
                                 f"(robots={robots}), got {p['index']}")
        for topic in ('mocap_topic', 'cmd_vel_topic'):
            if '{name}' not in p[topic] and len(robots) > 1:
                raise ParameterError(f"parameter '{topic}': must contain {{name}}, "
                                     f'got {p[topic]!r}')
        self.index: int = p['index']
        self.robot_name: str = robots[self.index]
        self.model, _ = robot_model(p.values)
        self.frame = p['world_frame']
        model = stream_preset(p['stream'])
        self.stream = None if model.name == 'ideal' else SimStream(
            model, self.model, p['seed'], self.index, p['x'], p['y'], p['theta'])
        self.rate = model.capture_rate if self.stream else p['mocap_rate']
        self.period_ns = max(1, int(round(NS / self.rate)))
        self.noise = p['mocap_noise']
        self.latency_ns = int(round(p['latency'] * NS))
        self.dropout = p['dropout']
        self.random_orientation = p['random_orientation']
        self.cmd_timeout_ns = int(round(p['cmd_timeout'] * NS))
        self.stamped = p['cmd_vel_stamped']
        self.hold_ns = int(round(p['lock_step_period'] * NS))
        self.t_cmd: int | None = None       # ns: when the newest command took effect
        p.on_change(('mocap_noise', 'dropout', 'random_orientation', 'cmd_timeout'),
                    self._apply_runtime)
        # one stream of random numbers per robot, reproducible from (seed, index)
        self.rng = random.Random(p['seed'] * 1_000_003 + self.index)
        self.robot = self.stream.robot if self.stream else SimRobot(self.model, p['x'], p['y'], p['theta'])

        self.t_state: int | None = None     # ns: the time self.robot's pose is at
        self.next_sample: int | None = None  # ns: the next mocap instant k * period
        self.stale_at: int | None = None     # ns: when the current command goes stale
        self.outbox: deque[tuple[int, PoseStamped]] = deque()
        self.counters = {'samples': 0, 'dropped': 0, 'published': 0, 'commands': 0,
                         'ignored_commands': 0, 'stale_stops': 0, 'clock_jumps_back': 0,
                         'odometry': 0, 'late_commands': 0,
                         'hold_releases': 0}
        self.stopped_stale = False

        name = self.robot_name
        self.pose_topic = contract.robot_topic(p['mocap_topic'], name)
        self.cmd_topic = contract.robot_topic(p['cmd_vel_topic'], name)
        # reliable: matches best-effort (sensor-data) and reliable subscribers; keep-last,
        # so a slow reader never blocks the simulator
        self.pub = self.create_publisher(PoseStamped, self.pose_topic, contract.RELIABLE_QOS)
        self.odom_topic = contract.robot_topic(p['odom_topic'], name) if self.stream else ''
        self.odom_pub = (self.create_publisher(Odometry, self.odom_topic, contract.RELIABLE_QOS)
                         if self.stream else None)
        self.taken_pub = (self.create_publisher(
            Header, contract.robot_topic(p['cmd_taken_topic'], name), contract.RELIABLE_QOS)
            if self.hold_ns else None)
        self.sub = self.create_subscription(TwistStamped if self.stamped else Twist,
                                            self.cmd_topic, self._on_cmd,
                                            contract.RELIABLE_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, contract.DIAGNOSTICS_TOPIC,
                                              contract.RELIABLE_QOS)
        # simulated time: the samples due at each /clock message, from that message (a
        # ROS-time timer can miss a tick the clock is held at); wall time: a timer
        self.timer = (None if on_clock_advance(self, self._on_timer)
                      else self.create_timer(self.period_ns / NS, self._on_timer))
        # the clock may already have been received while this node was being built
        self._on_timer()
        self.diag_timer = self.create_timer(1.0, self._publish_diagnostics)
        # simulated time held: the newest sample again, same stamp (robot nodes count it
        # as a duplicate if they had it)
        self.last_msg: PoseStamped | None = None
        self.repeats = repeat_last_while_held(
            self, lambda: () if self.last_msg is None else ((self.pub, self.last_msg),))
        self.get_logger().info(
            f"{name}: {self.model.name} at ({p['x']:.3f}, {p['y']:.3f}, {p['theta']:.3f}), "
            f'{self.cmd_topic} -> {self.pose_topic} at {self.rate:g} Hz'
            + (', random orientation' if self.random_orientation else '')
            + (f'; stream {model.name}, odometry on {self.odom_topic}' if self.stream else ''))

    def _apply_runtime(self, v: dict) -> None:
        self.noise = v['mocap_noise']
        self.dropout = v['dropout']
        self.random_orientation = v['random_orientation']
        self.cmd_timeout_ns = int(round(v['cmd_timeout'] * NS))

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
            self.counters['stale_stops'] += 1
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
            self.counters['clock_jumps_back'] += 1
            self.get_logger().warning('clock jumped back by %.3f s: restarting the sample clock'
                                      % ((self.t_state - now) / NS))
            self.t_state = now
            self.next_sample = -(-now // self.period_ns) * self.period_ns
            self.stale_at = None if self.stale_at is None else now + self.cmd_timeout_ns
            self.t_cmd = None
            self.outbox.clear()
        until = self._hold_until(now)
        while self.next_sample <= until:
            t = self.next_sample
            self._integrate(t)
            self._sample(t)
            self.next_sample = t + self.period_ns
        self._integrate(until)
        ob = self.outbox
        while ob and ob[0][0] <= now:
            self.last_msg = ob.popleft()[1]
            self.pub.publish(self.last_msg)
            self.counters['published'] += 1

    def _hold_until(self, now: int) -> int:
        """How far the robot may be integrated at ``now``: with ``lock_step_period``, up to
        one period after the newest command (the next one is due then), unless the clock
        is two periods past that (no command is coming: a stopped robot node)."""
        if not self.hold_ns or self.t_cmd is None:
            return now
        limit = self.t_cmd + self.hold_ns
        if now <= limit:
            return now
        if now - limit <= 2 * self.hold_ns:
            return limit
        self.counters['hold_releases'] += 1
        self.t_cmd = None
        return now

    def _sample(self, t: int) -> None:
        if self.stream is not None:
            self._sample_stream(t)
            return
        self.counters['samples'] += 1
        rng = self.rng
        if self.dropout and rng.random() < self.dropout:
            self.counters['dropped'] += 1
            return
        rb = self.robot
        if self.noise:
            x, y = rb.x + rng.gauss(0.0, self.noise), rb.y + rng.gauss(0.0, self.noise)
        else:
            x, y = rb.x, rb.y
        self._emit(t, t, x, y, rb.theta)

    def _emit(self, t: int, stamp: int, x: float, y: float, yaw: float) -> None:
        """Publish one mocap sample captured at ``t`` [ns] (now, or after ``latency``)."""
        msg = PoseStamped()
        msg.header.stamp = Time(nanoseconds=stamp).to_msg()
        msg.header.frame_id = self.frame
        msg.pose.position.x, msg.pose.position.y = x, y
        q = random_quaternion(self.rng) if self.random_orientation else yaw_quaternion(yaw)
        o = msg.pose.orientation
        o.x, o.y, o.z, o.w = q
        if self.latency_ns:
            self.outbox.append((t + self.latency_ns, msg))
        else:
            self.pub.publish(msg)
            self.last_msg = msg
            self.counters['published'] += 1

    def _sample_stream(self, t: int) -> None:
        """Capture instant ``t`` under the stream model: publish the frames and odometry it
        delivers (the robot is at ``t``)."""
        self.counters['samples'] += 1
        frames, w = self.stream.capture(t / NS)
        for f in frames:
            self._emit(t, int(round(f.stamp * NS)), f.x, f.y, f.yaw)
        self.counters['dropped'] = self.stream.lost
        if w is not None:
            od = Odometry()
            od.header.stamp = Time(nanoseconds=int(round(w.stamp * NS))).to_msg()
            od.header.frame_id = 'odom'
            od.child_frame_id = 'base_link'
            od.pose.pose.orientation.w = 1.0
            od.twist.twist.linear.x = self.robot.true_nu
            od.twist.twist.angular.z = w.omega
            self.odom_pub.publish(od)
            self.counters['odometry'] += 1

    # ------------------------------------------------------------------ callbacks
    def _on_timer(self) -> None:
        self.advance_to(self._now_ns())

    def _on_cmd(self, msg) -> None:
        now = self._now_ns()
        self.advance_to(now)
        if self.t_state is None:      # no time yet: nothing moves before the clock starts
            self.counters['ignored_commands'] += 1
            return
        tw = msg.twist if self.stamped else msg
        nu, omega = tw.linear.x, tw.angular.z
        if not (math.isfinite(nu) and math.isfinite(omega)):
            self.counters['ignored_commands'] += 1
            self.get_logger().warning(f'ignoring a non-finite command ({nu}, {omega})',
                                      throttle_duration_sec=1.0)
            self._taken(self.t_state)
            return
        # at the instant the robot is at: now, or where lock step waits for this command
        at = self.t_state
        self.robot.command(nu, omega)
        self.counters['commands'] += 1
        self.stale_at = at + self.cmd_timeout_ns
        if self.hold_ns:
            self.t_cmd = at
            if at < now:            # it came after the clock had moved on
                self.counters['late_commands'] += 1
                self.advance_to(now)
        self._taken(at)
        if self.stopped_stale:
            self.stopped_stale = False
            self.get_logger().info('commands resumed')

    def _taken(self, at: int) -> None:
        """Lock step: the command is in, acting from ``at`` [ns]; the clock may go on."""
        if self.taken_pub is not None:
            self.taken_pub.publish(Header(stamp=Time(nanoseconds=at).to_msg()))

    def _publish_diagnostics(self) -> None:
        st = DiagnosticStatus()
        st.name = f'{self.get_name()}: {self.robot_name}'   # test_faults_dds.py reads this name
        st.hardware_id = self.robot_name
        if self.stopped_stale:
            st.level, st.message = DiagnosticStatus.WARN, 'stopped: commands stale'
        elif self.counters['commands'] == 0:
            st.level, st.message = DiagnosticStatus.OK, 'waiting: no command yet'
        else:
            st.level, st.message = DiagnosticStatus.OK, 'running'
        rb = self.robot
        st.values = [KeyValue(key=k, value=str(v)) for k, v in self.counters.items()]
        st.values.append(KeyValue(key='repeated', value=str(self.repeats.count)))
        st.values += [KeyValue(key='x', value=f'{rb.x:.4f}'), KeyValue(key='y', value=f'{rb.y:.4f}'),
                      KeyValue(key='theta', value=f'{rb.theta:.4f}'),
                      KeyValue(key='nu', value=f'{rb.nu:.4f}'),
                      KeyValue(key='omega', value=f'{rb.omega:.4f}')]
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [st]
        self.diag_pub.publish(arr)


def _node_name(args=None) -> str:
    """``khepera_sim_<index>``: several simulators get distinct node names."""
    return indexed_node_name(lambda i: f'khepera_sim_{i}', 'khepera_sim', 0, args)


def main(args: list[str] | None = None) -> int:
    """``khepera_sim --ros-args -p index:=j [...]``: SIGINT/SIGTERM end it cleanly (exit 0),
    a bad parameter is refused with its name (exit 2)."""
    return run(lambda: KheperaSim(_node_name(args=args)), args, prog='khepera_sim')


if __name__ == '__main__':
    sys.exit(main())
