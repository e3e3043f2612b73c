"""WALL CLOCK (issue 11, 9): a robot node that is itself stopped does not fault on its inputs.

The one behaviour here exists only on wall time: a follower node on the system clock, fed
by the test's World (mocap at 100 Hz, reference, the robot ahead), is SIGSTOPped for 0.3 s
and continued while every input keeps publishing: its samples wait in its queue, and it
must not report an input stale. A real 0.3 s blackout of its mocap is still caught at the
pose timeout. The sleeps below are the stimuli (how long the process or the mocap is
stopped), never synchronisation: every wait is on an event with a deadline. A cycle in
which this test process itself stalled (its inputs then really went silent) does not
count; three that do must pass.
"""
from __future__ import annotations

import os
import signal
import time
from collections import deque

import pytest

from _nodes_support import NodeProcess, World, node_cmd, wait_for  # noqa: I100
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: I100
from formation_ros.contract import RELIABLE_QOS  # noqa: I100

pytestmark = pytest.mark.dds

POSE_TIMEOUT = 0.2          # pose_timeout's default
STOP_S = 0.3


class TimedWorld(World):
    """The World, with the time of each of its publishing ticks (to tell a stall of this
    test process, which would silence the inputs for real, from the node's own stop), of
    its last own-mocap sample, and the node's status and /diagnostics as they arrive."""

    def __init__(self, *args, **kwargs):
        self.tick_times: deque = deque(maxlen=100000)
        self.last_own_pub = None
        self.statuses: deque = deque(maxlen=10000)  # (monotonic, level, message)
        self.diag: dict[str, str] = {}
        self.diag_times: deque = deque(maxlen=1000)
        super().__init__(*args, **kwargs)
        n = self.node
        n.create_subscription(DiagnosticStatus, f'/{self.name}/status', self._on_status,
                              RELIABLE_QOS)
        n.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, RELIABLE_QOS)

    def _tick(self) -> None:
        mono = time.monotonic()
        self.tick_times.append(mono)
        super()._tick()
        if self.own_on:
            self.last_own_pub = mono

    def _on_status(self, msg: DiagnosticStatus) -> None:
        self.statuses.append((time.monotonic(), msg.level, msg.message))

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            if st.hardware_id == self.name:
                self.diag = {kv.key: kv.value for kv in st.values}
                self.diag_times.append(time.monotonic())

    def fresh_diag(self, after: float | None = None, timeout: float = 3.0) -> dict[str, str]:
        """The first /diagnostics of the robot received after ``after`` (default: now)."""
        after = time.monotonic() if after is None else after
        wait_for(lambda: self.diag_times and self.diag_times[-1] > after, timeout)
        return dict(self.diag)

    def largest_gap(self, t0: float, t1: float) -> float:
        ts = [t for t in list(self.tick_times) if t0 <= t <= t1]
        return max((b - a for a, b in zip(ts, ts[1:])), default=float('inf'))


@pytest.fixture
def follower(tmp_path):
    w = TimedWorld(index=1, lag=3.5)
    p = NodeProcess(node_cmd('follower', 'safety_distance:=0.0', index=1), tmp_path,
                    'follower1')
    try:
        assert w.wait_running(25), f'node never ran:\n{p.output()}'
        # past the start-up (reliable topics can pause while their matching completes):
        # 1 s of steps, with no fault, before anything is stopped
        for _ in range(10):
            t_ok = time.monotonic()
            assert wait_for(lambda: _commands_after(w, t_ok, 50), 20, 0.02), p.output()
            if not _faults_since(w, t_ok - 0.5):
                break
        else:
            pytest.fail(f'the node never ran 1 s without a fault:\n{p.output()}')
        # what the tests judge starts here: a start-up under load can have a fault of its
        # own (an own pose 0.22 s old before the first step, once beside a busy loop)
        p.clean_from = len(p.output())
        p.base_diag = w.fresh_diag(after=time.monotonic(), timeout=5)
        yield w, p
    finally:
        if p.alive():
            os.kill(p.proc.pid, signal.SIGCONT)     # never leave it stopped
        p.stop()
        w.close()


def _faults_since(w: World, mono: float, until: float = float('inf')) -> list[str]:
    return [m for t, _, m in list(w.statuses) if mono <= t <= until and m.startswith('fault')]


def _commands_after(w: World, mono: float, n: int) -> bool:
    return len([c for c in w.cmds_since(mono) if abs(c[1]) > 1e-6]) >= n


#: a stall of the test's own publishing longer than this silences the inputs for real, and
#: such a cycle does not count (largest gap between its 100 Hz ticks across a cycle,
#: measured 0.013-0.071 s, once 0.101 s with a convoy test running beside it)
RIG_GAP = 0.1


@pytest.mark.slow
def test_sigstop_of_the_node_is_not_an_input_blackout(follower):
    w, p = follower
    clean = attempts = 0
    while clean < 3:
        attempts += 1
        assert attempts <= 8, f"the test's publisher stalled in {attempts - 1 - clean} cycles"
        t_stop = time.monotonic()
        os.kill(p.proc.pid, signal.SIGSTOP)
        time.sleep(STOP_S)                       # the stimulus: 0.3 s not running
        os.kill(p.proc.pid, signal.SIGCONT)
        t_cont = time.monotonic()
        # it goes on stepping: 25 non-zero commands (0.5 s at 50 Hz) after the resume
        assert wait_for(lambda: _commands_after(w, t_cont, 25), 10, 0.02), p.output()[-3000:]
        t_end = time.monotonic()
        if w.largest_gap(t_stop - POSE_TIMEOUT, t_end) > RIG_GAP:
            continue                             # this process stalled: inputs really silent
        clean += 1
        assert _faults_since(w, t_stop, t_end) == [], p.output()[-3000:]
    # the node saw its stops as such, and no watchdog fired
    t_diag = time.monotonic()
    d = w.fresh_diag(after=t_diag, timeout=5)
    assert int(d['starvations']) >= attempts, d
    assert float(d['starved_s']) >= attempts * (STOP_S - 0.05), d
    if attempts == 3:                            # every cycle counted: not one stale input
        assert 'stale' not in p.output()[p.clean_from:], p.output()[-3000:]
        b = p.base_diag
        for key in ('own_pose', 'predecessor_pose', 'reference', 'delay_chain'):
            assert d[f'{key}.stale_count'] == b[f'{key}.stale_count'], (key, b, d)
        assert d['faults'] == b['faults'], (b, d)


def test_a_real_0_3_s_mocap_blackout_is_still_caught(follower):
    w, p = follower
    # a starvation just before, so the blackout comes right after one
    os.kill(p.proc.pid, signal.SIGSTOP)
    time.sleep(STOP_S)
    os.kill(p.proc.pid, signal.SIGCONT)
    t_cont = time.monotonic()
    assert wait_for(lambda: _commands_after(w, t_cont, 10), 10), p.output()[-3000:]
    w.own_on = False
    t_b = time.monotonic()
    time.sleep(STOP_S)                           # the stimulus: 0.3 s without mocap
    t_last = w.last_own_pub                      # the last sample before the blackout
    w.own_on = True
    t_back = time.monotonic()
    assert wait_for(lambda: _faults_since(w, t_b), 5), p.output()[-3000:]
    assert any('own pose stale' in m for m in _faults_since(w, t_b)), _faults_since(w, t_b)
    z = w.first_zero_after(t_b)
    assert z is not None and t_last <= t_b
    # stopped at the pose timeout after the last sample: measured 0.201-0.235 s (16 runs,
    # the 2-core machine at load 10)
    assert POSE_TIMEOUT - 0.005 <= z - t_last <= POSE_TIMEOUT + 0.15, (z - t_last, z - t_b)
    # and it resumes once the mocap is back
    assert wait_for(lambda: _commands_after(w, t_back, 10), 10), p.output()[-3000:]
    assert sum('fault: own pose stale' in ln
               for ln in p.output()[p.clean_from:].splitlines()) == 1
