"""Refused start-up parameters: non-zero exit, one line naming the parameter, no traceback.

Each refusal runs the executable's own ``main`` in the test process (the same ``run`` and
rclpy start-up as the console script, without a process start per case); one case per
executable also runs as a subprocess, as a user starts it.
"""
from __future__ import annotations

import subprocess

import pytest

from _nodes_support import env, node_cmd  # noqa: I100


def run_node(cmd, tmp_path, timeout=30):
    return subprocess.run(cmd, capture_output=True, text=True, env=env(), cwd=tmp_path,
                          timeout=timeout)


def run_in_process(cmd, capfd):
    """``cmd`` (from :func:`node_cmd`) run through its module's ``main`` here: (code, stderr)."""
    from formation_ros.nodes import khepera_sim, trajectory
    from formation_ros.nodes.robot import node

    module = cmd[2]
    argv = [module] + cmd[3:]
    capfd.readouterr()
    code = {'formation_ros.nodes.robot.node': node.main,
            'formation_ros.nodes.trajectory': trajectory.main,
            'formation_ros.nodes.khepera_sim': khepera_sim.main}[module](argv)
    return code, capfd.readouterr().err


class _Result:
    def __init__(self, returncode, stderr):
        self.returncode, self.stderr, self.stdout = returncode, stderr, ''


@pytest.mark.parametrize('role, index, params, name', [
    ('follower', 3, [], 'index'),                   # out of range (3 robots)
    ('follower', 7, ['robots:=[a,b]'], 'index'),
    ('follower', 0, [], 'index'),                   # a follower cannot be the leader
    ('follower', None, [], 'index'),                # not given
    ('leader', 1, [], 'index'),
    ('follower', 1, ['k_a:=-1.0'], 'k_a'),          # non-positive gains
    ('follower', 1, ['k_eta:=0.0'], 'k_eta'),
    ('leader', 0, ['kappa:=-2'], 'kappa'),
    ('leader', 0, ['delay_s0:=-0.5'], 'delay_s0'),
    ('leader', 0, ['robot_model:=roomba'], 'robot_model'),
    ('leader', 0, ['pose_timeout:=0.0'], 'pose_timeout'),
    ('follower', 1, ['delay_form:=sum'], 'delay_form'),
    ('leader', 0, ['attitude_observer:=ekf'], 'attitude_observer'),
    ('leader', 0, ['omega_type:=gps'], 'omega_type'),
    ('leader', 0, ['position_offset:=[0.1]'], 'position_offset'),   # [x, y] or empty
    ('leader', None, ['index:=0.5'], 'index'),      # wrong type
    ('trajectory', None, ['trajectory:=square'], 'trajectory'),
    ('trajectory', None, ['trajectory:=waypoints', 'waypoints_file:=/no/such/file.yaml'],
     'waypoints_file'),
    ('trajectory', None, ['trajectory:=waypoints'], 'waypoints_file'),
    ('trajectory', None, ['publish_rate:=0.0'], 'publish_rate'),
    ('khepera_sim', 3, [], 'index'),
    ('khepera_sim', -1, [], 'index'),
    ('khepera_sim', None, ['robot_model:=khepera9'], 'robot_model'),
    ('khepera_sim', None, ['mocap_rate:=0.0'], 'mocap_rate'),
    ('khepera_sim', None, ['mocap_noise:=-0.1'], 'mocap_noise'),
    ('khepera_sim', None, ['dropout:=1.0'], 'dropout'),
    ('khepera_sim', None, ['cmd_timeout:=0.0'], 'cmd_timeout'),
    ('khepera_sim', 2, ["robots:=['a','b']"], 'index'),
])
def test_refused_parameter(capfd, role, index, params, name):
    r = _Result(*run_in_process(node_cmd(role, *params, index=index), capfd))
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    err = r.stderr.strip()
    assert 'Traceback' not in err
    assert len(err.splitlines()) == 1, err
    assert f"parameter '{name}'" in err, err
    assert err.startswith(f'{role}: refused:'), err


@pytest.mark.parametrize('role, index, params, name', [
    ('follower', 1, ['k_a:=-1.0'], 'k_a'),
    ('leader', 1, [], 'index'),
    ('trajectory', None, ['publish_rate:=0.0'], 'publish_rate'),
    ('khepera_sim', None, ['mocap_rate:=0.0'], 'mocap_rate'),
])
def test_refused_parameter_as_a_process(tmp_path, role, index, params, name):
    """The executable as a user starts it: exit code 2 and the one line, from the process."""
    r = run_node(node_cmd(role, *params, index=index), tmp_path)
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    err = r.stderr.strip()
    assert 'Traceback' not in err and f"parameter '{name}'" in err, err
    assert len(err.splitlines()) == 1, err


def test_a_waypoint_file_without_speed_names_speed(tmp_path, capfd):
    wp = tmp_path / 'p.csv'
    wp.write_text('x,y\n0,0\n1,0\n')
    code, err = run_in_process(
        node_cmd('trajectory', 'trajectory:=waypoints', f'waypoints_file:={wp}'), capfd)
    assert code == 2 and "parameter 'speed'" in err, err


PARAMS = """/**:
  ros__parameters:
    robots: [khepera0, khepera1, khepera2]
    control_period: 0.02
    k_a: 3          # an integer where a double is meant: accepted as 3.0
    k_eta: {k_eta}
"""


def test_a_params_file_is_checked_the_same_way(tmp_path, capfd):
    f = tmp_path / 'convoy.yaml'
    f.write_text(PARAMS.format(k_eta='-4.0'))
    cmd = node_cmd('follower', index=1) + ['--params-file', str(f)]
    code, err = run_in_process(cmd, capfd)
    assert code == 2 and "parameter 'k_eta'" in err, err


@pytest.mark.dds
def test_integer_gains_in_a_params_file_are_accepted(tmp_path):
    import signal
    import time

    from _nodes_support import NodeProcess, wait_for
    f = tmp_path / 'convoy.yaml'
    f.write_text(PARAMS.format(k_eta='4'))
    p = NodeProcess(node_cmd('follower', index=1) + ['--params-file', str(f)], tmp_path, 'f')
    try:
        assert wait_for(lambda: "follower robot 1 'khepera1'" in p.output() or not p.alive(),
                        25), p.output()
        assert p.alive(), p.output()
        time.sleep(0.2)
        p.signal(signal.SIGINT)
        assert p.wait(10) == 0, p.output()
    finally:
        p.stop()


@pytest.mark.parametrize('argv, want', [
    (['--ros-args', '-p', 'index:=1'], 1),
    (['--ros-args', '--param', 'index:=12', '-r', '__node:=x'], 12),
    (['--ros-args', '-p', 'index:=1', '-p', 'index:=2'], 2),          # the last one wins
    (['--ros-args', '--params-file', 'f.yaml', '-p', 'index:=3'], 3),
    (['--ros-args', '-p', 'index:=3', '--params-file', 'f.yaml'], None),  # the file may set it
    (['-p', 'index:=4'], None),                                        # not a ROS argument
    (['--ros-args', '-p', 'index:=x'], None),                          # the node reports it
    (['--ros-args', '-p', 'index:=1.0'], None),
    (['--ros-args', '-p', 'follower_1:index:=5'], None),               # node-scoped: probe
    (['--ros-args', '-p', 'index:=-1'], -1),
    (['--ros-args', '--', '-p', 'index:=6'], None),
])
def test_index_from_the_command_line_without_a_probe_node(argv, want):
    from formation_ros.nodes.runtime import index_from_args

    assert index_from_args(argv) == want
