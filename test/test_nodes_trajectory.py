"""The trajectory node over DDS: reference stream, desired path, start service."""
from __future__ import annotations

import math
import time

import pytest

from _nodes_support import NodeProcess, node_cmd, spin_in_thread, wait_for  # noqa: I100

import rclpy  # noqa: E402
from nav_msgs.msg import Path  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402
from trajectory_msgs.msg import MultiDOFJointTrajectory  # noqa: E402

from formation_ros.core.reference import Circle, Waypoints  # noqa: E402
from formation_ros.nodes.common import LATCHED_QOS, REFERENCE_QOS, stamp_to_sec  # noqa: E402

pytestmark = pytest.mark.dds


class Listener:
    def __init__(self):
        self.ctx = Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node("test_traj_listener", context=self.ctx)
        self.refs = []
        self.paths = []
        self.node.create_subscription(MultiDOFJointTrajectory, "/formation/reference",
                                      lambda m: self.refs.append((time.monotonic(), m)),
                                      REFERENCE_QOS)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.th = spin_in_thread(self.ctx, self.ex)

    def subscribe_path(self):
        """A late joiner (after the path went out): transient local must still deliver it."""
        self.node.create_subscription(Path, "/formation/desired_path", self.paths.append,
                                      LATCHED_QOS)

    def close(self):
        self.ex.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)
        self.th.join(timeout=2)


@pytest.fixture
def listener():
    li = Listener()
    yield li
    li.close()


def point(m):
    p = m.points[0]
    tr, v, a = p.transforms[0].translation, p.velocities[0].linear, p.accelerations[0].linear
    return (stamp_to_sec(m.header.stamp), tr.x, tr.y, v.x, v.y, a.x, a.y,
            p.time_from_start.sec + p.time_from_start.nanosec * 1e-9)


def test_circle_stream_rate_content_and_late_joining_path(listener, tmp_path):
    p = NodeProcess(node_cmd("trajectory"), tmp_path, "trajectory")
    try:
        assert wait_for(lambda: len(listener.refs) > 5, 25), p.output()
        time.sleep(2.0)
        got = [point(m) for _, m in list(listener.refs)]
        recent = [g for g in got if g[0] > got[-1][0] - 1.5]
        rate = (len(recent) - 1) / (recent[-1][0] - recent[0][0])
        assert 40.0 < rate < 60.0, rate
        c = Circle()
        t_start = got[-1][0] - got[-1][7]        # stamp − time_from_start
        for t, x, y, vx, vy, ax, ay, tfs in got[-20:]:
            assert t - t_start == pytest.approx(tfs, abs=1e-6)
            ex = c.sample(tfs)
            assert (x, y, vx, vy) == pytest.approx(ex, abs=1e-9)
            assert (ax, ay) == pytest.approx(c.acceleration(tfs), abs=1e-9)
        stamps = [g[0] for g in got]
        assert all(b > a for a, b in zip(stamps, stamps[1:]))
        m = listener.refs[-1][1]
        assert m.header.frame_id == "world" and len(m.points) == 1
        listener.subscribe_path()
        assert wait_for(lambda: listener.paths, 5)
        path = listener.paths[0]
        assert len(path.poses) == 400 and path.header.frame_id == "world"
        radii = [math.hypot(ps.pose.position.x, ps.pose.position.y) for ps in path.poses]
        assert min(radii) == pytest.approx(0.3) and max(radii) == pytest.approx(0.3)
    finally:
        p.stop()


def test_without_autostart_it_holds_the_first_point_until_start(listener, tmp_path):
    wp = tmp_path / "path.yaml"
    wp.write_text("speed: 0.05\nwaypoints:\n  - [0.0, 0.0]\n  - [0.5, 0.0]\n  - [0.5, 0.5]\n")
    p = NodeProcess(node_cmd("trajectory", "trajectory:=waypoints",
                             f"waypoints_file:={wp}", "autostart:=false",
                             "start_delay:=0.3"), tmp_path, "trajectory")
    try:
        assert wait_for(lambda: len(listener.refs) > 20, 25), p.output()
        for _, m in list(listener.refs):
            _, x, y, vx, vy, ax, ay, tfs = point(m)
            assert (x, y, vx, vy, tfs) == (0.0, 0.0, 0.0, 0.0, 0.0)
        cli = listener.node.create_client(Trigger, "/trajectory/start")
        assert cli.wait_for_service(timeout_sec=10)
        fut = cli.call_async(Trigger.Request())
        assert wait_for(fut.done, 5)
        assert fut.result().success, fut.result().message
        t_call = time.monotonic()
        fut2 = cli.call_async(Trigger.Request())
        assert wait_for(fut2.done, 5)
        assert not fut2.result().success and "already started" in fut2.result().message
        # at rest during start_delay, then moving along the path at 0.05 m/s
        assert wait_for(lambda: point(listener.refs[-1][1])[3] > 0.0, 3)
        moving = [(mono, point(m)) for mono, m in list(listener.refs) if mono > t_call]
        first_move = next(mono for mono, pt in moving if pt[3] > 0.0)
        assert 0.2 < first_move - t_call < 0.3 + 0.15
        time.sleep(1.0)
        _, x, y, vx, vy, _, _, tfs = point(listener.refs[-1][1])
        ref = Waypoints.from_file(wp)
        assert (x, y, vx, vy) == pytest.approx(ref.sample(tfs), abs=1e-9)
        assert math.hypot(vx, vy) == pytest.approx(0.05, rel=1e-6)
    finally:
        p.stop()


def test_on_held_simulated_time_a_late_subscriber_still_gets_the_reference(listener, tmp_path):
    """A convoy in lock step holds simulated time at its first step until every robot has
    stepped; a robot whose reference subscription matches after the one reference of
    that step went out must still get it (the trajectory repeats it while time stands
    still), or the clock and the robot wait for each other."""
    from rosgraph_msgs.msg import Clock

    from formation_ros.nodes.sim_clock import CLOCK_QOS

    clock_pub = listener.node.create_publisher(Clock, "/clock", CLOCK_QOS)
    held_ns = 20_000_000

    def publish_clock(ns):
        m = Clock()
        m.clock.sec, m.clock.nanosec = divmod(ns, 1_000_000_000)
        clock_pub.publish(m)

    p = NodeProcess(node_cmd("trajectory", "use_sim_time:=true"), tmp_path, "trajectory")
    try:
        assert wait_for(lambda: clock_pub.get_subscription_count() >= 1, 25), p.output()
        # time starts and stays at one step (republished, as sim_clock does while held)
        deadline = time.monotonic() + 15
        while not listener.refs and time.monotonic() < deadline:
            publish_clock(held_ns)
            time.sleep(0.01)
        assert listener.refs, p.output()
        assert stamp_to_sec(listener.refs[0][1].header.stamp) == pytest.approx(0.02)
        late = []
        listener.node.create_subscription(MultiDOFJointTrajectory, "/formation/reference",
                                          late.append, REFERENCE_QOS)
        deadline = time.monotonic() + 10
        while not late and time.monotonic() < deadline:
            publish_clock(held_ns)
            time.sleep(0.01)
        assert late, "the late subscriber got no reference while time was held"
        assert all(stamp_to_sec(m.header.stamp) == pytest.approx(0.02) for m in late)
    finally:
        p.stop()
