"""``trajectory``: the leader's desired trajectory ``x_d(t)`` as a stamped stream.

Publishes ``/formation/reference`` (``trajectory_msgs/MultiDOFJointTrajectory``, one point a
message, at ``publish_rate`` from the node clock) and ``/formation/desired_path``
(``nav_msgs/Path``, transient local, the whole path once). Once in motion it also keeps
``/formation/reference_history`` (latched) with the last ``history_window`` seconds of the
reference at 5 Hz, refreshed every second, so that a follower started mid-run knows
``x_d(t − τ)`` for the past it was not there for. The trajectory is the paper's
circle (default), the lemniscate, or a lab's waypoint file (``trajectory:=waypoints
waypoints_file:=...``), all from :func:`formation_ros.core.reference.make_trajectory`.

Until it starts (``autostart`` false: call the ``~/start`` service, a ``std_srvs/Trigger``;
then ``start_delay`` seconds) it publishes the first point of the path at rest, so robots
placed by hand hold still. With ``use_sim_time`` the clock of the run drives it; it starts
at the first tick with a running clock.

It takes part in the convoy e-stop like every robot (:mod:`.estop`: it hears
``/formation/estop`` and holds and passes on the latched state) and hosts the
``/formation/estop`` service (``std_srvs/SetBool``), which answers once every robot of
``robots`` reports the state in its status, or after ``estop_timeout`` s naming those that
did not.
"""
from __future__ import annotations

import math
import sys

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, Transform, Twist
from nav_msgs.msg import Path
from rclpy.node import Node
from rclpy.time import Time
from std_srvs.srv import Trigger
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

from .. import contract
from ..convert import NS, sec_to_stamp, set_yaw
from ..core.errors import FormationError, ParameterError
from ..core.reference import make_trajectory
from . import cdr
from .estop import EstopRelay, EstopService
from .params import (Param, ParameterSet, int_at_least, name_list, non_negative, one_of,
                     positive_number)
from .runtime import on_clock_advance, repeat_last_while_held, run

TRAJECTORIES = ('circle', 'lemniscate', 'waypoints')
HISTORY_RATE = 5.0      # samples a second in the reference history (Hermite: µm on (27))
HISTORY_PERIOD = 1.0    # seconds of motion between two reference histories


def trajectory_params() -> list[Param]:
    return [
        Param('trajectory', 'circle', "circle | lemniscate (the paper's (27)) | waypoints",
              one_of(*TRAJECTORIES), read_only=True),
        Param('waypoints_file', '', 'YAML or CSV waypoint file, for trajectory:=waypoints',
              read_only=True),
        Param('speed', 0.0, "waypoint path speed [m/s]; 0 = the file's speed", non_negative,
              lo=0.0, hi=100.0, read_only=True),
        Param('loop', False, 'waypoint path: true = closed path that repeats; false = as '
              'the file says (open unless it says loop: true)', read_only=True),
        Param('start_delay', 0.0, 'seconds from the start (autostart or ~/start) to motion',
              non_negative, lo=0.0, hi=86400.0, read_only=True),
        Param('autostart', True, 'start at once; false = hold the first point until ~/start',
              read_only=True),
        Param('publish_rate', 50.0, 'reference messages per second [Hz]', positive_number, lo=1.0,
              hi=1000.0, read_only=True),
        Param('world_frame', 'world', 'frame_id of the reference and the path', read_only=True),
        Param('path_points', 400, 'poses in /formation/desired_path', int_at_least(2), lo=2,
              hi=100000, read_only=True),
        Param('reference_topic', contract.REFERENCE_TOPIC, 'reference stream topic',
              read_only=True),
        Param('path_topic', contract.PATH_TOPIC, 'desired path topic', read_only=True),
        Param('history_window', 120.0, 'seconds of the past in the latched reference history '
              '(cover the last follower\'s delay tau; 0 = none)', non_negative, lo=0.0,
              hi=86400.0, read_only=True),
        Param('history_topic', contract.REFERENCE_HISTORY_TOPIC, 'latched reference history '
              'topic', read_only=True),
        Param('robots', list(contract.DEFAULT_ROBOTS), "the convoy's robots: the e-stop service "
              "waits for each one's acknowledgement", name_list, read_only=True),
        Param('estop_topic', contract.ESTOP_TOPIC, 'convoy e-stop command (std_msgs/Bool)',
              read_only=True),
        Param('estop_state_topic', contract.ESTOP_STATE_TOPIC, 'e-stop state every node passes on '
              '(latched)', read_only=True),
        Param('estop_timeout', 3.0, 'wall seconds the /formation/estop service waits for '
              "every robot's acknowledgement", positive_number, lo=0.01, hi=600.0, read_only=True),
    ]


def history_instants(tau: float, window: float, rate: float = HISTORY_RATE) -> list[float]:
    """Times of motion in a reference history at ``τ``: every ``1/rate`` s of
    ``[max(0, τ − window), τ]`` and ``τ`` itself."""
    k0 = math.ceil(max(0.0, tau - window) * rate - 1e-9)
    k1 = math.floor(tau * rate + 1e-9)
    out = [k / rate for k in range(k0, k1 + 1)]
    if not out or out[-1] < tau:
        out.append(tau)
    return out


def _heading(vx: float, vy: float) -> float:
    """The direction of travel; 0 at rest."""
    return math.atan2(vy, vx) if (vx or vy) else 0.0


class TrajectoryNode(Node):
    def __init__(self, node_name: str = 'trajectory', **kwargs):
        super().__init__(node_name, **kwargs)
        self.params = p = ParameterSet(self, trajectory_params())
        name = p['trajectory']
        try:
            self.traj = make_trajectory(name, p['waypoints_file'], p['speed'] or None,
                                        True if p['loop'] else None)
        except FormationError as e:
            which = 'speed' if 'speed' in str(e) else 'waypoints_file'
            raise ParameterError(f"parameter '{which}': {e}") from None
        self.name_ = name
        self.frame = p['world_frame']
        self.start_delay = p['start_delay']
        self.autostart = p['autostart']
        self.t_start: float | None = None
        self.published = 0
        x0, y0, _, _ = self.traj.sample(0.0)
        self._rest = (x0, y0, 0.0, 0.0)
        self._accel = getattr(self.traj, 'acceleration', None)

        msg = MultiDOFJointTrajectory()
        msg.header.frame_id = self.frame
        msg.joint_names = [contract.robot_node_name(0)]
        pt = MultiDOFJointTrajectoryPoint(transforms=[Transform()], velocities=[Twist()],
                                          accelerations=[Twist()])
        pt.transforms[0].rotation.w = 1.0
        msg.points = [pt]
        self._msg = msg
        self._pt = pt
        self.ref_pub = self.create_publisher(MultiDOFJointTrajectory, p['reference_topic'],
                                             contract.REFERENCE_QOS)
        self.path_pub = self.create_publisher(Path, p['path_topic'], contract.LATCHED_QOS)
        self.history_window = p['history_window']
        self.history_pub = self.create_publisher(
            MultiDOFJointTrajectory, p['history_topic'], contract.LATCHED_QOS) \
            if self.history_window > 0.0 else None
        self._history_due = 0.0       # seconds of motion at which the next one goes out
        self._history_writer = cdr.HistoryWriter(self.frame, [contract.robot_node_name(0)])
        self.diag_pub = self.create_publisher(DiagnosticArray, contract.DIAGNOSTICS_TOPIC,
                                              contract.RELIABLE_QOS)
        self.create_service(Trigger, '~/start', self._on_start)
        self.estop = EstopRelay(self, p['estop_topic'], p['estop_state_topic'])
        self.estop_service = EstopService(self, p['robots'], p['estop_state_topic'],
                                          p['estop_timeout'])
        self._clock = self.get_clock()
        # simulated time: a reference at every instant k/publish_rate the clock reaches,
        # stamped exactly (as the offline simulation publishes it), from the /clock message
        # itself; wall time: a timer
        self._period_ns = int(round(1e9 / p['publish_rate']))
        self._next_ns: int | None = None
        if not on_clock_advance(self, self._on_clock):
            self.create_timer(1.0 / p['publish_rate'], self._tick)
        self.create_timer(1.0, self._publish_diagnostics)
        # simulated time held (a convoy in lock step waits at its first step for every
        # robot): the newest sample again, or a robot whose subscription matched after it
        # went out would wait for a reference that waits for it
        self.repeats = repeat_last_while_held(
            self, lambda: ((self.ref_pub, self._msg),) if self.published else ())
        self._publish_path()
        self.get_logger().info(
            f"trajectory '{name}'" + (f" from {p['waypoints_file']}" if name == 'waypoints' else '')
            + (' starts at once' if self.autostart else ' waits for ~/start')
            + (f' (+{self.start_delay} s)' if self.start_delay else ''))

    # ---------------------------------------------------------------- stream

    def _now(self) -> float:
        return self._clock.now().nanoseconds * 1e-9

    def start(self, now: float) -> float:
        self.t_start = now + self.start_delay
        return self.t_start

    def _on_start(self, request, response):
        now = self._now()
        if self.t_start is not None:
            response.success = False
            response.message = f'already started (motion from t={self.t_start:.3f} s)'
        else:
            t0 = self.start(now)
            response.success = True
            response.message = f'started: motion from t={t0:.3f} s'
            self.get_logger().info(response.message)
        return response

    #: instants published at once after a jump of the clock, at most (a bag's clock, a skip)
    CATCH_UP = 10

    def _on_clock(self) -> None:
        now_ns = self._clock.now().nanoseconds
        if now_ns <= 0:
            return
        per = self._period_ns
        nxt = self._next_ns
        if nxt is None or now_ns < nxt - per:       # the first tick, or the clock went back
            nxt = -(-now_ns // per) * per
        elif now_ns - nxt > self.CATCH_UP * per:    # far ahead: from the newest instant on
            nxt = now_ns - now_ns % per
        while nxt <= now_ns:
            self._tick(Time(nanoseconds=nxt, clock_type=self._clock.clock_type))
            nxt += per
        self._next_ns = nxt

    def _tick(self, now_t: Time | None = None) -> None:
        if now_t is None:
            now_t = self._clock.now()
        now = now_t.nanoseconds * 1e-9
        if self.t_start is None and self.autostart and now > 0.0:
            self.start(now)
        t0 = self.t_start
        pt = self._pt
        if t0 is None or now < t0:
            x, y, vx, vy = self._rest
            ax = ay = 0.0
            tau = 0.0
        else:
            tau = now - t0
            x, y, vx, vy = self.traj.sample(tau)
            ax, ay = self._accel(tau) if self._accel is not None else (0.0, 0.0)
        msg = self._msg
        msg.header.stamp = now_t.to_msg()
        tr = pt.transforms[0].translation
        tr.x, tr.y = x, y
        v = pt.velocities[0].linear
        v.x, v.y = vx, vy
        a = pt.accelerations[0].linear
        a.x, a.y = ax, ay
        ns = int(tau * 1e9)
        pt.time_from_start.sec, pt.time_from_start.nanosec = divmod(ns, NS)
        self.ref_pub.publish(msg)
        self.published += 1
        if t0 is not None and now >= t0 and tau >= self._history_due \
                and self.history_pub is not None:
            self._publish_history(t0, tau)
            self._history_due = math.floor(tau / HISTORY_PERIOD + 1e-9) * HISTORY_PERIOD \
                + HISTORY_PERIOD

    def _publish_history(self, t0: float, tau: float) -> None:
        """The reference at :func:`history_instants` of ``τ``, serialized (:mod:`.cdr`):
        the same function the stream samples."""
        pts = []
        for s in history_instants(tau, self.history_window):
            x, y, vx, vy = self.traj.sample(s)
            pts.append((x, y, vx, vy) + divmod(int(round(s * 1e9)), NS))
        sec, nanosec = divmod(int(round(t0 * 1e9)), NS)
        self.history_pub.publish(self._history_writer.encode(sec, nanosec, pts))

    # ---------------------------------------------------------------- path, status

    def _publish_path(self) -> None:
        traj = self.traj
        span = getattr(traj, 'period', None) or getattr(traj, 'duration', None) or 60.0
        n = self.params['path_points']
        path = Path()
        path.header.frame_id = self.frame
        path.header.stamp = self._clock.now().to_msg()
        poses = []
        for i in range(n):
            t = span * i / (n - 1)
            x, y, vx, vy = traj.sample(t)
            ps = PoseStamped()
            ps.header.frame_id = self.frame
            sec_to_stamp(t, ps.header.stamp)
            ps.pose.position.x, ps.pose.position.y = x, y
            set_yaw(ps.pose.orientation, _heading(vx, vy))
            poses.append(ps)
        path.poses = poses
        self.path_pub.publish(path)

    def status(self) -> DiagnosticStatus:
        now = self._now()
        if self.t_start is None:
            level = DiagnosticStatus.WARN
            text = 'waiting: start (call ~/start)' if not self.autostart else 'waiting: clock'
        elif now < self.t_start:
            level = DiagnosticStatus.OK
            text = f'running: holding the first point, motion in {self.t_start - now:.1f} s'
        else:
            level = DiagnosticStatus.OK
            text = f'running: {self.name_}, t={now - self.t_start:.1f} s'
        st = DiagnosticStatus(level=level, name=self.get_fully_qualified_name(), message=text,
                              hardware_id='formation')
        st.values = [KeyValue(key='trajectory', value=self.name_),
                     KeyValue(key='published', value=str(self.published)),
                     KeyValue(key='estop', value=str(self.estop.latch.engaged).lower())]
        return st

    def destroy_node(self) -> None:
        self.estop_service.close()
        super().destroy_node()

    def _publish_diagnostics(self) -> None:
        arr = DiagnosticArray(status=[self.status()])
        arr.header.stamp = self._clock.now().to_msg()
        self.diag_pub.publish(arr)


def main(args=None) -> int:
    return run(TrajectoryNode, args, prog='trajectory')


if __name__ == '__main__':
    sys.exit(main())
