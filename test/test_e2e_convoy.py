"""End to end over Fast DDS (issue 3): trajectory, leader, 2 followers and 3 khepera_sim,
each a real process started by the ``convoy`` runner, faster than real time.

The checks use this test's own subscriptions, not the runner's figures: after the
formation forms every robot's ‖x̃‖ (desired position against the true, simulated mocap
position) is under 0.5 mm and no two robots come closer than 0.13 m. The simulators
publish random orientations, and every step equals the offline simulation's, which never
sees one: the robot nodes never read the orientation. The run gets a DDS domain of its own.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from _sim_support import free_domain  # noqa: E402

pytestmark = [pytest.mark.dds, pytest.mark.slow]
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ROBOTS = ['khepera0', 'khepera1', 'khepera2']
DURATION = 16.0      # simulated seconds
# the offline simulation of this set-up converges by 6 s; from 10 s on its worst |x~| is
# 0.20 mm (follower 2; 0.17 mm the others)
FORMED_AFTER = 10.0
SPEED = 2.0       # 3x and more lose mocap samples (best effort) on a loaded 2-core machine
RUN_DEADLINE = 300.0


def runner_env(domain: int):
    return dict(os.environ, ROS_DOMAIN_ID=str(domain),
                PYTHONPATH=ROOT + os.pathsep + os.environ.get('PYTHONPATH', ''))


class Observer:
    """The test's own view of the run: true mocap poses, desired poses, tracking errors."""

    def __init__(self, domain: int):
        import rclpy
        from geometry_msgs.msg import PoseStamped, Vector3Stamped
        from rclpy.node import Node
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        self.rclpy = rclpy
        rclpy.init(domain_id=domain)
        self.node = Node('e2e_observer')
        qos = QoSProfile(depth=2000, reliability=ReliabilityPolicy.RELIABLE)
        self.mocap = {r: [] for r in ROBOTS}
        self.desired = {r: [] for r in ROBOTS}
        self.err = {r: [] for r in ROBOTS}

        def st(m):
            return m.header.stamp.sec + m.header.stamp.nanosec * 1e-9

        # the EventsExecutor: ~1200 messages a second at 2x, which spin_once's wait sets
        # fall behind on when the machine is loaded (the publishers' keep-last history
        # then drops what this reader has not acknowledged)
        from rclpy.experimental import EventsExecutor
        self.ex = EventsExecutor()
        self.ex.add_node(self.node)
        for r in ROBOTS:
            self.node.create_subscription(
                PoseStamped, f'/vrpn_mocap/{r}/pose',
                lambda m, r=r: self.mocap[r].append(
                    (st(m), m.pose.position.x, m.pose.position.y, m.pose.orientation.x,
                     m.pose.orientation.y, m.pose.orientation.z, m.pose.orientation.w)), qos)
            self.node.create_subscription(
                PoseStamped, f'/{r}/desired_pose',
                lambda m, r=r: self.desired[r].append((st(m), m.pose.position.x,
                                                       m.pose.position.y)), qos)
            self.node.create_subscription(
                Vector3Stamped, f'/{r}/tracking_error',
                lambda m, r=r: self.err[r].append((st(m), m.vector.z)), qos)

    def spin_while(self, proc, deadline):
        while proc.poll() is None:
            if time.monotonic() > deadline:
                proc.kill()
                raise AssertionError('the convoy run did not finish in time')
            self.ex.spin_once(timeout_sec=0.05)
        # what is still queued (a loaded machine leaves this observer seconds behind):
        # until nothing more has come for 1 s
        quiet_until = time.monotonic() + 1.0
        while time.monotonic() < min(quiet_until, deadline):
            n = self.count()
            self.ex.spin_once(timeout_sec=0.05)
            if self.count() != n:
                quiet_until = time.monotonic() + 1.0

    def count(self) -> int:
        return sum(len(v) for d in (self.mocap, self.desired, self.err) for v in d.values())

    def close(self):
        self.ex.shutdown()
        self.node.destroy_node()
        self.rclpy.try_shutdown()


def run_convoy(tmp_path, *extra):
    out = tmp_path / 'result.json'
    # a domain of its own: other sessions' convoys, and participants of processes an
    # earlier test SIGKILLed (they linger until their lease expires), stay out
    domain = free_domain()
    obs = Observer(domain)
    try:
        proc = subprocess.Popen(
            [sys.executable, '-m', 'formation_ros.convoy', '--duration', str(DURATION),
             '--speed', str(SPEED), '--quiet', '--json', str(out), '--log-dir',
             str(tmp_path / 'logs'), '--save-series', str(tmp_path / 'series.npz'), *extra],
            env=runner_env(domain), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            start_new_session=True)
        t0 = time.monotonic()
        obs.spin_while(proc, t0 + RUN_DEADLINE)
        text = proc.stdout.read()
        wall = time.monotonic() - t0
    finally:
        obs.close()
    result = json.loads(out.read_text()) if out.exists() else {}
    return proc.returncode, text, result, obs, wall


def heading_mismatch(m: np.ndarray) -> float:
    """Mean |yaw of the published orientation − direction of travel| while moving."""
    x, y = m[:, 1], m[:, 2]
    qx, qy, qz, qw = m[:, 3], m[:, 4], m[:, 5], m[:, 6]
    yaw = np.arctan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
    k = 10                                   # 0.1 s apart at 100 Hz
    dx, dy = x[k:] - x[:-k], y[k:] - y[:-k]
    moving = np.hypot(dx, dy) > 0.005
    travel = np.arctan2(dy, dx)
    mid = yaw[k // 2: k // 2 + travel.size]
    d = np.abs(np.arctan2(np.sin(mid - travel), np.cos(mid - travel)))
    return float(np.mean(d[moving]))


def check_formation(obs: Observer, result: dict):
    """|x~| = |x_d(t - tau) - x(t)| with x(t) the true (simulated mocap) position at the
    step's stamp t, as the paper scores it; spacing from the true positions. Returns the
    worst |x~| after formation, the closest spacing and each robot's RMS |x~| over the run."""
    t_start = result['t_start']
    formed = t_start + FORMED_AFTER
    end = t_start + DURATION
    worst, rms = {}, {}
    for r in ROBOTS:
        m = np.array(obs.mocap[r])
        d = np.array(obs.desired[r])
        # up to this unpaced observer's last mocap sample: under load the run can end
        # before it has the last ones (np.interp would hold the last position)
        end_r = min(end, m[-1, 0])
        sel = (d[:, 0] >= formed) & (d[:, 0] <= end_r)
        # this observer is not paced by the clock: beside a busy loop its reliable readers
        # lost up to 17 % of the steps (664 of 800 kept) when the publishers' keep-last
        # history ran past them; the runner's paced series has every step (compared below)
        assert sel.sum() >= 0.5 * 50 * (DURATION - FORMED_AFTER), f'{r}: too few control steps'
        td = d[sel, 0]
        x = np.interp(td, m[:, 0], m[:, 1])
        y = np.interp(td, m[:, 0], m[:, 2])
        e = np.hypot(d[sel, 1] - x, d[sel, 2] - y)
        worst[r] = (float(e.max()), round(float(td[np.argmax(e)] - t_start), 3))
        run = (d[:, 0] >= max(t_start, m[0, 0])) & (d[:, 0] <= end_r)
        ex = np.hypot(d[run, 1] - np.interp(d[run, 0], m[:, 0], m[:, 1]),
                      d[run, 2] - np.interp(d[run, 0], m[:, 0], m[:, 2]))
        rms[r] = float(np.sqrt(np.mean(ex ** 2)))
        # the node's own x~ (its newest sample, up to a clock tick old): 0.15 mm measured
        er = np.array(obs.err[r])
        er = er[(er[:, 0] >= formed) & (er[:, 0] <= end), 1]
        assert er.size and er.max() < 5e-4, f'{r}: its own |x~| reached {er.max():.6f} m'
    # measured 0.14-0.16 mm for every robot, with true or random orientations
    assert max(w for w, _ in worst.values()) < 5e-4, (
        f"|x~| after formation (worst, at t): {worst}; faults {result['faults']}")
    # spacing after formation (issue 3), on robot 0's mocap time base; the whole run's
    # minimum (the start, where the proximity guard works) is reported, not asserted
    base = np.array(obs.mocap[ROBOTS[0]])
    gaps = []
    for lo in (t_start, formed):
        tt = base[(base[:, 0] >= lo) & (base[:, 0] <= end), 0]
        pos = []
        for r in ROBOTS:
            m = np.array(obs.mocap[r])
            pos.append((np.interp(tt, m[:, 0], m[:, 1]), np.interp(tt, m[:, 0], m[:, 2])))
        gaps.append(min(float(np.min(np.hypot(pos[i][0] - pos[k][0], pos[i][1] - pos[k][1])))
                        for i in range(3) for k in range(i + 1, 3)))
    assert gaps[1] >= 0.13, f'two robots came {gaps[1]:.3f} m close after formation'
    return worst, gaps, rms


def test_convoy_forms_over_dds_as_offline_and_never_reads_the_orientation(tmp_path):
    """One run with random mocap orientations: it forms to 0.5 mm, scores the offline
    simulation's figures, and every step computes what the offline run's does (the
    runner's paced series against sim.single, which never sees an orientation). With the
    node-level ``test_every_command_is_the_core_agents_bit_for_bit[...-scrambled]``
    (commands bit for bit) this shows the orientation is never read; the true orientation
    the simulator publishes otherwise is checked in test_khepera_sim."""
    rc, text, result, obs, wall = run_convoy(tmp_path, '--random-orientation')
    assert rc == 0, text
    assert result['formed'] and all(c == 0 for c in result['exit_codes'].values()), text
    mism = [heading_mismatch(np.array(obs.mocap[r])) for r in ROBOTS]
    assert min(mism) > 0.5, f'the orientations were not random: {mism}'
    worst, gaps, rms = check_formation(obs, result)
    # lock step makes the run the offline one, so long as the clock never let go of a
    # robot. The runner's figures, from its monitor, which the clock paces: it has every
    # step. This test's observer is not paced and can miss a run's first samples, where
    # the leader's |x~| is largest (5.7 % apart for the leader alone, once, that way).
    assert result['lock_step_let_go'] == [], text
    off = {r: o['rms_distance'] for r, o in zip(ROBOTS, result['offline'])}
    dds = {r: row['rms_distance'] for r, row in zip(ROBOTS, result['rows'])}
    apart = {r: dds[r] / off[r] - 1 for r in ROBOTS}
    print(f"RMS |x~| over the run against offline: {apart} (this observer's: "
          f'{ {r: round(rms[r] / off[r] - 1, 4) for r in ROBOTS} })')
    # measured: equal, 0.0 apart
    assert all(abs(x) <= 1e-9 for x in apart.values()), (apart, text)
    # every step (desired point, heading estimate, delay, position) against offline, to
    # 1e-9 (verdict.departures; measured: every one equal), and none missing
    assert result['offline_departures'] == [], text
    assert result['lock_step_broken'] == [], text
    with np.load(tmp_path / 'series.npz') as z:
        steps = {r: z[f't_{j}'].size for j, r in enumerate(ROBOTS)}
    assert all(n >= 50 * DURATION for n in steps.values()), steps
    print(f'wall {wall:.1f} s; worst |x~| after formation {worst}; closest '
          f'{gaps[1]:.3f} m after formation, {gaps[0]:.3f} m over the whole run; '
          f'RMS |x~| {rms}; steps {steps}')
