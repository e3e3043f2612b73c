"""Reproduction of an open defect, not part of the suite (the name is not ``test_*.py``).

A follower restarted in the middle of a run can drive away from its desired point: once
in the wall-clock fault test (11 m after 40 s) and once in this lock-step run (4.1 m
after 25 s), while two more runs of this file re-formed. Run it alone:

    .venv/bin/python -m pytest test/repro_restarted_follower.py -s -n 0

On ``test_estop_dds``'s convoy (the test owns ``/clock``): 12 s of formation, follower 2
stopped with SIGTERM, 1 s without it, then started again, and 25 s stepped; it prints
follower 2's ‖x̃‖, its θ̂ against the true heading and its desired point each second,
and fails if it has not re-formed (‖x̃‖ under 5 cm over the last second).
"""
from __future__ import annotations

import signal

import pytest
from geometry_msgs.msg import PoseStamped, Vector3Stamped

from _nodes_support import NodeProcess, wait_for
from formation_ros.contract import RELIABLE_QOS
from formation_ros.convert import quaternion_yaw
from test_estop_dds import NS, ROBOTS, convoy, robot_cmd  # noqa: F401 (the fixture)

pytestmark = [pytest.mark.dds, pytest.mark.slow]


def _yaw(q) -> float:
    return quaternion_yaw(q.x, q.y, q.z, q.w)


def test_a_restarted_follower_re_forms(convoy):  # noqa: F811 (the fixture)
    b, r2 = convoy.bench, ROBOTS[2]
    err, last = [], {}
    n = b.node
    n.create_subscription(Vector3Stamped, f'/{r2}/tracking_error', lambda m: err.append(
        (m.header.stamp.sec + m.header.stamp.nanosec * 1e-9, m.vector.z)), RELIABLE_QOS)
    n.create_subscription(PoseStamped, f'/{r2}/desired_pose', lambda m: last.__setitem__(
        'desired', (m.pose.position.x, m.pose.position.y)), RELIABLE_QOS)
    n.create_subscription(PoseStamped, f'/{r2}/estimated_pose', lambda m: last.__setitem__(
        'theta_hat', _yaw(m.pose.orientation)), RELIABLE_QOS)
    n.create_subscription(PoseStamped, f'/vrpn_mocap/{r2}/pose', lambda m: last.__setitem__(
        'true', (m.pose.position.x, m.pose.position.y, _yaw(m.pose.orientation))),
        RELIABLE_QOS)
    b.step_to(b.t_ns + 12 * NS)
    p = convoy.procs[r2]
    p.signal(signal.SIGTERM)
    p.wait(30)
    b.step_to(b.t_ns + NS, robots=ROBOTS[:2])
    convoy.procs[r2] = NodeProcess(robot_cmd(2), convoy.work, f'{r2}_again')
    # its own status, not the latched one of the node before it
    assert wait_for(lambda: b.status[r2] is not None and 'running' not in b.status[r2].message,
                    60), convoy.dump()
    for _ in range(25):
        b.step_to(b.t_ns + NS)
        now = b.t_ns / NS
        e = [v for t, v in err if t > now - 1.0]
        print(f't={now:.1f} s |x~| {max(e) if e else float("nan"):.3f} m',
              {k: tuple(round(x, 3) for x in v) if isinstance(v, tuple) else round(v, 3)
               for k, v in last.items()}, b.status[r2].message[:50])
    e = [v for t, v in err if t > b.t_ns / NS - 1.0]
    assert e and max(e) < 0.05, (max(e) if e else None, convoy.procs[r2].output()[-2000:])
