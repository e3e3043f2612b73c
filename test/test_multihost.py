"""Robots on their own computers (issue 16): the convoy across network namespaces.

Four simulated hosts on one bridge (test/_netns.py): A runs the ``convoy`` runner (its
monitor), the trajectory, the simulated robots and, on simulated time, the sim_clock; B
the leader; C follower 1; D follower 2 (the runner's ``--prefix`` starts each one under
``ip netns exec``). Every host uses Jazzy's default discovery (SUBNET, multicast) in a
domain of its own and UDP only (no shared memory across "computers"). Test-side
recorders (test/_mh_observer.py) run on the hosts and stamp what they receive with the
monotonic clock the namespaces share with this test. (One file past 400 lines: every
multi-host test shares its runner wrapper, recorders and environment.)
"""
from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

import _netns
import _offline_exact
import _spacing
from _wait import wait_for
from _netns import UDP_ONLY, die_with_parent, hosts  # noqa: F401  (the fixture)

from formation_ros.nodes.robot.clock_offset import ENV as CLOCK_OFFSET_ENV
from formation_ros.convoy import domains
from formation_ros.convoy.dds import PROFILE_VARS

pytestmark = [pytest.mark.dds, pytest.mark.slow]
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
HERE = os.path.dirname(os.path.abspath(__file__))
ROBOTS = ['khepera0', 'khepera1', 'khepera2']
PLACES = {'leader': 'b', 'follower_1': 'c', 'follower_2': 'd'}   # the rest run on A
PERIOD = 0.02
POSE_TIMEOUT, DELAY_TIMEOUT = 0.2, 0.25       # the robot nodes' defaults
#: wall seconds a loaded machine may add to a robot's stop on a timeout (0.37 s seen in a
#: loaded fresh-clone suite, the Wi-Fi test), and the Wi-Fi test's schedule around it: host
#: C off the network for DROP_S (long enough to see both followers stop within their
#: bounds), RESUME_S for all to move again before host B goes
REACT_S = 1.2
DROP_S = POSE_TIMEOUT + DELAY_TIMEOUT + REACT_S
RESUME_S = 2.0
SAFETY = 0.13 + 0.03                          # khepera3 body diameter + the 3 cm margin
DS_PORT = 11811


@pytest.fixture
def domain():
    with domains.reserve() as r:
        yield r.domain


def lab_env() -> tuple[dict, dict]:
    """config/multihost.env, what a lab sources on every computer: its settings, and the
    optional ones it shows commented out (``# KEY=value``)."""
    active, optional = {}, {}
    for line in (Path(ROOT) / 'config' / 'multihost.env').read_text().splitlines():
        line = line.strip()
        commented = line.startswith('#')
        key, sep, value = line.lstrip('# ').partition('=')
        if sep and key.isupper() and ' ' not in key:
            (optional if commented else active)[key] = value
    return active, optional


def host_env(domain: int, udp_only: dict = UDP_ONLY, **extra: str) -> dict:
    """A host's environment: the lab's env file, this test's domain, UDP only."""
    active, _ = lab_env()
    assert active['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET'
    # nothing of this session's own DDS set-up (a profile, a server) leaks into the hosts
    outer = {k: v for k, v in os.environ.items() if k not in (
        *PROFILE_VARS, 'ROS_DISCOVERY_SERVER', 'ROS_SUPER_CLIENT', 'FASTDDS_BUILTIN_TRANSPORTS')}
    env = dict(outer, **active, **udp_only,
               PYTHONPATH=ROOT + os.pathsep + os.environ.get('PYTHONPATH', ''))
    env['ROS_DOMAIN_ID'] = str(domain)
    env.update(extra)
    return env


class Convoy:
    """The runner on host A, its output read line by line (``went`` is set at "go")."""

    def __init__(self, h, tmp_path, env, *args, wrap: dict | None = None, quiet: bool = True):
        self.json = tmp_path / 'result.json'
        self.series, self.tmp, self.args = tmp_path / 'series.npz', tmp_path, list(args)
        prefixes = []
        for child, host in PLACES.items():
            prefixes += ['--prefix', f'{child}=' + ' '.join(h.prefix(host)
                                                            + (wrap or {}).get(child, []))]
        argv = h.prefix('a') + [sys.executable, '-m', 'formation_ros.convoy.cli',
                                *(['--quiet'] if quiet else []), '--json', str(self.json), '--log-dir', str(tmp_path / 'logs'),
                                '--save-series', str(self.series),
                                *prefixes, *args]
        self.lines: list[str] = []
        self.errors: list[tuple[float, list[float]]] = []   # (arrival, each |x~| [m]) a second
        self.went = threading.Event()
        self.t_go = None
        self.proc = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, start_new_session=True,
                                     preexec_fn=die_with_parent)
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self):
        for line in self.proc.stdout:
            self.lines.append(line)
            m = re.search(r'\|x~\| cm: ([-\d. ]+)\|', line)   # the progress line, quiet=False
            if m:
                self.errors.append((time.monotonic(), [float(x) / 100 if x != '-' else math.inf
                                                       for x in m.group(1).split()]))
            if ': go (' in line and self.t_go is None:
                self.t_go = time.monotonic()
                self.went.set()

    def formed_at(self, after: float, deadline: float) -> float | None:
        """When (monotonic) the runner's progress lines have shown every robot's |x~| under
        1 cm twice in a row, not before ``after``; None at ``deadline``."""
        def formed() -> bool:
            pairs = zip(self.errors, self.errors[1:])
            return time.monotonic() >= after and any(
                t >= after and max(x + y) < 0.01 for (t, x), (_, y) in pairs)

        return time.monotonic() if wait_for(formed, deadline - time.monotonic(), 0.05) else None

    def finish(self, timeout: float) -> int:
        try:
            rc = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()
            raise AssertionError('the convoy runner did not finish in time:\n' + self.text())
        self.reader.join(5)
        return rc

    def kill(self):
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()

    def text(self) -> str:
        return ''.join(self.lines)

    def result(self) -> dict:
        return json.loads(self.json.read_text()) if self.json.exists() else {}


class Observers:
    """One recorder per host in ``on``; :meth:`stop` returns host -> its records."""

    def __init__(self, h, env, tmp_path, on):
        self.procs, self.out = {}, {}
        for host in on:
            self.out[host] = tmp_path / f'observed_{host}.json'
            self.procs[host] = subprocess.Popen(
                h.prefix(host) + [sys.executable, os.path.join(HERE, '_mh_observer.py'),
                                  str(self.out[host])],
                env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                start_new_session=True, preexec_fn=die_with_parent)
        for host, p in self.procs.items():
            line = p.stdout.readline()
            assert line.strip() == 'ready', (host, line + p.stdout.read())

    def stop(self) -> dict:
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        got = {}
        for host, p in self.procs.items():
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
            got[host] = json.loads(self.out[host].read_text()) if self.out[host].exists() else {}
        return got


def check_exact_offline(c: Convoy, result: dict, duration: float) -> None:
    """Lock step makes the run the core's offline simulation of the same set-up: every
    control instant present, each value of every step equal to 1e-9 (measured 7e-14 m /
    rad across hosts and on one host alike: rounding)."""
    assert result.get('rows') and result.get('offline'), c.text()
    assert result['lock_step_let_go'] == [], c.text()
    apart = _offline_exact.steps_apart(c.series, c.args, c.tmp / 'offline')
    for name, a in apart.items():
        assert a['offline_steps'] == round(duration / PERIOD) + 1, a
        assert a['missing'] == 0 and a['steps'] == a['offline_steps'], (name, a, c.text())
        assert max(a['worst'].values()) < 1e-9, (name, a)
    print('largest difference from offline per robot:', {
        n: max(a['worst'].values()) for n, a in apart.items()})
    for row, off in zip(result['rows'], result['offline']):
        for k in ('rms_distance', 'rms_orientation', 'rms_observation'):
            assert row[k] == pytest.approx(off[k], rel=1e-9, abs=1e-12), (k, row, off)


# ---------------------------------------------------------------- the harness
def test_hosts_are_torn_down_and_stale_ones_cleaned_up(hosts):  # noqa: F811 (the fixture)
    def ours():
        names = subprocess.run(['ip', 'netns', 'list'], capture_output=True, text=True).stdout
        links = subprocess.run(['ip', '-o', 'link'], capture_output=True, text=True).stdout
        return [n for n in (names + links).split() if n.startswith(_netns.PREFIX)]

    h = hosts(['a', 'b'])
    up = subprocess.run(h.prefix('a') + ['ip', '-o', 'addr', 'show', 'eth0'],
                        capture_output=True, text=True).stdout
    assert f"{h.addr['a']}/24" in up
    routes = subprocess.run(h.prefix('b') + ['ip', 'route'], capture_output=True, text=True).stdout
    assert '224.0.0.0/4 dev eth0' in routes
    h.close()
    assert not [n for n in ours() if n.startswith(h.tag)]
    # what a killed session left (its pid is gone) goes at the next start
    dead = subprocess.Popen(['true'])
    dead.wait()
    stale = f'{_netns.PREFIX}{dead.pid}x1a'
    subprocess.run(['ip', 'netns', 'add', stale], check=True)
    _netns.cleanup_stale()
    assert stale not in ours()


SHM_PROBE = """
import os, rclpy
from std_msgs.msg import Bool
rclpy.init()
node = rclpy.create_node("shm_probe")
node.create_publisher(Bool, "/shm_probe", 10)
maps = open(f"/proc/{os.getpid()}/maps").read().split()
print(sorted({m for m in maps if m.startswith("/dev/shm/fastrtps")}))
"""


@pytest.mark.parametrize('udp_only', [
    UDP_ONLY, {'FASTRTPS_DEFAULT_PROFILES_FILE': os.path.join(ROOT, 'config',
                                                              'fastdds_udp_only.xml')}],
    ids=['env', 'profile'])
def test_udp_only_leaves_fast_dds_no_shared_memory(hosts, domain, udp_only):  # noqa: F811 (the fixture)
    """What the hosts use (the env variable) and the lab's profile: Fast DDS maps none of
    its shared-memory segments, which it does with its default transports."""
    h = hosts(['a'])

    def segments(env):
        p = subprocess.run(h.prefix('a') + [sys.executable, '-c', SHM_PROBE], env=env,
                           capture_output=True, text=True, timeout=60)
        assert p.returncode == 0, p.stderr
        return p.stdout.strip()

    assert segments(host_env(domain, udp_only={})) != '[]'
    assert segments(host_env(domain, udp_only=udp_only)) == '[]'


# ---------------------------------------------------------------- lock step, multicast
def test_convoy_across_four_hosts_forms_as_the_offline_simulation(hosts, domain, tmp_path):  # noqa: F811 (the fixture)
    h = hosts(['a', 'b', 'c', 'd'])
    c = Convoy(h, tmp_path, host_env(domain), '--duration', '10', '--speed', '8')
    try:
        rc = c.finish(timeout=180)      # measured: 10 s wall in all, 3.4 s of it the run
    finally:
        c.kill()
    result = c.result()
    assert rc == 0 and result['formed'], c.text()
    assert all(code == 0 for code in result['exit_codes'].values()), result['exit_codes']
    check_exact_offline(c, result, 10.0)
    assert result['min_spacing_formed'] >= 0.13, result['min_spacing_formed']


# ---------------------------------------------------------------- faults (wall clock)
def first_zero(cmds, t0, t1=float('inf')):
    return next((t for t, nu, om in cmds if t0 <= t <= t1 and nu == 0.0 and om == 0.0), None)


def moving(cmds, t0, t1=float('inf')):
    return any(nu != 0.0 or om != 0.0 for t, nu, om in cmds if t0 <= t <= t1)


def stop_for_good(cmds, t0, t1):
    """The first zero in [t0, t1] after the last motion there: the stop that lasts (a
    loaded host can stop a robot briefly on a late input before it: a zero 26 ms after
    the cut once, the robot moving again after it)."""
    moves = [t for t, nu, om in cmds if t0 <= t <= t1 and (nu != 0.0 or om != 0.0)]
    return first_zero(cmds, moves[-1] if moves else t0, t1)


def closest(pos: dict, t0: float) -> float:
    """The smallest distance between two robots' true positions received from ``t0`` on,
    by stamp (:mod:`_spacing`)."""
    return _spacing.closest({r: [(st, x, y) for t, x, y, st in pos[r] if t >= t0]
                             for r in ROBOTS})[0]


def test_wifi_dropout_of_a_follower_host_and_loss_of_the_leader_host(hosts, domain, tmp_path):  # noqa: F811 (the fixture)
    """Wall clock (a link drop is a wall-time event; the robot nodes' watchdogs are on
    their own clocks). Host D's clock is 50 ms ahead of the others' (clock_offset.py):
    follower 2 forms all the same, and shows the offset. Then host C (follower 1) is off
    the network for DROP_S, and later host B (the leader) for good."""
    h = hosts(['a', 'b', 'c', 'd'])
    # the lab's UDP-only profile (the link cut below shows it holds)
    env = host_env(domain, udp_only={'FASTRTPS_DEFAULT_PROFILES_FILE': os.path.join(
        ROOT, 'config', 'fastdds_udp_only.xml')})
    obs = Observers(h, env, tmp_path, ['a', 'c', 'd'])
    # the faults come once the convoy has formed (follower 2 by 5.6 s, measured), past the
    # start, where the proximity guard holds the followers near the safety distance (down
    # to 0.156 m until 4.9 s, on one host and offline alike); a short stop timeout for the
    # leader cut off on B; the run is stopped (SIGTERM) 2 s after B is gone
    c = Convoy(h, tmp_path, env, '--wall-clock', '--duration', '60', '--stop-timeout', '3',
               wrap={'follower_2': ['env', f'{CLOCK_OFFSET_ENV}=0.05']}, quiet=False)
    try:
        assert c.went.wait(120), c.text()
        # from 7.5 s on, once formed (wall clock: a loaded machine converges later; one
        # run beside a busy loop still had follower 2 at 3 cm at 7.5 s)
        t_c = c.formed_at(c.t_go + 7.5, c.t_go + 40.0)
        assert t_c is not None, ('not formed by 40 s', c.text())
        h.link('c', False)
        down_wall = time.time()              # on the wall clock, as the mocap stamps
        time.sleep(max(0.0, t_c + DROP_S - time.monotonic()))
        up_wall = time.time()
        h.link('c', True)
        t_c_up = time.monotonic()
        time.sleep(max(0.0, t_c_up + RESUME_S - time.monotonic()))
        t_b = time.monotonic()
        h.link('b', False)
        t_end = t_b + DELAY_TIMEOUT + PERIOD + REACT_S + 0.5
        time.sleep(max(0.0, t_end + 0.05 - time.monotonic()))
    finally:
        c.kill()
        seen = obs.stop()
    a, cc, d = seen['a'], seen['c'], seen['d']
    k0, k1, k2 = ROBOTS
    # -- the clock offset: its watchdogs use receive times, which an offset cannot trip;
    # it steps and looks the reference up on its own clock, so it forms 50 ms further
    # along the path, by its own |x~|; its /diagnostics show the offset (own_pose.stamp_age
    # is its clock minus the newest mocap stamp)
    # formed: the median of its |x~| over the second before the dropout under 1 cm (not the
    # RMS: one late step on a loaded machine spiked that to 1.09 cm with every other sample
    # under 1 mm; single samples of 2.6 cm seen before)
    err = sorted(e for t, e in d['err'][k2] if t_c - 1.0 <= t <= t_c)
    formed = err[len(err) // 2] if err else float('inf')
    # (about 50 samples; 24 reached this observer at a load average of 25)
    assert len(err) >= 10 and formed < 0.01, (formed, len(err))
    # its age is the 50 ms plus the transport latency, the others' that latency alone
    # (measured: 0.002-0.02 s on a loaded machine); the least of each node's 1 Hz reports,
    # since one report can carry a scheduling delay near the offset (0.043 s seen)
    ages = d['least_age']
    assert 0.045 < ages['follower_2'] < 0.1, ages
    assert all(-0.005 < ages[n] < 0.04 for n in ('leader', 'follower_1')), ages
    print(f"clock offset: stamp ages {ages}; follower 2's median |x~| before the faults "
          f'{formed:.4f} m')
    # before the dropout every robot moves
    for where, r in ((a, k0), (cc, k1), (d, k2)):
        assert moving(where['cmd'][r], t_c - 0.5, t_c), (r, c.text())
    # -- the dropout of C: follower 1 (its inputs all come from elsewhere) stops at its
    # pose timeout, follower 2 at its delay-chain timeout (follower 1's delay is cut off);
    z1 = stop_for_good(cc['cmd'][k1], t_c, t_c_up)
    z2 = stop_for_good(d['cmd'][k2], t_c, t_c_up)
    assert z1 is not None and z2 is not None, c.text()
    # bounds: the timeout + one period + REACT_S (measured over the timeout: 0.01 s on an
    # idle machine, 0.12 s loaded by other test sessions, 0.37 s in a loaded fresh-clone
    # suite), and not before the timeout after the last input that reached the host (a
    # loaded host A can go quiet some time before the cut: follower 1 once stopped 0.115 s
    # after it); follower 1's commands stand for its delay chain, sent with them
    late = PERIOD + REACT_S
    last_pose = max(t for t, *_ in cc['pos'][k1] if t < t_c + 0.4)
    last_delay = max(t for t, *_ in d['cmd'][k1] if t < t_c + 0.4)
    assert POSE_TIMEOUT - 0.03 <= z1 - last_pose and z1 - t_c <= POSE_TIMEOUT + late, (
        z1 - t_c, z1 - last_pose)
    assert DELAY_TIMEOUT - 0.03 <= z2 - last_delay and z2 - t_c <= DELAY_TIMEOUT + late, (
        z2 - t_c, z2 - last_delay)
    # no data crossed the cut link (UDP only: no shared-memory path around it)
    assert not moving(cc['cmd'][k1], z1 + 1e-6, t_c_up), 'follower 1 moved while cut off'
    assert not moving(d['cmd'][k2], z2 + 1e-6, t_c_up), 'follower 2 moved during the dropout'
    # (by stamp, the simulators' wall clock: a late callback here is no leak)
    # (a sample stamped just before the link came back may be sent just after it)
    leaked = [st - down_wall for *_, st in cc['pos'][k0]
              if down_wall + 0.005 < st < up_wall - 0.05]
    assert not leaked, ('mocap stamped during the dropout reached C', leaked)
    # the leader goes on; all resume when the link returns
    assert first_zero(a['cmd'][k0], t_c, t_b) is None and moving(a['cmd'][k0], t_c, t_c_up)
    assert moving(cc['cmd'][k1], t_c_up, t_b) and moving(d['cmd'][k2], t_c_up, t_b), c.text()
    # -- host B gone: the followers stop and stay stopped, with ERROR statuses naming why
    print(f'dropout of C: follower 1 stopped after {z1 - t_c:.3f} s, follower 2 after '
          f'{z2 - t_c:.3f} s')
    z1 = stop_for_good(cc['cmd'][k1], t_b, t_end)
    z2 = stop_for_good(d['cmd'][k2], t_b, t_end)
    assert z1 is not None and z2 is not None, c.text()
    print(f'B gone: follower 1 stopped after {z1 - t_b:.3f} s, follower 2 after '
          f'{z2 - t_b:.3f} s; closest '
          f"{closest(a['pos'], t_c - 0.5):.3f} m")
    assert z1 - t_b <= DELAY_TIMEOUT + late, (z1, t_b)
    assert z2 - t_b <= DELAY_TIMEOUT + PERIOD + late, (z2, t_b)
    assert not moving(cc['cmd'][k1], z1 + 1e-6, t_end)
    assert not moving(d['cmd'][k2], z2 + 1e-6, t_end)
    err1 = [m for t, lvl, m in cc['status'][k1] if t_b < t < t_end and lvl == 2]
    err2 = [m for t, lvl, m in d['status'][k2] if t_b < t < t_end and lvl == 2]
    assert err1 and all('delay chain stale' in m for m in err1), cc['status'][k1][-5:]
    # follower 2 stops on follower 1's ERROR status, or on the delay chain that follower 1
    # stopped sending, whichever it notices first (the chain, first, in a loaded suite)
    assert err2 and all(f'{k1} in fault' in m or 'delay chain stale' in m for m in err2) \
        and any(f'{k1} in fault' in m for m in err2), d['status'][k2][-5:]
    # the true positions (simulated on A): nobody ever within the safety distance
    assert closest(a['pos'], t_c - 0.5) > SAFETY, closest(a['pos'], t_c - 0.5)


# ---------------------------------------------------------------- discovery server
def test_multicast_blocked_the_convoy_forms_only_through_a_discovery_server(hosts, domain,  # noqa: F811 (the fixture)
                                                                            tmp_path):
    """Two networks of four hosts, multicast blocked on both bridges, run at once: one
    without a discovery server (the convoy must not form), one with a server on A."""
    alone, served = hosts(['a', 'b', 'c', 'd']), hosts(['a', 'b', 'c', 'd'])
    alone.block_multicast()
    served.block_multicast()
    # without a server: host A's own processes meet (multicast loops back on A), the
    # robot nodes on B, C and D are never seen
    no = Convoy(alone, tmp_path / 'alone', host_env(domain), '--duration', '4', '--speed',
                '8', '--startup-timeout', '8', '--restart-unseen', '0')
    # through a discovery server on A: the robot nodes are plain clients; the runner (a
    # monitor that looks at the whole graph, like the ros2 CLI) a super client
    server = subprocess.Popen(served.prefix('a') + [
        os.path.join(os.path.dirname(sys.executable), 'fast-discovery-server'),
        '-i', '0', '-l', served.addr['a'], '-p', str(DS_PORT)],
        stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, preexec_fn=die_with_parent)
    try:
        _, optional = lab_env()       # what the env file tells a lab to set
        assert optional['ROS_DISCOVERY_SERVER'].endswith(f':{DS_PORT}')
        env = host_env(domain, ROS_DISCOVERY_SERVER=f"{served.addr['a']}:{DS_PORT}",
                       ROS_SUPER_CLIENT=optional['ROS_SUPER_CLIENT'])
        plain = ['env', '-u', 'ROS_SUPER_CLIENT']
        c = Convoy(served, tmp_path / 'server', env, '--duration', '8', '--speed', '8',
                   wrap={n: plain for n in PLACES})
        try:
            rc = c.finish(timeout=180)
            assert no.finish(timeout=120) == 1, no.text()
        finally:
            c.kill()
            no.kill()
    finally:
        server.terminate()
        server.wait(10)
    text = no.text()
    unseen = {n for n in ['trajectory', 'khepera_sim_0', *PLACES] if f'  {n}: process ' in text}
    assert unseen == set(PLACES), text
    result = c.result()
    assert rc == 0 and result['formed'], c.text()
    assert all(code == 0 for code in result['exit_codes'].values()), c.text()
    check_exact_offline(c, result, 8.0)
