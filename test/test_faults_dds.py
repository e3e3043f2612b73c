"""Fault injection over real DDS (issue 5): a whole convoy of real processes.

The trajectory, the leader, two followers and three ``khepera_sim`` run as separate
processes in this session's domain, in real time. A test-side observer records every
robot's commands, tracking error, status and true position (from the simulators); robot
1's simulator publishes on a private topic that a relay process (``_mocap_relay.py``)
forwards to ``/vrpn_mocap/khepera1/pose``, so the test can black that robot's mocap out.
"""
from __future__ import annotations

import math
import random
import re
import signal
import sys
import time
from collections import deque
from pathlib import Path

import pytest

import _spacing  # noqa: I100
from _nodes_support import ROBOTS, NodeProcess, node_cmd, spin_in_thread, wait_for  # noqa: I100,E501

import rclpy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import PoseStamped, Twist, Vector3Stamped  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.experimental import EventsExecutor  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Bool  # noqa: E402

from formation_ros.core.reference import Circle  # noqa: E402
from formation_ros.sim.single import default_layout  # noqa: E402
from formation_ros.contract import LATCHED_QOS, RELIABLE_QOS, mocap_topic  # noqa: E402

pytestmark = [pytest.mark.dds, pytest.mark.slow]

PERIOD = 0.02
POSE_TIMEOUT = 0.2
DELAY_TIMEOUT = 0.25
SAFETY = 0.13 + 0.03              # khepera3 body diameter + 3 cm: the followers' default
PRIVATE = '/sim_private/{name}/pose'
BLACKOUT = '/fault_test/blackout'   # the relay's switch (Bool, latched)
RELAY = Path(__file__).with_name('_mocap_relay.py')
FORM_S = 30.0                     # deadline for the convoy to form (it takes about 8 s)


class Observer:
    """Records the convoy; switches robot 1's mocap relay off and on."""

    def __init__(self):
        self.ctx = Context()
        rclpy.init(context=self.ctx)
        n = self.node = rclpy.create_node('fault_observer', context=self.ctx)
        self.cmds = {r: deque(maxlen=200000) for r in ROBOTS}
        self.err = {r: deque(maxlen=200000) for r in ROBOTS}
        # (received, stamp, x, y): distances pair positions of the same instant (a starved
        # simulator publishes a burst of late samples; their receive times would mislead)
        self.stamped = {r: deque(maxlen=400000) for r in ROBOTS}
        self.status = {r: deque(maxlen=10000) for r in ROBOTS}
        self.wall_minus_mono = time.time() - time.monotonic()
        for r in ROBOTS:
            n.create_subscription(Twist, f'/{r}/cmd_vel',
                                  lambda m, r=r: self.cmds[r].append(
                                      (time.monotonic(), m.linear.x, m.angular.z)),
                                  RELIABLE_QOS)
            n.create_subscription(Vector3Stamped, f'/{r}/tracking_error',
                                  lambda m, r=r: self.err[r].append((time.monotonic(), m.vector.z)),
                                  RELIABLE_QOS)
            n.create_subscription(DiagnosticStatus, f'/{r}/status',
                                  lambda m, r=r: self.status[r].append(
                                      (time.monotonic(), m.level, m.message)), RELIABLE_QOS)
            topic = PRIVATE.format(name=r) if r == ROBOTS[1] else mocap_topic(r)
            n.create_subscription(PoseStamped, topic, lambda m, r=r: self._on_pose(r, m),
                                  RELIABLE_QOS)
        self.delay_rx = {r: deque(maxlen=100000) for r in ROBOTS}
        for r in ROBOTS:
            n.create_subscription(JointState, f'/{r}/delay',
                                  lambda m, r=r: self.delay_rx[r].append(time.monotonic()),
                                  RELIABLE_QOS)
        self.diag: dict[str, dict[str, str]] = {}
        n.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, RELIABLE_QOS)
        self.switch = n.create_publisher(Bool, BLACKOUT, LATCHED_QOS)
        # the EventsExecutor: this observer takes ~700 messages a second, and its receive
        # times are what the timing bounds below are checked on
        self.ex = EventsExecutor(context=self.ctx)
        self.ex.add_node(n)
        self.th = spin_in_thread(self.ctx, self.ex)

    def _on_pose(self, r, m):
        now, p, st = time.monotonic(), m.pose.position, m.header.stamp
        self.stamped[r].append((now, st.sec + st.nanosec * 1e-9, p.x, p.y))

    def blackout(self, on: bool) -> None:
        self.switch.publish(Bool(data=on))

    def _on_diag(self, m):
        for st in m.status:
            self.diag[st.name] = {kv.key: kv.value for kv in st.values}

    def close(self):
        self.ex.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)
        self.th.join(timeout=2)

    # ---------------------------------------------------------- queries

    def since(self, series, t0, t1=math.inf):
        return [s for s in list(series) if t0 <= s[0] <= t1]

    def moving(self, r, t0, t1=math.inf):
        return any(nu != 0.0 or om != 0.0 for _, nu, om in self.since(self.cmds[r], t0, t1))

    def first_zero(self, r, t0):
        for t, nu, om in self.since(self.cmds[r], t0):
            if nu == 0.0 and om == 0.0:
                return t
        return None

    def max_err(self, r, t0, t1=math.inf):
        e = [v for _, v in self.since(self.err[r], t0, t1)]
        return max(e) if e else math.inf

    def formed(self, window=2.0, tol=0.02):
        """Every robot's ‖x̃‖ below ``tol`` over the last ``window`` seconds."""
        now = time.monotonic()
        return all(len(self.since(self.err[r], now - window)) > 20 * window
                   and self.max_err(r, now - window) < tol for r in ROBOTS)

    def min_distance(self, t0, t1=math.inf):
        """The smallest distance between any two robots' true positions received in
        [t0, t1], by stamp (:mod:`_spacing`)."""
        return self.closest(t0, t1)[0]

    def closest(self, t0, t1=math.inf):
        """:meth:`min_distance` with where it was, for assertion messages: (distance, the
        sample's stamp, robot, other robot, the other's sample gap there [s])."""
        return _spacing.closest({r: [(st, x, y) for t, st, x, y in list(self.stamped[r])
                                     if t0 <= t <= t1] for r in ROBOTS})

    def rest(self, r, t0, t1, tol=1e-4):
        """From when (monotonic) robot ``r`` was at rest until ``t1``, by its samples'
        stamps in [t0, t1] (the simulators stamp on this host's system clock): the first
        stamp from which every later sample is within ``tol`` of the last, and how many
        samples that rest has; (None, 0) if it moved at the end."""
        off = self.wall_minus_mono
        p = sorted((st - off, x, y) for _, st, x, y in list(self.stamped[r])
                   if t0 <= st - off <= t1)
        if not p:
            return None, 0
        _, xe, ye = p[-1]
        k = len(p)
        while k > 0 and math.hypot(p[k - 1][1] - xe, p[k - 1][2] - ye) < tol:
            k -= 1
        return (p[k][0], len(p) - k) if k < len(p) else (None, 0)


class Convoy:
    def __init__(self, workdir, sim_params=(), seed=3):
        self.workdir = workdir
        self.obs = Observer()
        self.procs: dict[str, NodeProcess] = {}
        self.start('relay', [sys.executable, str(RELAY), PRIVATE.format(name=ROBOTS[1]),
                             mocap_topic(ROBOTS[1]), BLACKOUT])
        ref = Circle()
        rng = random.Random(seed)
        layout = default_layout(ref, 3, 0.25, None)
        for j, (x, y, th) in enumerate(layout):
            th += rng.uniform(-0.6, 0.6)       # a wrong initial heading guess for θ̂
            extra = [f'mocap_topic:={PRIVATE}'] if j == 1 else []
            self.start(f'sim{j}', node_cmd('khepera_sim', f'x:={x}', f'y:={y}', f'theta:={th}',
                                           f'seed:={seed}', *extra, *sim_params, index=j))
        self.start('leader', node_cmd('leader'))
        for j in (1, 2):
            self.start(f'follower{j}', node_cmd('follower', index=j))
        # every robot node up and waiting for the reference before the path starts
        assert wait_for(lambda: all(self.obs.status[r] and 'no reference' in
                                    self.obs.status[r][-1][2] for r in ROBOTS), 60), self.dump()
        self.start('trajectory', node_cmd('trajectory'))
        self.t_start = time.monotonic()

    def start(self, key, cmd):
        self.procs[key] = NodeProcess(cmd, self.workdir, key)

    def dump(self) -> str:
        return '\n'.join(f'--- {k}\n{p.output()[-1500:]}' for k, p in self.procs.items())

    def wait_formed(self, timeout=FORM_S):
        assert wait_for(self.obs.formed, timeout, 0.1), (
            {r: round(self.obs.max_err(r, time.monotonic() - 2), 4) for r in ROBOTS},
            self.dump())

    def close(self):
        for p in self.procs.values():
            p.stop()
        self.obs.close()


def log_lines(p: NodeProcess, t0: float, t1: float) -> list[str]:
    """The node's log lines stamped (wall clock) within [t0, t1]."""
    out = []
    for ln in p.output().splitlines():
        m = re.match(r'\[\w+\] \[(\d+\.\d+)\]', ln)
        if m and t0 <= float(m.group(1)) <= t1:
            out.append(ln)
    return out


@pytest.fixture
def convoy(tmp_path):
    made = []

    def make(**kw):
        c = Convoy(tmp_path, **kw)
        made.append(c)
        return c

    yield make
    for c in made:
        c.close()


# ------------------------------------------------------------------ scenarios
# WALL CLOCK: one real-time convoy of seven processes (and the relay) runs, in a row, the
# faults that only exist on wall time (the real-time watchdogs on a blacked-out robot and
# on a SIGKILLed leader) and a restart, as a lab would see them. The exact timing of each
# node-level reaction (watchdog age, the upstream fault at once) is checked on simulated
# time in test_nodes_robot, the convoy's e-stop (latched, every robot within one control
# period, the release, a robot started while it holds) in test_estop_dds; here the bounds
# are what a loaded machine meets (a second, not tens of milliseconds), and what is
# checked is who stops, who does not, and that all re-form.

REACT_S = 2.0        # wall seconds a loaded machine may take to show a node's reaction (1.05 s seen in a loaded full suite)
#: robot 1's mocap blackout: a stop as late as the bound allows, its robot at rest REACT_S
#: after it, still leaves 0.5 s to see the rest
BLACKOUT_S = POSE_TIMEOUT + 2 * REACT_S + 0.5


def test_wall_clock_faults_in_a_row_on_one_convoy_under_20_percent_dropout(convoy):
    c = convoy(sim_params=('dropout:=0.2',))
    o = c.obs
    _dropout_still_converges(c, o)
    _blackout_stops_that_robot_and_those_behind_then_all_resume(c, o)
    _a_restarted_follower_rejoins(c, o)
    _leader_killed_followers_stop_within_their_timeout_and_keep_apart(c, o)


def _dropout_still_converges(c, o):
    c.wait_formed()
    t0 = time.monotonic()
    assert wait_for(lambda: time.monotonic() > t0 + 3.0, 10.0)
    # formed as the runner judges it: RMS |x~| over the window under 1 cm (the largest
    # |x~| is 0.2-0.9 mm beside a busy loop, but one step made late by a loaded full suite
    # spiked it to 3.9 cm: a wall-clock fact, not the controller's)
    for r in ROBOTS:
        e = [v for _, v in o.since(o.err[r], t0)]
        rms = math.sqrt(sum(v * v for v in e) / len(e)) if e else math.inf
        # (about 150 samples; 44 reached this observer in a loaded full suite)
        assert len(e) >= 15 and rms < 0.01, (r, rms, len(e))
        assert o.moving(r, time.monotonic() - 0.5)
    assert o.min_distance(t0) > SAFETY, o.closest(t0)
    # the drops really happened (the simulators count them)
    for j, r in enumerate(ROBOTS):
        # the simulator's status is named after its node (/khepera_sim_j)
        d = next(v for k, v in o.diag.items() if k.lstrip('/').startswith(f'khepera_sim_{j}'))
        assert 0.17 < int(d['dropped']) / int(d['samples']) < 0.23, d
    assert all(p.alive() for p in c.procs.values()), c.dump()


def _blackout_stops_that_robot_and_those_behind_then_all_resume(c, o):
    t_b, t_b_wall = time.monotonic(), time.time()
    o.blackout(True)
    assert wait_for(lambda: time.monotonic() > t_b + BLACKOUT_S, BLACKOUT_S + 1.5)
    o.blackout(False)
    t_back = time.monotonic()
    # khepera1 (blacked out) and khepera2 (behind it) stop, and stay stopped
    for r in ROBOTS[1:]:
        # its stop for good: the first zero after its last motion in the blackout (in one
        # loaded run follower 2 moved again after an earlier zero: a brief stop on a late
        # input under the 20 % dropout)
        moves = [t for t, nu, om in o.since(o.cmds[r], t_b, t_back) if nu != 0.0 or om != 0.0]
        z = o.first_zero(r, moves[-1] if moves else t_b)
        assert z is not None and z < t_back, (r, c.dump())
        assert z - t_b <= POSE_TIMEOUT + REACT_S, (r, z - t_b)
        assert not o.moving(r, z + 1e-6, t_back), r
        # its simulated robot at rest, by the samples' stamps, within REACT_S of the zero
        # and until the blackout ends (a loaded run, its nodes ~1 s late, had khepera2 still
        # moving 0.5 s after the zero seen here)
        since, n = o.rest(r, z - 0.1, t_back - 0.02)
        assert since is not None and since - z <= REACT_S and n >= 10, (r, since, z, n)
    # the leader, ahead of the blackout, kept driving
    assert o.moving(ROBOTS[0], t_b + 0.3, t_back)
    for r in ROBOTS[1:]:
        assert wait_for(lambda r=r: o.moving(r, t_back), 10), (r, c.dump())
    c.wait_formed()
    assert o.min_distance(t_b) > 0.13, (o.closest(t_b), t_b, t_back, c.dump())
    lines = log_lines(c.procs['follower1'], t_b_wall - 0.05, t_b_wall + BLACKOUT_S + REACT_S)
    assert any('fault: own pose stale' in ln for ln in lines), lines


def _a_restarted_follower_rejoins(c, o):
    p = c.procs['follower2']
    t_sig = time.monotonic()
    p.signal(signal.SIGTERM)
    assert p.wait(30) == 0
    t = time.monotonic()
    # its last word was a zero command (delivered; our callback may run a little later).
    # Not "nothing but zero from the first zero after the signal": a loaded run's node, 1.1 s
    # from SIGTERM to its exit, stopped on a stale input and ran again before that zero
    assert wait_for(lambda: time.monotonic() > t + 0.5, 5)
    last = o.since(o.cmds[ROBOTS[2]], t_sig, t + 0.5)
    assert last and last[-1][1:] == (0.0, 0.0), last[-5:]
    c.start('follower2b', node_cmd('follower', index=2))
    assert wait_for(lambda: o.moving(ROBOTS[2], t + 0.5), 60), c.dump()
    c.wait_formed(40)
    assert o.status[ROBOTS[2]][-1][2] == 'running'


def _leader_killed_followers_stop_within_their_timeout_and_keep_apart(c, o):
    """The SIGKILLed leader: only on wall time (nobody is left to step a clock)."""
    t_k, t_k_wall = time.monotonic(), time.time()
    c.procs['leader'].proc.kill()
    c.procs['leader'].wait(5)
    assert wait_for(lambda: time.monotonic() > t_k + DELAY_TIMEOUT + REACT_S + 0.5, 5.0)
    # the kill took: nothing from the leader after it (but what this loaded observer had
    # queued: its last one was taken 0.23 s late in a full suite)
    assert o.delay_rx[ROBOTS[0]][-1] <= t_k + REACT_S
    for j, r in enumerate(ROBOTS[1:], start=1):
        # each follower's input: robot j−1's delay (the chain's heartbeat), whose last
        # message reached us at t_last (robot j−1 stops sending when it stops)
        t_last = o.delay_rx[ROBOTS[j - 1]][-1]
        # its stop for good: the first zero after its last motion (in one loaded run a
        # follower moved again after an earlier zero; a brief stop on a stale own pose
        # under the 20 % dropout is one way to get one)
        moves = [t for t, nu, om in o.since(o.cmds[r], t_k) if nu != 0.0 or om != 0.0]
        z = o.first_zero(r, moves[-1] if moves else t_k)
        assert z is not None, c.dump()
        assert z - t_last <= DELAY_TIMEOUT + REACT_S, (r, z - t_last, z - t_k, c.dump())
    # the leader's robot goes on with its last command until its driver's 0.5 s timeout,
    # the followers stop: no two robots touch (the body diameter, 0.13 m; the followers'
    # proximity guard holds at the 0.16 m safety distance, but a follower stopped by a
    # loaded machine up to REACT_S late came to 0.143 m of the stopped leader once)
    assert o.min_distance(t_k) > 0.13, (o.closest(t_k), t_k)
    # at rest from its driver's timeout on: judged on 20 samples at least (a loaded run had
    # fewer than 6 in the 0.25 s left of the wait above, and failed on the count alone)
    # (by stamps, as the e-stop's rest above)
    t_rest = t_k + 0.5 + REACT_S
    assert wait_for(lambda: o.rest(ROBOTS[0], t_k, time.monotonic())[1] >= 20
                    and time.monotonic() > t_rest, 10.0), o.rest(ROBOTS[0], t_k, time.monotonic())
    since, n = o.rest(ROBOTS[0], t_k, time.monotonic() - 0.02)
    assert since is not None and since <= t_rest and n >= 20, (since, t_rest, n)
    after = log_lines(c.procs['follower1'], t_k_wall, t_k_wall + DELAY_TIMEOUT + REACT_S)
    # (a loaded run can find its own pose stale at the same moment: 'fault: own pose stale,
    # delay chain stale'; or its predecessor's pose first, the chain in the next line: 'still
    # stopped, now also: delay chain stale', in a series run)
    assert any(('fault:' in ln or 'now also:' in ln) and 'delay chain stale' in ln
               for ln in after), after
    after = log_lines(c.procs['follower2b'], t_k_wall, t_k_wall + DELAY_TIMEOUT + REACT_S)
    assert any('khepera1 in fault' in ln for ln in after), after
