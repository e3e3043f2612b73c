"""robot_host (formation_ros/nodes/robot_host.py): several robot nodes in one process.

- in one rclpy context, no traffic: each hosted robot gets the params file's ``/**`` and
  its own node-name section, as in a process of its own; bad ``indices`` are refused; an
  exception in a hosted robot's callback stops that robot only;
- over DDS, in lock step on simulated time (the convoy runner's ``--host``): the convoy
  forms with the offline simulation's figures, as closely as separate processes do (not
  to 1e-9 in every run: see DISTANCE_APART); a hosted
  robot whose control step raises (the test-only fault hook) reports ERROR naming the
  exception and commands zero, while the other two form to the end of the run.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.context import Context

from formation_ros.core.errors import ParameterError
from formation_ros.nodes import robot_host

ROOT = Path(__file__).resolve().parent.parent
ROBOTS = ['khepera0', 'khepera1', 'khepera2']


# ------------------------------------------------------------------ one context, no traffic
@pytest.fixture
def context_with(tmp_path):
    made = []

    def make(yaml_text: str, *ros_args: str) -> Context:
        f = tmp_path / 'params.yaml'
        f.write_text(yaml_text)
        ctx = Context()
        rclpy.init(context=ctx, args=['robot_host', '--ros-args', '--params-file', str(f),
                                      *ros_args])
        made.append(ctx)
        return ctx

    yield make
    for ctx in made:
        ctx.try_shutdown()


PARAMS = """/**:
  ros__parameters:
    robots: [a, b, c]
    k_eta: 4.0
follower_2:
  ros__parameters:
    k_eta: 5.5
leader:
  ros__parameters:
    pose_timeout: 0.3
"""


def test_each_hosted_robot_gets_its_own_params_file_section(context_with) -> None:
    ctx = context_with(PARAMS, '-p', 'indices:=[0,2]', '-p', 'jump_margin:=0.07')
    nodes = robot_host.make_nodes(context=ctx, start_parameter_services=False)
    try:
        host, *robots = nodes
        assert host.get_name() == 'robot_host' and host.indices == [0, 2]
        assert [n.get_name() for n in robots] == ['leader', 'follower_2']
        leader, f2 = robots
        assert (leader.index, leader.name_, f2.index, f2.name_) == (0, 'a', 2, 'c')
        # its own section, else /**; every -p applies to every node
        assert [n.get_parameter('k_eta').value for n in robots] == [4.0, 5.5]
        assert [n.get_parameter('pose_timeout').value for n in robots] == [0.3, 0.2]
        assert [n.get_parameter('jump_margin').value for n in robots] == [0.07, 0.07]
        assert isinstance(f2, robot_host.HostedRobot) and f2.pred_name == 'b'
    finally:
        for n in nodes:
            n.destroy_node()


def test_one_host_timer_ticks_every_robot(context_with) -> None:
    """The robots' control-rate ticks (watchdogs, zero while waiting) come from one timer
    on the robot_host node, not one per robot: one firing of it is one tick of each."""
    ctx = context_with(PARAMS)
    nodes = robot_host.make_nodes(context=ctx, start_parameter_services=False)
    try:
        host, *robots = nodes
        timers = list(host.timers)
        assert len(timers) == 1 and list(host.ticks.groups) == [0.02]
        assert timers[0].timer_period_ns == 20_000_000
        # their own timers: diagnostics and wall-clock checks, no control-rate one
        assert all(t.timer_period_ns != 20_000_000 for r in robots for t in r.timers)
        before = [r.counts['zero_commands'] for r in robots]
        timers[0].callback()
        # waiting for mocap: each robot commands zero once per tick
        assert [r.counts['zero_commands'] - b for r, b in zip(robots, before)] == [1, 1, 1]
    finally:
        for n in nodes:
            n.destroy_node()


@pytest.mark.parametrize('indices', ['[0,3]', '[1,1]'])
def test_bad_indices_are_refused(context_with, indices: str) -> None:
    ctx = context_with(PARAMS, '-p', f'indices:={indices}')
    with pytest.raises(ParameterError, match='indices'):
        robot_host.make_nodes(context=ctx, start_parameter_services=False)


def test_an_exception_in_a_callback_stops_that_robot_only(context_with) -> None:
    ctx = context_with(PARAMS)
    nodes = robot_host.make_nodes(context=ctx, start_parameter_services=False)
    try:
        _, leader, f1, f2 = nodes
        sent = []
        f1.status_pub.publish = sent.append

        def broken():
            raise ZeroDivisionError('boom')

        zeros = f1.counts['zero_commands']
        f1._guarded(broken)()                      # does not raise out of the executor
        assert f1.host_fault == 'ZeroDivisionError: boom'
        assert f1.counts['zero_commands'] == zeros + 1
        assert sent[-1].level == DiagnosticStatus.ERROR and 'ZeroDivisionError: boom' in sent[-1].message
        f1._guarded(f1._on_reference)(None)        # any later callback: ignored
        f1._guarded(f1._tick)()                    # the control timer: zero again
        assert f1.counts['zero_commands'] == zeros + 2
        assert leader.host_fault is None and f2.host_fault is None
        # the /clock callback is rclpy's, unguarded: a stopped robot's time goes on
        clock_cb = f1._time_source.clock_callback
        assert f1._guarded(clock_cb) == clock_cb
    finally:
        for n in nodes:
            n.destroy_node()


# ------------------------------------------------------------------ over DDS, in lock step
RUN_DEADLINE = 240.0


class Observer:
    """Every status and command of one robot, from this test's own context."""

    def __init__(self, domain: int, robot: str):
        from geometry_msgs.msg import Twist
        from rclpy.executors import SingleThreadedExecutor

        from formation_ros.contract import LATCHED_QOS, RELIABLE_QOS

        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node('robot_host_observer', context=self.ctx)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.events: list[tuple[str, object]] = []      # in arrival order
        self.node.create_subscription(
            DiagnosticStatus, f'/{robot}/status',
            lambda m: self.events.append(('status', (m.level, m.message))), LATCHED_QOS)
        self.node.create_subscription(
            Twist, f'/{robot}/cmd_vel',
            lambda m: self.events.append(('cmd', (m.linear.x, m.angular.z))), RELIABLE_QOS)

    def spin_while(self, proc, deadline: float) -> None:
        while proc.poll() is None:
            if time.monotonic() > deadline:
                proc.kill()
                raise AssertionError('the convoy run did not finish in time')
            self.ex.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        self.node.destroy_node()
        self.ctx.try_shutdown()


def run_host_convoy(tmp_path: Path, *extra: str, env_extra: dict | None = None,
                    watch: str = 'khepera2'):
    from _sim_support import free_domain

    domain = free_domain()
    out = tmp_path / 'result.json'
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), **(env_extra or {}),
               PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get('PYTHONPATH', ''))
    obs = Observer(domain, watch)
    try:
        proc = subprocess.Popen(
            [sys.executable, '-m', 'formation_ros.convoy.cli', '--host', '--quiet',
             '--json', str(out), '--log-dir', str(tmp_path / 'logs'), *extra],
            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            start_new_session=True)
        obs.spin_while(proc, time.monotonic() + RUN_DEADLINE)
        text = proc.stdout.read()
    finally:
        obs.close()
    result = json.loads(out.read_text()) if out.exists() else {}
    return proc.returncode, text, result, obs


#: |runner - offline| of each robot's RMS figures, to 1e-9 (issue 15): since the simulators
#: hold for each step's command and the trajectory and simulators run on the /clock
#: message itself, lock step is exact (measured: 4e-16 m and 9e-16 rad at most, twice,
#: beside a busy loop and a full suite).
DISTANCE_APART = 1e-9
ANGLE_APART = 1e-9


@pytest.mark.dds
@pytest.mark.slow
def test_three_hosted_robots_form_as_offline_in_lock_step(tmp_path: Path) -> None:
    """The runner's figures of a robot_host convoy against the core's offline simulation
    of the same set-up (which separate processes reproduce the same way)."""
    rc, text, result, _ = run_host_convoy(tmp_path, '--duration', '8', '--speed', '2')
    assert rc == 0 and result['formed'], text
    assert result['lock_step_let_go'] == [], text
    assert set(result['exit_codes']) == {'sim_clock', 'trajectory', 'robot_host',
                                         'khepera_sim_0', 'khepera_sim_1', 'khepera_sim_2'}
    apart = {}
    for row, off in zip(result['rows'], result['offline']):
        apart[row['name']] = (abs(row['rms_distance'] - off['rms_distance']), max(
            abs(row[k] - off[k]) for k in ('rms_orientation', 'rms_observation')))
    print(f'RMS figures, robot_host against offline (distance, angles): {apart}')
    assert all(d < DISTANCE_APART and a < ANGLE_APART for d, a in apart.values()), (apart, text)


@pytest.mark.dds
@pytest.mark.slow
def test_a_hosted_robots_exception_stops_it_alone(tmp_path: Path) -> None:
    """follower_2's control step raises after 2 simulated seconds: it sends zero, its
    status turns ERROR naming the exception, it commands nothing but zero from then on;
    the leader and follower 1 form and step to the end of the run."""
    duration = 6.0
    # the stopped robot's desired pose goes quiet: the clock holds 3 s, not 10, before it
    # runs on without it (the run then fails for that too)
    rc, text, result, obs = run_host_convoy(
        tmp_path, '--duration', str(duration), '--speed', '2', '--pace-silent', '3',
        env_extra={robot_host.TEST_FAULT_ENV: 'follower_2:100'})
    assert rc == 1 and not result['formed'], text      # khepera2 stopped: not formed
    rows = {r['name']: r for r in result['rows']}
    for name in ('leader', 'follower 1'):
        assert rows[name]['final_distance'] < 0.01, (rows, text)
        # steps to the end: 50 a second
        assert rows[name]['samples'] >= 50 * duration - 2, (rows, text)
    assert rows['follower 2']['samples'] <= 102, rows
    # the broken robot's own view: ERROR naming the exception, then only zero commands
    fault = [i for i, (kind, v) in enumerate(obs.events)
             if kind == 'status' and v[0] == DiagnosticStatus.ERROR and 'injected test fault' in v[1]]
    assert fault, obs.events[-20:]
    assert 'RuntimeError' in obs.events[fault[0]][1][1]
    after = [v for kind, v in obs.events[fault[0]:] if kind == 'cmd']
    assert len(after) >= 10, after      # every control period until the end
    assert all(v == (0.0, 0.0) for v in after), after
    log = (tmp_path / 'logs' / 'robot_host.log').read_text()
    assert 'exception in a callback, robot stopped' in log and 'injected test fault' in log


@pytest.mark.dds
def test_sigint_stops_every_hosted_robot_with_a_zero_command(tmp_path: Path) -> None:
    """The console script with the README's arguments: its three robots come up under
    their own names; SIGINT makes each send zero and its ERROR status, and it exits 0."""
    from _sim_support import free_domain

    domain = free_domain()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED='1')
    exe = Path(sys.executable).parent / 'robot_host'
    log = open(tmp_path / 'robot_host.log', 'w')
    proc = subprocess.Popen([str(exe), '--ros-args', '--params-file', str(ROOT / 'config' /
                            'convoy.yaml'), '-p', 'indices:=[0,1,2]'], env=env, stdout=log,
                            stderr=subprocess.STDOUT, start_new_session=True)
    watchers = [Observer(domain, r) for r in ROBOTS]
    try:
        def spin(until, what: str, seconds: float = 60.0) -> None:
            end = time.monotonic() + seconds
            while not until():
                assert proc.poll() is None or what == 'exit', (what, proc.returncode)
                assert time.monotonic() < end, f'timed out waiting for {what}'
                for w in watchers:
                    w.ex.spin_once(timeout_sec=0.02)

        # waiting for mocap, every robot commands zero each control period
        spin(lambda: all(any(k == 'cmd' for k, _ in w.events) for w in watchers), 'commands')
        # each under its own name in the graph (which can reach a participant after data)
        spin(lambda: {'robot_host', 'leader', 'follower_1', 'follower_2'}
             <= set(watchers[0].node.get_node_names()), 'the hosted nodes in the graph')
        proc.send_signal(signal.SIGINT)
        spin(lambda: proc.poll() is not None, 'exit')
        for w in watchers:
            w.ex.spin_once(timeout_sec=0.2)
        assert proc.returncode == 0
        for r, w in zip(ROBOTS, watchers):
            last = [v for k, v in w.events if k == 'status'][-1]
            assert last == (DiagnosticStatus.ERROR, 'fault: node shutting down'), (r, last)
            assert [v for k, v in w.events if k == 'cmd'][-1] == (0.0, 0.0), r
        text = (tmp_path / 'robot_host.log').read_text()
        assert text.count('shut down: zero command sent') == 3, text
    finally:
        if proc.poll() is None:
            proc.kill()
        for w in watchers:
            w.close()
        log.close()
