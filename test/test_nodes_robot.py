"""leader/follower nodes in a subprocess, driven by a scripted world over real DDS.

Each test starts one robot node as a user would (``--ros-args -p ...``) and a test-side
:class:`World` that plays mocap, trajectory and the robot ahead, then asserts on the
commands the node sends, its status and its /diagnostics counters.
"""
from __future__ import annotations

import math
import signal
import time

import pytest

from _nodes_support import NodeProcess, World, node_cmd, wait_for  # noqa: I100

from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402
from rcl_interfaces.msg import Parameter as ParameterMsg  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402

pytestmark = pytest.mark.dds

PERIOD = 0.02
TOL = 0.04          # DDS delivery and scheduling on a loaded 2-core machine


@pytest.fixture
def rig(tmp_path):
    """``rig(role, index, *params)`` → (world, node process); both cleaned up."""
    made = []

    def make(role: str = "follower", index: int = 1, *params: str, lag: float = 3.5,
             stamped: bool = False):
        w = World(index=index, lag=lag, stamped=stamped)
        p = NodeProcess(node_cmd(role, *params, index=index), tmp_path, f"{role}{index}")
        made.append((w, p))
        assert w.wait_running(25), f"node never ran:\n{p.output()}"
        return w, p

    yield make
    for w, p in made:
        p.stop()
        w.close()


def assert_clean_log(p: NodeProcess) -> None:
    err = p.stderr()
    assert "Traceback" not in err, err


# ---------------------------------------------------------------- shutdown

@pytest.mark.parametrize("role, index", [("leader", 0), ("follower", 1)])
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_ends_cleanly_with_a_zero_command(rig, role, index, sig):
    w, p = rig(role, index, "safety_distance:=0.0")
    assert wait_for(lambda: w.moving_since(time.monotonic() - 0.05), 5)
    t_sig = time.monotonic()
    p.signal(sig)
    rc = p.wait(timeout=10)
    assert rc == 0, p.output()
    assert_clean_log(p)
    assert "shut down: zero command sent" in p.output()
    assert wait_for(lambda: w.cmds and w.cmds[-1][0] > t_sig, 2)
    last = w.cmds[-1]
    assert last[1] == 0.0 and last[2] == 0.0, last
    # the zero was the node's last word: nothing but zero after the first zero
    z = w.first_zero_after(t_sig)
    assert z is not None and not w.moving_since(z + 1e-9)


# ---------------------------------------------------------------- watchdogs

@pytest.mark.parametrize("which, timeout", [("own", 0.2), ("pred", 0.2), ("ref", 0.25),
                                            ("delay", 0.25)])
def test_a_stale_input_stops_the_robot_warns_once_and_it_resumes(rig, which, timeout):
    w, p = rig("follower", 1, "safety_distance:=0.0")
    label = {"own": "own pose", "pred": "predecessor pose", "ref": "reference",
             "delay": "delay chain"}[which]
    time.sleep(0.3)
    assert w.moving_since(time.monotonic() - 0.1)
    # stop that input (its last message goes out at ~t_off)
    t_off = time.monotonic()
    setattr(w, f"{which}_on", False)
    assert wait_for(lambda: w.first_zero_after(t_off) is not None, 2), p.output()
    t_zero = w.first_zero_after(t_off)
    # the last input message went out at most one publish period before t_off
    dt = t_zero - t_off
    pub_period = 0.01 if which in ("own", "pred") else 0.02
    assert timeout - pub_period - 0.01 <= dt <= timeout + PERIOD + TOL, dt
    # zero keeps coming at the control rate while the fault lasts, and nothing else
    time.sleep(0.4)
    held = w.cmds_since(t_zero)
    assert all(nu == 0.0 and om == 0.0 for _, nu, om in held)
    assert len(held) >= 0.4 / PERIOD * 0.6, len(held)
    assert w.status_now()[0] == DiagnosticStatus.ERROR
    assert f"{label} stale" in w.status_now()[1]
    # back: the robot resumes without help
    t_on = time.monotonic()
    setattr(w, f"{which}_on", True)
    assert wait_for(lambda: w.moving_since(t_on), 3), p.output()
    assert wait_for(lambda: w.status_now()[1] == "running", 2)
    out = p.output()
    assert out.count(f"fault: {label} stale") == 1, out
    assert out.count("running again after") == 1, out
    # the first command after the fault is no jump: within the robot's limits
    nu, om = w.cmds_since(t_on)[0][1:]
    assert abs(nu) <= 0.3 + 1e-9
    assert_clean_log(p)


def test_upstream_fault_stops_the_follower_at_once(rig):
    w, p = rig("follower", 1, "safety_distance:=0.0")
    time.sleep(0.2)
    t = time.monotonic()
    w.publish_pred_status(DiagnosticStatus.ERROR, "fault: own pose stale")
    assert wait_for(lambda: w.first_zero_after(t) is not None, 1)
    assert w.first_zero_after(t) - t <= PERIOD + TOL
    assert wait_for(lambda: "khepera0 in fault" in (w.status_now() or (0, ""))[1], 1)
    time.sleep(0.2)
    assert not w.moving_since(w.first_zero_after(t) + 1e-9)
    t2 = time.monotonic()
    w.publish_pred_status(DiagnosticStatus.OK)
    assert wait_for(lambda: w.moving_since(t2), 2)


# ---------------------------------------------------------------- input checks

def test_bad_poses_are_rejected_counted_and_do_not_stop_the_robot(rig):
    w, p = rig("follower", 1, "safety_distance:=0.0")
    time.sleep(0.3)
    before = w.fresh_diag()
    w.own_on = False                    # script the next samples ourselves (< 0.2 s)
    time.sleep(0.012)
    x, y = w.robot_xy()
    t1 = w.now()
    seq = [(t1, x, y, None),                    # accepted
           (t1, x, y, None),                    # duplicate stamp
           (t1 - 0.5, x, y, None),              # backwards
           (t1 + 0.01, math.nan, y, None),      # NaN
           (t1 + 0.02, x, math.inf, None),      # Inf
           (t1 + 0.03, x + 1.0, y, None),       # a 1 m jump in 30 ms
           (t1 + 0.04, x, y, "map")]            # wrong frame
    for t, px, py, frame in seq:
        w.inject(t, px, py, frame)
        time.sleep(0.004)
    time.sleep(0.01)
    w.own_on = True
    after = w.fresh_diag(time.monotonic() + 0.01)

    def delta(k):
        return int(after[f"own_pose.{k}"]) - int(before[f"own_pose.{k}"])
    assert delta("rejected_duplicate") == 1
    assert delta("rejected_backward") == 1
    assert delta("rejected_nonfinite") == 2
    assert delta("rejected_jump") == 1
    assert delta("rejected_frame") == 1
    assert after["faults"] == "0"
    assert w.moving_since(time.monotonic() - 0.1)
    out = p.output()
    for reason in ("backward", "nonfinite", "jump", "frame"):
        assert out.count(f"'{reason}' rejections are only counted") == 1, out
    # a sample again (a held simulator, some mocap drivers) is only counted
    assert "'duplicate' rejections" not in out, out
    assert "frame_id 'map' is not world_frame 'world'" in out


def test_the_predecessor_pose_is_gated_too(rig):
    w, p = rig("follower", 1, "safety_distance:=0.0")
    before = w.fresh_diag()
    w.pred_pub.publish(w.pose_msg(w.now() + 0.001, math.nan, 0.0))
    after = w.fresh_diag(time.monotonic() + 0.01)
    assert (int(after["predecessor_pose.rejected_nonfinite"])
            - int(before["predecessor_pose.rejected_nonfinite"])) == 1
    assert w.moving_since(time.monotonic() - 0.1)


# ---------------------------------------------------------------- e-stop

def test_estop_stops_within_one_period_latches_and_releases(rig):
    w, p = rig("follower", 1, "safety_distance:=0.0")
    time.sleep(0.2)
    t = time.monotonic()
    w.estop(True)
    assert wait_for(lambda: w.first_zero_after(t) is not None, 1)
    assert w.first_zero_after(t) - t <= PERIOD + TOL
    time.sleep(0.6)                 # every input stays fresh: still stopped (latched)
    assert not w.moving_since(w.first_zero_after(t) + 1e-9)
    assert w.status_now()[0] == DiagnosticStatus.ERROR
    assert "e-stop" in w.status_now()[1]
    t2 = time.monotonic()
    w.estop(False)
    assert wait_for(lambda: w.moving_since(t2), 2)
    assert w.fresh_diag()["estops"] == "1"


def test_a_node_started_after_the_estop_stays_stopped(tmp_path):
    w = World(index=0)
    p = None
    try:
        w.estop(True)
        p = NodeProcess(node_cmd("leader"), tmp_path, "leader")
        assert wait_for(lambda: "e-stop" in (w.status_now() or (0, ""))[1], 25), p.output()
        time.sleep(0.5)
        assert w.cmds and not w.moving_since(0.0)
        t = time.monotonic()
        w.estop(False)
        assert wait_for(lambda: w.moving_since(t), 3), p.output()
    finally:
        if p is not None:
            p.stop()
        w.close()


def test_estop_required_holds_a_node_until_the_estop_topic_is_heard(tmp_path):
    """The e-stop publisher is in the graph but silent: without estop_required a node moves
    after ESTOP_GRACE (1 s); with it, it keeps sending zero until a latched false comes."""
    w = World(index=0)
    p = None
    try:
        p = NodeProcess(node_cmd("leader", "estop_required:=true"), tmp_path, "leader")
        assert wait_for(lambda: len(w.cmds) >= 10, 25), p.output()
        t_cmds = time.monotonic()
        time.sleep(2.5)                     # well past the 1 s grace
        assert len(w.cmds) > 10 and not w.moving_since(0.0), p.output()
        assert time.monotonic() - t_cmds >= 2.5
        t = time.monotonic()
        w.estop(False)
        assert wait_for(lambda: w.moving_since(t), 3), p.output()
    finally:
        if p is not None:
            p.stop()
        w.close()


# ---------------------------------------------------------------- proximity guard

def test_the_proximity_guard_holds_a_follower_too_close_and_releases_it(rig):
    w, p = rig("follower", 1)          # default safety distance: 0.13 + 0.03 m
    time.sleep(0.3)
    # put the robot ahead 5 cm in front of the follower
    x, y = w.robot_xy()
    lx, ly, _, _ = w.circle.sample(w.now() - w.t0)
    t = time.monotonic()
    w.pred_offset = (x + 0.05 - lx, y - ly)
    assert wait_for(lambda: w.first_zero_after(t) is not None, 1)
    assert wait_for(lambda: "held by the proximity guard" in w.status_now()[1], 1)
    time.sleep(0.3)
    assert not w.moving_since(time.monotonic() - 0.25)
    t2 = time.monotonic()
    w.pred_offset = (0.0, 0.0)
    assert wait_for(lambda: w.moving_since(t2), 2)
    assert wait_for(lambda: w.status_now()[1] == "running", 2)
    assert p.output().count("proximity guard released") == 1


# ---------------------------------------------------------------- runtime parameters

def _set(client, params, timeout=5.0):
    fut = client.set_parameters(params)
    assert wait_for(fut.done, timeout)
    return fut.result().results


def _get(client, names, timeout=5.0):
    fut = client.get_parameters(names)
    assert wait_for(fut.done, timeout)
    return [Parameter.from_parameter_msg(ParameterMsg(name=n, value=v)).value
            for n, v in zip(names, fut.result().values)]


def test_a_negative_gain_update_is_refused_and_values_stay(rig):
    w, p = rig("follower", 1, "safety_distance:=0.0")
    client = AsyncParameterClient(w.node, "follower_1")
    assert client.wait_for_services(timeout_sec=10.0)
    faults_before = int(w.fresh_diag()["faults"])
    for value in (-1.0, 0.0, -3):
        (res,) = _set(client, [Parameter("k_a", value=value)])
        assert not res.successful
        assert "k_a" in res.reason, res.reason
    (res,) = _set(client, [Parameter("index", value=2)])          # read-only
    assert not res.successful
    assert _get(client, ["k_a", "index"]) == [3.0, 1]
    d = w.fresh_diag()
    assert d["gain_updates"] == "0"
    if int(d["faults"]) != faults_before:
        # the refusals fault nothing; on a loaded machine this rig's own pose publisher
        # can fall 0.2 s behind, and that watchdog fault is all that may have happened
        faults = [ln for ln in p.output().splitlines() if "fault:" in ln]
        assert faults and all(" stale" in ln for ln in faults), faults
    assert w.wait_running(5.0)
    # a good update is applied and the robot keeps driving
    (res,) = _set(client, [Parameter("k_a", value=2.5)])
    assert res.successful, res.reason
    assert _get(client, ["k_a"]) == [2.5]
    assert wait_for(lambda: w.fresh_diag().get("gain_updates") == "1", 3)
    t = time.monotonic()
    assert wait_for(lambda: w.moving_since(t), 1)
    assert "parameters updated: k_a=2.5" in p.output()


def test_shutdown_parameter_stops_the_robot_and_ends_the_node(rig):
    w, p = rig("follower", 1, "safety_distance:=0.0")
    client = AsyncParameterClient(w.node, "follower_1")
    assert client.wait_for_services(timeout_sec=10.0)
    assert wait_for(lambda: w.moving_since(time.monotonic() - 0.1), 3)
    (res,) = _set(client, [Parameter("shutdown", value=True)])
    assert res.successful, res.reason
    assert p.wait(timeout=10) == 0
    assert wait_for(lambda: w.cmds[-1][1:] == (0.0, 0.0), 2)
    assert "shutdown requested by parameter" in p.output()
    assert_clean_log(p)


def test_stamped_commands_carry_the_node_clock_and_end_with_zero(rig):
    w, p = rig("leader", 0, "cmd_vel_stamped:=true", stamped=True)
    time.sleep(0.3)
    recent = [c for c in list(w.cmd_stamps) if c[0] > time.monotonic() - 0.25]
    assert len(recent) > 5
    for _, stamp, now_rx in recent:
        assert 0.0 <= now_rx - stamp < 0.1          # stamped when sent, on the same clock
    p.signal(signal.SIGTERM)
    assert p.wait(timeout=10) == 0
    assert wait_for(lambda: w.cmds[-1][1:] == (0.0, 0.0), 2)
    assert_clean_log(p)


# ---------------------------------------------------------------- telemetry rate

def test_telemetry_rate_thins_the_visualisation_topics_not_the_command_or_delay(rig):
    """telemetry_rate:=10 at a 20 ms period: estimated_pose, desired_pose and
    tracking_error go out at every 5th step (stamped with that step), while the command
    and the delay chain still go out at every step."""
    from geometry_msgs.msg import PoseStamped, Vector3Stamped
    from sensor_msgs.msg import JointState

    from formation_ros.nodes.common import RELIABLE_QOS, stamp_to_sec

    w, p = rig("leader", 0, "telemetry_rate:=10.0")
    got = {"delay": [], "desired_pose": [], "estimated_pose": [], "tracking_error": []}
    types = {"delay": JointState, "desired_pose": PoseStamped, "estimated_pose": PoseStamped,
             "tracking_error": Vector3Stamped}
    for topic, typ in types.items():
        w.node.create_subscription(
            typ, f"/{w.name}/{topic}",
            lambda m, k=topic: got[k].append(round(stamp_to_sec(m.header.stamp), 6)),
            RELIABLE_QOS)
    assert wait_for(lambda: len(got["desired_pose"]) >= 12, 20), p.output()
    steps = sorted(set(got["delay"]))
    for topic in ("desired_pose", "estimated_pose", "tracking_error"):
        # the subscriptions match at slightly different times: compare where both ran
        thin = [t for t in got[topic] if steps[0] <= t <= steps[-1]]
        assert len(thin) >= 8, (topic, got[topic])
        idx = [steps.index(t) for t in thin]          # every one is a step's stamp
        assert all(b - a == 5 for a, b in zip(idx, idx[1:])), (topic, idx)
    assert_clean_log(p)
