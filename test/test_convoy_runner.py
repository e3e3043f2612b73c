"""The convoy runner: its plan, how it finds the executables, and that it never leaves a
process behind (Ctrl-C, SIGTERM, its own SIGKILL, a crashed child)."""
from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

import pytest  # noqa: E402
import yaml  # noqa: E402
from _sim_support import free_domain  # noqa: E402

from formation_ros import contract  # noqa: E402
from formation_ros.convoy import discovery  # noqa: E402
from formation_ros.convoy.cli import main as cli_main, parse_args  # noqa: E402
from formation_ros.convoy.plan import make_plan  # noqa: E402
from formation_ros.convoy.processes import child_argv, find_executable, ros_value  # noqa: E402
from formation_ros.convoy.runner import Runner  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


# ---------------------------------------------------------------- no processes
def test_ros_values_keep_their_type():
    assert ros_value(True) == 'true'
    assert ros_value(3) == '3'
    assert ros_value(3.0) == '3.0'
    assert ros_value(1e-05) == '1e-05'
    assert ros_value(['a:/b', 'c']) == "['a:/b', 'c']"
    with pytest.raises(ValueError):
        ros_value(float('nan'))


def test_find_executable_prefers_console_scripts(tmp_path, monkeypatch):
    fake = tmp_path / 'bin'
    fake.mkdir()
    (fake / 'python').write_text('')
    script = fake / 'leader'
    script.write_text('#!/bin/sh\n')
    script.chmod(script.stat().st_mode | stat.S_IXUSR)
    monkeypatch.setattr(sys, 'executable', str(fake / 'python'))
    assert find_executable('leader') == [str(script)]
    # no console script: this interpreter runs the module
    assert find_executable('follower') == [str(fake / 'python'), '-m',
                                           'formation_ros.nodes.robot.node', 'follower']
    assert find_executable('khepera_sim')[1:] == ['-m', 'formation_ros.nodes.khepera_sim']


def plan_for(tmp_path, *argv):
    return make_plan(parse_args(list(argv)), tmp_path)


def test_plan_processes_parameters_and_seeded_postures(tmp_path):
    plan = plan_for(tmp_path, '--robots', '4', '--speed', '3', '--seed', '7')
    names = [c.name for c in plan.children]
    assert names == ['sim_clock', 'trajectory', 'leader', 'follower_1', 'follower_2',
                     'follower_3', 'khepera_sim_0', 'khepera_sim_1', 'khepera_sim_2',
                     'khepera_sim_3']
    clock = plan.children[0].params
    assert clock['speed'] == 3.0 and clock['paused'] is True and clock['step'] == 0.02
    assert clock['min_subscribers'] == len(plan.children)   # every node and the monitor
    # every robot's desired pose, its simulator's acknowledgement of each command, the
    # reference, and the monitor with its own lag
    assert len(clock['pace_topics']) == 10
    assert clock['pace_topics'][4:8] == [f'std_msgs/msg/Header:/khepera{j}/cmd_taken:/khepera{j}/desired_pose'
                                         for j in range(4)]
    assert clock['pace_topics'][-1] == f'std_msgs/msg/Header:{contract.PROGRESS_TOPIC}:0.06'
    assert plan.paces_monitor()
    assert not plan_for(tmp_path, '--robots', '4', '--no-pace').paces_monitor()
    assert 'silent_after' not in clock     # sim_clock's own (10 s)
    over = yaml.safe_load(Path(plan.params_files[-1]).read_text())['/**']['ros__parameters']
    assert over['robots'] == ['khepera0', 'khepera1', 'khepera2', 'khepera3']
    assert over['use_sim_time'] is True
    sims = [c.params for c in plan.children if c.exe == 'khepera_sim']
    assert [s['index'] for s in sims] == [0, 1, 2, 3]
    # lock step: a command acts at its step's instant, whenever it arrives
    assert all(s['lock_step_period'] == 0.02 for s in sims)
    assert not any('lock_step_period' in c.params for c in plan_for(
        tmp_path, '--robots', '4', '--no-pace').children)
    again = plan_for(tmp_path, '--robots', '4', '--seed', '7')
    other = plan_for(tmp_path, '--robots', '4', '--seed', '8')
    assert again.initial == plan.initial and other.initial != plan.initial
    # off the path: the robots start behind its first point, not on the circle
    assert all(abs((x * x + y * y) ** 0.5 - 0.3) > 0.005 for x, y, _ in plan.initial[1:])
    argv = child_argv(plan.children[3], plan)
    assert argv[-2:] == ['-r', '__node:=follower_1'] and 'index:=1' in argv
    assert plan_for(tmp_path, '--pace-silent', '2.5').children[0].params['silent_after'] == 2.5


def test_plan_for_lemniscate_and_wall_clock(tmp_path):
    plan = plan_for(tmp_path, '--trajectory', 'lemniscate', '--wall-clock')
    over = yaml.safe_load(Path(plan.params_files[-1]).read_text())['/**']['ros__parameters']
    assert over['delay_a'] == 5.0 and over['use_sim_time'] is False
    assert 'sim_clock' not in [c.name for c in plan.children]
    assert plan.children[0].params == {'autostart': False}


@pytest.mark.parametrize('argv', [['--robots', '0'], ['--speed', '0'], ['--duration', '-1'],
                                  ['--dropout', '1.0'], ['--wall-clock', '--speed', '2'],
                                  ['--set', 'k_a=3'], ['--params-file', '/nonexistent.yaml'],
                                  ['--prefix', 'leader'], ['--restart-unseen', '-1'],
                                  ['--pace-silent', '0']])
def test_bad_arguments_exit_2(argv, capsys):
    """Refused in this process, by the runner's own ``main`` (argparse exits 2 before
    anything starts); test_prefix_for_an_unknown_child_is_refused runs one as a process."""
    with pytest.raises(SystemExit) as e:
        cli_main(argv)
    err = capsys.readouterr().err
    assert e.value.code == 2, err
    assert 'usage:' in err


# ---------------------------------------------------------------- with processes
class Run:
    """A convoy runner in its own session and its own DDS domain (a SIGKILLed process of
    an earlier test leaves its participant behind until the lease expires), its output
    collected line by line."""

    def __init__(self, tmp_path, *argv):
        self.json = tmp_path / 'result.json'
        domain = free_domain()
        self.p = subprocess.Popen(
            [sys.executable, '-m', 'formation_ros.convoy', '--json', str(self.json),
             '--log-dir', str(tmp_path / 'logs'), *argv],
            env=dict(os.environ, PYTHONPATH=ROOT, ROS_DOMAIN_ID=str(domain)),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True, start_new_session=True)
        self.lines: list[str] = []
        self.go = threading.Event()
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self):
        for line in self.p.stdout:
            self.lines.append(line)
            if ': go (' in line:
                self.go.set()

    def wait_running(self, timeout=120):
        assert self.go.wait(timeout), ''.join(self.lines)

    def children(self) -> dict[int, str]:
        """pid -> node name of the runner's live children."""
        out = {}
        for d in Path('/proc').iterdir():
            if not d.name.isdigit():
                continue
            try:
                fields = (d / 'stat').read_text().rsplit(')', 1)[1].split()
                if int(fields[1]) != self.p.pid:
                    continue
                cmd = (d / 'cmdline').read_bytes().split(b'\0')
            except (OSError, IndexError, ValueError):
                continue
            name = next((c.decode()[len('__node:='):] for c in cmd
                         if c.startswith(b'__node:=')), '?')
            out[int(d.name)] = name
        return out

    def finish(self, timeout=120) -> int:
        rc = self.p.wait(timeout)
        self.reader.join(5)
        return rc

    def text(self) -> str:
        return ''.join(self.lines)


def alive(pid: int) -> bool:
    try:
        state = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0]
    except OSError:
        return False
    return state != 'Z'


def wait_gone(pids, timeout=30.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        left = [p for p in pids if alive(p)]
        if not left:
            return []
        time.sleep(0.05)
    return [p for p in pids if alive(p)]


#: the smallest convoy (one robot: 4 processes) for the signal, kill and crash handling
ONE = {'sim_clock', 'trajectory', 'leader', 'khepera_sim_0'}


@pytest.mark.slow
def test_sigint_sigterm_and_sigkill_each_stop_every_child(tmp_path):
    """Three one-robot convoys side by side (their start-ups overlap): SIGINT and SIGTERM
    make the runner stop each child cleanly and exit 130 and 143; a SIGKILLed runner,
    with no chance to clean up, leaves no orphan either (PDEATHSIG)."""
    cases = {'SIGINT': (signal.SIGINT, 130), 'SIGTERM': (signal.SIGTERM, 143),
             'SIGKILL': (signal.SIGKILL, None)}
    runs = {}
    kids: dict[str, dict[int, str]] = {}
    try:
        for name in cases:
            (tmp_path / name).mkdir()
            runs[name] = Run(tmp_path / name, '--robots', '1', '--duration', '600', '--quiet')
        for name, run in runs.items():
            run.wait_running()
            kids[name] = run.children()
            assert set(kids[name].values()) == ONE, (name, kids[name])
        for name, run in runs.items():
            run.p.send_signal(cases[name][0])
        codes = {name: run.finish() for name, run in runs.items()}
        left = {name: wait_gone(k, 30.0 if name == 'SIGKILL' else 5.0)
                for name, k in kids.items()}
    finally:
        for name, run in runs.items():
            if run.p.poll() is None:
                os.killpg(run.p.pid, signal.SIGKILL)
        # orphans of the killed runner, if the test fails
        for pid in list(kids.get('SIGKILL', {})) + list(runs['SIGKILL'].children()
                                                        if 'SIGKILL' in runs else []):
            if alive(pid):
                os.kill(pid, signal.SIGKILL)
    for name, (sig, code) in cases.items():
        assert left[name] == [], f'{name}: left behind: {[kids[name][p] for p in left[name]]}'
        if code is None:
            continue
        run = runs[name]
        assert codes[name] == code, (name, run.text())
        result = json.loads(run.json.read_text())
        # each child exited by itself, cleanly, on the runner's SIGINT (no SIGKILL needed)
        assert result['exit_codes'] == {n: 0 for n in ONE}, (name, result['exit_codes'])
        assert 'Traceback' not in run.text(), (name, run.text())


@pytest.mark.slow
def test_a_crashed_child_fails_the_run_and_the_rest_is_stopped(tmp_path):
    # two robots (6 processes): the crashed child is a follower, with a robot ahead of it
    run = Run(tmp_path, '--robots', '2', '--duration', '600', '--quiet')
    try:
        run.wait_running()
        kids = run.children()
        victim = next(pid for pid, name in kids.items() if name == 'follower_1')
        os.kill(victim, signal.SIGKILL)
        rc = run.finish()
    finally:
        if run.p.poll() is None:
            os.killpg(run.p.pid, signal.SIGKILL)
    assert rc == 1, run.text()
    assert 'follower_1 (code -9)' in run.text()
    assert wait_gone(kids, 5.0) == []
    result = json.loads(run.json.read_text())
    assert result['exit_codes']['follower_1'] == -9
    assert all(c == 0 for n, c in result['exit_codes'].items() if n != 'follower_1')


@pytest.mark.slow
def test_record_writes_every_convoy_topic_to_a_bag_and_a_run_that_does_not_form_fails(tmp_path, capsys):
    """One 3 s run: too short to form (follower 2 needs ~6 s) at any threshold, and at
    1e-6 m not even the leader forms, so the run fails; the bag is written all the same."""
    bag = tmp_path / 'bag'
    run = Run(tmp_path, '--duration', '3', '--speed', '2', '--quiet', '--record', str(bag),
              '--form-threshold', '1e-6')
    rc = run.finish(timeout=300)
    assert rc == 1, run.text()
    assert 'did not form' in run.text()
    result = json.loads(run.json.read_text())
    assert result['formed'] is False and result['rows'], result
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    counts = {t['topic_metadata']['name']: t['message_count']
              for t in meta['topics_with_message_count']}
    for r in ('khepera0', 'khepera1', 'khepera2'):
        for topic in (f'/vrpn_mocap/{r}/pose', f'/{r}/cmd_vel', f'/{r}/desired_pose',
                      f'/{r}/estimated_pose', f'/{r}/delay'):
            assert counts.get(topic, 0) > 0, (topic, counts)
    assert counts.get('/clock', 0) > 0 and counts.get('/formation/reference', 0) > 0
    assert result['recorded_messages'] == meta['message_count']
    # the recorder is in the clock's lock step: every receive time (simulated) is the
    # message's stamp within one control period (0.5 s late before, the monitor's lag)
    from formation_ros.bag.counts import bag_counts
    from formation_ros.bag.open import open_bag
    with open_bag(bag) as b:
        c = bag_counts(b)
    assert c.worst_lag <= 0.02 + 1e-9, c.lag
    # a bag is never overwritten: refused before anything starts
    with pytest.raises(SystemExit) as again:
        cli_main(['--record', str(bag)])
    assert again.value.code == 2 and 'exists already' in capsys.readouterr().err


@pytest.mark.slow
def test_wall_clock_run_holds_the_robots_until_the_trajectory_starts(tmp_path):
    """Without simulated time the robots are up before the trajectory starts; the runner's
    e-stop keeps them at their initial postures until then."""
    from geometry_msgs.msg import PoseStamped
    from mcap.reader import make_reader
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import Bool

    bag = tmp_path / 'bag'
    run = Run(tmp_path, '--wall-clock', '--robots', '2', '--duration', '4', '--quiet',
              '--record', str(bag), '--form-threshold', '1.0')
    rc = run.finish(timeout=300)
    assert rc == 0, run.text()
    result = json.loads(run.json.read_text())
    t0 = result['t_start']
    before = {r: [] for r in result['robots']}
    estop = []
    with open(bag / 'bag.mcap', 'rb') as f:
        for _, channel, message in make_reader(f).iter_messages():
            if channel.topic == '/formation/estop':
                estop.append(deserialize_message(message.data, Bool).data)
            for j, r in enumerate(result['robots']):
                if channel.topic == f'/vrpn_mocap/{r}/pose':
                    m = deserialize_message(message.data, PoseStamped)
                    t = m.header.stamp.sec + m.header.stamp.nanosec * 1e-9
                    if t < t0:
                        before[r].append((m.pose.position.x, m.pose.position.y))
    assert estop == [True, False], estop      # held from start-up, released at the start
    for j, r in enumerate(result['robots']):
        x0, y0, _ = result['initial'][j]
        assert len(before[r]) >= 3, f'{r}: recorded too little before the start'
        assert all(abs(x - x0) < 1e-9 and abs(y - y0) < 1e-9 for x, y in before[r]), r


@pytest.mark.slow
def test_a_convoy_that_does_not_start_says_why(tmp_path):
    """follower_1 (only it, from a node section of the params file) expects another world
    frame, so it rejects every mocap sample and never runs; follower_2 then never gets a
    delay. The runner fails and prints, for each silent robot, its last status and the end
    of its node's log."""
    data = yaml.safe_load((Path(ROOT) / 'config' / 'convoy.yaml').read_text())
    data['/follower_1'] = {'ros__parameters': {'world_frame': 'elsewhere'}}
    params = tmp_path / 'params.yaml'
    params.write_text(yaml.safe_dump(data))
    run = Run(tmp_path, '--duration', '5', '--quiet', '--start-timeout', '6',
              '--params-file', str(params))
    rc = run.finish(timeout=300)
    text = run.text()
    assert rc == 1, text
    assert "no control output from ['khepera1', 'khepera2']" in text, text
    lines = text.splitlines()
    k1 = next(i for i, ln in enumerate(lines) if ln.startswith('  khepera1 (follower_1): last'))
    assert 'own pose' in lines[k1], text                 # what it is waiting for
    assert lines[k1 + 1].startswith('    | '), text        # and its log
    assert 'frame' in '\n'.join(lines[k1:k1 + 5]), text   # the rejections, in its log
    assert any(ln.startswith('  khepera2 (follower_2): last') and 'delay' in ln
               for ln in lines), text


def test_a_node_never_discovered_is_shown_with_its_log_and_stacks(tmp_path, monkeypatch):
    """What a discovery timeout prints about a child that is alive but unseen: its pid,
    that it runs, the end of its log, and every thread's Python stack (SIGUSR1, which each
    node's main loop registers with faulthandler): the real khepera_sim here."""
    monkeypatch.setenv('PYTHONPATH', ROOT)
    runner = Runner(parse_args(['--robots', '1', '--log-dir',
                                str(tmp_path / 'logs'), '--quiet']))
    if runner.domain_lease is not None:
        monkeypatch.delenv('ROS_DOMAIN_ID')   # the runner set it for itself
    sim = next(c for c in runner.plan.children if c.name == 'khepera_sim_0')
    try:
        runner.procs.start(sim.name, child_argv(sim, runner.plan), 'sim')
        log = runner.procs.logs[sim.name]
        deadline = time.monotonic() + 60
        while '-> /vrpn_mocap/khepera0/pose' not in log.read_text(errors='replace'):
            assert runner.procs._reap(sim.name) is None, log.read_text()
            assert time.monotonic() < deadline, log.read_text()
            time.sleep(0.05)
        text = discovery.why_unseen(runner.procs, ['khepera_sim_0'])
        pid = runner.procs.procs[sim.name].pid
        assert f'khepera_sim_0: process {pid} running' in text, text
        assert '-> /vrpn_mocap/khepera0/pose' in text         # its log
        assert 'thread 0x' in text.lower() and 'File ' in text, text  # its stacks
        assert 'khepera_sim' in text
    finally:
        codes = runner.procs.stop_all(10.0)
        if runner.domain_lease is not None:
            runner.domain_lease.release()
    assert codes == {'khepera_sim_0': 0}, runner.procs.tail(sim.name)


HANG_ONCE = """#!/bin/sh
# the first start of this child never creates its node; the second runs it
if [ ! -e "$0.started" ]; then
  touch "$0.started"
  echo "hang-once: sleeping instead of starting"
  exec sleep 600
fi
exec "$@"
"""


@pytest.mark.slow
def test_a_child_nobody_discovers_is_shown_and_restarted_once(tmp_path):
    """khepera_sim_1 runs under a --prefix that, the first time, sleeps instead of starting
    the node: the runner prints that it is alive but unseen, with its log, restarts it
    after --restart-unseen s, and the convoy (two robots) then runs to its end."""
    wrapper = tmp_path / 'hang_once.sh'
    wrapper.write_text(HANG_ONCE)
    wrapper.chmod(0o755)
    run = Run(tmp_path, '--robots', '2', '--duration', '3', '--speed', '2', '--restart-unseen', '5',
              '--form-threshold', '1.0',   # 3 s is too short to form; it must run
              '--prefix', f'khepera_sim_1={wrapper}')
    rc = run.finish(timeout=300)
    text = run.text()
    assert rc == 0, text
    warning = next((ln for ln in text.splitlines() if 'not discovered after' in ln), '')
    # on a loaded machine a child still starting can be unseen then too and is restarted
    # with it (beside a busy loop one .ci/run failed the check for khepera_sim_1 alone)
    assert "'khepera_sim_1'" in warning and 'restarting them once' in warning, text
    assert 'khepera_sim_1: process' in text and 'running' in text
    assert 'hang-once: sleeping instead of starting' in text
    assert 'khepera_sim_1: publishers seen here of its topics: /vrpn_mocap/khepera1/pose 0' \
        in text
    assert 'khepera_sim_1 restarted' in text
    result = json.loads(run.json.read_text())
    assert 'khepera_sim_1' in result['restarted'], result['restarted']
    assert result['exit_codes']['khepera_sim_1'] == 0
    assert (tmp_path / 'logs' / 'khepera_sim_1.1.log').exists()


def test_prefix_for_an_unknown_child_is_refused(tmp_path):
    p = subprocess.run([sys.executable, '-m', 'formation_ros.convoy', '--prefix',
                        'follower_9=valgrind', '--log-dir', str(tmp_path)],
                       env=dict(os.environ, PYTHONPATH=ROOT), capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 2, p.stderr
    assert "--prefix for ['follower_9']" in p.stderr and 'follower_2' in p.stderr


@pytest.mark.slow
def test_a_monitor_slower_than_the_convoy_holds_the_clock_and_misses_nothing(tmp_path):
    """Regression (found with two busy loops on 2 cores): the runner's monitor fell
    seconds behind the convoy, saw the end of the run on /clock before the data, and
    scored 40 of the 50 steps a second. Here every monitor callback sleeps 0.5 ms, far
    slower than the convoy at 4x: the clock must wait for the monitor's progress, and the
    run must score every step and the offline prediction's figures."""
    run = Run(tmp_path, '--duration', '5', '--speed', '4', '--quiet', '--form-threshold',
              '1.0', '--monitor-cost', '0.0005')
    rc = run.finish(timeout=300)
    assert rc == 0, run.text()
    result = json.loads(run.json.read_text())
    for row, off in zip(result['rows'], result['offline']):
        assert row['samples'] >= 5 * 50, (row, run.text())
        for k in ('rms_distance', 'rms_orientation', 'rms_observation'):
            assert row[k] == pytest.approx(off[k], rel=0.01), (k, row, off)
    clock_log = (tmp_path / 'logs' / 'sim_clock.log').read_text()
    # 3 robots' steps, their simulators' acknowledgements, the reference and the monitor
    assert 'waiting for 8 pace stream(s)' in clock_log, clock_log
