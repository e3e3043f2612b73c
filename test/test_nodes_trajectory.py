"""The trajectory node over DDS: reference stream, desired path, start service.

On simulated time, the test owning /clock: the node in this process for the stream and
the start service, as a process for the reference repeated while time is held."""
from __future__ import annotations

import math
import time

import pytest

from _lockstep import NS, NodeUnderTest  # noqa: I100
from _nodes_support import NodeProcess, node_cmd, spin_in_thread, wait_for  # noqa: I100

import rclpy  # noqa: E402
from nav_msgs.msg import Path  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402
from trajectory_msgs.msg import MultiDOFJointTrajectory  # noqa: E402

from formation_ros.core.reference import Circle, Waypoints  # noqa: E402
from formation_ros.contract import LATCHED_QOS, REFERENCE_QOS  # noqa: E402
from formation_ros.convert import stamp_to_sec  # noqa: E402

pytestmark = pytest.mark.dds


class Listener:
    def __init__(self):
        self.ctx = Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node('test_traj_listener', context=self.ctx)
        self.refs = []
        self.paths = []
        self.node.create_subscription(MultiDOFJointTrajectory, '/formation/reference',
                                      lambda m: self.refs.append((time.monotonic(), m)),
                                      REFERENCE_QOS)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.th = spin_in_thread(self.ctx, self.ex)

    def subscribe_path(self):
        """A late joiner (after the path went out): transient local must still deliver it."""
        self.node.create_subscription(Path, '/formation/desired_path', self.paths.append,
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


@pytest.fixture
def traj():
    """``traj(*params)`` → a TrajectoryNode on simulated time in this process, the test
    owning /clock (:class:`NodeUnderTest`), its references collected in ``h.refs``."""
    made = []

    def make(*params):
        from formation_ros.nodes.trajectory import TrajectoryNode

        overrides = [Parameter('use_sim_time', value=True)] + [
            Parameter(k, value=v) for k, v in params]
        h = NodeUnderTest(lambda ctx: TrajectoryNode(context=ctx,
                                                     parameter_overrides=overrides))
        h.refs = []
        h.got = [0]

        def on_ref(m):
            h.got[0] += 1
            h.refs.append(m)
        h.test.create_subscription(MultiDOFJointTrajectory, '/formation/reference', on_ref,
                                   REFERENCE_QOS)
        h.count(h.node.ref_pub, 'ref')
        h.wait(lambda: h.node.ref_pub.get_subscription_count() >= 1, 'discovery')
        made.append(h)
        return h

    yield make
    for h in made:
        h.close()


def run_clock(h, t0_ns: int, t1_ns: int, step_ns: int = 10_000_000):
    """Step /clock from t0 to t1; after each instant, wait for what the node sent."""
    for t in range(t0_ns, t1_ns + 1, step_ns):
        h.tick(t)
        h.wait(lambda: h.got[0] >= h.sent['ref'], 'the references sent')


def test_circle_stream_rate_content_and_late_joining_path(traj):
    h = traj()
    run_clock(h, 1 * NS, 3 * NS)
    got = [point(m) for m in h.refs]
    # 50 Hz of simulated time exactly: one reference per 20 ms instant, stamped with it
    stamps = [round(g[0] * 1000) for g in got]
    assert len(got) >= 100
    assert all(b - a == 20 for a, b in zip(stamps, stamps[1:])), stamps
    c = Circle()
    t_start = got[-1][0] - got[-1][7]        # stamp − time_from_start
    for t, x, y, vx, vy, ax, ay, tfs in got:
        assert t - t_start == pytest.approx(tfs, abs=1e-6)
        assert (x, y, vx, vy) == pytest.approx(c.sample(tfs), abs=1e-9)
        assert (ax, ay) == pytest.approx(c.acceleration(tfs), abs=1e-9)
    m = h.refs[-1]
    assert m.header.frame_id == 'world' and len(m.points) == 1
    # a late joiner (after the path went out): transient local must still deliver it
    paths = []
    h.test.create_subscription(Path, '/formation/desired_path', paths.append, LATCHED_QOS)
    h.wait(lambda: paths, 'the latched path')
    path = paths[0]
    assert len(path.poses) == 400 and path.header.frame_id == 'world'
    radii = [math.hypot(ps.pose.position.x, ps.pose.position.y) for ps in path.poses]
    assert min(radii) == pytest.approx(0.3) and max(radii) == pytest.approx(0.3)
    # the latched reference history, for a follower started mid-run: from the start of
    # the motion (header.stamp) at 5 Hz, refreshed every second of it
    hist = []
    h.test.create_subscription(MultiDOFJointTrajectory, '/formation/reference_history',
                               hist.append, LATCHED_QOS)
    h.wait(lambda: hist, 'the latched reference history')
    m = hist[-1]
    assert stamp_to_sec(m.header.stamp) == pytest.approx(t_start, abs=1e-9)
    tfs = [p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in m.points]
    assert tfs[0] == 0.0 and got[-1][7] - 1.0 <= tfs[-1] <= got[-1][7], (tfs, got[-1])
    assert all(b - a == pytest.approx(0.2, abs=1e-9) for a, b in zip(tfs, tfs[1:-1])), tfs
    for p, s in zip(m.points, tfs):
        tr, v = p.transforms[0].translation, p.velocities[0].linear
        assert (tr.x, tr.y, v.x, v.y) == pytest.approx(c.sample(s), abs=1e-9)


def test_the_reference_history_spans_its_window_at_5_hz_and_ends_at_now():
    from formation_ros.nodes.trajectory import history_instants

    assert history_instants(0.0, 120.0) == [0.0]
    assert history_instants(0.5, 120.0) == pytest.approx([0.0, 0.2, 0.4, 0.5])
    assert history_instants(1.0, 120.0) == pytest.approx([0.0, 0.2, 0.4, 0.6, 0.8, 1.0])
    t = history_instants(300.03, 120.0)
    assert t[0] == pytest.approx(180.2) and t[-1] == 300.03 and len(t) == 601   # 600 + now


def test_on_simulated_time_the_clock_message_itself_publishes_every_instant(traj):
    """No ROS-time timer publishes the reference on simulated time (an executor can miss
    a timer's wake-up at a held tick, and a whole convoy then waited 3 s on it): setting
    the node's clock, with nothing spun, publishes the reference of every 20 ms instant
    reached, stamped exactly; a jump far ahead goes on from the newest instant."""
    from rclpy.time import Time

    h = traj()
    run_clock(h, 1 * NS, 1 * NS + 20_000_000)
    n = h.sent['ref']
    clock = h.node.get_clock()
    clock.set_ros_time_override(Time(nanoseconds=1 * NS + 65_000_000))
    assert h.sent['ref'] == n + 2                # 1.04 and 1.06, at once
    assert h.node._msg.header.stamp.nanosec == 60_000_000
    clock.set_ros_time_override(Time(nanoseconds=9 * NS + 5_000_000))
    assert h.sent['ref'] == n + 3                # far ahead: 9.00 only
    assert (h.node._msg.header.stamp.sec, h.node._msg.header.stamp.nanosec) == (9, 0)
    h.node.repeats.publish()                   # held: the newest again, same stamp
    assert h.sent['ref'] == n + 4 and h.node._msg.header.stamp.sec == 9


def test_without_autostart_it_holds_the_first_point_until_start(traj, tmp_path):
    wp = tmp_path / 'path.yaml'
    wp.write_text('speed: 0.05\nwaypoints:\n  - [0.0, 0.0]\n  - [0.5, 0.0]\n  - [0.5, 0.5]\n')
    h = traj(('trajectory', 'waypoints'), ('waypoints_file', str(wp)), ('autostart', False),
             ('start_delay', 0.3))
    run_clock(h, 1 * NS, 2 * NS)
    assert len(h.refs) >= 50
    for m in h.refs:
        _, x, y, vx, vy, ax, ay, tfs = point(m)
        assert (x, y, vx, vy, tfs) == (0.0, 0.0, 0.0, 0.0, 0.0)
    cli = h.test.create_client(Trigger, '/trajectory/start')
    h.wait(cli.service_is_ready, 'the start service')
    fut = cli.call_async(Trigger.Request())
    h.wait(fut.done, 'the start reply')
    assert fut.result().success, fut.result().message
    fut2 = cli.call_async(Trigger.Request())
    h.wait(fut2.done, 'the second start reply')
    assert not fut2.result().success and 'already started' in fut2.result().message
    # at rest for start_delay (simulated), then along the path at 0.05 m/s
    n = len(h.refs)
    run_clock(h, 2 * NS + 10_000_000, 4 * NS)
    after = [point(m) for m in h.refs[n:]]
    first_move = next(pt[0] for pt in after if pt[3] > 0.0)
    assert first_move - 2.0 == pytest.approx(0.3 + 0.02, abs=0.021)   # the next 20 ms tick
    assert all(pt[3] == 0.0 for pt in after if pt[0] < 2.3 - 1e-9)
    _, x, y, vx, vy, _, _, tfs = after[-1]
    ref = Waypoints.from_file(wp)
    assert (x, y, vx, vy) == pytest.approx(ref.sample(tfs), abs=1e-9)
    assert math.hypot(vx, vy) == pytest.approx(0.05, rel=1e-6)


def test_on_held_simulated_time_a_late_subscriber_still_gets_the_reference(listener, tmp_path):
    """A convoy in lock step holds simulated time at its first step until every robot has
    stepped; a robot whose reference subscription matches after the one reference of
    that step went out must still get it (the trajectory repeats it while time stands
    still), or the clock and the robot wait for each other."""
    from rosgraph_msgs.msg import Clock

    from formation_ros.contract import CLOCK_QOS

    clock_pub = listener.node.create_publisher(Clock, '/clock', CLOCK_QOS)
    held_ns = 20_000_000

    def publish_clock(ns):
        m = Clock()
        m.clock.sec, m.clock.nanosec = divmod(ns, 1_000_000_000)
        clock_pub.publish(m)

    p = NodeProcess(node_cmd('trajectory', 'use_sim_time:=true'), tmp_path, 'trajectory')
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
        listener.node.create_subscription(MultiDOFJointTrajectory, '/formation/reference',
                                          late.append, REFERENCE_QOS)
        deadline = time.monotonic() + 10
        while not late and time.monotonic() < deadline:
            publish_clock(held_ns)
            time.sleep(0.01)
        assert late, 'the late subscriber got no reference while time was held'
        assert all(stamp_to_sec(m.header.stamp) == pytest.approx(0.02) for m in late)
    finally:
        p.stop()
