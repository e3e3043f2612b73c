"""bench/host.py: 3 robot nodes + 3 simulators + the trajectory in ONE process, over DDS.

The host runs as a subprocess (its own rclpy context, SingleThreadedExecutor, the stock
settings); this test watches the robots' topics from its own context: the convoy forms
(every robot's ‖x̃‖ < 1 cm, held), then SIGINT makes every robot node send a zero command
before the process exits 0. Again with ``--robot-host`` (the robot nodes as the
``robot_host`` executable makes them, bench_scale's robot_host mode).
"""
from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import rclpy
from geometry_msgs.msg import Twist, Vector3Stamped
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy

pytestmark = [pytest.mark.dds, pytest.mark.slow]

REPO = Path(__file__).resolve().parent.parent
ROBOTS = ['khepera0', 'khepera1', 'khepera2']
FORM_M = 0.01
HOLD_S = 2.0


@pytest.mark.parametrize('extra', [[], ['--robot-host']], ids=['robot_nodes', 'robot_host'])
def test_three_robots_and_sims_in_one_process_form_and_stop_on_sigint(
        tmp_path: Path, extra: list[str]) -> None:
    env = dict(os.environ)
    env['PYTHONPATH'] = str(REPO) + os.pathsep + env.get('PYTHONPATH', '')
    env['PYTHONUNBUFFERED'] = '1'
    out = open(tmp_path / 'host.out', 'w')
    proc = subprocess.Popen([sys.executable, str(REPO / 'bench' / 'host.py'), '--robots', '3',
                             '--with-sim', *extra], stdout=out, stderr=subprocess.STDOUT, env=env,
                            start_new_session=True)
    ctx = Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('test_host_observer', context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    err = {r: math.inf for r in ROBOTS}
    below_since: dict[str, float | None] = {r: None for r in ROBOTS}
    cmds: dict[str, list[tuple[float, float, float]]] = {r: [] for r in ROBOTS}

    def on_err(m, r):
        err[r] = m.vector.z
        if m.vector.z < FORM_M:
            if below_since[r] is None:
                below_since[r] = time.monotonic()
        else:
            below_since[r] = None

    for r in ROBOTS:
        node.create_subscription(Vector3Stamped, f'/{r}/tracking_error',
                                 lambda m, r=r: on_err(m, r), qos)
        node.create_subscription(Twist, f'/{r}/cmd_vel',
                                 lambda m, r=r: cmds[r].append(
                                     (time.monotonic(), m.linear.x, m.angular.z)), qos)

    def log() -> str:
        out.flush()
        return (tmp_path / 'host.out').read_text()

    try:
        def formed() -> bool:
            now = time.monotonic()
            return all(b is not None and now - b >= HOLD_S for b in below_since.values())

        deadline = time.monotonic() + 90.0
        while not formed():
            assert proc.poll() is None, f'host exited early ({proc.returncode}):\n{log()}'
            assert time.monotonic() < deadline, \
                f'the convoy did not form: |x~| = {err}\n{log()[-3000:]}'
            ex.spin_once(timeout_sec=0.05)
        assert all(e < FORM_M for e in err.values())
        t_sig = time.monotonic()
        moving = {r: any(abs(nu) > 1e-3 for t, nu, om in c if t > t_sig - 1.0)
                  for r, c in cmds.items()}
        assert all(moving.values()), f'not every robot was driving before SIGINT: {moving}'
        os.killpg(proc.pid, signal.SIGINT)
        end = time.monotonic() + 30.0
        while proc.poll() is None and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        assert proc.poll() is not None, 'host did not exit within 30 s of SIGINT'
        # what was in flight arrives (each node waited for its zero to be acknowledged)
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        assert proc.returncode == 0, log()[-3000:]
        for r in ROBOTS:
            after = [c for c in cmds[r] if c[0] >= t_sig]
            assert after, f'{r}: no command after SIGINT'
            assert after[-1][1:] == (0.0, 0.0), f'{r}: last command {after[-1][1:]} is not zero'
        assert log().count('shut down: zero command sent') == 3, log()[-3000:]
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        out.close()
        node.destroy_node()
        ex.shutdown()
        rclpy.try_shutdown(context=ctx)
