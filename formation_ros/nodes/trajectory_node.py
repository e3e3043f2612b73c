"""``trajectory``: the leader's desired trajectory ``x_d(t)`` as a stamped stream.

Publishes ``/formation/reference`` (``trajectory_msgs/MultiDOFJointTrajectory``, one point a
message, at ``publish_rate`` from the node clock) and ``/formation/desired_path``
(``nav_msgs/Path``, transient local, the whole path once). The trajectory is the paper's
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
from std_srvs.srv import Trigger
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

from ..bag.topics import DEFAULT_ROBOTS, ESTOP_STATE_TOPIC, ESTOP_TOPIC
from ..core.errors import FormationError, ParameterError
from ..core.reference import make_trajectory
from .common import (LATCHED_QOS, REFERENCE_QOS, RELIABLE_QOS, Param, ParameterSet,
                     int_at_least, name_list, non_negative, one_of, positive,
                     repeat_while_held, run, sec_to_stamp)
from .estop import EstopRelay, EstopService

TRAJECTORIES = ("circle", "lemniscate", "waypoints")


def trajectory_params() -> list[Param]:
    return [
        Param("trajectory", "circle", "circle | lemniscate (the paper's (27)) | waypoints",
              one_of(*TRAJECTORIES), read_only=True),
        Param("waypoints_file", "", "YAML or CSV waypoint file, for trajectory:=waypoints",
              read_only=True),
        Param("speed", 0.0, "waypoint path speed [m/s]; 0 = the file's speed", non_negative,
              lo=0.0, hi=100.0, read_only=True),
        Param("loop", False, "waypoint path: true = closed path that repeats; false = as "
              "the file says (open unless it says loop: true)", read_only=True),
        Param("start_delay", 0.0, "seconds from the start (autostart or ~/start) to motion",
              non_negative, lo=0.0, hi=86400.0, read_only=True),
        Param("autostart", True, "start at once; false = hold the first point until ~/start",
              read_only=True),
        Param("publish_rate", 50.0, "reference messages per second [Hz]", positive, lo=1.0,
              hi=1000.0, read_only=True),
        Param("world_frame", "world", "frame_id of the reference and the path", read_only=True),
        Param("path_points", 400, "poses in /formation/desired_path", int_at_least(2), lo=2,
              hi=100000, read_only=True),
        Param("reference_topic", "/formation/reference", "reference stream topic",
              read_only=True),
        Param("path_topic", "/formation/desired_path", "desired path topic", read_only=True),
        Param("robots", list(DEFAULT_ROBOTS), "the convoy's robots: the e-stop service "
              "waits for each one's acknowledgement", name_list, read_only=True),
        Param("estop_topic", ESTOP_TOPIC, "convoy e-stop command (std_msgs/Bool)",
              read_only=True),
        Param("estop_state_topic", ESTOP_STATE_TOPIC, "e-stop state every node passes on "
              "(latched)", read_only=True),
        Param("estop_timeout", 3.0, "wall seconds the /formation/estop service waits for "
              "every robot's acknowledgement", positive, lo=0.01, hi=600.0, read_only=True),
    ]


def _heading_quat(q, vx: float, vy: float) -> None:
    th = math.atan2(vy, vx) if (vx or vy) else 0.0
    q.x = q.y = 0.0
    q.z = math.sin(0.5 * th)
    q.w = math.cos(0.5 * th)


class TrajectoryNode(Node):
    def __init__(self, node_name: str = "trajectory", **kwargs):
        super().__init__(node_name, **kwargs)
        self.params = p = ParameterSet(self, trajectory_params())
        name = p["trajectory"]
        try:
            self.traj = make_trajectory(name, p["waypoints_file"], p["speed"] or None,
                                        True if p["loop"] else None)
        except FormationError as e:
            which = "speed" if "speed" in str(e) else "waypoints_file"
            raise ParameterError(f"parameter '{which}': {e}") from None
        self.name_ = name
        self.frame = p["world_frame"]
        self.start_delay = p["start_delay"]
        self.autostart = p["autostart"]
        self.t_start: float | None = None
        self.published = 0
        self.counts_caught_up = 0     # samples published by the held-time check (below)
        x0, y0, _, _ = self.traj.sample(0.0)
        self._rest = (x0, y0, 0.0, 0.0)
        self._accel = getattr(self.traj, "acceleration", None)

        msg = MultiDOFJointTrajectory()
        msg.header.frame_id = self.frame
        msg.joint_names = ["leader"]
        pt = MultiDOFJointTrajectoryPoint(transforms=[Transform()], velocities=[Twist()],
                                          accelerations=[Twist()])
        pt.transforms[0].rotation.w = 1.0
        msg.points = [pt]
        self._msg = msg
        self._pt = pt
        self.ref_pub = self.create_publisher(MultiDOFJointTrajectory, p["reference_topic"],
                                             REFERENCE_QOS)
        self.path_pub = self.create_publisher(Path, p["path_topic"], LATCHED_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", RELIABLE_QOS)
        self.create_service(Trigger, "~/start", self._on_start)
        self.estop = EstopRelay(self, p["estop_topic"], p["estop_state_topic"])
        self.estop_service = EstopService(self, p["robots"], p["estop_state_topic"],
                                          p["estop_timeout"])
        self._clock = self.get_clock()
        self._tick_timer = self.create_timer(1.0 / p["publish_rate"], self._tick)
        self.create_timer(1.0, self._publish_diagnostics)
        # simulated time held (a convoy in lock step waits at its first step for every
        # robot): the newest sample again, or a robot whose subscription matched after it
        # went out would wait for a reference that waits for it
        repeat_while_held(self, self._repeat_reference)
        self._publish_path()
        self.get_logger().info(
            f"trajectory '{name}'" + (f" from {p['waypoints_file']}" if name == "waypoints" else "")
            + (" starts at once" if self.autostart else " waits for ~/start")
            + (f" (+{self.start_delay} s)" if self.start_delay else ""))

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
            response.message = f"already started (motion from t={self.t_start:.3f} s)"
        else:
            t0 = self.start(now)
            response.success = True
            response.message = f"started: motion from t={t0:.3f} s"
            self.get_logger().info(response.message)
        return response

    def _tick(self) -> None:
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
        pt.time_from_start.sec, pt.time_from_start.nanosec = divmod(ns, 1_000_000_000)
        self.ref_pub.publish(msg)
        self.published += 1

    def _repeat_reference(self) -> None:
        """While held: the sample of the held instant if the timer has not fired for it
        (an executor can miss a wake-up on simulated time, and the held time repeated
        does not wake it again: the whole convoy waited on this reference for 3 s, once),
        else the newest again."""
        if not self.published:
            return
        due = self._tick_timer.time_until_next_call()
        if due is not None and due <= 0:
            self.counts_caught_up += 1
            self._tick()
        else:
            self.ref_pub.publish(self._msg)

    # ---------------------------------------------------------------- path, status

    def _publish_path(self) -> None:
        traj = self.traj
        span = getattr(traj, "period", None) or getattr(traj, "duration", None) or 60.0
        n = self.params["path_points"]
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
            _heading_quat(ps.pose.orientation, vx, vy)
            poses.append(ps)
        path.poses = poses
        self.path_pub.publish(path)

    def status(self) -> DiagnosticStatus:
        now = self._now()
        if self.t_start is None:
            level = DiagnosticStatus.WARN
            text = "waiting: start (call ~/start)" if not self.autostart else "waiting: clock"
        elif now < self.t_start:
            level = DiagnosticStatus.OK
            text = f"running: holding the first point, motion in {self.t_start - now:.1f} s"
        else:
            level = DiagnosticStatus.OK
            text = f"running: {self.name_}, t={now - self.t_start:.1f} s"
        st = DiagnosticStatus(level=level, name=self.get_fully_qualified_name(), message=text,
                              hardware_id="formation")
        st.values = [KeyValue(key="trajectory", value=self.name_),
                     KeyValue(key="published", value=str(self.published)),
                     KeyValue(key="caught_up", value=str(self.counts_caught_up)),
                     KeyValue(key="estop", value=str(self.estop.latch.engaged).lower())]
        return st

    def destroy_node(self) -> None:
        self.estop_service.close()
        super().destroy_node()

    def _publish_diagnostics(self) -> None:
        arr = DiagnosticArray(status=[self.status()])
        arr.header.stamp = self._clock.now().to_msg()
        self.diag_pub.publish(arr)


def main(args=None) -> int:
    return run(TrajectoryNode, args, prog="trajectory")


if __name__ == "__main__":
    sys.exit(main())
