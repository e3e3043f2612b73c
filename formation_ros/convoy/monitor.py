"""The runner's monitor: every robot's topics on one node, kept as plain lists for scoring.

It also publishes its progress (:data:`formation_ros.contract.PROGRESS_TOPIC`), the newest
instant every robot's steps have reached it, so that the clock can keep it in lock step.
"""
from __future__ import annotations

import functools
import math
import time

import numpy as np

from formation_ros import contract
from formation_ros.contract import robot_label, robot_topic
from formation_ros.convert import quaternion_yaw, sec_to_stamp, stamp_to_sec
from formation_ros.analysis.series import build_series

# the scored topics of a robot, by index into Monitor.topic_t
MOCAP, DESIRED, ESTIMATED, DELAY, TRACKING_ERROR = range(5)
#: seconds a stamp may lie outside the scored range and still count: stamps are whole
#: nanoseconds, their float seconds are off by rounding (a few 1e-7 s on the wall clock)
STAMP_TOLERANCE = 1e-6


def _t(m) -> float:
    return stamp_to_sec(m.header.stamp)


def _yaw(q) -> float:
    return quaternion_yaw(q.x, q.y, q.z, q.w)


class Monitor:
    """Subscribes to every robot's topics on ``node`` and keeps plain lists for scoring."""

    def __init__(self, node, robots: list[str], stamped: bool = False,
                 progress: bool = False, cost: float = 0.0, complete: bool = True):
        """``progress``: publish :data:`~formation_ros.contract.PROGRESS_TOPIC` (a
        ``std_msgs/Header`` stamped with the newest instant every robot's last message of a
        step has reached this monitor). ``cost``: seconds slept in every callback, for tests
        that need a monitor slower than the convoy it watches. ``complete``: every robot
        steps at every instant (not on lab streams nor with dropouts)."""
        self.node = node
        self.clock = node.get_clock()
        self.robots = robots
        self.cost = cost
        n = len(robots)
        self.mocap = [[] for _ in range(n)]        # (t, x, y, qx, qy, qz, qw)
        self.desired = [[] for _ in range(n)]      # (t, x_d, y_d, theta_d)
        self.estimated = [[] for _ in range(n)]    # (t, theta_hat)
        self.cmd = [[] for _ in range(n)]          # (t received, nu, omega)
        self.delay = [[] for _ in range(n)]        # (t, tau)
        self.err = [math.nan] * n
        self.tau = [math.nan] * n
        self.status: list[tuple[int, str]] = [(-1, 'no status yet')] * n
        self.faults = [0] * n
        self.t_start: float | None = None
        # each robot node's own counters from its 1 Hz /diagnostics (its step count is the
        # truth the received desired poses are checked against)
        self.node_counts: dict[str, dict[str, str]] = {}
        self.subs = []
        # per robot, the newest stamp on each scored topic; its steps are in up to the
        # smallest. Not ``complete``: the tracking error, a step's last message, alone
        self.topic_t = [[-math.inf] * 5 for _ in range(n)]
        self.progress_topics = range(5) if complete else (TRACKING_ERROR,)
        self.step_t = [-math.inf] * n
        self.progress_t = -math.inf
        self.progress_pub = None
        if progress:
            self._start_progress()
        self._subscribe(stamped)

    def _start_progress(self) -> None:
        from std_msgs.msg import Header

        from formation_ros.nodes.runtime import repeat_while_held

        self._progress = Header()
        self.progress_pub = self.node.create_publisher(Header, contract.PROGRESS_TOPIC,
                                                       contract.RELIABLE_QOS)
        # the clock's subscription may match after a progress message went out, and the
        # clock then waits for it: while time is held, the newest again
        repeat_while_held(self.node, self._repeat_progress)

    def _subscribe(self, stamped: bool) -> None:
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
        from geometry_msgs.msg import PoseStamped, Twist, TwistStamped, Vector3Stamped
        from sensor_msgs.msg import JointState
        from trajectory_msgs.msg import MultiDOFJointTrajectory

        # A deep reliable history on every subscription: this monitor must not lose samples
        # when it falls behind for a moment, or the scores would have holes. Statuses are
        # latched: a monitor that matches late still gets each robot's last.
        deep = contract.qos('reliable', depth=1000)
        deep_latched = contract.qos('latched', depth=1000)
        self._error = ord(DiagnosticStatus.ERROR)
        self._stamped = stamped
        per_robot = [
            (PoseStamped, contract.MOCAP_TOPIC, self._on_mocap, deep),
            (PoseStamped, contract.DESIRED_POSE_TOPIC, self._on_desired, deep),
            (PoseStamped, contract.ESTIMATED_POSE_TOPIC, self._on_estimated, deep),
            (TwistStamped if stamped else Twist, contract.CMD_VEL_TOPIC, self._on_cmd, deep),
            (JointState, contract.DELAY_TOPIC, self._on_delay, deep),
            (Vector3Stamped, contract.TRACKING_ERROR_TOPIC, self._on_error, deep),
            (DiagnosticStatus, contract.STATUS_TOPIC, self._on_status, deep_latched),
        ]
        for j, name in enumerate(self.robots):
            self.subs += [self._sub(typ, robot_topic(topic, name), functools.partial(cb, j), qos)
                          for typ, topic, cb, qos in per_robot]
        self.diag_sub = self._sub(DiagnosticArray, contract.DIAGNOSTICS_TOPIC,
                                  self._on_diagnostics, deep)
        self.subs.append(self._sub(MultiDOFJointTrajectory, contract.REFERENCE_TOPIC,
                                   self._on_reference, deep))

    def _sub(self, typ, topic: str, cb, qos):
        if self.cost > 0:
            def cb(m, inner=cb, cost=self.cost):
                time.sleep(cost)
                inner(m)
        return self.node.create_subscription(typ, topic, cb, qos)

    # ---- callbacks. While simulated time is held the simulators and robots repeat their
    # newest message (same stamp) for late subscribers: kept once.
    def _on_mocap(self, j: int, m) -> None:
        t, ser = _t(m), self.mocap[j]
        if ser and ser[-1][0] == t:
            return
        p, q = m.pose.position, m.pose.orientation
        ser.append((t, p.x, p.y, q.x, q.y, q.z, q.w))
        self._stepped(j, MOCAP, t)

    def _on_desired(self, j: int, m) -> None:
        t, ser = _t(m), self.desired[j]
        if ser and ser[-1][0] == t:
            return
        p = m.pose.position
        ser.append((t, p.x, p.y, _yaw(m.pose.orientation)))
        self._stepped(j, DESIRED, t)

    def _on_estimated(self, j: int, m) -> None:
        t, ser = _t(m), self.estimated[j]
        if ser and ser[-1][0] == t:
            return
        ser.append((t, _yaw(m.pose.orientation)))
        self._stepped(j, ESTIMATED, t)

    def _on_cmd(self, j: int, m) -> None:
        tw = m.twist if self._stamped else m
        self.cmd[j].append((self.now(), tw.linear.x, tw.angular.z))

    def _on_delay(self, j: int, m) -> None:
        t = _t(m)
        if m.position and not (self.delay[j] and self.delay[j][-1][0] == t):
            self.delay[j].append((t, m.position[0]))
            self.tau[j] = m.position[0]
            self._stepped(j, DELAY, t)

    def _on_error(self, j: int, m) -> None:
        self.err[j] = m.vector.z
        self._stepped(j, TRACKING_ERROR, _t(m))

    def _on_status(self, j: int, m) -> None:
        level = m.level if isinstance(m.level, int) else ord(m.level)  # a 'byte' field
        if level == self._error and self.status[j][0] != self._error:
            self.faults[j] += 1
        self.status[j] = (level, m.message)

    def _on_diagnostics(self, m) -> None:
        for status in m.status:
            self.node_counts[status.name.lstrip('/')] = {kv.key: kv.value for kv in status.values}

    def _on_reference(self, m) -> None:
        if self.t_start is None and m.points:
            tfs = m.points[0].time_from_start
            if tfs.sec or tfs.nanosec:
                self.t_start = _t(m) - stamp_to_sec(tfs)

    # ---- progress
    def _stepped(self, j: int, k: int, t: float) -> None:
        """Robot ``j``'s topic ``k`` has reached ``t``: the progress is the instant every
        robot's every scored topic has reached (while time is held at the start, each
        publisher repeats its newest message until it has matched this monitor)."""
        ts = self.topic_t[j]
        if t <= ts[k]:
            return
        ts[k] = t
        step = min(ts[i] for i in self.progress_topics)
        if step <= self.step_t[j]:
            return
        self.step_t[j] = step
        low = min(self.step_t)
        if low > self.progress_t:
            self.progress_t = low
            if self.progress_pub is not None:
                sec_to_stamp(low, self._progress.stamp)
                self.progress_pub.publish(self._progress)

    def _repeat_progress(self) -> None:
        if self.progress_t > -math.inf:
            self.progress_pub.publish(self._progress)

    def data_time(self) -> float:
        """The newest instant every robot's steps have reached this monitor."""
        return self.progress_t

    # ---- what the runner asks
    def unmatched(self) -> list[str]:
        return [s.topic_name for s in self.subs if s.get_publisher_count() == 0]

    def now(self) -> float:
        return self.clock.now().nanoseconds * 1e-9

    def positions(self) -> list[tuple[float, float] | None]:
        return [(m[-1][1], m[-1][2]) if m else None for m in self.mocap]

    def min_gap(self) -> float:
        pos = [p for p in self.positions() if p is not None]
        d = [math.dist(pos[i], pos[k]) for i in range(len(pos)) for k in range(i + 1, len(pos))]
        return min(d) if d else math.nan

    def series(self, t_from: float, t_to: float, orientation_is_true: bool = True):
        """Every robot's :class:`~formation_ros.analysis.metrics.RobotSeries` over
        ``[t_from, t_to]`` (time from ``t_from``; both ends included, up to
        :data:`STAMP_TOLERANCE`); without a true orientation its heading columns are NaN."""
        t_range = (t_from - STAMP_TOLERANCE, t_to + STAMP_TOLERANCE)
        out = []
        for j in range(len(self.robots)):
            d = np.array(self.desired[j], dtype=float).reshape(-1, 4)
            m = np.array(self.mocap[j], dtype=float).reshape(-1, 7)
            e = np.array(self.estimated[j], dtype=float).reshape(-1, 2)
            c = np.array(self.cmd[j], dtype=float).reshape(-1, 3)
            tau = np.array(self.delay[j], dtype=float).reshape(-1, 2)
            th = (quaternion_yaw(m[:, 3], m[:, 4], m[:, 5], m[:, 6]) if orientation_is_true
                  else np.full(m.shape[0], np.nan))
            out.append(build_series(robot_label(j), (d[:, 0], d[:, 1], d[:, 2], d[:, 3]),
                                    (m[:, 0], m[:, 1], m[:, 2], th), (e[:, 0], e[:, 1]),
                                    (c[:, 0], c[:, 1], c[:, 2]), (tau[:, 0], tau[:, 1]),
                                    t0=t_from, t_range=t_range))
        return out
