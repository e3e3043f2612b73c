"""The installed node executables start from the venv's bin/ and come up on DDS.

Runs each as a user would (`.venv/bin/follower --ros-args --params-file ... -p index:=1`)
and waits for the topic docs/interfaces.md says it publishes, with that type, to appear
in the ROS graph of this session's domain (conftest.py sets ROS_DOMAIN_ID).
"""
from __future__ import annotations

import os
import signal
import subprocess
import sysconfig
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import rclpy
from rclpy.context import Context
from rclpy.node import Node

pytestmark = pytest.mark.dds

BIN = Path(sysconfig.get_path('scripts'))
PARAMS = Path(__file__).resolve().parent.parent / 'config' / 'convoy.yaml'
STARTUP_S = 20.0


@pytest.fixture(scope='module')
def observer() -> Iterator[Node]:
    context = Context()
    rclpy.init(context=context)
    node = rclpy.create_node('formation_test_observer', context=context)
    yield node
    node.destroy_node()
    rclpy.shutdown(context=context)


def stop(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def run_until(cmd: list[str], tmp_path: Path, ready, failure) -> None:
    """Start ``cmd`` as a user would, wait (deadline STARTUP_S) until ``ready()``, stop it.
    Fails with its output if it exits first or ``ready()`` never holds (``failure()`` says
    what was missing)."""
    log = (tmp_path / 'out.log').open('w+')
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, text=True,
                            cwd=tmp_path, env=dict(os.environ))
    try:
        deadline = time.monotonic() + STARTUP_S
        while time.monotonic() < deadline:
            if proc.poll() is not None:
                log.seek(0)
                pytest.fail(f'{Path(cmd[0]).name} exited with {proc.returncode}:\n{log.read()}')
            if ready():
                return
            time.sleep(0.2)
        log.seek(0)
        pytest.fail(f'{failure()} after {STARTUP_S} s:\n{log.read()}')
    finally:
        stop(proc)
        log.close()


@pytest.mark.parametrize('executable, index, topic, msg_type', [
    ('trajectory', None, '/formation/reference', 'trajectory_msgs/msg/MultiDOFJointTrajectory'),
    ('leader', 0, '/khepera0/cmd_vel', 'geometry_msgs/msg/Twist'),
    ('follower', 1, '/khepera1/cmd_vel', 'geometry_msgs/msg/Twist'),
    ('follower', 1, '/khepera1/delay', 'sensor_msgs/msg/JointState'),
    ('khepera_sim', 1, '/vrpn_mocap/khepera1/pose', 'geometry_msgs/msg/PoseStamped'),
])
def test_executable_publishes_its_topic(observer: Node, tmp_path: Path, executable: str,
                                        index: int | None, topic: str, msg_type: str) -> None:
    cmd = [str(BIN / executable), '--ros-args', '--params-file', str(PARAMS)]
    if index is not None:
        cmd += ['-p', f'index:={index}']
    run_until(cmd, tmp_path,
              lambda: msg_type in dict(observer.get_topic_names_and_types()).get(topic, []),
              lambda: f'{executable}: no {topic} [{msg_type}]')


@pytest.mark.parametrize('executable, how', [('follower', 'arg'), ('follower', 'file'),
                                             ('khepera_sim', 'arg'), ('khepera_sim', 'file')])
def test_node_name_follows_the_index(observer: Node, tmp_path: Path, executable: str,
                                     how: str) -> None:
    """`follower_2` / `khepera_sim_2`, whether the index comes with `-p index:=2` (read from
    the command line) or from a params file (read by a probe node)."""
    cmd = [str(BIN / executable), '--ros-args', '--params-file', str(PARAMS)]
    if how == 'arg':
        cmd += ['-p', 'index:=2']
    else:
        extra = tmp_path / 'index.yaml'
        extra.write_text('/**:\n  ros__parameters:\n    index: 2\n')
        cmd += ['--params-file', str(extra)]
    want = f'{executable}_2'
    gone = time.monotonic() + STARTUP_S      # the previous case's node has left the graph
    while want in observer.get_node_names():
        assert time.monotonic() < gone, f'{want} still in the graph from an earlier test'
        time.sleep(0.1)
    run_until(cmd, tmp_path, lambda: want in observer.get_node_names(),
              lambda: f'{executable}: no node {want} ({observer.get_node_names()})')
