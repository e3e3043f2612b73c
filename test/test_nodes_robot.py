"""leader/follower nodes over DDS, on simulated time in lock step with the test.

Most tests run the node in the test process under a :class:`LockstepWorld` (mocap,
reference and the robot ahead, stepped 10 ms at a time with ``/clock``) and assert on
header stamps and simulated time, exactly: a loaded machine makes them slower, not
different. The tests at the bottom run the executable in a subprocess on wall time, for
what only exists there: signal handling, the end of the process, the real-time watchdog.
"""
from __future__ import annotations

import math
import signal
import time

import pytest

from _lockstep_world import LockstepWorld  # noqa: I100
from _nodes_support import NodeProcess, World, node_cmd, wait_for  # noqa: I100

from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402
from rcl_interfaces.msg import Parameter as ParameterMsg  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402

pytestmark = pytest.mark.dds

PERIOD = 0.02
NO_GUARD = Parameter('safety_distance', value=0.0)


@pytest.fixture
def world():
    """``world(role, index, *params, **kw)`` → a running :class:`LockstepWorld`."""
    made = []

    def make(role: str = 'follower', index: int = 1, *params, run: bool = True, **kw):
        w = LockstepWorld(role, index, *params, **kw)
        made.append(w)
        if run:
            w.run_until(lambda: w.moving_since(w.T0), 1.0, 'the node to drive')
            w.run(0.3)
        return w

    yield make
    for w in made:
        w.close()


# ---------------------------------------------------------------- watchdogs

@pytest.mark.parametrize('which, timeout, every', [('own', 0.2, 0.01), ('pred', 0.2, 0.01),
                                                   ('ref', 0.25, 0.02),
                                                   ('delay', 0.25, 0.02)])
def test_a_stale_input_stops_the_robot_warns_once_and_it_resumes(world, which, timeout, every):
    w = world('follower', 1, NO_GUARD)
    label = {'own': 'own pose', 'pred': 'predecessor pose', 'ref': 'reference',
             'delay': 'delay chain'}[which]
    assert w.moving_since(w.t - 0.1)
    if every == 0.02 and w.k % 2:
        w.step()                            # stop it right after one of its messages
    t_last = w.t                            # the stamp of its last message
    setattr(w, f'{which}_on', False)
    t_zero = w.run_until(lambda: w.first_zero_after(t_last) is not None, 1.0, 'a zero')
    # stale once the timeout old, seen at the first 20 ms watchdog tick from then
    assert timeout - 1e-9 <= t_zero - t_last <= timeout + PERIOD + 1e-9, t_zero - t_last
    # zero at every control period while the fault lasts, and nothing else
    w.run(0.4)
    held = w.after_first_zero(t_last)
    assert all(nu == 0.0 and om == 0.0 for _, nu, om in held)
    stamps = sorted({round(s, 6) for s, _, _ in held})
    assert all(round((b - a) * 1000) == 20 for a, b in zip(stamps, stamps[1:])), stamps
    assert len(stamps) == 21, stamps          # t_zero .. t_zero + 0.4 s
    assert w.status_now()[0] == DiagnosticStatus.ERROR
    assert f'{label} stale' in w.status_now()[1]
    # back: the robot resumes without help, at the first step after the input's first
    # message (own, pred: 0.01-0.02 s; reference, delay: 0.04 s measured)
    t_on = w.t
    setattr(w, f'{which}_on', True)
    t_move = w.run_until(lambda: w.moving_since(t_on), 0.2, 'moving again')
    assert t_move - t_on <= every + PERIOD + 0.01 + 1e-9
    w.run(0.1)
    assert w.status_now() == (DiagnosticStatus.OK, 'running')
    assert w.log_count(f'fault: {label} stale') == 1, w.logs
    assert w.log_count('running again after') == 1, w.logs
    # the first command after the fault is no jump: within the robot's limits
    nu, om = w.cmds_since(t_on)[0][1:]
    assert abs(nu) <= 0.3 + 1e-9


def test_upstream_fault_stops_the_follower_at_once(world):
    w = world('follower', 1, NO_GUARD)
    t = w.t
    w.publish_pred_status(DiagnosticStatus.ERROR, 'fault: own pose stale')
    w.deliver({w.pred_status_pub.topic_name: 1})
    assert w.first_zero_after(t) == t          # in the same instant, before any step
    w.step()
    assert 'khepera0 in fault' in w.status_now()[1]
    w.run(0.2)
    assert not any(nu or om for _, nu, om in w.after_first_zero(t))
    t2 = w.t
    w.publish_pred_status(DiagnosticStatus.OK)
    w.deliver({w.pred_status_pub.topic_name: 1})
    # at the next step: 0.01-0.02 s after the status (0.03 s from an odd instant)
    assert w.run_until(lambda: w.moving_since(t2), 0.1, 'moving again') - t2 <= 0.03 + 1e-9


# ---------------------------------------------------------------- input checks

def test_bad_poses_are_rejected_counted_and_do_not_stop_the_robot(world):
    w = world('follower', 1, NO_GUARD)
    before = w.fresh_diag()
    resent = w.resent
    x, y = w.robot.x, w.robot.y
    t1 = w.t_ns                                 # this instant's sample is out already
    ms = 10_000_000
    for t_ns, px, py, frame in [(t1, x, y, 'world'),               # duplicate stamp
                                (t1 - 50 * ms, x, y, 'world'),     # backwards
                                (t1 + ms, math.nan, y, 'world'),   # NaN
                                (t1 + 2 * ms, x, math.inf, 'world'),   # Inf
                                (t1 + 3 * ms, x + 1.0, y, 'world'),    # a 1 m jump in 30 ms
                                (t1 + 4 * ms, x, y, 'map')]:           # wrong frame
        w.send(w.own_pub, w.pose_msg(px, py, t_ns, frame))
    after = w.fresh_diag()

    def delta(k):
        return int(after[f'own_pose.{k}']) - int(before[f'own_pose.{k}'])
    # a mocap sample sent again by the world (lost, or late) is a duplicate at most
    assert 1 <= delta('rejected_duplicate') <= 1 + w.resent - resent
    assert delta('rejected_backward') == 1
    assert delta('rejected_nonfinite') == 2
    assert delta('rejected_jump') == 1
    assert delta('rejected_frame') == 1
    assert after['faults'] == '0'
    assert w.moving_since(w.t - 0.1)
    for reason in ('backward', 'nonfinite', 'jump', 'frame'):
        assert w.log_count(f"'{reason}' rejections are only counted") == 1, w.logs
    # a sample again (a held simulator, some mocap drivers) is only counted
    assert w.log_count("'duplicate' rejections") == 0, w.logs
    assert w.log_count("frame_id 'map' is not world_frame 'world'") == 1


def test_the_predecessor_pose_is_gated_too(world):
    w = world('follower', 1, NO_GUARD)
    before = w.fresh_diag()
    w.send(w.pred_pub, w.pose_msg(math.nan, 0.0, w.t_ns + 1_000_000))
    after = w.fresh_diag()
    assert (int(after['predecessor_pose.rejected_nonfinite'])
            - int(before['predecessor_pose.rejected_nonfinite'])) == 1
    assert after['faults'] == '0' and w.moving_since(w.t - 0.1)


# ---------------------------------------------------------------- e-stop

def test_estop_stops_in_the_same_instant_latches_and_releases(world):
    w = world('follower', 1, NO_GUARD)
    t = w.t
    w.estop(True)
    assert w.first_zero_after(t) == t          # at once, not at the next step
    w.run(0.6)                                 # every input stays fresh: still stopped
    assert not any(nu or om for _, nu, om in w.after_first_zero(t))
    assert w.status_now()[0] == DiagnosticStatus.ERROR
    assert 'e-stop' in w.status_now()[1]
    t2 = w.t
    w.estop(False)
    assert w.run_until(lambda: w.moving_since(t2), 0.1, 'moving again') - t2 <= PERIOD
    assert w.fresh_diag()['estops'] == '1'


def test_a_node_started_after_the_estop_stays_stopped(world):
    w = world('leader', 0, estop=True, run=False)
    w.run(0.5)
    assert len(w.cmds) >= 20 and not w.moving_since(0.0)    # zero every period
    assert 'e-stop' in w.status_now()[1]
    t = w.t
    w.estop(False)
    assert w.run_until(lambda: w.moving_since(t), 0.1, 'moving') - t <= PERIOD


def test_estop_required_holds_a_node_until_the_estop_topic_is_heard(world):
    """The e-stop publisher is in the graph but silent: with estop_required a node keeps
    sending zero (for 2.5 s here, past the 1 s grace without it) until a latched false."""
    w = world('leader', 0, Parameter('estop_required', value=True), estop_publisher=True,
              run=False)
    w.run(2.5)
    assert len(w.cmds) >= 120 and not w.moving_since(0.0)
    t = w.t
    w.estop(False)
    assert w.run_until(lambda: w.moving_since(t), 0.1, 'moving') - t <= PERIOD


# ---------------------------------------------------------------- proximity guard

def test_the_proximity_guard_holds_a_follower_too_close_and_releases_it(world):
    # default safety distance 0.13 + 0.03 m; a jump margin that lets the robot ahead be
    # put 5 cm in front of it from one sample to the next
    w = world('follower', 1, Parameter('jump_margin', value=1.0))
    lx, ly, _, _ = w.circle.sample(w.now_rel() + w.PERIOD)
    t = w.t
    w.pred_offset = (w.robot.x + 0.05 - lx, w.robot.y - ly)   # 5 cm ahead of it
    t_zero = w.run_until(lambda: w.first_zero_after(t) is not None, 0.1, 'held')
    assert t_zero - t <= PERIOD + 1e-9
    w.step()
    assert w.status_now() == (DiagnosticStatus.WARN, 'running: held by the proximity guard')
    w.run(0.3)
    assert not any(nu or om for _, nu, om in w.after_first_zero(t))
    t2 = w.t
    w.pred_offset = (0.0, 0.0)
    assert w.run_until(lambda: w.moving_since(t2), 0.1, 'released') - t2 <= PERIOD + 1e-9
    w.step()
    assert w.status_now() == (DiagnosticStatus.OK, 'running')
    assert w.log_count('proximity guard released') == 1


# ---------------------------------------------------------------- runtime parameters

def _call(w, fut):
    w.wait(fut.done, 'a parameter service reply')
    return fut.result()


def _set(w, client, params):
    return _call(w, client.set_parameters(params)).results


def _get(w, client, names):
    return [Parameter.from_parameter_msg(ParameterMsg(name=n, value=v)).value
            for n, v in zip(names, _call(w, client.get_parameters(names)).values)]


def test_a_negative_gain_update_is_refused_and_values_stay(world):
    w = world('follower', 1, NO_GUARD)
    client = AsyncParameterClient(w.test, 'follower_1')
    assert client.wait_for_services(timeout_sec=20.0)
    for value in (-1.0, 0.0, -3):
        (res,) = _set(w, client, [Parameter('k_a', value=value)])
        assert not res.successful
        assert 'k_a' in res.reason, res.reason
    (res,) = _set(w, client, [Parameter('index', value=2)])          # read-only
    assert not res.successful
    assert _get(w, client, ['k_a', 'index']) == [3.0, 1]
    d = w.fresh_diag()
    assert d['gain_updates'] == '0' and d['faults'] == '0'
    # a good update is applied and the robot keeps driving
    (res,) = _set(w, client, [Parameter('k_a', value=2.5)])
    assert res.successful, res.reason
    assert _get(w, client, ['k_a']) == [2.5]
    assert w.node.agent.gains.k_a == 2.5
    t = w.t
    assert w.fresh_diag()['gain_updates'] == '1'
    assert w.moving_since(t)
    assert w.log_count('parameters updated: k_a=2.5') == 1


def test_shutdown_parameter_stops_the_robot(world):
    """The node's side; that the process then exits is checked on wall time below."""
    w = world('follower', 1, NO_GUARD)
    client = AsyncParameterClient(w.test, 'follower_1')
    assert client.wait_for_services(timeout_sec=20.0)
    (res,) = _set(w, client, [Parameter('shutdown', value=True)])
    assert res.successful, res.reason
    assert w.node.shutdown_requested
    w.wait(lambda: w.got['cmd'] >= w.sent['cmd'], 'the zero command')
    assert w.cmds[-1][1:] == (0.0, 0.0)
    assert w.log_count('shutdown requested by parameter') == 1


def test_stamped_commands_carry_the_step_time_and_end_with_zero(world):
    w = world('leader', 0)
    steps = [s for s, _, _ in w.cmds_since(w.T0 + 0.1)]
    # one command per 20 ms step, stamped with that step's mocap instant
    assert len(steps) >= 10
    assert all(round((b - a) * 1000) == 20 for a, b in zip(steps, steps[1:])), steps
    w.node.on_shutdown()
    w.wait(lambda: w.got['cmd'] >= w.sent['cmd'], 'the zero command')
    assert w.cmds[-1] == (w.t, 0.0, 0.0)


# ---------------------------------------------------------------- telemetry rate

def test_telemetry_rate_thins_the_visualisation_topics_not_the_command_or_delay(world):
    """telemetry_rate:=10 at a 20 ms period: estimated_pose, desired_pose and
    tracking_error go out at every 5th step (stamped with that step), while the command
    and the delay chain still go out at every step."""
    from geometry_msgs.msg import PoseStamped, Vector3Stamped

    from formation_ros.contract import RELIABLE_QOS
    from formation_ros.convert import stamp_to_sec

    w = world('leader', 0, Parameter('telemetry_rate', value=10.0), run=False)
    got = {'desired_pose': [], 'estimated_pose': [], 'tracking_error': []}
    types = {'desired_pose': PoseStamped, 'estimated_pose': PoseStamped,
             'tracking_error': Vector3Stamped}
    subs = []
    for topic, typ in types.items():
        subs.append(w.test.create_subscription(
            typ, f'/{w.name}/{topic}',
            lambda m, k=topic: got[k].append(round(stamp_to_sec(m.header.stamp), 6)),
            RELIABLE_QOS))
    w.wait(lambda: all(w.node.est_pub.get_subscription_count() >= 1 for _ in (0,))
           and w.node.err_pub.get_subscription_count() >= 1
           and w.node.des_pub.get_subscription_count() >= 1, 'the telemetry subscriptions')
    w.run(1.0)
    steps = [round(s, 6) for s, _, _ in w.delays]
    assert len(steps) == w.node.counts['steps'] >= 45
    want = steps[::5]
    for topic in got:
        w.wait(lambda k=topic: len(got[k]) >= len(want), f'{topic} of every 5th step')
        assert got[topic] == want, topic


def test_telemetry_goes_only_to_topics_someone_subscribes_to(world):
    """Nobody subscribes to estimated_pose or tracking_error: the node does not publish
    them (the command and the delay chain go out every step regardless); once a
    subscriber has matched, estimated_pose goes out at every step."""
    from geometry_msgs.msg import PoseStamped

    from formation_ros.contract import RELIABLE_QOS

    w = world('leader', 0, run=False)
    sent = {'est': 0, 'err': 0}
    for key, pub in (('est', w.node.est_pub), ('err', w.node.err_pub)):
        inner = pub.publish

        def counted(msg, key=key, inner=inner):
            sent[key] += 1
            inner(msg)
        pub.publish = counted
    w.run(0.5)
    assert w.node.counts['steps'] >= 20 and len(w.delays) == w.node.counts['steps']
    assert sent == {'est': 0, 'err': 0}
    got = []
    w.test.create_subscription(PoseStamped, f'/{w.name}/estimated_pose', got.append,
                               RELIABLE_QOS)
    w.wait(lambda: w.node.est_pub.get_subscription_count() >= 1, 'the subscription')
    before = w.node.counts['steps']
    w.run(0.5)
    assert sent['est'] == w.node.counts['steps'] - before >= 20 and sent['err'] == 0
    w.wait(lambda: len(got) >= sent['est'], 'every estimated pose')


# ---------------------------------------------------------------- the process, on wall time

@pytest.mark.parametrize('role, index, how', [('leader', 0, 'SIGINT'),
                                              ('follower', 1, 'SIGTERM'),
                                              ('follower', 1, 'shutdown')])
def test_wall_clock_the_process_ends_cleanly_with_a_zero_command(tmp_path, role, index, how):
    """WALL CLOCK: the executable under a real-time world (signals, the end of the process).
    Bounds are for a loaded machine: generous deadlines, exact content."""
    w = World(index=index, lag=3.5)
    p = NodeProcess(node_cmd(role, 'safety_distance:=0.0', index=index), tmp_path, role)
    try:
        assert w.wait_running(60), f'node never ran:\n{p.output()}'
        t_end = time.monotonic()
        if how == 'shutdown':
            client = AsyncParameterClient(w.node, 'follower_1')
            assert client.wait_for_services(timeout_sec=30.0)
            fut = client.set_parameters([Parameter('shutdown', value=True)])
            assert wait_for(fut.done, 30) and fut.result().results[0].successful
        else:
            p.signal(getattr(signal, how))
        assert p.wait(timeout=30) == 0, p.output()
        assert 'Traceback' not in p.stderr(), p.stderr()
        assert 'shut down: zero command sent' in p.output()
        assert wait_for(lambda: w.cmds and w.cmds[-1][0] > t_end, 10)
        # the zero was the node's last word: nothing but zero after the first zero
        z = w.first_zero_after(t_end)
        assert z is not None and not w.moving_since(z + 1e-9)
        assert w.cmds[-1][1:] == (0.0, 0.0)
    finally:
        p.stop()
        w.close()


def test_wall_clock_the_real_time_watchdog_stops_and_resumes(tmp_path):
    """WALL CLOCK: the pose watchdog on wall time (how a lab runs it). The exact timing is
    checked on simulated time above; here only that it fires after the 0.2 s timeout and
    before a loaded machine's second, and that the robot resumes."""
    w = World(index=0)
    p = NodeProcess(node_cmd('leader'), tmp_path, 'leader')
    try:
        assert w.wait_running(60), f'node never ran:\n{p.output()}'
        t_off = time.monotonic()
        w.own_on = False
        assert wait_for(lambda: w.first_zero_after(t_off) is not None, 10), p.output()
        assert 0.2 - 0.02 <= w.first_zero_after(t_off) - t_off <= 1.2
        t_on = time.monotonic()
        w.own_on = True
        assert wait_for(lambda: w.moving_since(t_on), 10), p.output()
        assert 'fault: own pose stale' in p.output()
    finally:
        p.stop()
        w.close()


# ---------------------------------------------------------------- the node is the core

@pytest.mark.parametrize('scramble', [False, True], ids=['identity', 'scrambled'])
@pytest.mark.parametrize('role, index', [('leader', 0), ('follower', 1), ('follower', 2)])
def test_every_command_is_the_core_agents_bit_for_bit(world, role, index, scramble):
    """The node is thin: its commands over 3 s of simulated time are those of a core
    RobotAgent fed the same samples (reference, robot ahead, delay chain, own pose) in
    the same order, compared exactly. The agent sees positions only, so with a random
    orientation in every mocap pose (scrambled) the commands are still the same, bit for
    bit: the node never reads the orientation."""
    from formation_ros.core.agent import Gains, RobotAgent
    from formation_ros.core.delay import DelayInfo
    from formation_ros.core.reference import ReferenceHistory
    from formation_ros.core.robot import preset

    w = world(role, index, run=False, scramble=scramble)
    w.run(3.0)
    n = w.node
    agent = RobotAgent(index, Gains(), robot=preset('khepera3'),
                       safety_distance=n.params['safety_distance'],
                       speed_law=n.params['speed_law'],
                       heading_from_motion=n.params['heading_from_motion'] or None)
    hist = ReferenceHistory(300.0)
    pred, upstream = None, None
    expected = []
    for kind, t, *v in w.log:
        if kind == 'ref':
            hist.add(t, *v)
        elif kind == 'pred':
            pred = list(v)
        elif kind == 'delay':
            upstream = DelayInfo(*v)
        else:
            agent.on_position(t, *v)
            if agent.due(t):
                out = agent.step(t, hist, pred, upstream)
                expected.append((t, out.nu, out.omega))
    # the zeros it sent while waiting for its inputs are no steps
    got = [(round(t, 6), nu, om) for t, nu, om in w.cmds if (nu, om) != (0.0, 0.0)]
    want = [(round(t, 6), nu, om) for t, nu, om in expected if (nu, om) != (0.0, 0.0)]
    # a follower's first commands are zero (no step count); follower 2 waits longest for
    # a reference its delay reaches back to (measured 63 of its steps non-zero)
    assert len(want) >= (80 if index < 2 else 50)
    for a, b in zip(got, want):
        assert a == b, (a, b)
    assert len(got) == len(want)
